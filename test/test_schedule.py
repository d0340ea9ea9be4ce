"""The sim's frame schedule without DDS (pbvs_ros/sim/schedule.py): startup readers, frame 0's
wait, lockstep answers, free-run pacing."""
import pytest

from pbvs_ros.sim.schedule import (
    Endpoints,
    Lockstep,
    ReaderSpec,
    Settling,
    answer_timeout,
    free_run_deadline,
    missing_before_frame0,
    parse_readers,
)


@pytest.mark.parametrize("text,namespace,expected", [
    ("/sim/target_pose_true@pbvs_launch_monitor", "/", ReaderSpec("/sim/target_pose_true", "/pbvs_launch_monitor")),
    ("sim/target_pose_true@pbvs_launch_monitor", "/", ReaderSpec("/sim/target_pose_true", "/pbvs_launch_monitor")),
    ("sim/target_pose_true@pbvs_launch_monitor", "/robot1", ReaderSpec("/robot1/sim/target_pose_true", "/robot1/pbvs_launch_monitor")),
    ("/cmd_twist@/tools/listener", "/robot1", ReaderSpec("/cmd_twist", "/tools/listener")),
    ("camera/image_raw", "/robot2", ReaderSpec("/robot2/camera/image_raw")),
    ("camera/image_raw=3", "robot2", ReaderSpec("/robot2/camera/image_raw", count=3)),
    ("/camera/image_raw=2", "/robot2", ReaderSpec("/camera/image_raw", count=2)),
])
def test_reader_specs_parse_with_relative_names_in_the_sims_namespace(text, namespace, expected):
    assert ReaderSpec.parse(text, namespace) == expected


def test_the_empty_entry_of_a_params_file_is_no_reader():
    assert parse_readers([""]) == ()
    assert parse_readers(["", "cmd_twist@sim"], "/r") == (ReaderSpec("/r/cmd_twist", "/r/sim"),)


@pytest.mark.parametrize("text,says", [
    ("/camera/image_raw=two", "whole number"),
    ("/camera/image_raw=", "whole number"),
    ("/camera/image_raw=0", "at least 1"),
    ("/camera/image_raw@", "node name"),
    ("/camera/image_raw@a@b", "node name"),
    ("@recorder", "topic name"),
    ("=2", "topic name"),
    ("~/private@recorder", "topic name"),
    ("/camera/image_raw @recorder", "topic name"),
    # names rcl refuses: refused here, not by a sim dying with a traceback after the graph started
    ("/camera//image_raw", "'//'"),
    ("camera/image_raw=1@recorder", "may hold only"),
    ("{node}/image_raw", "may hold only"),
    ("camera/1image", "must not start with a digit"),
    ("camera/image_raw/", "must not end with '/'"),
    ("/camera/image_raw@~", "node name"),
    ("/camera/image_raw@~/x", "node name"),
    ("/camera/image_raw@/tools//probe", "'//'"),
    ("/camera/image_raw@1probe", "must not start with a digit"),
    ("/camera/image_raw@probe-1", "may hold only"),
])
def test_bad_reader_specs_are_refused_naming_the_entry(text, says):
    with pytest.raises(ValueError) as error:
        parse_readers(["", text])
    assert repr(text) in str(error.value) and says in str(error.value)


def test_a_node_in_a_sub_namespace_of_the_sims_is_a_valid_reader():
    assert ReaderSpec.parse("cmd_twist@tools/probe", "/robot1") == ReaderSpec("/robot1/cmd_twist", "/robot1/tools/probe")


def test_a_bad_namespace_is_refused_by_the_reader_spec_too():
    with pytest.raises(ValueError, match="digit"):
        ReaderSpec.parse("cmd_twist", "/1robot")


def test_a_node_reader_waits_for_that_node_in_its_namespace_only():
    reader = ReaderSpec.parse("camera/image_raw@led_detector", "/robot1")
    assert reader.missing(["/robot2/led_detector", "/led_detector"]) == \
        "/robot1/camera/image_raw (no subscription of node led_detector)"  # named as written: in the sim's namespace
    assert ReaderSpec.parse("cmd_twist@/tools/probe", "/robot1").missing([]) == "/robot1/cmd_twist (no subscription of node /tools/probe)"
    assert reader.missing(["/robot2/led_detector", "/robot1/led_detector"]) is None


def test_a_count_reader_counts_subscriptions_of_any_node():
    reader = ReaderSpec.parse("/camera/image_raw=2")
    assert reader.missing(["/a"]) == "/camera/image_raw (1 of 2 subscribers)"
    assert reader.missing(["/a", "/a"]) is None  # two subscriptions of one node count twice, as count_subscribers


def test_reader_specs_print_as_they_parse():
    for text in ("/robot1/cmd_twist@/robot1/sim", "/camera/image_raw", "/camera/image_raw=4"):
        assert str(ReaderSpec.parse(text)) == text


def test_frame_0_waits_for_an_image_subscriber_each_reader_and_in_lockstep_a_command_publisher():
    readers = parse_readers(["sim/target_pose_true@pbvs_launch_monitor", "leds/points=2"], "/r1")
    nothing = Endpoints(image_subscribers=0, command_publishers=0, subscribers={})
    assert missing_before_frame0(nothing, readers, lockstep=True) == [
        "an image subscriber",
        "/r1/sim/target_pose_true (no subscription of node pbvs_launch_monitor)",
        "/r1/leds/points (0 of 2 subscribers)",
        "a command publisher",
    ]
    assert missing_before_frame0(nothing, (), lockstep=False) == ["an image subscriber"]
    ready = Endpoints(1, 1, {"/r1/sim/target_pose_true": ["/r1/pbvs_launch_monitor"], "/r1/leds/points": ["/r1/a", "/r1/b"]})
    assert missing_before_frame0(ready, readers, lockstep=True) == []
    # free-run does not wait for a command publisher
    assert missing_before_frame0(Endpoints(1, 0, ready.subscribers), readers, lockstep=False) == []
    assert missing_before_frame0(Endpoints(1, 0, ready.subscribers), readers, lockstep=True) == ["a command publisher"]


def test_endpoints_settle_once_unchanged_for_the_settle_time():
    settling = Settling((1, 0), now=10.0, settle=0.5)
    assert not settling.observe((1, 0), 10.4)
    assert not settling.observe((1, 1), 10.6)  # a change restarts the wait
    assert settling.deadline == pytest.approx(11.1)
    assert not settling.observe((1, 1), 11.0)
    assert settling.observe((1, 1), 11.1)


def test_lockstep_a_twist_answers_only_the_frame_of_its_stamp():
    step = Lockstep(enabled=True)
    assert not step.twist_heard(0)  # no frame published yet: nothing to answer
    step.published(40_000_000)
    assert not step.twist_heard(0) and not step.twist_heard(80_000_000)  # another frame's stamp: not heard
    step.twist_executed(0)
    assert not step.answered
    assert step.twist_heard(40_000_000)
    step.twist_executed(40_000_000)
    assert step.answered
    step.stepped()
    assert not step.twist_heard(40_000_000)  # a late copy answers nothing once the frame is stepped
    step.published(80_000_000)
    assert not step.answered  # each frame waits for its own answer


def test_lockstep_any_joint_command_after_the_frame_answers_it():
    step = Lockstep(enabled=True)
    step.joint_command_executed()
    assert not step.answered  # before any frame
    step.published(0)
    step.joint_command_executed()
    assert step.answered


def test_free_run_hears_every_twist_and_answers_only_with_the_frames_stamp():
    step = Lockstep(enabled=False)
    assert step.twist_heard(123) and step.twist_heard(0)
    step.published(0)
    step.twist_executed(123)
    assert not step.answered
    step.twist_executed(0)
    assert step.answered


def test_free_run_frames_are_due_at_the_rate_and_run_late_rather_than_in_bursts():
    start, due = free_run_deadline(100.0, frame=0, rate_hz=25.0, now=100.01)
    assert (start, due) == (100.0, pytest.approx(100.04))
    start, due = free_run_deadline(100.0, frame=4, rate_hz=25.0, now=100.23)  # within one frame of schedule
    assert (start, due) == (100.0, pytest.approx(100.2))  # already due: no wait, and no schedule change
    start, due = free_run_deadline(100.0, frame=4, rate_hz=25.0, now=101.0)  # more than a frame behind
    # the schedule restarts from now: this frame is due at once, the next one a period later
    assert due == pytest.approx(101.0) and start == pytest.approx(100.8)
    assert free_run_deadline(start, frame=5, rate_hz=25.0, now=101.001)[1] == pytest.approx(101.04)


def test_frame_0_waits_for_its_answer_up_to_the_startup_timeout_when_a_command_publisher_is_matched():
    assert answer_timeout(0, lockstep_timeout=1.0, startup_timeout=10.0, command_publishers=1) == 10.0
    assert answer_timeout(0, lockstep_timeout=20.0, startup_timeout=10.0, command_publishers=1) == 20.0
    # nothing can answer: no longer than any other frame
    assert answer_timeout(0, lockstep_timeout=1.0, startup_timeout=10.0, command_publishers=0) == 1.0
    assert answer_timeout(1, lockstep_timeout=1.0, startup_timeout=10.0, command_publishers=1) == 1.0
    # lockstep_timeout 0 waits for no answer, frame 0's included; startup_timeout 0 adds no wait
    assert answer_timeout(0, lockstep_timeout=0.0, startup_timeout=10.0, command_publishers=1) == 0.0
    assert answer_timeout(0, lockstep_timeout=1.0, startup_timeout=0.0, command_publishers=1) == 1.0
