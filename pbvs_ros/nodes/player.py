"""`player` node: replays a bag (directory or bare .mcap) onto its topics, with the recorded timing.

The recorded bytes are published as they are (raw publish), each topic with the QoS its
publishers offered when recorded (rosbag2's adapt_offer_to_recorded_offers: the common
reliability and durability when every recorded offer agrees, else reliable + volatile), so a
transient-local topic is replayed transient-local; `qos_reliability` / `qos_durability` override
them for every topic. Messages are scheduled on log_time: message k is published at
t0 + (log_time_k - start) / rate on the monotonic clock, t0 being shifted by every pause.

Topic names are remapped the ROS way (`--ros-args -r /old:=/new`, or `pbvs bag play --remap`).
`clock` > 0 publishes /clock (rosgraph_msgs/Clock) at that rate [Hz] with the bag time of the
playback position, so use_sim_time nodes follow the bag.

Every file is checked when the bag is opened (each chunk's CRC): a damaged or truncated bag is
refused with the file and chunk named (exit 1), unless `skip_damaged`, which plays its intact
chunks and says how many chunks and messages it left out. A topic of `topics` that is not in the
bag is refused with the list of those that are (exit 2). Every parameter is read-only (applied
when the node starts): a set is refused with "read-only: restart the node".

Services (std_srvs/Trigger): `~/pause`, `~/resume`, `~/toggle_paused`, `~/is_paused` (success =
paused). The node exits at the end of the bag unless `loop` (or `exit_on_end:=false`).
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from pbvs_ros import exit_status, names, rosbag
from pbvs_ros.nodes._bagnode import explain_read_only, message_class, run
from pbvs_ros.nodes._ros import GuardedNode, Param, declare, wait_for_acknowledgements

_PARAMS = [
    Param("bag", "", "bag directory or .mcap file to play", per_run=True),
    Param("topics", [], "topics to play (recorded names); empty: all", array_of=str, per_run=True),
    Param("rate", 1.0, "playback speed factor (2: twice as fast) [-]", 0.001, 1000.0, per_run=True),
    Param("loop", False, "play the bag again and again", per_run=True),
    Param("start_offset", 0.0, "skip this much of the bag's beginning [s]", 0.0, 1e9, per_run=True),
    Param("delay", 0.0, "wait this long after creating the publishers before playing [s]", 0.0, 3600.0, per_run=True),
    Param("clock", 0.0, "publish /clock at this rate [Hz] from the bag time; 0: do not", 0.0, 10000.0, per_run=True),
    Param("qos_reliability", "", "override every topic's reliability; empty: as recorded", choices=("", "reliable", "best_effort"), per_run=True),
    Param("qos_durability", "", "override every topic's durability; empty: as recorded", choices=("", "volatile", "transient_local"), per_run=True),
    Param("qos_depth", 10, "history depth of the playback publishers [messages]", 1, 100000),
    Param("wait_for_subscribers", 0, "before playing, wait until every publisher has this many subscribers [-]", 0, 1000, per_run=True),
    Param("wait_for_subscribers_timeout", 10.0, "give up waiting for subscribers after this long [s]", 0.0, 3600.0),
    Param("start_paused", False, "start paused (resume with the ~/resume service)", per_run=True),
    Param("exit_on_end", True, "exit when the bag has been played (no effect with loop)"),
    Param("skip_damaged", False, "play the intact chunks of a damaged or truncated bag instead of refusing it", per_run=True),
]
# applied once, when the bag is opened and the publishers created
PARAMS = [dataclasses.replace(p, read_only=True) for p in _PARAMS]

RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def playback_qos(recorded: list[dict[str, Any]], depth: int, reliability: str = "", durability: str = "") -> QoSProfile:
    """The publisher QoS of a recorded topic: its offers' common reliability and durability."""
    reliabilities = {p["reliability"] for p in recorded}
    durabilities = {p["durability"] for p in recorded}
    agree = len(reliabilities) == 1 and len(durabilities) == 1
    recorded_reliability = next(iter(reliabilities)) if agree else "reliable"
    recorded_durability = next(iter(durabilities)) if agree else "volatile"
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=RELIABILITY.get(reliability or recorded_reliability, ReliabilityPolicy.RELIABLE),
        durability=DURABILITY.get(durability or recorded_durability, DurabilityPolicy.VOLATILE),
    )


class Player(GuardedNode):
    """Publishes a bag's messages from a playback thread; services pause and resume it."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("player", **node_kwargs)
        self.p = declare(self, PARAMS)
        wanted = self.p["topics"]
        if not self.p["bag"]:
            raise ValueError("no bag to play: set the parameter bag:=<directory or .mcap>")
        self.bag = rosbag.Bag(self.p["bag"], skip_damaged=self.p["skip_damaged"])
        unknown = sorted(set(wanted) - {t.name for t in self.bag.topics})
        if unknown:
            self.bag.close()
            raise ValueError(
                f"topics: {', '.join(unknown)} not in {self.bag.path}; it holds {', '.join(t.name for t in self.bag.topics) or 'no topic'}"
            )
        self.skipped = self.bag.skipped()
        if self.skipped.problems:
            lost = "an unknown number of" if self.skipped.messages is None else str(self.skipped.messages)
            self.get_logger().warning(
                f"skipping {self.skipped.chunks} damaged chunks ({lost} messages): " + "; ".join(self.skipped.problems)
            )
        self.publishers_by_topic: dict[str, Any] = {}
        for topic in self.bag.topics:
            if wanted and topic.name not in wanted:
                continue
            try:
                msg_type = message_class(topic.type)
            except (ImportError, AttributeError, ValueError) as error:
                self.get_logger().warning(f"not playing {topic.name}: type {topic.type!r} is not installed ({error})")
                continue
            qos = playback_qos(topic.offered_qos_profiles, self.p["qos_depth"], self.p["qos_reliability"], self.p["qos_durability"])
            self.publishers_by_topic[topic.name] = self.create_publisher(msg_type, topic.name, qos)
        self.clock_publisher = None
        self._clock_period: int | None = None  # ns between /clock messages
        if self.p["clock"] > 0:
            self.clock_publisher = self.create_publisher(Clock, names.CLOCK, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
            self._clock_period = max(1, int(1e9 / self.p["clock"]))
        self._next_tick = 0  # monotonic time [ns] of the next /clock message; set when playing starts
        self.played = 0
        self.finished = False
        self.exit_code = exit_status.OK
        self.position = self.bag.start_time
        self._stop = threading.Event()
        self._wake = threading.Condition()
        self._paused = bool(self.p["start_paused"])
        self._paused_at = time.monotonic_ns()
        self._shift = 0  # ns of pause to add to the schedule
        self._progress = sys.stderr.isatty()
        for name, callback in (
            (names.PLAYER_PAUSE, self._on_pause),
            (names.PLAYER_RESUME, self._on_resume),
            (names.PLAYER_TOGGLE_PAUSED, self._on_toggle),
            (names.PLAYER_IS_PAUSED, self._on_is_paused),
        ):
            self.create_service(Trigger, name, callback)
        self.get_logger().info(
            f"playing {self.bag.path}: {len(self.publishers_by_topic)} topics, {self.bag.message_count} messages, "
            f"{self.bag.duration / 1e9:.3f} s at rate {self.p['rate']}"
        )
        self._thread = threading.Thread(target=self._play, name="playback", daemon=True)
        self._thread.start()

    def set_parameters_atomically(self, parameter_list: list[Any]) -> Any:
        return explain_read_only(super().set_parameters_atomically(parameter_list))

    # --- pause / resume ---------------------------------------------------------------------

    def set_paused(self, paused: bool) -> None:
        with self._wake:
            if paused and not self._paused:
                self._paused_at = time.monotonic_ns()
            elif not paused and self._paused:
                self._shift += time.monotonic_ns() - self._paused_at
            self._paused = paused
            self._wake.notify_all()

    def _answer(self, response: Trigger.Response) -> Trigger.Response:
        response.success = self._paused
        response.message = "paused" if self._paused else "playing"
        return response

    def _on_pause(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_paused(True)
        return self._answer(response)

    def _on_resume(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_paused(False)
        response = self._answer(response)
        response.success = True
        return response

    def _on_toggle(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.set_paused(not self._paused)
        return self._answer(response)

    def _on_is_paused(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        return self._answer(response)

    # --- playback -----------------------------------------------------------------------------

    def _wait_for_subscribers(self) -> None:
        needed = self.p["wait_for_subscribers"]
        deadline = time.monotonic() + self.p["wait_for_subscribers_timeout"]
        while not self._stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= needed for p in self.publishers_by_topic.values()):
                return
            time.sleep(0.01)
        short = [t for t, p in self.publishers_by_topic.items() if p.get_subscription_count() < needed]
        if short:
            self.get_logger().warning(f"playing without {needed} subscribers on {', '.join(short)}")

    def _bag_time(self, t0: int, start: int) -> int:
        """Bag time [ns] of the playback position now."""
        now = self._paused_at if self._paused else time.monotonic_ns()
        return start + int((now - t0 - self._shift) * self.p["rate"])

    def _sleep_until(self, due: int, t0: int, start: int) -> bool:
        """Wait until monotonic time `due` (+ pauses), publishing /clock on its own schedule
        (self._next_tick, kept across messages, so /clock follows `clock` [Hz], not the messages);
        False when stopped."""
        period = self._clock_period
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if period is not None and now >= self._next_tick:
                self._publish_clock(self._bag_time(t0, start))
                self._next_tick += period
                if self._next_tick <= now:  # fell behind (a slow publish, a long pause): no burst
                    self._next_tick = now + period
            if self._paused:
                with self._wake:
                    self._wake.wait((self._next_tick - now) / 1e9 if period else 0.1)
                continue
            remaining = due + self._shift - now
            if remaining <= 0:
                return True
            wait = remaining if period is None else min(remaining, self._next_tick - now)
            with self._wake:
                self._wake.wait(wait / 1e9)
        return False

    def _publish_clock(self, stamp: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
        self.clock_publisher.publish(msg)

    def _play_once(self) -> None:
        start = self.bag.start_time + int(self.p["start_offset"] * 1e9)
        t0 = time.monotonic_ns()
        with self._wake:
            self._shift = 0
            if self._paused:
                self._paused_at = t0
        last_progress = 0
        for message in self.bag.messages(list(self.publishers_by_topic), start_time=start):
            due = t0 + int((message.log_time - start) / self.p["rate"])
            if not self._sleep_until(due, t0, start):
                return
            self.publishers_by_topic[message.topic].publish(message.data)
            self.position = message.log_time
            self.played += 1
            if self._progress and time.monotonic_ns() - last_progress > 100_000_000:
                last_progress = time.monotonic_ns()
                self._print_progress()

    def _print_progress(self) -> None:
        done = (self.position - self.bag.start_time) / 1e9
        total = self.bag.duration / 1e9
        state = "PAUSED" if self._paused else "RUNNING"
        share = 100.0 * done / total if total > 0 else 100.0
        print(
            f"\r[{state}]  Bag Time {self.position / 1e9:.6f}  Duration {done:.3f}/{total:.3f} s ({share:3.0f} %)",
            end="", file=sys.stderr, flush=True,
        )

    def _play(self) -> None:
        try:
            self._play_all()
        except rosbag.BagError as error:  # a chunk that no longer checks: say which file, exit 1
            self.get_logger().error(str(error))
            self.exit_code = exit_status.FAILURE
        finally:
            self.finished = self.p["exit_on_end"] or self.exit_code != 0

    def _play_all(self) -> None:
        self._wait_for_subscribers()
        if self._stop.wait(self.p["delay"]):
            return
        self._next_tick = time.monotonic_ns()  # /clock at its rate from here, across loops
        while not self._stop.is_set():
            self._play_once()
            if not self.p["loop"]:
                break
        if self._progress:
            self._print_progress()
            print(file=sys.stderr)
        # reliable subscribers take the last messages before the publishers go (as every node does
        # when it stops: a missed sample is sent again only at the next heartbeat)
        wait_for_acknowledgements(self)

    def destroy_node(self) -> None:
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        if self._thread.is_alive():
            self._thread.join(5.0)
        skipped = ""
        if self.skipped.chunks:
            lost = "an unknown number of" if self.skipped.messages is None else str(self.skipped.messages)
            skipped = f", skipped {self.skipped.chunks} damaged chunks ({lost} messages)"
        self.get_logger().info(f"played {self.played} messages{skipped}")
        self.bag.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(Player, args, finished=lambda node: node.finished)


if __name__ == "__main__":
    sys.exit(main())
