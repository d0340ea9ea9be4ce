"""The controller's freshness rules on a pose's stamp and frame, without DDS."""
import pytest

from pbvs_ros.control.freshness import Freshness

FRAME = "camera_optical_frame"
S = 1_000_000_000


def gate() -> Freshness:
    return Freshness(0.1, FRAME)


def test_lockstep_pose_of_age_zero_is_acted_on_frame_after_frame():
    freshness = gate()
    for k in range(5):
        t = k * 40_000_000  # frame k at 25 Hz: the clock holds at the frame's stamp
        assert freshness.refusal(t, FRAME, t) is None
        freshness.acted_on(t)


def test_free_run_pose_within_max_age_is_acted_on_and_one_beyond_is_stale():
    freshness = gate()
    assert freshness.refusal(10 * S, FRAME, 10 * S + 100_000_000) is None  # exactly max_age old
    reason = freshness.refusal(10 * S, FRAME, 10 * S + 100_000_001)
    assert reason.startswith("stale:") and "pose_max_age 0.1 s" in reason


def test_future_stamp_beyond_max_age_is_refused():
    reason = gate().refusal(20 * S, FRAME, 10 * S)
    assert reason.startswith("from the future:") and "10.000 s after the clock" in reason


@pytest.mark.parametrize("frame", ["", "base_link", "camera_link"])
def test_other_frames_are_refused_by_name(frame):
    reason = gate().refusal(S, frame, S)
    assert reason.startswith("wrong frame:") and repr(frame) in reason


def test_older_than_last_acted_on_is_out_of_order_but_equal_is_not():
    freshness = gate()
    freshness.acted_on(5 * S)
    assert freshness.refusal(5 * S, FRAME, 5 * S) is None
    reason = freshness.refusal(5 * S - 10_000_000, FRAME, 5 * S)
    assert reason.startswith("out of order:") and "0.010 s before the last pose" in reason


def test_a_refused_pose_does_not_move_the_order():
    freshness = gate()
    freshness.acted_on(5 * S)
    assert freshness.refusal(9 * S, FRAME, 5 * S) is not None  # refused: not acted on
    assert freshness.refusal(5 * S + 1, FRAME, 5 * S) is None


def test_clock_going_back_forgets_the_order_of_the_old_run():
    freshness = gate()
    freshness.acted_on(100 * S)
    assert freshness.refusal(0, FRAME, 0) is None  # a restarted sim: clock and stamps at 0 again
    freshness.acted_on(0)
    assert freshness.last_ns == 0


def test_replayed_bag_poses_in_a_live_run_are_refused():
    """A bag's poses of 0..4.4 s of an old run, replayed at its pace into a run whose clock is at 30 s."""
    freshness = gate()
    now = 30 * S
    stamps = [k * 40_000_000 for k in range(111)]
    assert all(freshness.refusal(stamp, FRAME, now + stamp) is not None for stamp in stamps)
