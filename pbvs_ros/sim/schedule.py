"""The sim's frame schedule (no rclpy): who must be listening before frame 0, which command
answers which frame in lockstep, and when the next frame is due.

Before frame 0 the sim waits (at most `startup_timeout`) until it is `connected`: an image
subscriber is matched, in lockstep a command publisher too, and every startup reader of
`startup_readers` is in the graph; then until the matched endpoints have stayed unchanged for
`STARTUP_SETTLE_SECONDS` (`Settling`): DDS discovery is done, and no reader misses frame 0.

A startup reader (`ReaderSpec`) is written `TOPIC@NODE` (a subscription of node NODE), `TOPIC`
(one subscriber) or `TOPIC=N` (N subscribers). Relative topics and node names resolve in the
sim's namespace, as the sim's own topics do (pbvs_ros.names); `/x` is absolute.

Lockstep (`Lockstep`): after frame k (stamp t_k) is published, a /cmd_twist stamped t_k answers
it, and so does any joint command received after it; the sim waits for that answer at most
`lockstep_timeout` of wall time (`answer_timeout`: frame 0, with a command publisher matched, up
to max(lockstep_timeout, startup_timeout)). A twist stamped otherwise answers nothing and is
not heard.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

from pbvs_ros import names

STARTUP_SETTLE_SECONDS = 0.5  # [s, wall] the matched endpoints stay unchanged this long before frame 0


@dataclass(frozen=True)
class ReaderSpec:
    """A subscription frame 0 waits for: on `topic`, of node `node` (a fully qualified name), or
    `count` subscribers of any node."""

    topic: str
    node: str | None = None
    count: int = 1
    namespace: str = field(default=names.ROOT, compare=False)  # the sim's, where relative names were resolved

    @classmethod
    def parse(cls, text: str, namespace: str = names.ROOT) -> "ReaderSpec":
        """`TOPIC@NODE`, `TOPIC` or `TOPIC=N`, resolved in `namespace`; ValueError saying why not."""
        if "@" in text:
            topic, _, node = text.partition("@")
            if not node or "@" in node or "=" in node:
                raise ValueError(f"startup reader {text!r}: expected TOPIC@NODE with a node name after '@'")
            count = 1
        else:
            topic, sep, number = text.partition("=")
            node = None
            try:
                count = int(number) if sep else 1
            except ValueError:
                raise ValueError(f"startup reader {text!r}: expected TOPIC=N with N a whole number, got {number!r}") from None
            if count < 1:
                raise ValueError(f"startup reader {text!r}: N of TOPIC=N must be at least 1")
        if not topic or topic.startswith("~") or any(c.isspace() for c in text):
            raise ValueError(f"startup reader {text!r}: expected TOPIC@NODE, TOPIC or TOPIC=N with a topic name")
        namespace = names.namespace(namespace)
        if node is not None and node.startswith("~"):
            raise ValueError(f"startup reader {text!r}: expected TOPIC@NODE with a node name after '@', not a private name")
        # names rcl would refuse, refused here (the sim's graph queries raise on them)
        topic = names.checked_full_name(names.resolve(topic, namespace), f"startup reader {text!r}: topic")
        if node is not None:
            node = names.checked_full_name(names.resolve(node, namespace), f"startup reader {text!r}: node")
        return cls(topic, node, count, namespace)

    def missing(self, subscribers: Sequence[str]) -> str | None:
        """What is missing given the fully qualified names of the nodes subscribed to `topic`, or None."""
        if self.node is not None:
            return None if self.node in subscribers else f"{self.topic} (no subscription of node {self.node_name})"
        found = len(subscribers)
        return None if found >= self.count else f"{self.topic} ({found} of {self.count} subscribers)"

    @property
    def node_name(self) -> str | None:
        """The node as a message names it: relative to the sim's namespace when it is in it."""
        prefix = self.namespace.rstrip("/") + "/"
        if self.node is not None and self.node.startswith(prefix) and "/" not in self.node[len(prefix):]:
            return self.node[len(prefix):]
        return self.node

    def __str__(self) -> str:
        return f"{self.topic}@{self.node}" if self.node else (self.topic if self.count == 1 else f"{self.topic}={self.count}")


def parse_readers(entries: Iterable[str], namespace: str = names.ROOT) -> tuple[ReaderSpec, ...]:
    """The `startup_readers` parameter: its entries but the empty ones (a ROS params file cannot
    type an empty list, so `[""]` is none)."""
    return tuple(ReaderSpec.parse(entry, namespace) for entry in entries if entry != "")


def node_name(namespace: str, name: str) -> str:
    """A node's fully qualified name from the graph's (namespace, name) pair."""
    return f"{namespace.rstrip('/')}/{name}"


@dataclass(frozen=True)
class Endpoints:
    """What the sim sees of the graph before frame 0."""

    image_subscribers: int
    command_publishers: int  # on both command topics
    subscribers: Mapping[str, Sequence[str]]  # per startup reader's topic: the subscribed nodes' full names


def missing_before_frame0(endpoints: Endpoints, readers: Sequence[ReaderSpec], lockstep: bool) -> list[str]:
    """What frame 0 still waits for: 'an image subscriber', each reader's 'TOPIC (...)', 'a command publisher'."""
    missing = [] if endpoints.image_subscribers else ["an image subscriber"]
    missing += [m for r in readers if (m := r.missing(endpoints.subscribers.get(r.topic, ()))) is not None]
    if lockstep and not endpoints.command_publishers:
        missing.append("a command publisher")
    return missing


class Settling:
    """Whether the matched endpoints have stayed the same for `settle` [s] (DDS discovery is done)."""

    def __init__(self, matched: tuple, now: float, settle: float = STARTUP_SETTLE_SECONDS) -> None:
        self.matched, self.since, self.settle = matched, now, settle

    def observe(self, matched: tuple, now: float) -> bool:
        """Note the endpoints seen at `now`; True once they have not changed for `settle`."""
        if matched != self.matched:
            self.matched, self.since = matched, now
        return now >= self.since + self.settle

    @property
    def deadline(self) -> float:
        return self.since + self.settle


class Lockstep:
    """The frame whose answer the sim waits for, and whether a command has answered it.

    Stamps are nanoseconds of sim time. Outside lockstep every command is heard and none waits.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.awaiting: int | None = None  # stamp of the frame published and not yet stepped
        self.answered = False

    def published(self, stamp_ns: int) -> None:
        """Frame `stamp_ns` is out: its answer is awaited from now."""
        self.awaiting, self.answered = stamp_ns, False

    def stepped(self) -> None:
        """The frame's period has been executed: no frame is awaited until the next is published."""
        self.awaiting = None

    def twist_answers(self, stamp_ns: int) -> bool:
        """Whether a twist stamped `stamp_ns` answers the awaited frame."""
        return self.awaiting is not None and stamp_ns == self.awaiting

    def twist_heard(self, stamp_ns: int) -> bool:
        """Whether a twist stamped `stamp_ns` counts: in lockstep only one answering the frame."""
        return not self.enabled or self.twist_answers(stamp_ns)

    def twist_executed(self, stamp_ns: int) -> None:
        """A heard twist was applied (or refused): it answers the frame if its stamp does."""
        self.answered = self.answered or self.twist_answers(stamp_ns)

    def joint_command_executed(self) -> None:
        """A joint command answers whichever frame is awaited."""
        self.answered = self.answered or self.awaiting is not None


def answer_timeout(frame: int, lockstep_timeout: float, startup_timeout: float, command_publishers: int) -> float:
    """The longest wait [s, wall] for frame `frame`'s answer in lockstep (it ends at the answer).

    `lockstep_timeout`; for frame 0 with a command publisher matched, max(lockstep_timeout,
    startup_timeout): the pipeline's nodes are in the graph, but on a loaded machine their first
    callbacks can come a second or more later, and an answer after the timeout answers no frame,
    so the run would differ from an unhurried one. Without a command publisher nothing can answer
    frame 0, and `lockstep_timeout` 0 (no wait for any answer) holds for frame 0 too. A frame 0
    that nothing answers (no pose in it, say) costs the longer wait once.
    """
    if frame == 0 and command_publishers > 0 and lockstep_timeout > 0:
        return max(lockstep_timeout, startup_timeout)
    return lockstep_timeout


def free_run_deadline(start: float, frame: int, rate_hz: float, now: float) -> tuple[float, float]:
    """Free-run pacing: (start, wall time the next frame is due) for frame `frame` published at `now`.

    Frame k + 1 is due at start + (k + 1) / rate_hz; more than a frame behind (rate_hz beyond the
    machine), the schedule restarts from now (frame k + 1 due at once, the next a period later):
    the sim runs late, not in bursts.
    """
    if now > start + (frame + 2) / rate_hz:
        start = now - (frame + 1) / rate_hz
    return start, start + (frame + 1) / rate_hz
