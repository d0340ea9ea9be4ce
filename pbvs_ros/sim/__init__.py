"""The PyBullet world: robot, end-effector camera and LED target (no rclpy)."""
