# The paper's Fig. 3 case: relative-position formation control of three vehicles with velocity
# saturation (max_speed 1 m/s) and one obstacle in the way. The vehicles start in a north-south
# line and must end evenly spaced on an east-west line; r1's path crosses the obstacle.
# Positions are NED metres in the mission frame (north, east, down): down -5 is 5 m up.
swarmlink: 1
name: paper-fig3
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
control:
  task: relative_position
  kinematics: single_integrator
  gain: 1.0          # multiplies f_i; 1/s for this task
  max_speed: 1.0     # m/s (nu_max)
  rate_hz: 20
graph: complete
vehicles:
  - {id: r1, start: [-9.0, 0.0, -5.0], target: [0.0, -4.0, -5.0]}
  - {id: r2, start: [0.0, 0.0, -5.0],  target: [0.0, 0.0, -5.0]}
  - {id: r3, start: [9.0, 0.0, -5.0],  target: [0.0, 4.0, -5.0]}
obstacles:
  - {center: [-4.5, -2.0, -5.0], radius: 1.2}
# position_error / vertical_position_error: how far PX4 SITL's estimates were measured off the
# truth (99th percentiles, README "What holds on real PX4"); margin covers the horizontal one
# plus a control step, as validate asks (the obstacle is centred on the plane flown).
avoidance: {trigger_distance: 3.0, blend_rate: 3.0, margin: 0.8, agent_radius: 0.0,
            position_error: 0.75, vertical_position_error: 1.25}
convergence: {tolerance: 0.01, timeout_s: 120}
