"""A publisher whose first messages wait for their readers: a node's first output is not lost to discovery.

DDS discovery has two sides, and each pair of processes discovers the other on its own time. A
reliable, volatile writer delivers a message to the readers it has matched when it writes it,
and to no other: a reader that its writer matches a moment later never gets it. The sim waits
before frame 0 for its own writers to match their readers, but it cannot see whether the
detector's writer has matched the pose estimator, or the estimator's the controller. On a loaded
machine one of them, now and then, had not (3 of 117 lockstep runs): frame 0 went unanswered, the
sim waited 10 s for it and the run came one frame late, unlike an unhurried one.

`FirstReaders.publish` therefore holds messages, in order, until the publisher has matched at
least one reader and every subscription of its type and a compatible QoS that the graph shows on
its topic (the graph can list a subscription before the writer has matched it), or until
`HOLD_SECONDS` of wall time have passed since the first one was held (a warning then names the
readers not matched). Then it sends them and holds nothing more: once the
first message has gone, a reader that joins later misses what it missed before, as with any
volatile topic. The wait does not block the node: held messages go out from a wall-clock timer,
and at most the publisher's depth of them are held (the oldest dropped first, as KEEP_LAST would).

A held message is sent only if the node clock has moved by at most `MAX_HELD_AGE` since it was
held; older ones are dropped. In lockstep the sim holds the clock until frame 0 is answered, so
frame 0's messages wait as long as discovery takes; free-running, or on wall time, a command that
waited is not sent late to steer a robot with an old pose (the next one comes a period later).
"""
from __future__ import annotations

import time
from collections import deque
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSCompatibility, qos_check_compatible

from pbvs_ros.nodes._ros import interface_name

HOLD_SECONDS = 5.0  # [s, wall] longest hold of a publisher's first messages; the sim waits 10 s for frame 0's answer
CHECK_PERIOD = 0.005  # [s, wall] how often held messages look for their readers
MAX_HELD_AGE = 0.1  # [s, node clock] a held message older than this is dropped, not sent (the controller's pose_max_age)


def compatible_readers(node: Node, publisher: Publisher) -> int:
    """Subscriptions the graph shows on the publisher's topic, of its type, whose QoS can match it."""
    type_name = interface_name(publisher.msg_type)
    return sum(info.topic_type == type_name and qos_check_compatible(publisher.qos_profile, info.qos_profile)[0] != QoSCompatibility.ERROR
               for info in node.get_subscriptions_info_by_topic(publisher.topic_name))


class FirstReaders:
    """`publish` as the publisher's, but its first messages wait (at most HOLD_SECONDS) for their readers."""

    def __init__(self, node: Node, publisher: Publisher) -> None:
        self.node, self.publisher = node, publisher
        self.held: deque[Any] = deque(maxlen=max(1, publisher.qos_profile.depth))
        self.released = False
        self.deadline = 0.0
        self.timer = None

    def publish(self, msg: Any) -> None:
        """Send `msg` now, or hold it behind the messages held before it until the readers match."""
        if self.released:
            self.publisher.publish(msg)
            return
        if not self.held:
            self.deadline = time.monotonic() + HOLD_SECONDS
        self.held.append((msg, self.node.get_clock().now().nanoseconds))
        self.check()
        if not self.released and self.timer is None:
            self.timer = self.node.create_timer(CHECK_PERIOD, self.check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def check(self) -> None:
        """Send the held messages once the readers are matched or the hold is over."""
        if self.released:
            return
        matched, listed = self.publisher.get_subscription_count(), compatible_readers(self.node, self.publisher)
        if matched < max(1, listed):
            if time.monotonic() < self.deadline:
                return
            if listed > matched:
                self.node.get_logger().warn(f"{self.publisher.topic_name}: first messages sent after {HOLD_SECONDS:g} s with "
                                            f"{matched} of {listed} readers matched; the others may miss them")
        self.released = True
        if self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None
        now_ns = self.node.get_clock().now().nanoseconds
        while self.held:
            msg, held_ns = self.held.popleft()
            if abs(now_ns - held_ns) <= MAX_HELD_AGE * 1e9:
                self.publisher.publish(msg)
