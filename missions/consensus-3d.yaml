# Consensus in 3-D (Example 1): six vehicles at different heights meet at one point over a
# ring graph. Consensus needs no targets; the meeting point is the average of the starts.
# It is a rendezvous: the vehicles end at one point. That is fine in the simulator and with
# mock vehicles; real vehicles want relative_position, which keeps them apart.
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
convergence: {tolerance: 0.01, timeout_s: 120}
