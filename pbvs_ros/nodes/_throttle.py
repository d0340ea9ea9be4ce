"""Log lines throttled per cause: one line per cause and period, however often the cause recurs.

rclpy's `throttle_duration_sec` throttles per call site, so a warning whose text names the cause
(which rule a pose broke, which publisher was ignored) would hide a second cause behind the first.
It also costs about 1.5 ms per call even when the line is not logged (rclpy finds the caller with
`inspect`, which reads the source file): on a message path, one bad message after another would
cost each node that much. A call here that logs nothing costs about a microsecond.

A key may name what a message carries (a publisher, an error's text), so a sender could make
every message a new cause: the keys kept are only those logged within their period, and at most
MAX_CAUSES_PER_PERIOD causes are logged per period; past that, the lines are counted and one
line says how many were not logged.
"""
from __future__ import annotations

import time
from typing import Callable

MAX_CAUSES_PER_PERIOD = 20  # distinct causes logged per period at most, however many there are
PRUNE_ABOVE = 64  # keys kept before those whose period is over are dropped


class ThrottledWarnings:
    """At most one line per `key` per `period` [s of steady time], through `logger`."""

    def __init__(self, logger, period: float = 1.0) -> None:
        self.logger, self.period = logger, period
        self._last: dict[str, tuple[float, float]] = {}  # key -> (when it was last logged, its period)
        self._window = (-float("inf"), 0)  # (start of the current period, causes logged in it)
        self.suppressed = 0  # lines not logged because too many causes came within one period

    def warn(self, key: str, text: str | Callable[[], str], period: float | None = None) -> None:
        """Warn `text` unless `key` was logged within the period (`period` [s] instead of the
        instance's, where a parameter sets it); a callable text is built only when logged."""
        if self._due(key, period):
            self.logger.warning(text() if callable(text) else text)

    def info(self, key: str, text: str | Callable[[], str]) -> None:
        """As warn, at info level (news that may recur, such as which publisher is followed).

        Its own call of the logger: rclpy refuses two severities from one call site."""
        if self._due(key):
            self.logger.info(text() if callable(text) else text)

    def _due(self, key: str, period: float | None = None) -> bool:
        """Whether `key` may be logged now (and is then counted as logged)."""
        now, period = time.monotonic(), self.period if period is None else period
        last = self._last.get(key)
        if last is not None and now - last[0] < last[1]:
            return False
        start, causes = self._window
        if now - start >= self.period:
            if self.suppressed:
                self.logger.warning(f"{self.suppressed} more log lines of other causes were not logged within {self.period:g} s")
                self.suppressed = 0
            start, causes = now, 0
        if causes >= MAX_CAUSES_PER_PERIOD:
            self.suppressed += 1
            self._window = (start, causes)
            return False
        self._window = (start, causes + 1)
        if len(self._last) >= PRUNE_ABOVE:
            self._last = {k: v for k, v in self._last.items() if now - v[0] < v[1]}
        self._last[key] = (now, period)
        return True
