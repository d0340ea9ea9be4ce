"""What never reached the recorder, per topic, from the DDS publication sequence numbers.

A DDS writer numbers its samples 1, 2, 3, ... A reader that takes s and then s + n lost the n - 1
between them in transport: a best-effort sample lost on the wire, or a reliable one that left the
writer's KEEP_LAST history (or the reader's) before it was read. A first message numbered s above
1 from a sole, volatile publisher says the s - 1 before it were published before the subscription
(`missed`, not dropped: the numbers cannot tell those from the first ones dropped after it). A
number at or below the last one is a new publisher epoch (it restarted, or another one took its
place): counting restarts from it.

The numbers say nothing about which publisher sent a message (rclpy gives no publisher GID), so a
topic is tracked only while the graph shows it one publisher: with several, their numbers would
interleave into false gaps. Such a topic is `untracked` from then on (its `dropped` covers only the
times it had one publisher). With no publisher (it left) the count goes on: its last messages may
still be arriving. Messages of a second publisher taken before the graph shows it (at most one
discovery poll) can be miscounted.

Pure: no rclpy.
"""
from __future__ import annotations

from typing import NamedTuple

UNSUPPORTED = (0, 2**64 - 1)  # rmw's RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED, and no number at all


class Gap(NamedTuple):
    """What one message's sequence number says about the messages before it."""

    missed: int = 0  # published before the subscription (the first message only)
    dropped: int = 0  # dropped in transport since the previous message


def skipped(last: int, sequence: int) -> int:
    """Numbers strictly between `last` and `sequence` (0 when `sequence` does not follow `last`)."""
    return max(sequence - last - 1, 0)


class Delivery:
    """Per topic, the last sequence number taken from its sole publisher and the counts of the gaps."""

    def __init__(self) -> None:
        self.dropped: dict[str, int] = {}  # topic -> messages dropped in transport
        self.missed: dict[str, int] = {}  # topic -> messages published before the subscription
        self.untracked: set[str] = set()  # topics the graph showed with several publishers
        self._last: dict[str, int | None] = {}  # None: the next message starts an epoch
        self._several: set[str] = set()  # topics with several publishers now
        self._first_counts_missed: set[str] = set()

    def subscribed(self, topic: str, publishers: int, volatile: bool) -> None:
        """A new subscription to `topic`, whose graph shows `publishers` publishers; with one,
        volatile, its first message's number counts the messages missed before it."""
        self._last[topic] = None
        if publishers == 1 and volatile:
            self._first_counts_missed.add(topic)
        self.publishers(topic, publishers)

    def publishers(self, topic: str, count: int) -> None:
        """The graph's publisher count of `topic` now (from the discovery poll)."""
        if topic not in self._last:
            return
        if count > 1:
            self._several.add(topic)
            self.untracked.add(topic)
            self._first_counts_missed.discard(topic)
            self._last[topic] = None
        elif count == 1 and topic in self._several:
            self._several.discard(topic)
            self._last[topic] = None  # whichever is left, its next number starts an epoch

    def received(self, topic: str, sequence: int) -> Gap:
        """Account for a message of `topic` numbered `sequence` by its publisher."""
        if topic not in self._last or topic in self._several or sequence in UNSUPPORTED:
            return Gap()
        last, self._last[topic] = self._last[topic], sequence
        if last is None:
            if topic in self._first_counts_missed:
                self._first_counts_missed.discard(topic)
                missed = skipped(0, sequence)
                if missed:
                    self.missed[topic] = missed
                return Gap(missed=missed)
            return Gap()
        dropped = skipped(last, sequence)
        if dropped:
            self.dropped[topic] = self.dropped.get(topic, 0) + dropped
        return Gap(dropped=dropped)
