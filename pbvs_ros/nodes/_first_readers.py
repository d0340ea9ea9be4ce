"""A publisher whose first messages wait for their readers: a node's first output is not lost to discovery.

DDS discovery has two sides, and each pair of processes discovers the other on its own time. A
reliable, volatile writer sends a message to the readers it has matched, and a reader drops what
comes from a writer it has not matched yet: the message is lost to it for good (Fast DDS does not
send a volatile reader, once matched, what it had dropped). The sim waits before frame 0 for its
own writers to match their readers and then for the matches to settle, but it cannot see whether
the detector and the pose estimator, or the estimator and the controller, have matched each
other. On a loaded machine, now and then, they had not (3 of 117 separate lockstep runs; once
the detector's writer matched the estimator 1.2 s after frame 0, and the estimator still lost
it): frame 0 went unanswered, the sim waited 10 s for it and the run came one frame late.

`FirstReaders.publish` therefore holds messages, in order, until the publisher has matched at
least one reader and every subscription of its type and a compatible QoS that the graph shows on
its topic (the graph lists a subscription before the writer has matched it), and its matches have
then stayed unchanged for `SETTLE_SECONDS`, as the sim's before frame 0 (the reader's side of a
match comes about when the writer's does, give or take discovery's delays); or until
`HOLD_SECONDS` of wall time have passed since the first one was held (then they go, with a
warning saying whether readers were unmatched or their matches still changing): three stages in a row stay within the sim's 10 s
wait for frame 0's answer. Then nothing more is held: a reader that joins later misses what it
missed before, as with any volatile topic. A reader the writer's process has not discovered at
all is not waited for, unless it comes within the settling time of another. A graph started
before the sim has long settled when frame 0 comes, and nothing waits. The wait does not block
the node: held messages go out from a wall-clock timer, every one of them (up to `MAX_HELD`, the
oldest dropped first), one per `CHECK_PERIOD`, later messages queued behind them: a reader that
was there all along, only not yet settled, misses none (a burst overwrote what it had not taken).

A held command is sent only if the node clock, forward or back, is within the controller's
pose_max_age (`max_age()`) of the stamp of the pose it answers; older ones are dropped, with a log
line, but a stop command never is (a zero is
safe to send late, and the robot must not be left on the command before it). In lockstep the sim
holds the clock until frame 0 is answered, so frame 0's messages wait as long as discovery takes;
free-running, a command older than pose_max_age is not sent late to steer a robot. A change of
the controller's parameters replaces its held commands by one stop with the newest one's stamp
(`replace_held`): they were computed with the old values, a disabled controller's full-speed
command for one, and the stop still answers a lockstep frame. The detector's and the estimator's
held outputs stay: they answered their frames with the values then in force, as any message in
flight. Points and poses are never dropped for their age: the controller refuses a stale pose
itself, and their stamps may come from a camera's clock that the node's does not share.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.publisher import Publisher
from rclpy.qos import QoSCompatibility, QoSProfile, qos_check_compatible

from pbvs_ros.nodes._ros import interface_name

HOLD_SECONDS = 3.0  # [s, wall] longest hold of a publisher's first messages: three in a row stay within the sim's 10 s for frame 0's answer
SETTLE_SECONDS = 0.5  # [s, wall] the publisher's matches stay unchanged this long before its first message goes (the sim's STARTUP_SETTLE_SECONDS)
MAX_HELD = 1000  # messages held at most (the oldest dropped first): the pipeline's are small, and a reader matched at once must get every one
CHECK_PERIOD = 0.005  # [s, wall] how often held messages look for their readers


def offered_qos(node: Node, publisher: Publisher) -> QoSProfile | None:
    """The QoS the publisher offers, as the graph shows it (its requested profile's defaults
    resolved: rcl's check reads an unset deadline as incompatible with any subscription's)."""
    for info in node.get_publishers_info_by_topic(publisher.topic_name):
        if (info.node_name, info.node_namespace) == (node.get_name(), node.get_namespace()):
            return info.qos_profile
    return None


def compatible_readers(node: Node, publisher: Publisher) -> int:
    """Subscriptions the graph shows on the publisher's topic, of its type, whose QoS can match it
    (all of its type while the graph does not show the publisher yet)."""
    type_name, offered = interface_name(publisher.msg_type), offered_qos(node, publisher)
    return sum(info.topic_type == type_name
               and (offered is None or qos_check_compatible(offered, info.qos_profile)[0] != QoSCompatibility.ERROR)
               for info in node.get_subscriptions_info_by_topic(publisher.topic_name))


class FirstReaders:
    """A publisher (`publisher`) of `msg_type` on `topic` with `qos`, whose first messages wait
    (at most HOLD_SECONDS) for their readers: publish through `publish`.

    `max_age()` [s] is the oldest a held message may be when sent, unless `always(msg)`: a stop
    command is safe to send late, and is never dropped for its age. `on_drop()` is called when
    held messages were dropped and none of them sent. `sent` tells whether any message has left."""

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile,
                 max_age: Callable[[], float] = lambda: math.inf, always: Callable[[Any], bool] = lambda msg: False,
                 on_drop: Callable[[], None] = lambda: None) -> None:
        self.node, self.max_age, self.always, self.on_drop = node, max_age, always, on_drop
        self.matched_at = time.monotonic()  # none matched yet: a match takes at least SETTLE_SECONDS from now
        self.publisher = node.create_publisher(msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(matched=self.on_matched))
        self.held: deque[tuple[Any, int]] = deque(maxlen=MAX_HELD)
        self.released = self.sent = False
        self.deadline = 0.0
        self.timer = None

    def on_matched(self, _info: Any) -> None:
        """A reader matched or unmatched: the matches settle SETTLE_SECONDS from now."""
        self.matched_at = time.monotonic()

    def publish(self, msg: Any, stamp_ns: int = 0) -> None:
        """Send `msg` now, or hold it behind the messages held before it until the readers match;
        its age is counted from `stamp_ns` [ns, node clock], the stamp of the data it answers
        (needed only with a finite max_age: the controller's commands)."""
        if self.released and not self.held:
            self.publisher.publish(msg)
            self.sent = True
            return
        if not self.released and not self.held:
            self.deadline = time.monotonic() + HOLD_SECONDS
        self.held.append((msg, stamp_ns))
        if not self.released:
            self.check()
        if self.held and self.timer is None:
            self.timer = self.node.create_timer(CHECK_PERIOD, self.tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def tick(self) -> None:
        """Held: look for the readers; released: send the next held message, one a tick (a burst
        would overwrite what the readers have not taken yet); nothing left: stop ticking."""
        if not self.released:
            self.check()
        elif self.held:
            self.send_next()
        if self.released and not self.held and self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None

    def send_next(self) -> None:
        msg, _ = self.held.popleft()
        self.publisher.publish(msg)
        self.sent = True

    def replace_held(self, replacement: Callable[[Any], Any], why: str) -> None:
        """Hold `replacement(newest)` (with the newest's stamp) instead of what is held, which is out of date (`why`)."""
        if self.held:
            count, (newest, stamp_ns) = len(self.held), self.held[-1]
            self.held.clear()
            self.held.append((replacement(newest), stamp_ns))
            self.node.get_logger().info(f"{self.publisher.topic_name}: {count} held first message(s) replaced by a stop, unsent: {why}")

    def check(self) -> None:
        """Release the held messages once the readers are matched and settled, or the hold is over."""
        if self.released or not self.held:
            return
        matched, listed = self.publisher.get_subscription_count(), compatible_readers(self.node, self.publisher)
        now = time.monotonic()
        unmatched, unsettled = matched < max(1, listed), now < self.matched_at + SETTLE_SECONDS
        if unmatched or unsettled:
            if now < self.deadline:
                return
            why = f"{matched} of {max(1, listed)} readers in the graph matched" if unmatched else "its readers' matches still changing"
            self.node.get_logger().warn(f"{self.publisher.topic_name}: first messages sent after {HOLD_SECONDS:g} s, {why}; "
                                        "a reader may miss them")
        self.released = True
        now_ns, max_age_ns = self.node.get_clock().now().nanoseconds, self.max_age() * 1e9
        fresh = deque((entry for entry in self.held if abs(now_ns - entry[1]) <= max_age_ns or self.always(entry[0])), maxlen=MAX_HELD)
        stale = len(self.held) - len(fresh)
        self.held = fresh
        if stale:
            self.node.get_logger().info(f"{self.publisher.topic_name}: {stale} held first message(s) dropped, unsent: "
                                        f"more than {self.max_age():g} s of the node clock from their stamps when their readers matched")
            if not fresh:
                self.on_drop()
        if self.held:
            self.send_next()  # the first at once: in lockstep it is the only one
