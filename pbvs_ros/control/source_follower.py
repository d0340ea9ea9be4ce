"""Which publisher of a topic a node listens to: one source, the first heard, until it falls silent.

Two publishers on one command or pose topic (a replayed bag next to the live estimator, a second
controller, a teleop left running) would otherwise be obeyed in turn, message by message. The
node follows the first publisher it hears; a message from any other is ignored while the followed
one has been heard within `timeout`; once the followed one has been silent that long, the next
publisher heard is followed. What counts as hearing it is the node's to say (`hear`): the sim
counts every command, the controller only the poses it acts on (fresh and well formed). A publisher taken on is not heard until a
message of it counts, so that a bag player whose poses are all stale, taken on while nothing else
spoke, does not keep the live estimator out: the estimator's first pose takes over, however fast
the player sends. Publishers are identified by their DDS endpoint gid (bytes). Times
are integer nanoseconds: the node's clock and the message's arrival; if a clock goes back (a
restarted sim), the silence is counted from the jump.
"""
from __future__ import annotations

NS_PER_S = 1_000_000_000


class SourceFollower:
    """The publisher followed on one topic, and when its last message was handled and arrived."""

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout  # [s]; may change at run time
        self.followed: bytes | None = None
        self.heard_ns: int | None = None  # node clock when its last message that counted was handled
        self.arrived_ns: int | None = None  # arrival time (the middleware's reception stamp) of that message

    def silent(self, now_ns: int, arrival_ns: int) -> bool:
        """Whether the followed publisher has been silent for `timeout` (True when there is none, or it was never heard).

        Silent on both clocks: on the node clock (sim time in lockstep holds still while a frame is
        worked on), and between arrivals, so that a stall of this node, which handles late the
        messages that arrived in time, is not taken for the publisher's silence.
        """
        if self.followed is None or self.heard_ns is None or self.arrived_ns is None:
            return True
        self.heard_ns = min(self.heard_ns, now_ns)  # the clock went back: count the silence from the jump
        self.arrived_ns = min(self.arrived_ns, arrival_ns)
        timeout_ns = round(self.timeout * NS_PER_S)
        return now_ns - self.heard_ns >= timeout_ns and arrival_ns - self.arrived_ns >= timeout_ns

    def admit(self, publisher: bytes, now_ns: int, arrival_ns: int) -> bool:
        """Whether a message from `publisher`, handled at `now_ns` and arrived at `arrival_ns`, is to be considered.

        Yes from the followed publisher; from another only once the followed one is silent, and
        that one is then followed, not heard yet: it keeps others out only once a message of it
        counts (`hear`).
        """
        if publisher == self.followed:
            return True
        if not self.silent(now_ns, arrival_ns):
            return False
        self.followed = publisher
        self.heard_ns = self.arrived_ns = None
        return True

    def hear(self, now_ns: int, arrival_ns: int) -> None:
        """The followed publisher sent a message that counts (for the controller: a fresh pose)."""
        self.heard_ns, self.arrived_ns = now_ns, arrival_ns
