"""Rosbag2-compatible MCAP bags (ROS 2 Jazzy): write, read, metadata.yaml, reindex and recover.

A bag is a directory `<bag>/` holding `<bag>_0.mcap`, `<bag>_1.mcap`, ... (one per split) and
`metadata.yaml`, written item by item as rosbag2 Jazzy writes them:
MCAP profile `ros2`; one `ros2msg` schema per type (msgdefs.py); one `cdr` channel per topic with
the metadata `offered_qos_profiles` (YAML, version 9 encoding) and `topic_type_hash`; chunks with
message indexes, summary and statistics; a `rosbag2` metadata record with the bag's metadata; and
metadata.yaml version 9. A bare `.mcap` file is read as a bag of one file.

Times are integer nanoseconds: `log_time` is the receive time, `publish_time` the source time.

One job a module: qos.py (QoS profiles), metadata.py (topics, files, metadata.yaml), writer.py
(BagWriter), reader.py (Bag), recovery.py (salvage, reindex), errors.py, delivery.py (Delivery:
what never reached the recorder, from the DDS sequence numbers); msgdefs.py (message definitions
and type hashes), integrity.py (the record-by-record check of an MCAP file) and crc.py (the
CRC-32 of both, zlib-ng's when installed).
Callers use the names below from the package (`from pbvs_ros import rosbag; rosbag.Bag(...)`);
msgdefs and integrity are imported as modules.

Pure: mcap and yaml only, no rclpy.
"""
from pbvs_ros.rosbag.delivery import Delivery, Gap
from pbvs_ros.rosbag.errors import BagError, BagExistsError, BagWriteError, DamagedBagError, TruncatedBagError
from pbvs_ros.rosbag.metadata import (
    METADATA_FILE, METADATA_VERSION, ROS_DISTRO, STORAGE_ID, FileInfo, TopicInfo, bag_metadata, dump_metadata,
    read_metadata_file, write_metadata_file,
)
from pbvs_ros.rosbag.qos import (
    INFINITE_NS, dump_qos_profiles, duration, duration_ns, load_qos_profiles, normalize_qos, qos_profile,
)
from pbvs_ros.rosbag.reader import Bag, BagMessage, Skipped, check_file, mcap_files
from pbvs_ros.rosbag.recovery import Recovery, listed_topics, reindex, salvage_file
from pbvs_ros.rosbag.writer import (
    COMPRESSIONS, DEFAULT_CHUNK_SIZE, LIBRARY, MIN_SPLIT_SIZE, PROFILE, RESERVE_FILE, RESERVE_SIZE, BagWriter,
    check_writer_options, default_schema,
)

__all__ = [
    "Delivery", "Gap",
    "BagError", "BagExistsError", "BagWriteError", "DamagedBagError", "TruncatedBagError",
    "METADATA_FILE", "METADATA_VERSION", "ROS_DISTRO", "STORAGE_ID", "FileInfo", "TopicInfo", "bag_metadata",
    "dump_metadata", "read_metadata_file", "write_metadata_file",
    "INFINITE_NS", "dump_qos_profiles", "duration", "duration_ns", "load_qos_profiles", "normalize_qos", "qos_profile",
    "Bag", "BagMessage", "Skipped", "check_file", "mcap_files",
    "Recovery", "listed_topics", "reindex", "salvage_file",
    "COMPRESSIONS", "DEFAULT_CHUNK_SIZE", "LIBRARY", "MIN_SPLIT_SIZE", "PROFILE", "RESERVE_FILE", "RESERVE_SIZE",
    "BagWriter", "check_writer_options", "default_schema",
]
