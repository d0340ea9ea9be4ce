"""Log lines throttled per cause: one line per cause and period, however often the cause recurs.

rclpy's `throttle_duration_sec` throttles per call site, so a warning whose text names the cause
(which rule a pose broke, which publisher was ignored) would hide a second cause behind the first.
It also costs about 1.5 ms per call even when the line is not logged (rclpy finds the caller with
`inspect`, which reads the source file): on a message path, one bad message after another would
cost each node that much. A call here that logs nothing costs about a microsecond.

A key may name what a message carries (a publisher, an error's text), so a sender could make
every message a new cause: the keys kept are only those logged within their period, and warnings
of at most MAX_CAUSES_PER_PERIOD causes are logged per period (a cause logged already in it, as
one with a period of 0, logs again freely); the causes past that are counted, and the first warning
after the period begins with one line saying how many were not logged. `info` lines (news said
once, such as which publisher is followed) are throttled per key only, never held back by that bound.
"""
from __future__ import annotations

import time
from typing import Callable

MAX_CAUSES_PER_PERIOD = 20  # distinct causes whose warnings are logged per period, however many there are
PRUNE_ABOVE = 64  # keys kept before those whose period is over are dropped
COUNTED_CAUSES = 1000  # causes not logged that are told apart (as many again are only said to be more)


class ThrottledWarnings:
    """At most one line per `key` per `period` [s of steady time], through `logger`."""

    def __init__(self, logger, period: float = 1.0) -> None:
        self.logger, self.period = logger, period
        self._last: dict[str, tuple[float, float]] = {}  # key -> (when it was last logged, its period)
        self._window_start = -float("inf")  # the current period of the cause bound
        self._window_causes: set[str] = set()  # causes whose warnings were logged in it
        self._held: set[str] = set()  # causes whose warnings the bound kept back in it
        self._held_beyond = False  # more causes than COUNTED_CAUSES were kept back

    def warn(self, key: str, text: str | Callable[[], str], period: float | None = None) -> None:
        """Warn `text` unless `key` was logged within the period (`period` [s] instead of the
        instance's, where a parameter sets it); a callable text is built only when logged."""
        now = time.monotonic()
        self._next_window(now)
        if not self._due(key, period, now):
            return
        if key not in self._window_causes and len(self._window_causes) >= MAX_CAUSES_PER_PERIOD:
            if len(self._held) < COUNTED_CAUSES:
                self._held.add(key)
            else:
                self._held_beyond = True
            return
        self._window_causes.add(key)
        self._logged(key, period, now)
        self.logger.warning(text() if callable(text) else text)

    def info(self, key: str, text: str | Callable[[], str]) -> None:
        """As warn, at info level (news that may recur, such as which publisher is followed), and
        never held back by the cause bound.

        Its own call of the logger: rclpy refuses two severities from one call site."""
        now = time.monotonic()
        if self._due(key, None, now):
            self._logged(key, None, now)
            self.logger.info(text() if callable(text) else text)

    def _next_window(self, now: float) -> None:
        """Start the next period of the cause bound once this one is over, saying what it held back."""
        if now - self._window_start < self.period:
            return
        if self._held:
            more = f"more than {len(self._held)}" if self._held_beyond else str(len(self._held))
            self.logger.warning(f"{more} more causes of warnings were not logged within {self.period:g} s")
        self._window_start, self._window_causes, self._held, self._held_beyond = now, set(), set(), False

    def _due(self, key: str, period: float | None, now: float) -> bool:
        """Whether `key` is not within its period."""
        last = self._last.get(key)
        return last is None or now - last[0] >= last[1]

    def _logged(self, key: str, period: float | None, now: float) -> None:
        """Count `key` as logged now, for `period` (the instance's if None)."""
        if len(self._last) >= PRUNE_ABOVE:
            self._last = {k: v for k, v in self._last.items() if now - v[0] < v[1]}
        self._last[key] = (now, self.period if period is None else period)
