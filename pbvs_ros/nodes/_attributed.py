"""A subscription whose callback is told which publisher sent each message, and when it arrived.

Why this module exists: following one publisher of a topic (pbvs_ros.control.source_follower) needs the
publisher of every message, and rclpy 7.1 (Jazzy) does not give it: its MessageInfo holds
timestamps and sequence numbers only (the publisher gid came to rclpy later, ros2/rclpy#1465),
and its EventsExecutor raises SystemError for callbacks that take a MessageInfo at all. rcl
itself fills `rmw_message_info_t.publisher_gid` on every take. So this subscription is an rcl
subscription that no executor takes from: it is wrapped in an rclpy Waitable (which both the
EventsExecutor and the SingleThreadedExecutor run, in the node's own thread), whose take_data
calls `rcl_take_serialized_message` through ctypes with a message-info struct, and deserializes
the bytes with rclpy. The gid bytes are those of `endpoint_gid` in
`node.get_publishers_info_by_topic`, which names the publisher's node.

The ctypes structs mirror the Jazzy headers (rmw/types.h, rcutils/types/uint8_array.h,
rcutils/allocator.h) of the installed rmw 7.3 / rcutils 6.7; their sizes and offsets were checked
against those headers with a C compiler (rmw_message_info_t 64 bytes, publisher_gid at 32, gid data
of RMW_GID_STORAGE_SIZE = 16 bytes at 8; rcutils_uint8_array_t 64 bytes) and are asserted at import.
"""
from __future__ import annotations

import ctypes
import threading
from typing import Any, Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type
from rclpy.waitable import NumberOfEntities, Waitable

GID_SIZE = 16  # RMW_GID_STORAGE_SIZE in Jazzy's rmw/types.h
RCL_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401  # nothing to take (rcl/types.h)
# rmw grows the take buffer to the largest message taken and never shrinks it: one 48 MB command
# kept 48 MB for the node's life. A buffer grown beyond this (far above any pose, twist or joint
# command) is freed once its message is copied out.
RETAINED_BUFFER_BYTES = 1 << 20
# for a subscription of images (the recorder's): its take buffer follows the largest message, and
# one beyond this (far above a 4K mono8 image, 8 MB) is freed once copied out
RETAINED_IMAGE_BUFFER_BYTES = 32 * 2**20


class _Allocator(ctypes.Structure):
    """rcutils_allocator_t: four function pointers and a state pointer."""

    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p), ("reallocate", ctypes.c_void_p),
                ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):
    """rcutils_uint8_array_t (= rmw_serialized_message_t)."""

    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Gid(ctypes.Structure):
    """rmw_gid_t."""

    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):
    """rmw_message_info_t."""

    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64), ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


assert ctypes.sizeof(_MessageInfo) == 64 and _MessageInfo.publisher_gid.offset == 32 and _Gid.data.offset == 8
assert ctypes.sizeof(_SerializedMessage) == 64 and ctypes.sizeof(_Allocator) == 40

# rclpy's extension has loaded librcl and librcutils already: dlopen by soname returns those copies
_rcl = ctypes.CDLL("librcl.so")
_rcutils = ctypes.CDLL("librcutils.so")
_rcutils.rcutils_get_default_allocator.restype = _Allocator
_rcutils.rcutils_get_default_allocator.argtypes = []
_rcutils.rcutils_uint8_array_init.restype = ctypes.c_int32
_rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_SerializedMessage), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
_rcutils.rcutils_uint8_array_fini.restype = ctypes.c_int32
_rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
_rcl.rcl_take_serialized_message.restype = ctypes.c_int32
_rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage),
                                             ctypes.POINTER(_MessageInfo), ctypes.c_void_p]

# callback(message, publisher gid, arrival [ns]: the middleware's reception stamp, system clock)
AttributedCallback = Callable[[Any, bytes, int], None]
# raw: callback(serialized bytes, info) with the keys of rclpy's raw MessageInfo dict (recorder)
RawCallback = Callable[[bytes, dict], None]


class AttributedSubscription(Waitable):
    """A subscription of `node` whose callback gets (message, publisher gid, arrival ns), in the node's executor.

    `raw`: the callback gets (serialized bytes, info) instead, info with the keys of rclpy's
    MessageInfo (source_timestamp, received_timestamp, publication_sequence_number,
    reception_sequence_number) and publisher_gid: what a recorder needs, without deserializing,
    and on the EventsExecutor, which refuses rclpy's own subscriptions that take a MessageInfo.
    """

    def __init__(self, node: Node, msg_type: type, topic: str, callback: AttributedCallback | RawCallback, qos: QoSProfile,
                 raw: bool = False, retained_bytes: int = RETAINED_BUFFER_BYTES) -> None:
        super().__init__(node.default_callback_group)
        check_is_valid_msg_type(msg_type)  # imports the type support the rcl subscription needs
        self.msg_type, self.callback, self._node, self.raw = msg_type, callback, node, raw
        self.qos_profile = qos  # as rclpy's Subscription has it
        self.retained_bytes = retained_bytes  # a take buffer grown beyond this is freed after its message
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.topic = self.handle.get_topic_name()
        self._buffer = _SerializedMessage()
        self._init_buffer()
        self._info = _MessageInfo()
        self._index: int | None = None
        self._destroyed = False
        # the buffer is taken into and freed under this lock: destroy() from another thread than
        # the executor's (a test's listener spins in a thread) never frees it during a take
        self._buffer_lock = threading.Lock()
        node.add_waitable(self)

    def _init_buffer(self) -> None:
        """An empty buffer (no allocation yet: rmw sizes it at the first take)."""
        allocator = _rcutils.rcutils_get_default_allocator()
        if _rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 0, ctypes.byref(allocator)) != RCL_RET_OK:
            raise MemoryError("rcutils_uint8_array_init failed")

    def get_publisher_count(self) -> int:
        return self.handle.get_publisher_count()

    def take(self) -> tuple[Any, bytes, int] | tuple[bytes, dict] | None:
        """The next (message, publisher gid, arrival ns) from rcl ((serialized bytes, info) when raw),
        or None if there is none (or it is destroyed)."""
        with self._buffer_lock:
            if self._destroyed:
                return None
            with self.handle:
                ret = _rcl.rcl_take_serialized_message(self.handle.pointer, ctypes.byref(self._buffer), ctypes.byref(self._info), None)
            if ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                return None
            if ret != RCL_RET_OK:
                raise RuntimeError(f"rcl_take_serialized_message on {self.topic} failed with {ret}")
            data = ctypes.string_at(self._buffer.buffer, self._buffer.buffer_length)
            publisher, arrival = bytes(self._info.publisher_gid.data), self._info.received_timestamp
            info = self._info_dict(publisher) if self.raw else None
            if self._buffer.buffer_capacity > self.retained_bytes:
                _rcutils.rcutils_uint8_array_fini(ctypes.byref(self._buffer))
                self._init_buffer()
        if info is not None:
            return data, info
        return deserialize_message(data, self.msg_type), publisher, arrival

    def _info_dict(self, publisher: bytes) -> dict:
        """The message info of the last take, with the keys of rclpy's raw MessageInfo (raw mode)."""
        info = self._info
        return {"source_timestamp": info.source_timestamp, "received_timestamp": info.received_timestamp,
                "publication_sequence_number": info.publication_sequence_number,
                "reception_sequence_number": info.reception_sequence_number, "publisher_gid": publisher}

    def publisher_name(self, gid: bytes) -> str:
        """The fully qualified node name of the publisher `gid` on this topic, from the ROS graph."""
        for info in self._node.get_publishers_info_by_topic(self.topic):
            # the node's name reaches the graph after its endpoints (rmw's discovery info topic)
            if bytes(info.endpoint_gid) == gid and info.node_name != "_NODE_NAME_UNKNOWN_":
                return f"{info.node_namespace.rstrip('/')}/{info.node_name}"
        return f"a publisher whose node is not discovered yet (gid {gid.hex()})"

    def destroy(self) -> None:
        """Remove it from the node and free the rcl subscription and the buffer."""
        with self._buffer_lock:
            if self._destroyed:
                return
            self._destroyed = True
            _rcutils.rcutils_uint8_array_fini(ctypes.byref(self._buffer))
        if self in self._node.waitables:
            self._node.remove_waitable(self)
        self.handle.destroy_when_not_in_use()  # deferred while an executor still holds it

    # --- the Waitable interface the executors call ----------------------------------------------

    def __enter__(self) -> None:
        self.handle.__enter__()

    def __exit__(self, *exc: Any) -> None:
        self.handle.__exit__(*exc)

    def get_num_entities(self) -> NumberOfEntities:
        return NumberOfEntities(num_subs=1)

    def add_to_wait_set(self, wait_set: Any) -> None:
        self._index = wait_set.add_subscription(self.handle)

    def is_ready(self, wait_set: Any) -> bool:
        return self._index is not None and wait_set.is_ready("subscription", self._index)

    def take_data(self) -> None:
        """Take a message and run the callback on it here, in the executor's thread.

        The executors run `execute` later, as a Task in a further turn of their loop (the
        EventsExecutor's spin_once returns in between); running the callback at take time saves
        that turn on every message (docs/benchmarks.md).
        """
        taken = self.take()
        if taken is not None:
            self.callback(*taken)

    async def execute(self, taken: None) -> None:
        """Nothing left to do: take_data ran the callback."""
