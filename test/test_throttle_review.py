"""REVIEW: defects of ThrottledWarnings' cause bound (each test fails on 5a6ef4a)."""
import time

from pbvs_ros.nodes import _throttle
from pbvs_ros.nodes._throttle import ThrottledWarnings
from test_throttle import Lines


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
