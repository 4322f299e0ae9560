# Distance-based formation in 3-D (Example 3): four vehicles form a regular tetrahedron with
# 6 m edges; the complete graph on a tetrahedron is infinitesimally rigid in 3-D. Only the
# distances matter, so the tetrahedron may end up anywhere and turned any way.
swarmlink: 1
name: distance-3d
control:
  task: distance
  gain: 0.02          # 1/(m^2 s)
  max_speed: 1.0
  rate_hz: 20
graph: complete
vehicles:
  - {id: d1, start: [0.0, 0.0, -4.0],  target: [0.0, 0.0, -5.0]}
  - {id: d2, start: [5.0, 1.0, -5.0],  target: [6.0, 0.0, -5.0]}
  - {id: d3, start: [1.0, 6.0, -6.0],  target: [3.0, 5.196, -5.0]}
  - {id: d4, start: [2.0, 3.0, -10.0], target: [3.0, 1.732, -9.899]}
convergence: {tolerance_m: 0.1, timeout_s: 120}   # 10 cm of RMS edge-length error
