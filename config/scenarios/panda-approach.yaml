# The paper's experiment scaled to the Franka panda's reach (0.855 m): from its "ready" pose the
# camera looks down; the target starts 0.9 m away, off-centre, and is to be seen 0.5 m straight
# ahead rotated 15 deg about x. (The paper's own 0.75 m approach is beyond the panda's reach.)
name: panda-approach
description: "Paper-like approach within the panda's workspace: (-0.1, -0.05, 0.9) m -> (0, 0, 0.5) m, theta_x = 15 deg"
dt: 0.04
max_iterations: 200
initial:
  translation: [-0.100, -0.050, 0.900]
  rotation: [0.0, 0.0, 0.0]
desired:
  translation: [0.0, 0.0, 0.500]
  rotation: [0.2617993877991494, 0.0, 0.0]
theta_x_deg: [10, -10, 15, -15, -20]
