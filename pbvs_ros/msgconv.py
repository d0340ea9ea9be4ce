"""Conversions between ROS messages and numpy arrays, for nodes, commands, benchmarks and tests.

Poses are (4, 4) homogeneous transforms, twists (6,) arrays linear first (vx, vy, vz, wx, wy, wz),
in the units of the messages (m, rad, m/s, rad/s). No rclpy: only the message classes.
"""
from __future__ import annotations

import struct

import numpy as np
from geometry_msgs.msg import Pose, Twist

from pbvs_ros.control import se3


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """(4, 4) transform of a geometry_msgs/Pose (quaternion x, y, z, w).

    ValueError naming the orientation if its quaternion is far from unit norm (se3.checked_quaternion).
    """
    p, q = pose.position, pose.orientation
    try:
        quaternion = se3.checked_quaternion([q.x, q.y, q.z, q.w])
    except ValueError as error:
        raise ValueError(f"orientation: {error}") from None
    return se3.transform(se3.quaternion_to_matrix(quaternion), [p.x, p.y, p.z])


def matrix_to_pose(M: np.ndarray) -> Pose:
    """geometry_msgs/Pose of a (4, 4) transform."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in M[:3, 3])
    x, y, z, w = se3.matrix_to_quaternion(M[:3, :3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = float(x), float(y), float(z), float(w)
    return pose


def twist_to_array(twist: Twist) -> np.ndarray:
    """(6,) array (vx, vy, vz, wx, wy, wz) of a geometry_msgs/Twist."""
    return np.array([twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z])


def array_to_twist(xi: np.ndarray) -> Twist:
    """geometry_msgs/Twist of a (6,) array (linear first)."""
    twist = Twist()
    twist.linear.x, twist.linear.y, twist.linear.z = (float(v) for v in xi[:3])
    twist.angular.x, twist.angular.y, twist.angular.z = (float(v) for v in xi[3:])
    return twist


def header_stamp_ns(serialized: bytes) -> int:
    """The header stamp [ns] of a serialized message that starts with a std_msgs/Header (Image,
    TwistStamped, PoseStamped, PolygonStamped ...): its first field, after the 4-byte CDR encapsulation."""
    byte_order = "<" if serialized[1] & 1 else ">"  # encapsulation 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(byte_order + "iI", serialized, 4)
    return sec * 1_000_000_000 + nanosec
