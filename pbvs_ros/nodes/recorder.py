"""`recorder` node: records topics to a rosbag2-compatible MCAP bag, the serialized bytes as received.

Topics: `topics` (explicit names), or `all_topics`, or `regex`; minus `exclude_regex`. The graph is
polled every `discovery_period`; a selected topic is subscribed (raw, no deserialization) as soon as
the graph shows a publisher, however late it comes, with the QoS rosbag2 requests for the
publishers' offers: reliable if every publisher is reliable, else best effort; transient local if
every publisher is, else volatile. The channel stores the publishers' offered profiles and their
type hash. DDS discovery can show a publisher seconds after it was created: a first message
numbered above 1 by its (sole, volatile) publisher is reported as that many messages missed.

Messages lost in transport (a cut link, a writer's or the recorder's history overrun) show as gaps
in the DDS publication sequence numbers of a topic's sole publisher (rosbag/delivery.py): each gap
is logged as a warning naming the topic, the messages dropped and the topic's total (at most one
line per topic per second, the counts exact), and the totals are logged when the node stops. A
topic the discovery poll shows with several publishers is not checked from then on (`untracked`).

log_time = receive time on the node clock (sim time with use_sim_time), publish_time = the DDS
source timestamp. SIGINT / SIGTERM finish the bag (summary, metadata.yaml); after a SIGKILL,
`pbvs bag reindex BAG` keeps every complete chunk, and the chunk being built is closed at least
every `max_chunk_interval` of wall time, so a SIGKILL loses at most about that much.

A write that fails (disk full) closes the bag at once with everything written before it
(metadata.yaml included); the failure is logged once per topic with its counts, later messages
are counted as lost, and the node exits 1 when stopped.

Every parameter is read-only (applied when the node starts): a set is refused with
"read-only: restart the node".

Services (std_srvs/Trigger): `~/counts` answers JSON {topic: messages recorded} of the subscribed
topics (a launcher polls it to know every topic is subscribed), `~/split` starts the next file,
`~/status` answers JSON {"ok": bool, "lost": {topic: messages the bag writer failed to write},
"error": text, "missed": {topic: messages published before the subscription}, "dropped": {topic:
messages dropped in transport}, "untracked": [topics not checked for drops: several publishers]}
(success = ok; a topic without losses is absent from lost, missed and dropped).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import re
import sys
import time
from datetime import datetime
from typing import Any

from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from std_srvs.srv import Trigger

from pbvs_ros import exit_status, names, rosbag
from pbvs_ros.nodes._attributed import RETAINED_IMAGE_BUFFER_BYTES
from pbvs_ros.nodes._bagnode import explain_read_only, message_class, run
from pbvs_ros.nodes._ros import GuardedNode, Param, declare
from pbvs_ros.nodes._throttle import ThrottledWarnings

DRAIN_TIMEOUT = 5.0  # [s] the longest a stopped recorder takes what it had received
DRAIN_QUIET = 0.2  # [s] a drain ends when nothing received before the stop is taken within this

_PARAMS = [
    Param("output", "", "bag directory to create; empty: bags/rosbag2_<YYYY_MM_DD-HH_MM_SS>", per_run=True),
    Param("topics", [], "topics to record (full names); empty: see all_topics and regex", array_of=str, per_run=True),
    Param("all_topics", False, "record every topic (hidden ones only with include_hidden_topics)", per_run=True),
    Param("regex", "", "also record the topics whose full name matches this regular expression", per_run=True),
    Param("exclude_regex", "", "do not record the topics whose full name matches this regular expression", per_run=True),
    Param("include_hidden_topics", False, "with all_topics or regex, also record hidden topics (a name part starting with _)"),
    Param("compression", "none", "MCAP chunk compression", choices=rosbag.COMPRESSIONS, per_run=True),
    Param("chunk_size", rosbag.DEFAULT_CHUNK_SIZE, "MCAP chunk size [bytes]; a SIGKILL loses at most the chunk being built", 1, 2**31),
    Param("max_chunk_interval", 1.0, "close the chunk being built at least this often [s, wall]: what a SIGKILL can lose", 0.01, 3600.0),
    # rosbag2 refuses a split size below the storage's minimum, so 0 (never) stands apart from the range
    Param("max_bag_size", 0, "start the next .mcap file beyond this size [bytes]; 0: never split by size",
          rosbag.MIN_SPLIT_SIZE, 2**62, off=0, per_run=True),
    Param("max_bag_duration", 0.0, "start the next .mcap file beyond this span of log time [s]; 0: never", 0.0, 1e9, per_run=True),
    Param("overwrite", False, "replace an existing bag at output instead of refusing", per_run=True),
    Param("qos_depth", 100, "history depth of the recording subscriptions [messages]", 1, 100000),
    Param("discovery_period", 0.1, "period of the graph polling for new topics and publishers [s]", 0.01, 60.0),
]
# applied once, when the bag is opened and the graph first polled
PARAMS = [dataclasses.replace(p, read_only=True) for p in _PARAMS]


def default_output() -> str:
    """bags/rosbag2_<date>, rosbag2's default bag name, under the project's bags/ folder."""
    return os.path.join("bags", datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


def offered_profile(qos: QoSProfile) -> dict[str, Any]:
    """A publisher's QoS as rclpy reports it -> rosbag2 version-9 profile dict."""
    return rosbag.qos_profile(
        history=int(qos.history),
        depth=int(qos.depth),
        reliability=int(qos.reliability),
        durability=int(qos.durability),
        deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=int(qos.liveliness),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


def request_for_offers(offers: list[QoSProfile], depth: int) -> QoSProfile:
    """rosbag2's Rosbag2QoS::adapt_request_to_offers: a request compatible with every publisher."""
    reliable = bool(offers) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    latched = bool(offers) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Recorder(GuardedNode):
    """Subscribes raw to the selected topics and writes every message to a BagWriter."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("recorder", **node_kwargs)
        self.writer: rosbag.BagWriter | None = None
        self.p = declare(self, PARAMS)
        self.topics = {self._topic_name(t) for t in self.p["topics"]}
        self.regex = pattern(self.p["regex"], "regex")
        self.exclude = pattern(self.p["exclude_regex"], "exclude_regex")
        if not (self.topics or self.p["all_topics"] or self.regex):
            raise ValueError("nothing to record: give topics, all_topics:=true or a regex")
        self.writer = rosbag.BagWriter(
            self.p["output"] or default_output(),
            compression=self.p["compression"],
            chunk_size=self.p["chunk_size"],
            max_bag_size=self.p["max_bag_size"],
            max_bag_duration=int(self.p["max_bag_duration"] * 1e9),
            overwrite=self.p["overwrite"],
        )
        self.subscribed: dict[str, Any] = {}
        self._taken_before_stop = 0  # messages the drain took that came before the stop
        self._stopped_at: int | None = None  # [ns, system time] of the stop, while draining
        self._done_topics: set[str] = set()  # topics drained (a message after the stop came)
        self._skipped: set[str] = set()
        self._reported: set[str] = set()  # topics whose loss has been logged
        self.delivery = rosbag.Delivery()  # missed and dropped messages, from the sequence numbers
        self._unwarned: dict[str, int] = {}  # messages dropped since the topic's last warning
        self._drop_warnings = ThrottledWarnings(self.get_logger(), period=1.0)
        self.exit_code = exit_status.OK
        self._progress = sys.stderr.isatty()
        self._started = time.monotonic()
        self.create_service(Trigger, names.RECORDER_COUNTS, self._on_counts)
        self.create_service(Trigger, names.RECORDER_SPLIT, self._on_split)
        self.create_service(Trigger, names.RECORDER_STATUS, self._on_status)
        # graph polling, chunk closing and progress run on wall time: with use_sim_time, /clock
        # may not tick yet
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.p["discovery_period"], self._discover, clock=steady)
        self.create_timer(self.p["max_chunk_interval"], self._close_chunk, clock=steady)
        if self._progress:
            self.create_timer(0.5, self._print_progress, clock=steady)
        self.get_logger().info(f"recording to {self.writer.path}")
        self._discover()

    def _topic_name(self, topic: str) -> str:
        """The full name of one entry of `topics`; ValueError naming it when rcl refuses it."""
        try:
            return self.resolve_topic_name(topic, only_expand=True)
        except RCLError as error:
            raise ValueError(f"topics: {topic!r} is not a topic name ({str(error).split(', at ')[0]})") from None

    def set_parameters_atomically(self, parameter_list: list[Any]) -> Any:
        return explain_read_only(super().set_parameters_atomically(parameter_list))

    def selected(self, topic: str) -> bool:
        """Whether a topic of the graph is to be recorded."""
        if self.exclude is not None and self.exclude.fullmatch(topic):
            return False
        if topic in self.topics:
            return True
        if topic_or_service_is_hidden(topic) and not self.p["include_hidden_topics"]:
            return False
        return self.p["all_topics"] or (self.regex is not None and self.regex.fullmatch(topic) is not None)

    def _discover(self) -> None:
        if self._stopped_at is not None:
            return  # draining after a stop: no new topics
        for topic in self.subscribed:
            self._count_publishers(topic)
        for topic in list(self._unwarned):
            self._warn_dropped(topic)
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscribed or topic in self._skipped or not self.selected(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # the offers decide the QoS: wait for a publisher
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording it as {types[0]}")
            self._subscribe(topic, types[0], publishers)

    def _subscribe(self, topic: str, type_name: str, publishers: list[Any]) -> None:
        try:
            msg_type = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as error:
            self.get_logger().error(f"not recording {topic}: type {type_name} is not installed ({error})")
            self._skipped.add(topic)
            return
        offers = [info.qos_profile for info in publishers]
        hashes = {str(info.topic_type_hash) for info in publishers} - {"INVALID"}
        try:
            self.writer.add_topic(topic, type_name, [offered_profile(q) for q in offers], sorted(hashes)[0] if hashes else "")
        except rosbag.BagWriteError:
            self._report_loss()  # subscribed all the same: its messages are counted as lost
        except rosbag.BagError as error:
            self.get_logger().error(f"not recording {topic}: {error}")
            self._skipped.add(topic)
            return
        callback = functools.partial(self._on_message, topic)
        qos = request_for_offers(offers, self.p["qos_depth"])
        # raw, with its MessageInfo, on the EventsExecutor (nodes/_attributed.py): about 2.4 times less
        # CPU per small message than rclpy's raw subscription on the SingleThreadedExecutor
        self.subscribed[topic] = self.create_attributed_subscription(msg_type, topic, callback, qos, raw=True,
                                                                     retained_bytes=RETAINED_IMAGE_BUFFER_BYTES)
        self.delivery.subscribed(topic, len(publishers), qos.durability == DurabilityPolicy.VOLATILE)
        self.get_logger().info(f"subscribed to {topic} [{type_name}]")

    def _count_publishers(self, topic: str) -> None:
        """Tell the delivery check the topic's publisher count; say so when it stops checking the topic."""
        was_untracked = topic in self.delivery.untracked
        self.delivery.publishers(topic, self.count_publishers(topic))
        if not was_untracked and topic in self.delivery.untracked:
            self.get_logger().info(f"{topic} has several publishers: its messages dropped in transport are not counted any more")

    def drain(self, executor) -> None:
        """After a stop: take what the middleware had received before it. A message DDS has
        acknowledged to its publisher is no longer the publisher's to resend: untaken, it would be
        lost with this process (a burst, a recorder behind). A topic is done at its first message
        received after the stop (or without a reception time); the drain ends once DRAIN_QUIET
        passes without a message of before the stop, after DRAIN_TIMEOUT, or at a second signal
        (SIGINT, SIGTERM) later than StopSignals' REPEAT_AFTER; it says so if cut short."""
        signals = getattr(self, "stop_signals", None)
        self._stopped_at = getattr(signals, "first_ns", None) or time.time_ns()  # received_timestamp: system time
        self._done_topics: set[str] = set()
        start = time.monotonic()
        before, last_taken = self._taken_before_stop, start
        cut = ""
        while time.monotonic() - last_taken < DRAIN_QUIET:
            if time.monotonic() - start >= DRAIN_TIMEOUT:
                cut = f"after {DRAIN_TIMEOUT:g} s"
                break
            if signals is not None and signals.repeated():
                cut = "at a second signal"
                break
            executor.spin_once(timeout_sec=DRAIN_QUIET / 4)
            if self._taken_before_stop != before:
                before, last_taken = self._taken_before_stop, time.monotonic()
        taken = self._taken_before_stop
        self._stopped_at = None
        if cut:
            self.get_logger().warning(f"stopped taking what was received before the stop {cut} ({taken} messages taken): "
                                      "messages still held by the middleware are not in the bag")
        elif taken:
            self.get_logger().info(f"took {taken} messages received before the stop")

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if self._stopped_at is not None:
            received = int(info.get("received_timestamp") or 0)
            if topic in self._done_topics or not 0 < received <= self._stopped_at:
                self._done_topics.add(topic)  # received after the stop (or when, unknown): not the run's
                return
            self._taken_before_stop += 1
        now = self.get_clock().now().nanoseconds
        sequence = int(info.get("publication_sequence_number") or 0)
        gap = self.delivery.received(topic, sequence)
        if gap.missed:
            self.get_logger().warning(
                f"{topic}: its first {gap.missed} messages were published before the recorder subscribed "
                "(DDS discovery found the publisher late); they are not in the bag"
            )
        if gap.dropped:
            self._unwarned[topic] = self._unwarned.get(topic, 0) + gap.dropped
            self._warn_dropped(topic)
        try:
            self.writer.write(topic, data, now, info.get("source_timestamp") or now, sequence)
        except rosbag.BagWriteError:
            self._report_loss()
        except rosbag.BagError as error:
            self.get_logger().error(f"lost a message on {topic}: {error}")

    def _warn_dropped(self, topic: str) -> None:
        """One line for the messages of `topic` dropped since its last line, unless that line is
        less than a second old (the discovery poll logs them then): the counts stay exact."""
        def line() -> str:  # built only when logged: those dropped are then told
            dropped = self._unwarned.pop(topic)
            return (f"{topic}: {dropped} messages dropped in transport ({self.delivery.dropped[topic]} so far); "
                    "they are not in the bag")

        self._drop_warnings.warn(topic, line)

    def _close_chunk(self) -> None:
        try:
            self.writer.flush()
        except rosbag.BagWriteError:
            self._report_loss()
        except rosbag.BagError:
            pass  # closed: nothing to flush

    def _report_loss(self) -> None:
        """The recording failed: say so once per topic, with what it holds and what it lost."""
        self.exit_code = exit_status.FAILURE
        counts = self.writer.counts()
        for topic, lost in sorted(self.writer.lost.items()):
            if topic not in self._reported:
                self._reported.add(topic)
                self.get_logger().error(
                    f"recording failed: {topic}: {counts.get(topic, 0)} messages in the bag, {lost} lost so far ({self.writer.failure})"
                )

    def _on_status(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = not self.writer.failure
        response.message = json.dumps(
            {"ok": not self.writer.failure, "lost": dict(self.writer.lost), "error": self.writer.failure,
             "missed": dict(self.delivery.missed), "dropped": dict(self.delivery.dropped),
             "untracked": sorted(self.delivery.untracked)}
        )
        return response

    def _on_counts(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = True
        response.message = json.dumps(self.writer.counts())  # the writer has exactly the subscribed topics
        return response

    def _on_split(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            self.writer.split()
        except rosbag.BagError as error:
            if isinstance(error, rosbag.BagWriteError):
                self._report_loss()
            response.success = False
            response.message = str(error)
            return response
        response.success = True
        response.message = str(self.writer.path / self.writer.files[-1].path)
        return response

    def _print_progress(self) -> None:
        elapsed = time.monotonic() - self._started
        size = self.writer.size() / 2**20
        line = f"[RECORDING] {elapsed:7.1f} s  {self.writer.message_count} messages  {size:.1f} MiB  {len(self.subscribed)} topics"
        print(f"\r{line}", end="", file=sys.stderr, flush=True)

    def destroy_node(self) -> None:
        for subscription in self.subscribed.values():
            subscription.destroy()  # its DDS reader goes now, not with the process (rclpy's destroy_node leaves waitables)
        if self.writer is not None:
            if self._progress:
                print(file=sys.stderr)
            try:
                metadata = self.writer.close()
            except rosbag.BagWriteError:
                metadata = None
            if self.writer.failure:
                self._report_loss()
                lost = ", ".join(f"{t}: {n}" for t, n in sorted(self.writer.lost.items()))
                self.get_logger().error(f"recording failed: {sum(self.writer.lost.values())} messages lost ({lost}); {self.writer.failure}")
            if metadata is not None:
                counts = ", ".join(f"{t['topic_metadata']['name']}: {t['message_count']}" for t in metadata["topics_with_message_count"])
                self.get_logger().info(f"wrote {metadata['message_count']} messages to {self.writer.path} ({counts})")
            if self.delivery.dropped:
                dropped = ", ".join(f"{t}: {n}" for t, n in sorted(self.delivery.dropped.items()))
                self.get_logger().warning(
                    f"{sum(self.delivery.dropped.values())} messages dropped in transport, not in the bag ({dropped})"
                )
            self.writer = None
        super().destroy_node()


def pattern(text: str, name: str) -> re.Pattern | None:
    """The compiled regular expression of parameter `name`; ValueError naming it when invalid."""
    if not text:
        return None
    try:
        return re.compile(text)
    except re.error as error:
        raise ValueError(f"{name}: {text!r} is not a regular expression ({error})") from None


def main(args: list[str] | None = None) -> int:
    return run(Recorder, args)


if __name__ == "__main__":
    sys.exit(main())
