"""Log lines throttled per cause (pbvs_ros.nodes._throttle): one line per cause and period, a bound
on the causes logged per period and on the keys kept, against a logger that keeps its lines."""
import time

from pbvs_ros.nodes import _throttle
from pbvs_ros.nodes._throttle import ThrottledWarnings


class Lines:
    """A logger's interface (warning, info) that keeps what it is given."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))

    def info(self, text: str) -> None:
        self.lines.append(("info", text))


def test_one_line_per_cause_and_period_and_a_callable_text_built_only_when_logged():
    logger, built = Lines(), []
    warnings = ThrottledWarnings(logger, period=0.2)
    for _ in range(50):
        warnings.warn("a", "cause a")
        warnings.warn("b", lambda: built.append(1) or "cause b")
    assert logger.lines == [("warning", "cause a"), ("warning", "cause b")] and built == [1]
    time.sleep(0.25)
    warnings.warn("a", "cause a again")
    assert logger.lines[-1] == ("warning", "cause a again")


def test_a_period_per_call_overrides_the_instances():
    logger = Lines()
    warnings = ThrottledWarnings(logger, period=60.0)
    warnings.warn("p", "first", period=0.0)
    warnings.warn("p", "second", period=0.0)  # period 0: every call logs
    assert [text for _, text in logger.lines] == ["first", "second"]


def test_a_flood_of_new_causes_logs_at_most_the_bound_per_period_then_says_how_many_were_not():
    logger = Lines()
    warnings = ThrottledWarnings(logger, period=0.2)
    for k in range(1000):  # each message a cause of its own, as a sender could make them
        warnings.warn(f"refused {k}", f"refused {k}")
    assert len(logger.lines) == _throttle.MAX_CAUSES_PER_PERIOD
    assert warnings.suppressed == 1000 - _throttle.MAX_CAUSES_PER_PERIOD
    time.sleep(0.25)
    warnings.warn("later", "later")
    assert logger.lines[-2:] == [("warning", f"{1000 - _throttle.MAX_CAUSES_PER_PERIOD} more log lines of other causes were not "
                                             "logged within 0.2 s"), ("warning", "later")]
    assert warnings.suppressed == 0


def test_keys_are_kept_only_while_their_period_runs():
    warnings = ThrottledWarnings(Lines(), period=0.05)
    for k in range(300):
        warnings.warn(f"cause {k}", "x")
        time.sleep(0.003)  # ~20 causes per period: within the bound, all logged
    assert len(warnings._last) <= _throttle.PRUNE_ABOVE
