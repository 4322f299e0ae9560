# Bearing-based formation in 3-D (Example 4): five vehicles form a square pyramid given only
# the directions between neighbours (scale and position follow from the starts). The graph is
# chosen infinitesimally bearing rigid in 3-D; validate checks that.
swarmlink: 1
name: bearing-3d
control:
  task: bearing
  gain: 0.5
  max_speed: 1.0
  rate_hz: 20
graph: [[p1, p2], [p2, p3], [p3, p4], [p4, p1], [p5, p1], [p5, p2], [p5, p3], [p5, p4]]
vehicles:
  - {id: p1, start: [3.0, -1.0, -5.0],  target: [4.0, -4.0, -5.0]}
  - {id: p2, start: [5.0, 5.0, -6.0],   target: [4.0, 4.0, -5.0]}
  - {id: p3, start: [-3.0, 2.0, -4.0],  target: [-4.0, 4.0, -5.0]}
  - {id: p4, start: [-4.0, -6.0, -5.0], target: [-4.0, -4.0, -5.0]}
  - {id: p5, start: [1.0, 0.0, -9.0],   target: [0.0, 0.0, -11.0]}
convergence: {tolerance_m: 0.25, timeout_s: 120}  # RMS sideways edge error; PX4 SITL holds 0.15-0.45 m
