"""msgdefs.py against the installed .msg files, rosbags' parser and type hashes, and mcap_ros2's decoder."""
from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import CameraInfo

from pbvs_ros.rosbag import msgdefs

DESIGN_TYPES = [
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
    "geometry_msgs/msg/PolygonStamped",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TwistStamped",
    "std_msgs/msg/Float64MultiArray",
    "sensor_msgs/msg/JointState",
    "rosgraph_msgs/msg/Clock",
]


def test_definition_starts_with_the_installed_msg_text_verbatim():
    encoding, text = msgdefs.definition("geometry_msgs/msg/PoseStamped")
    installed = (msgdefs.share_directory("geometry_msgs") / "msg" / "PoseStamped.msg").read_text()
    assert encoding == "ros2msg"
    assert text.startswith(installed)


def test_dependencies_once_each_sorted_depth_first_as_fields_spell_them():
    _, text = msgdefs.definition("geometry_msgs/msg/PoseStamped")
    headers = [line for line in text.split("\n") if line.startswith("MSG: ")]
    # PoseStamped: {geometry_msgs/Pose: {Point, Quaternion}, std_msgs/Header: {builtin_interfaces/Time}}
    assert headers == [
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    separator = "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
    header_msg = (msgdefs.share_directory("std_msgs") / "msg" / "Header.msg").read_text()
    assert separator + header_msg in text


@pytest.mark.parametrize("type_name", DESIGN_TYPES)
def test_schema_text_gives_rosbags_the_installed_type_hash(type_name):
    # rosbags parses the concatenated text alone; a missing or altered field would change RIHS01
    _, text = msgdefs.definition(type_name)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == msgdefs.type_hash(type_name)


@pytest.mark.parametrize("type_name", DESIGN_TYPES)
def test_type_hash_equals_rosbags_jazzy_typestore(type_name):
    assert msgdefs.type_hash(type_name) == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(type_name)


def test_schema_text_decodes_rclpy_bytes_with_mcap_ros2():
    msg = CameraInfo(height=480, width=640, distortion_model="plumb_bob")
    msg.header.frame_id = "camera_optical_frame"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    msg.d = [0.0] * 5
    msg.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
    _, text = msgdefs.definition("sensor_msgs/msg/CameraInfo")
    decoded = generate_dynamic("sensor_msgs/msg/CameraInfo", text)["sensor_msgs/msg/CameraInfo"](serialize_message(msg))
    assert (decoded.height, decoded.width, decoded.distortion_model) == (480, 640, "plumb_bob")
    assert decoded.header.frame_id == "camera_optical_frame"
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (12, 345)
    np.testing.assert_array_equal(decoded.k, msg.k)


def test_type_names_with_and_without_msg_namespace_split_alike():
    assert msgdefs.split_type_name("std_msgs/Header") == ("std_msgs", "msg", "Header")
    assert msgdefs.split_type_name("std_msgs/msg/Header") == ("std_msgs", "msg", "Header")
    with pytest.raises(ValueError):
        msgdefs.split_type_name("Header")


def test_unknown_package_raises_definition_not_found():
    with pytest.raises(msgdefs.DefinitionNotFound):
        msgdefs.definition("no_such_msgs/msg/Thing")
    assert msgdefs.type_hash("no_such_msgs/msg/Thing") == ""


def test_idl_only_types_fall_back_to_ros2idl_like_rosbag2(tmp_path, monkeypatch):
    share = tmp_path / "share"
    (share / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (share / "ament_index" / "resource_index" / "packages" / "idl_msgs").write_text("")
    (share / "idl_msgs" / "msg").mkdir(parents=True)
    outer = '#include "idl_msgs/msg/Inner.idl"\nmodule idl_msgs { module msg { struct Outer { idl_msgs::msg::Inner a; }; }; };\n'
    inner = "module idl_msgs { module msg { struct Inner { double x; }; }; };\n"
    (share / "idl_msgs" / "msg" / "Outer.idl").write_text(outer)
    (share / "idl_msgs" / "msg" / "Inner.idl").write_text(inner)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    msgdefs.share_directory.cache_clear()
    msgdefs.definition.cache_clear()
    try:
        encoding, text = msgdefs.definition("idl_msgs/msg/Outer")
    finally:
        msgdefs.share_directory.cache_clear()
        msgdefs.definition.cache_clear()
    separator = "=" * 80
    assert encoding == "ros2idl"
    assert text == f"{separator}\nIDL: idl_msgs/msg/Outer\n{outer}\n{separator}\nIDL: idl_msgs/msg/Inner\n{inner}"
