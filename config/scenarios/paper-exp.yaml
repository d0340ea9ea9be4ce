# The paper's experiment (RESULTS, "Experimental results: both approaches"; docs/design.md).
# Poses are the target frame in the camera optical frame, c_M_o: translation [m], rotation vector [rad].
name: paper-exp
description: "Martinet et al. experiment: target from (-0.253, -0.101, 1.5) m to (0, 0, 0.75) m rotated theta_x about x"
dt: 0.04                       # sampling period [s], image acquisition at 25 Hz
max_iterations: 200            # the paper: convergence at around 200 iterations
initial:
  translation: [-0.253, -0.101, 1.500]
  rotation: [0.0, 0.0, 0.0]
desired:
  translation: [0.0, 0.0, 0.750]
  rotation: [0.2617993877991494, 0.0, 0.0]   # theta_x = 15 deg, the case the paper plots
theta_x_deg: [10, -10, 15, -15, -20]         # the desired theta_x the paper tested (--theta-x DEG)
