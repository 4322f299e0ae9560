# Relative-position formation in 3-D with several obstacles and vehicle-to-vehicle avoidance:
# two groups of three swap sides through a field of spheres, so their paths cross in the
# middle. Every other vehicle is a sphere of agent_radius (inflated by margin) to avoid.
swarmlink: 1
name: crossing-3d
control:
  task: relative_position
  gain: 0.5
  max_speed: 1.0
  rate_hz: 20
graph: [[a1, a2], [a2, a3], [a1, a3], [b1, b2], [b2, b3], [b1, b3], [a1, b1], [a2, b2], [a3, b3]]
vehicles:
  - {id: a1, start: [-10.0, -4.0, -5.0], target: [10.0, -4.0, -6.0]}
  - {id: a2, start: [-10.0, 0.0, -6.0],  target: [10.0, 0.0, -7.0]}
  - {id: a3, start: [-10.0, 4.0, -7.0],  target: [10.0, 4.0, -8.0]}
  - {id: b1, start: [10.0, -4.0, -6.0],  target: [-10.0, -4.0, -5.0]}
  - {id: b2, start: [10.0, 0.0, -7.0],   target: [-10.0, 0.0, -6.0]}
  - {id: b3, start: [10.0, 4.0, -8.0],   target: [-10.0, 4.0, -7.0]}
obstacles:
  - {center: [-5.0, -4.0, -5.5], radius: 1.0}   # on the a1/b1 lane
  - {center: [5.0, 0.0, -6.5], radius: 1.0}     # on the a2/b2 lane
  - {center: [0.0, 4.3, -7.5], radius: 1.0}     # on the a3/b3 lane, where they meet
# position_error / vertical_position_error: how far PX4 SITL's estimates were measured off the
# truth (99th percentiles, README "What holds on real PX4"); margin covers the larger one plus
# a control step, as validate asks (spheres are met from any direction in 3-D).
avoidance: {trigger_distance: 3.0, blend_rate: 3.0, margin: 1.3, agent_radius: 0.7,
            position_error: 0.75, vertical_position_error: 1.25}
convergence: {tolerance_m: 0.1, timeout_s: 150}   # 10 cm of RMS edge error
