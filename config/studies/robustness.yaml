# How far the laws hold beyond the paper's perfect conditions (docs/design.md "Studies"): both laws
# on the paper's experiment at theta_x = 15 deg through the whole graph, each condition changing one
# thing at a time from the nominal run (a kinematic robot, no delay, an exact camera_info, a still
# target): 2 laws x 7 conditions = 14 runs.
name: robustness
base:
  scenario: paper-exp
grid:
  law: [task_function, screw]
  theta_x: [15]                # [deg], the case the paper plots
conditions:
  nominal: {}
  # look-and-move delay: the command answering frame k moves the robot from frame k + d on
  # (the controller is told the same d, as `pbvs launch -p sim.command_delay_frames:=d` does)
  delay-1: {sim.command_delay_frames: 1}
  delay-2: {sim.command_delay_frames: 2}
  # the published camera_info's fx, fy are the true ones times (1 + focal): a 2 % and a 5 % error
  focal-2%: {sim.camera_info_error.focal: 0.02}
  focal-5%: {sim.camera_info_error.focal: 0.05}
  # PyBullet's motors, with their lag and effort limits, instead of a perfect robot
  dynamic: {sim.robot_dynamics: dynamic}
  # the target moving at 0.05 m/s along the goal camera's x axis (the world's -y at theta_x = 15 deg),
  # as test/test_following_target.py does: the loop lags by v / lambda and never holds the goal
  moving-target: {sim.target.motion: linear, sim.target.speed: 0.05, sim.target.direction: [0.0, -1.0, 0.0]}
