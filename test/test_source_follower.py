"""Following one publisher of a topic, without DDS."""
from pbvs_ros.control.source_follower import SourceFollower

A, B, C = b"a" * 16, b"b" * 16, b"c" * 16
MS = 1_000_000


def heard(follower: SourceFollower, publisher: bytes, now_ns: int, arrival_ns: int | None = None) -> bool:
    """admit, then hear it if admitted: a message that counts (the sim's rule for commands)."""
    arrival_ns = now_ns if arrival_ns is None else arrival_ns
    admitted = follower.admit(publisher, now_ns, arrival_ns)
    if admitted:
        follower.hear(now_ns, arrival_ns)
    return admitted


def test_the_first_publisher_heard_is_followed_and_the_others_ignored_while_it_speaks():
    follower = SourceFollower(0.2)
    assert heard(follower, A, 0)
    for t in range(10, 1000, 40):
        assert not heard(follower, B, t * MS)
        assert heard(follower, A, (t + 20) * MS)
    assert follower.followed == A


def test_the_next_publisher_is_taken_once_the_followed_one_is_silent_for_the_timeout():
    follower = SourceFollower(0.2)
    assert heard(follower, A, 0)
    assert not heard(follower, B, 199 * MS)
    assert heard(follower, B, 200 * MS)
    assert follower.followed == B
    assert not heard(follower, A, 250 * MS)  # A came back: B is followed now


def test_a_followed_publisher_whose_messages_do_not_count_is_silent():
    """A bag player heard first, all of whose poses are stale: admitted, never heard, so the first
    message that counts from another publisher takes over."""
    follower = SourceFollower(0.2)
    assert follower.admit(A, 0, 0)
    assert follower.admit(A, 40 * MS, 40 * MS)  # considered (and refused by the controller)
    assert heard(follower, B, 60 * MS)
    assert follower.followed == B
    assert not follower.admit(A, 80 * MS, 80 * MS)


def test_a_fast_stale_player_does_not_keep_a_live_source_out():
    """The controller's rule: only fresh poses are heard. A player sends stale poses every 4 ms (a
    bag played at ten times its rate), the estimator fresh ones every 40 ms, from 2 ms on."""
    follower = SourceFollower(0.2)
    followed_at = []
    for t in range(0, 2000, 2):
        now = t * MS
        if t % 4 == 0:
            follower.admit(A, now, now)  # stale: never heard
        if t % 40 == 2 and follower.admit(B, now, now):
            follower.hear(now, now)  # fresh
            followed_at.append(t)
    assert followed_at[0] == 2 and followed_at == list(range(2, 2000, 40))  # every estimator pose considered
    assert follower.followed == B


def test_a_timeout_changed_at_run_time_applies_to_the_next_message():
    follower = SourceFollower(10.0)
    assert heard(follower, A, 0)
    assert not heard(follower, B, 1000 * MS)
    follower.timeout = 0.5
    assert heard(follower, B, 1000 * MS)


def test_clock_going_back_counts_the_silence_from_the_jump():
    follower = SourceFollower(0.2)
    assert heard(follower, A, 100_000 * MS)
    assert not heard(follower, C, 0)  # a restarted sim: silence counted from 0
    assert not heard(follower, C, 199 * MS)
    assert heard(follower, C, 200 * MS)


def test_a_stall_of_the_node_is_not_the_followed_publishers_silence():
    """The node handles at 1.0 s two messages that arrived 40 ms apart, before a 1 s stall."""
    follower = SourceFollower(0.2)
    assert heard(follower, A, 0, 0)
    assert not heard(follower, B, 1000 * MS, 40 * MS)
    assert heard(follower, A, 1000 * MS, 60 * MS)


def test_lockstep_sim_time_holding_still_keeps_the_followed_publisher():
    """Sim time holds at a frame while the estimator works on it: arrivals 1 s apart, the node clock still."""
    follower = SourceFollower(0.2)
    assert heard(follower, A, 40 * MS, 0)
    assert not heard(follower, B, 40 * MS, 1000 * MS)
