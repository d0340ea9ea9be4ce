"""The PyBullet world: robot, end-effector camera and LED target (no rclpy).

- `render`: the pinhole camera as PyBullet projection/view matrices, the LED scene, mono8 exposure.
- `robot`: the kinematic ("perfect") robot executing joint-velocity or camera-twist commands.
- `world`: robot + camera + target advanced frame by frame in sim time, placed from a scenario.

The robot's kinematic model itself is `pbvs_ros.robot.kinematics`, shared with the controller.
"""
