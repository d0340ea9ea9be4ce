"""`pbvs report` on small bags written here message by message (no graph run): the bag named by a
path without a name of its own, a folder holding an older report, an attacker's strings in the
status, and stamps or values a real run never makes. Each is a report or a one-line error with
its exit status, never a traceback."""
from __future__ import annotations

import html
import json
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import rosproc
from pbvs_ros import exit_status, rosbag
from rosproc import pbvs_here


def run_pbvs(*argv: str, cwd: str | Path = rosproc.ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pbvs_ros.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def pose(stamp_s: float, z: float):
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_s), int(round((stamp_s % 1) * 1e9))
    msg.header.frame_id = "camera_optical_frame"
    msg.pose.position.z, msg.pose.orientation.w = z, 1.0
    return msg


def status(stamp_s: float, iteration: int, e: float, law: str = "screw", **changed: str):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    sec, nanosec = int(stamp_s), int(round((stamp_s % 1) * 1e9))
    fields = {"law": law, "output": "twist", "iteration": str(iteration), "stamp": f"{sec}.{nanosec:09d}", "gain": "0.5",
              "sample_period": "0.04", "max_linear_speed": "1.0", "max_angular_speed": "1.99",
              "desired_signal": "0.0 0.0 0.75 0.0 0.0 0.0", **{f"e{i}": "0.0" for i in range(6)}, "e2": repr(e), **changed}
    return DiagnosticStatus(name="pbvs controller", values=[KeyValue(key=k, value=v) for k, v in fields.items()])


def write_bag(path: Path, messages: dict[str, tuple[str, list]]) -> Path:
    from rclpy.serialization import serialize_message

    with rosbag.BagWriter(path) as writer:
        for topic, (type_name, items) in messages.items():
            writer.add_topic(topic, type_name)
            for k, msg in enumerate(items):
                writer.write(topic, serialize_message(msg), 1_000 + k)
    return path


def twist(stamp_s: float, v_z: float):
    from geometry_msgs.msg import TwistStamped

    msg = TwistStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_s), int(round((stamp_s % 1) * 1e9))
    msg.twist.linear.z = v_z
    return msg


def converging_bag(path: Path, law: str = "screw", frames: int = 12) -> Path:
    """A screw-law run in numbers: z halves its distance to 0.75 m each frame, the status says so,
    each answered by a command below the speed limits."""
    z = [0.75 + 0.5 * 0.5 ** k for k in range(frames)]
    t = [0.04 * k for k in range(frames)]
    return write_bag(path, {
        "/cmd_twist": ("geometry_msgs/msg/TwistStamped", [twist(s, -0.1) for s in t]),
        "/sim/target_pose_true": ("geometry_msgs/msg/PoseStamped", [pose(s, v) for s, v in zip(t, z)]),
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(s, v) for s, v in zip(t, z)]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status(s, k, v - 0.75, law) for k, (s, v) in enumerate(zip(t, z))]),
    })


def assert_report(result: subprocess.CompletedProcess) -> dict:
    assert result.returncode == exit_status.OK and "Traceback" not in result.stderr, result.stderr
    return json.loads(result.stdout)


def test_a_bag_named_dot_reports_beside_it(tmp_path):
    """`pbvs report .` inside the bag directory: BAG_report beside the bag, as for its name."""
    bag = converging_bag(tmp_path / "run1")
    printed = assert_report(run_pbvs("report", ".", "--json", cwd=bag))
    assert Path(printed["html"]).resolve() == (tmp_path / "run1_report" / "index.html").resolve()


def test_a_status_with_numbers_beyond_int64_is_dropped_not_a_traceback(tmp_path):
    """An iteration of 23 digits and a stamp of 1e30 s parse as Python ints but no int64 column
    holds them: those statuses are counted as unusable, the others reported."""
    bag = tmp_path / "huge"
    statuses = [status(0.04 * k, k, 0.5 ** k) for k in range(5)]
    statuses += [status(0.2, 10**22, 0.01), status(0.24, 6, 0.01, stamp="1" + "0" * 30 + ".0")]
    write_bag(bag, {"/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(0.04 * k, 1.0) for k in range(5)]),
                    "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus", statuses)})
    printed = assert_report(pbvs_here("report", str(bag), "--json"))
    summary = json.loads(Path(printed["summary"]).read_text())
    assert summary["dropped_messages"] == {"/controller/status": 2}
    assert "error_decay" in printed["figures"]


def test_a_folder_with_an_older_report_keeps_no_figure_of_it(tmp_path):
    """-o a folder holding a screw run's report, for a task-function bag: the screw figures this
    bag cannot have are gone, not left beside the new page as if they were its."""
    folder = tmp_path / "report"
    first = assert_report(pbvs_here("report", str(converging_bag(tmp_path / "screw")), "-o", str(folder), "--json"))
    assert "screw_angle" in first["figures"] and (folder / "screw_angle.png").is_file()
    second = assert_report(pbvs_here("report", str(converging_bag(tmp_path / "task", "task_function")), "-o", str(folder),
                                    "--json"))
    assert "screw_angle" in second["omitted"]
    names = {path.stem for path in folder.iterdir() if path.suffix in (".png", ".svg", ".csv")}
    assert names == set(second["figures"])


def test_a_law_switch_mid_run_names_the_starting_law_and_fits_the_last(tmp_path):
    """Five task-function iterations, then the screw law (`pbvs param set` during a run): `law` is
    the one the run started with (pbvs launch --json's), `laws_in_run` both in the run's order, and
    the decay fit starts at the first screw iteration."""
    z = [0.75 + 0.5 * 0.5 ** k for k in range(12)]
    laws = ["task_function"] * 5 + ["screw"] * 7
    bag = write_bag(tmp_path / "switch", {
        "/cmd_twist": ("geometry_msgs/msg/TwistStamped", [twist(0.04 * k, -0.1) for k in range(12)]),
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(0.04 * k, v) for k, v in enumerate(z)]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status(0.04 * k, k, v - 0.75, law) for k, (v, law) in enumerate(zip(z, laws))]),
    })
    summary = json.loads(Path(assert_report(pbvs_here("report", str(bag), "--json"))["summary"]).read_text())
    assert summary["law"] == "task_function"
    assert summary["parameters"]["laws_in_run"] == ["task_function", "screw"]
    assert summary["decay"]["window_iterations"][0] == 5
    assert summary["decay"]["factor_fitted_per_iteration"] == pytest.approx(0.5, rel=1e-9)


def test_seconds_of_a_wall_clock_stamp_are_the_launch_monitors():
    """A robot's bag has wall-clock stamps (1.8e9 s): stamp_ns * 1e-9 rounds them otherwise than the
    launcher's monitor (sec + 1e-9 nanosec), and Progress would see other times than the launch."""
    from pbvs_ros.report.series import seconds

    sec, nanosec = 1_765_000_000, np.arange(123_456_789, 123_456_789 + 1000)
    assert np.array_equal(seconds(sec * 1_000_000_000 + nanosec), sec + 1e-9 * nanosec)


class Tags(HTMLParser):
    """Every start tag of a page and its attributes, as a browser's parser finds them."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag: str, attrs: list) -> None:
        self.tags.append((tag, dict(attrs)))


def test_an_attackers_strings_in_the_bag_are_text_on_the_page(tmp_path):
    """A law and an output that are markup (a namespace cannot be: it is refused): the page shows
    them as text; no script, no event handler, no tag but the report's own."""
    law, output = "<script>alert(1)</script>", '<img src=x onerror="alert(2)">'
    z = [0.75 + 0.5 * 0.5 ** k for k in range(6)]
    bag = write_bag(tmp_path / "hostile", {
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(0.04 * k, v) for k, v in enumerate(z)]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status(0.04 * k, k, v - 0.75, law, output=output) for k, v in enumerate(z)]),
    })
    printed = assert_report(pbvs_here("report", str(bag), "--json"))
    page = Path(printed["html"]).read_text()
    parser = Tags()
    parser.feed(page)
    assert {tag for tag, _ in parser.tags} <= {"html", "head", "meta", "title", "style", "body", "h1", "h2", "p", "code",
                                                "a", "table", "tr", "th", "td", "ul", "li", "b", "figure", "img",
                                                "figcaption"}
    assert not [attrs for _, attrs in parser.tags if any(name.startswith("on") for name in attrs)]
    assert html.escape(law) in page and html.escape(output) in page


def test_a_status_with_a_goal_or_gain_no_controller_takes_is_dropped(tmp_path):
    """A NaN goal first (the outcome's cd_M_o), an infinite gain, a negative period, a zero limit:
    no controller publishes them (it refuses such parameters); they are dropped, the rest reported,
    and the outcome is measured against the good statuses' goal."""
    z = [0.75 + 0.5 * 0.5 ** k for k in range(12)]
    bad = [status(0.0, 0, 0.5, desired_signal="nan 0 0.75 0 0 0"), status(0.0, 0, 0.5, gain="inf"),
           status(0.0, 0, 0.5, sample_period="-0.04"), status(0.0, 0, 0.5, max_linear_speed="0")]
    bag = write_bag(tmp_path / "garbage", {
        "/sim/target_pose_true": ("geometry_msgs/msg/PoseStamped", [pose(0.04 * k, v) for k, v in enumerate(z)]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               bad + [status(0.04 * k, k, v - 0.75) for k, v in enumerate(z)]),
    })
    summary = json.loads(Path(assert_report(pbvs_here("report", str(bag), "--json"))["summary"]).read_text())
    assert summary["dropped_messages"] == {"/controller/status": 4}
    assert summary["final_translation_error_m"] == pytest.approx(z[-1] - 0.75, rel=1e-9)


def test_a_topic_of_another_type_or_without_messages_is_named_with_why(tmp_path):
    """/target/pose recorded as a String, /controller/status declared but never sent: the figures
    are left out, and the note says why the topic the bag does have gave nothing."""
    from std_msgs.msg import String

    bag = write_bag(tmp_path / "odd", {"/target/pose": ("std_msgs/msg/String", [String(data="x")]),
                                       "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus", [])})
    omitted = assert_report(pbvs_here("report", str(bag), "--json"))["omitted"]
    assert omitted["sensor_position"] == "/target/pose (the bag's is std_msgs/msg/String, a report reads geometry_msgs/msg/PoseStamped)"
    assert omitted["error_decay"] == "/controller/status (the bag has it, with no message)"


def test_values_that_overflow_are_reported_without_warnings(tmp_path):
    """Poses at 1e300 m, twists of inf and 1e308, a status |e| of 1e300: the report is written,
    each figure drawn or left out with its reason, and stderr stays empty (no numpy warning)."""
    from geometry_msgs.msg import TwistStamped

    twists = []
    for k, value in enumerate([float("inf"), 1e308, float("nan"), -1e308]):
        msg = TwistStamped()
        msg.header.stamp.sec, msg.twist.linear.x, msg.twist.angular.z = k, value, value
        twists.append(msg)
    bag = write_bag(tmp_path / "huge_values", {
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(k, z) for k, z in enumerate([1e300, -1e300, 1e-300, 1.0])]),
        "/sim/target_pose_true": ("geometry_msgs/msg/PoseStamped", [pose(k, z) for k, z in enumerate([1e300, 1.0, 2.0, 3.0])]),
        "/cmd_twist": ("geometry_msgs/msg/TwistStamped", twists),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status(k, k, e) for k, e in enumerate([1e300, 1e-300, 0.0, float("inf")])]),
    })
    result = run_pbvs("report", str(bag), "--json")
    printed = assert_report(result)
    assert result.stderr == ""
    assert {"camera_trajectory", "error_decay", "perception_error"} <= set(printed["figures"])


def test_a_bag_whose_metadata_is_not_yaml_is_one_line(tmp_path):
    """metadata.yaml of garbage: YAML's own error spans three lines; the command's is one, exit 2."""
    bag = converging_bag(tmp_path / "run")
    (bag / "metadata.yaml").write_text("{{{: [\n")
    result = pbvs_here("report", str(bag))
    assert result.returncode == exit_status.USAGE and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "not a rosbag2 metadata file" in result.stderr


def test_a_run_without_cmd_twist_has_no_decay_fit_with_the_reason(tmp_path):
    """A joint_velocity run publishes no /cmd_twist: the speed-limited iterations cannot be told,
    so no fit is made over them as if they were the law's decay; the report says why."""
    z = [0.75 + 0.5 * 0.5 ** k for k in range(12)]
    bag = write_bag(tmp_path / "joints", {
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [pose(0.04 * k, v) for k, v in enumerate(z)]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status(0.04 * k, k, v - 0.75, output="joint_velocity") for k, v in enumerate(z)]),
    })
    summary = json.loads(Path(assert_report(pbvs_here("report", str(bag), "--json"))["summary"]).read_text())
    assert summary["decay"] == {"omitted": "no /cmd_twist to leave the iterations at a speed limit out of the fit window"}
