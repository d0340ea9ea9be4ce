"""rosbag/delivery.py: the messages dropped in transport and missed before the subscription, from
the DDS sequence numbers, against the set difference of what was sent and what arrived."""
from __future__ import annotations

from hypothesis import assume, given
from hypothesis import strategies as st

from pbvs_ros.rosbag import Delivery, Gap

TOPIC = "/t"


@st.composite
def arrivals(draw, most: int = 60) -> tuple[list[int], list[int]]:
    """(sent, received): one publisher numbering 1..N, and what a reader took of it, in order."""
    sent = list(range(1, draw(st.integers(1, most)) + 1))
    kept = draw(st.lists(st.booleans(), min_size=len(sent), max_size=len(sent)))
    received = [s for s, k in zip(sent, kept) if k]
    assume(received)
    return sent, received


def unseen_between(sent: list[int], received: list[int]) -> int:
    """Sent numbers that did not arrive, from the first received to the last: a trailing loss
    shows in no later number."""
    return len(set(sent) - set(received) - set(range(1, received[0])) - set(range(received[-1] + 1, sent[-1] + 1)))


def take(delivery: Delivery, received: list[int]) -> list[Gap]:
    return [delivery.received(TOPIC, s) for s in received]


@given(arrivals(), st.booleans())
def test_dropped_is_the_set_difference_of_sent_and_received(epoch, volatile):
    sent, received = epoch
    delivery = Delivery()
    delivery.subscribed(TOPIC, publishers=1, volatile=volatile)
    gaps = take(delivery, received)
    assert delivery.dropped.get(TOPIC, 0) == sum(g.dropped for g in gaps) == unseen_between(sent, received)
    # the first number counts those before it only for a sole volatile publisher (transient local
    # replays its history: its first number says nothing of the subscription)
    missed = received[0] - 1 if volatile else 0
    assert delivery.missed.get(TOPIC, 0) == gaps[0].missed == missed
    assert delivery.untracked == set()
    if volatile:  # between them, every number below the last one received that did not arrive
        assert delivery.dropped.get(TOPIC, 0) + delivery.missed.get(TOPIC, 0) == len(set(range(1, received[-1] + 1)) - set(received))


@given(st.lists(arrivals(), min_size=2, max_size=5))
def test_a_restarted_publisher_starts_a_new_epoch_counting_nothing_for_its_first_number(epochs):
    # a restart is seen as one only when its first number is not above the last one taken
    assume(all(later[1][0] <= earlier[1][-1] for earlier, later in zip(epochs, epochs[1:])))
    delivery = Delivery()
    delivery.subscribed(TOPIC, publishers=1, volatile=True)
    for _, received in epochs:
        take(delivery, received)
    assert delivery.dropped.get(TOPIC, 0) == sum(unseen_between(sent, received) for sent, received in epochs)
    assert delivery.missed.get(TOPIC, 0) == epochs[0][1][0] - 1


@given(arrivals(), arrivals(), st.lists(st.booleans(), min_size=120, max_size=120), arrivals())
def test_a_topic_with_several_publishers_is_untracked_and_counts_nothing(first, second, order, after):
    """Two publishers interleave (their numbers would make false gaps): nothing is counted while
    the graph shows both; once one is left its numbers count again, from its next message."""
    delivery = Delivery()
    delivery.subscribed(TOPIC, publishers=2, volatile=True)
    a, b = list(first[1]), list(second[1])
    for from_a in order:
        if a and (from_a or not b):
            delivery.received(TOPIC, a.pop(0))
        elif b:
            delivery.received(TOPIC, b.pop(0))
    assert delivery.dropped == {} and delivery.missed == {} and delivery.untracked == {TOPIC}
    delivery.publishers(TOPIC, 1)
    sent, received = after
    gaps = take(delivery, received)
    assert gaps[0] == Gap() and delivery.dropped.get(TOPIC, 0) == unseen_between(sent, received)
    assert delivery.untracked == {TOPIC}  # its count covers only the times it had one publisher


def test_a_publisher_leaving_keeps_the_count_of_its_last_messages_in_flight():
    delivery = Delivery()
    delivery.subscribed(TOPIC, publishers=1, volatile=True)
    take(delivery, [1, 2, 3])
    delivery.publishers(TOPIC, 0)
    assert take(delivery, [6]) == [Gap(dropped=2)] and delivery.dropped == {TOPIC: 2}
    assert delivery.untracked == set()


def test_unnumbered_messages_and_unknown_topics_count_nothing():
    delivery = Delivery()
    delivery.subscribed(TOPIC, publishers=1, volatile=True)
    # 0: no number given; UINT64_MAX: rmw's RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED
    assert take(delivery, [0, 2**64 - 1]) == [Gap(), Gap()]
    assert take(delivery, [3, 0, 4]) == [Gap(missed=2), Gap(), Gap()]
    assert delivery.received("/other", 9) == Gap() and delivery.dropped == {}
    delivery.publishers("/other", 2)
    assert delivery.untracked == set()
