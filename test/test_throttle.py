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
        warnings.warn(f"refused {k}", f"refused {k} again")  # the same cause again: one cause
    assert logger.lines == [("warning", f"refused {k}") for k in range(_throttle.MAX_CAUSES_PER_PERIOD)]
    time.sleep(0.25)
    warnings.warn("later", "later")
    assert logger.lines[-2:] == [("warning", f"{1000 - _throttle.MAX_CAUSES_PER_PERIOD} more causes of warnings were not "
                                             "logged within 0.2 s"), ("warning", "later")]
    time.sleep(0.25)
    warnings.warn("last", "last")  # nothing held back in the period before: no count line
    assert logger.lines[-1] == ("warning", "last") and logger.lines[-2] == ("warning", "later")


def test_more_causes_held_back_than_are_told_apart_are_said_to_be_more():
    logger = Lines()
    warnings = ThrottledWarnings(logger, period=0.2)
    for k in range(_throttle.MAX_CAUSES_PER_PERIOD + _throttle.COUNTED_CAUSES + 500):
        warnings.warn(f"refused {k}", "x")
    assert len(warnings._held) == _throttle.COUNTED_CAUSES  # bounded, however many come
    time.sleep(0.25)
    warnings.warn("later", "later")
    assert logger.lines[-2] == ("warning", f"more than {_throttle.COUNTED_CAUSES} more causes of warnings were not logged within 0.2 s")


def test_keys_are_kept_only_while_their_period_runs():
    warnings = ThrottledWarnings(Lines(), period=0.05)
    for k in range(300):
        warnings.warn(f"cause {k}", "x")
        time.sleep(0.003)  # ~20 causes per period: within the bound, all logged
    assert len(warnings._last) <= _throttle.PRUNE_ABOVE


def test_a_following_line_is_not_lost_behind_a_flood_of_refusals():
    """'following X' is said once, when the source changes: suppressed, it is never logged."""
    logger = Lines()
    warnings = ThrottledWarnings(logger, period=1.0)
    for k in range(_throttle.MAX_CAUSES_PER_PERIOD):
        warnings.warn(f"twist frame 'junk{k}'", f"/cmd_twist in frame 'junk{k}': refused")
    warnings.info("following /cmd_twist ab", "/cmd_twist: following /other")
    assert ("info", "/cmd_twist: following /other") in logger.lines


def test_one_cause_recurring_past_the_bound_counts_one_line_not_one_per_message():
    logger = Lines()
    warnings = ThrottledWarnings(logger, period=0.2)
    for k in range(_throttle.MAX_CAUSES_PER_PERIOD):
        warnings.warn(f"cause {k}", f"cause {k}")
    for _ in range(1000):
        warnings.warn("one more", "one more cause")  # would have been one line
    time.sleep(0.25)
    warnings.warn("later", "later")
    assert logger.lines[-2][1].startswith("1 more"), logger.lines[-2]


def test_a_per_call_period_of_zero_logs_every_call():
    """pose_estimator log_period 0: 'each refused camera_info is logged' (test_perception_nodes)."""
    logger = Lines()
    warnings = ThrottledWarnings(logger)
    for k in range(50):
        warnings.warn("camera_info refused", f"camera_info refused: {k}", 0.0)
    assert len(logger.lines) == 50
