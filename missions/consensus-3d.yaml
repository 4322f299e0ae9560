# Consensus in 3-D (Example 1): six vehicles at different heights gather over a ring graph.
# Consensus needs no targets; they gather about the average of the starts. Alone the law would
# bring them to one point; as spheres of agent_radius (below) they stop when they touch, each
# keeping its position error (below) from the others, so the mission counts as done when
# neighbours are 3.5 m apart (RMS over the ring's edges): as tight as that guard packs them.
swarmlink: 1
name: consensus-3d
control:
  task: consensus
  gain: 0.5          # 1/s
  max_speed: 1.5     # m/s
  rate_hz: 20
graph: ring
vehicles:
  - {id: c1, start: [8.0, 0.0, -4.0]}
  - {id: c2, start: [4.0, 7.0, -6.0]}
  - {id: c3, start: [-4.0, 7.0, -8.0]}
  - {id: c4, start: [-8.0, 0.0, -10.0]}
  - {id: c5, start: [-4.0, -7.0, -8.0]}
  - {id: c6, start: [4.0, -7.0, -6.0]}
# position_error / vertical_position_error: how far PX4 SITL's estimates were measured off the
# truth (99th percentiles, README "What holds on real PX4"); margin covers the larger one
# plus a control step, as validate asks.
avoidance: {agent_radius: 1.0, margin: 1.35, position_error: 0.75, vertical_position_error: 1.25}
convergence: {tolerance_m: 3.5, timeout_s: 120}
