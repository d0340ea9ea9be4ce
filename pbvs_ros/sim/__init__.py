"""The PyBullet world: robot, end-effector camera and LED target, and the frame schedule (no rclpy).

- `render`: the pinhole camera as PyBullet projection/view matrices, the LED scene, mono8 exposure.
- `robot`: the kinematic ("perfect") robot executing joint-velocity or camera-twist commands.
- `world`: robot + camera + target advanced frame by frame in sim time, placed from a scenario.
- `schedule`: the frame schedule of the sim node: its startup readers, frame 0's wait, lockstep answers.

The robot's kinematic model itself is `pbvs_ros.robot.kinematics`, shared with the controller.
"""
