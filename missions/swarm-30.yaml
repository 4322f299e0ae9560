# A 30-vehicle swarm opens from a flat ellipse into a circle of radius 20 m: a
# relative-position task over a ring graph (each vehicle hears only its two neighbours on the
# circle), with vehicle-to-vehicle avoidance. Ring order is the file order.
swarmlink: 1
name: swarm-30
control:
  task: relative_position
  # 1/s. On a ring lambda_max is 4, so gain*lambda_max/rate_hz = 0.2 (the sampled loop) and,
  # behind PX4's 0.6 s lag, gain*lambda_max*(response_time + 1/rate_hz) = 2.6 (validate's
  # "lagged loop"): at 2.0 (5.2) a ring flew a limit cycle at max_speed on the PX4-like mock.
  gain: 1.0
  max_speed: 2.0
  rate_hz: 20
graph: ring
vehicles:
  - {id: s01, start: [8.000, 0.000, -10.0], target: [20.000, 0.000, -10.0]}
  - {id: s02, start: [7.825, 6.237, -10.0], target: [19.563, 4.158, -10.0]}
  - {id: s03, start: [7.308, 12.202, -10.0], target: [18.271, 8.135, -10.0]}
  - {id: s04, start: [6.472, 17.634, -10.0], target: [16.180, 11.756, -10.0]}
  - {id: s05, start: [5.353, 22.294, -10.0], target: [13.383, 14.863, -10.0]}
  - {id: s06, start: [4.000, 25.981, -10.0], target: [10.000, 17.321, -10.0]}
  - {id: s07, start: [2.472, 28.532, -10.0], target: [6.180, 19.021, -10.0]}
  - {id: s08, start: [0.836, 29.836, -10.0], target: [2.091, 19.890, -10.0]}
  - {id: s09, start: [-0.836, 29.836, -10.0], target: [-2.091, 19.890, -10.0]}
  - {id: s10, start: [-2.472, 28.532, -10.0], target: [-6.180, 19.021, -10.0]}
  - {id: s11, start: [-4.000, 25.981, -10.0], target: [-10.000, 17.321, -10.0]}
  - {id: s12, start: [-5.353, 22.294, -10.0], target: [-13.383, 14.863, -10.0]}
  - {id: s13, start: [-6.472, 17.634, -10.0], target: [-16.180, 11.756, -10.0]}
  - {id: s14, start: [-7.308, 12.202, -10.0], target: [-18.271, 8.135, -10.0]}
  - {id: s15, start: [-7.825, 6.237, -10.0], target: [-19.563, 4.158, -10.0]}
  - {id: s16, start: [-8.000, 0.000, -10.0], target: [-20.000, 0.000, -10.0]}
  - {id: s17, start: [-7.825, -6.237, -10.0], target: [-19.563, -4.158, -10.0]}
  - {id: s18, start: [-7.308, -12.202, -10.0], target: [-18.271, -8.135, -10.0]}
  - {id: s19, start: [-6.472, -17.634, -10.0], target: [-16.180, -11.756, -10.0]}
  - {id: s20, start: [-5.353, -22.294, -10.0], target: [-13.383, -14.863, -10.0]}
  - {id: s21, start: [-4.000, -25.981, -10.0], target: [-10.000, -17.321, -10.0]}
  - {id: s22, start: [-2.472, -28.532, -10.0], target: [-6.180, -19.021, -10.0]}
  - {id: s23, start: [-0.836, -29.836, -10.0], target: [-2.091, -19.890, -10.0]}
  - {id: s24, start: [0.836, -29.836, -10.0], target: [2.091, -19.890, -10.0]}
  - {id: s25, start: [2.472, -28.532, -10.0], target: [6.180, -19.021, -10.0]}
  - {id: s26, start: [4.000, -25.981, -10.0], target: [10.000, -17.321, -10.0]}
  - {id: s27, start: [5.353, -22.294, -10.0], target: [13.383, -14.863, -10.0]}
  - {id: s28, start: [6.472, -17.634, -10.0], target: [16.180, -11.756, -10.0]}
  - {id: s29, start: [7.308, -12.202, -10.0], target: [18.271, -8.135, -10.0]}
  - {id: s30, start: [7.825, -6.237, -10.0], target: [19.563, -4.158, -10.0]}
avoidance: {trigger_distance: 2.0, blend_rate: 3.0, margin: 0.5, agent_radius: 0.5}
# 25 cm of RMS formation error: a V of 0.01 (2.6 cm) was below what PX4's position estimates
# (tenths of a metre off, README "What holds on real PX4") let a ring of 30 hold.
convergence: {tolerance_m: 0.25, timeout_s: 200}
