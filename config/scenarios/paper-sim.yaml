# The paper's Matlab simulation of the first approach (RESULTS, eq. 25), numbers as printed:
# S = (X, theta), X in metres, theta a rotation vector in radians (1.047 = 60 deg).
name: paper-sim
description: "Martinet et al. simulation, eq. (25): S_i -> S_f"
dt: 0.04
max_iterations: 400
initial:
  translation: [-1.691, -1.978, -0.691]
  rotation: [1.047, 0.0, -1.047]
desired:
  translation: [-0.150, -2.589, -0.076]
  rotation: [-1.034, 1.561, -0.007]
