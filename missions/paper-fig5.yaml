# The paper's Fig. 5 case: distance-based formation control of three unicycles (eqs. 9-11)
# into an equilateral triangle with 5 m sides. The paper tamed |f| ~ 1e4 with a gain of 1e-4;
# here forward speed and yaw rate are saturated instead (max_speed, max_yaw_rate), which keeps
# the convergence proof (see swarmlink/control/law.py) and flies at realistic speeds.
swarmlink: 1
name: paper-fig5
control:
  task: distance
  kinematics: unicycle
  gain: 0.05          # 1/(m^2 s): the distance flow grows with the cube of the error
  max_speed: 1.0      # m/s forward speed limit
  max_yaw_rate: 1.0   # rad/s
  rate_hz: 20
graph: complete
vehicles:
  # Targets only define the side lengths (5 m); the triangle may end anywhere, rotated.
  - {id: u1, start: [0.0, 0.0, -5.0],  target: [0.0, 0.0, -5.0],    heading: 0.0}
  - {id: u2, start: [1.0, 9.0, -5.0],  target: [0.0, 5.0, -5.0],    heading: 3.1416}
  - {id: u3, start: [-7.0, 3.0, -5.0], target: [4.330, 2.5, -5.0],  heading: 1.5708}
convergence: {tolerance_m: 0.1, timeout_s: 120}   # 10 cm of RMS side-length error
