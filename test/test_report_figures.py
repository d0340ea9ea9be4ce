"""`pbvs report` and `pbvs launch --report`: every CSV is the bag decoded by rosbags, the summary is
the launch's, the decay fit is the laws' theory, missing topics leave out their figures, bad input
is one line and an exit status.

Two graph runs (a screw run through `pbvs launch --report`, a task-function run through `pbvs launch
--record` then `pbvs report`); the series are recomputed from rosbags' own decoding with SciPy
(Rotation) and numpy, never with pbvs_ros's SE(3) code.
"""
from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

import browser
import rosproc
from pbvs_ros import exit_status, rosbag
from rosproc import pbvs_here
from pbvs_ros.rosbag.reader import Bag

pytestmark = pytest.mark.dds
OUTCOME = ("iterations", "converged", "final_translation_error_m", "final_rotation_error_rad", "max_linear_speed",
           "max_angular_speed", "path_length_m")
ALL_FIGURES = {"camera_trajectory", "sensor_position", "sensor_orientation", "led_image_paths", "target_in_camera",
               "screw_angle", "screw_translation_norm", "commanded_rotation", "commanded_translation", "commanded_speeds",
               "error_decay", "perception_error"}
SCREW_ONLY = {"screw_angle", "screw_translation_norm"}


def run_pbvs(*argv: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pbvs_ros.cli", *argv], cwd=rosproc.ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def screw_run(tmp_path_factory):
    """(launch summary, report folder, bag) of `pbvs launch --law screw --theta-x 15 --report DIR`."""
    base = tmp_path_factory.mktemp("screw")
    result = run_pbvs("launch", "--law", "screw", "--theta-x", "15", "--report", str(base / "report"), "--json",
                      "--log-dir", str(base / "logs"))
    assert result.returncode == exit_status.OK, result.stderr
    return json.loads(result.stdout), base / "report", base / "report" / "bag"


@pytest.fixture(scope="module")
def task_function_run(tmp_path_factory):
    """(launch summary, report folder, bag, report --json) of `pbvs launch --record BAG` and `pbvs report BAG -o DIR`."""
    base = tmp_path_factory.mktemp("task_function")
    launched = run_pbvs("launch", "--record", str(base / "bag"), "--json", "--log-dir", str(base / "logs"))
    assert launched.returncode == exit_status.OK, launched.stderr
    reported = pbvs_here("report", str(base / "bag"), "-o", str(base / "report"), "--json")  # as the other reports here
    assert reported.returncode == exit_status.OK, reported.stderr
    return json.loads(launched.stdout), base / "report", base / "bag", json.loads(reported.stdout)


@pytest.fixture(params=["screw", "task_function"])
def run(request, screw_run, task_function_run):
    return {"screw": screw_run, "task_function": task_function_run}[request.param][:3]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as stream:
        rows = list(csv.reader(stream))
    return {name: np.array([float(row[i]) for row in rows[1:]]) for i, name in enumerate(rows[0])}


def assert_table(path: Path, expected: dict[str, list]) -> None:
    table = read_csv(path)
    assert list(table) == list(expected), path.name
    for name, column in expected.items():
        np.testing.assert_allclose(table[name], np.array(column, float), rtol=0, atol=1e-9, equal_nan=True,
                                   err_msg=f"{path.name}: {name}")


# --- the bag as rosbags decodes it ---------------------------------------------------------------

def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def seconds(ns: int) -> float:
    return ns // 1_000_000_000 + 1e-9 * (ns % 1_000_000_000)


def decoded(bag: Path) -> dict[str, list]:
    """{topic: [message]} by rosbags' AnyReader."""
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            out.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return out


def pose(msg) -> tuple[Rotation, np.ndarray]:
    q, p = msg.pose.orientation, msg.pose.position
    return Rotation.from_quat([q.x, q.y, q.z, q.w]), np.array([p.x, p.y, p.z])


def first_by_stamp(messages: list) -> dict[int, object]:
    out: dict[int, object] = {}
    for msg in messages:
        out.setdefault(stamp_ns(msg.header.stamp), msg)
    return out


def statuses(messages: list) -> list[dict]:
    rows = []
    for msg in messages:
        fields = {kv.key: kv.value for kv in msg.values}
        sec, nanosec = fields["stamp"].split(".")
        rows.append({"stamp": int(sec) * 1_000_000_000 + int(nanosec), "iteration": int(fields["iteration"]),
                     "law": fields["law"], "e": np.array([float(fields[f"e{i}"]) for i in range(6)]),
                     "S*": np.array([float(v) for v in fields["desired_signal"].split()]), "dt": float(fields["sample_period"]),
                     "gain": float(fields["gain"]), "limits": (float(fields["max_linear_speed"]), float(fields["max_angular_speed"]))})
    return rows


def latest(rows: list[dict], stamp: int) -> dict | None:
    before = [row for row in rows if row["stamp"] <= stamp]
    return before[-1] if before else None


def expected_tables(bag: Path) -> dict[str, dict[str, list]]:
    """Every figure's table, recomputed from rosbags' messages."""
    topics = decoded(bag)
    estimate, truth = topics["/target/pose"], topics["/sim/target_pose_true"]
    status = statuses(topics["/controller/status"])
    twists = topics["/cmd_twist"]
    tables: dict[str, dict[str, list]] = {}

    est_at, true_at = first_by_stamp(estimate), first_by_stamp(truth)
    union = sorted(set(est_at) | set(true_at))
    nan3 = [np.nan] * 3

    def in_target(msg) -> list:
        if msg is None:
            return nan3
        R, t = pose(msg)
        return list(-R.inv().apply(t))

    def in_camera(msg) -> list:
        return nan3 if msg is None else list(pose(msg)[1])

    for name, where in (("camera_trajectory", in_target), ("target_in_camera", in_camera)):
        e = np.array([where(est_at.get(s)) for s in union])
        g = np.array([where(true_at.get(s)) for s in union])
        tables[name] = {"time_s": [seconds(s) for s in union],
                        **{f"estimate_{a}_m": e[:, i] for i, a in enumerate("xyz")},
                        **{f"truth_{a}_m": g[:, i] for i, a in enumerate("xyz")}}

    times = [seconds(stamp_ns(m.header.stamp)) for m in estimate]
    goals = [latest(status, stamp_ns(m.header.stamp)) for m in estimate]
    goal = np.array([row["S*"] if row else [np.nan] * 6 for row in goals])
    X = np.array([pose(m)[1] for m in estimate])
    theta = np.array([pose(m)[0].as_rotvec() for m in estimate])
    tables["sensor_position"] = {"time_s": times, **{f"X_{a}_m": X[:, i] for i, a in enumerate("xyz")},
                                 **{f"desired_X_{a}_m": goal[:, i] for i, a in enumerate("xyz")}}
    tables["sensor_orientation"] = {"time_s": times, **{f"theta_{a}_rad": theta[:, i] for i, a in enumerate("xyz")},
                                    **{f"desired_theta_{a}_rad": goal[:, 3 + i] for i, a in enumerate("xyz")}}

    points = [(seconds(stamp_ns(m.header.stamp)), i, p.x, p.y, p.z) for m in topics["/leds/points"] for i, p in enumerate(m.polygon.points)]
    tables["led_image_paths"] = dict(zip(("time_s", "index_in_message", "u_px", "v_px", "area_px"), zip(*points)))

    screw = [row for row in status if row["law"] == "screw"]
    if screw:
        angle, norm = [], []
        for row in screw:
            S, S_star = row["S*"] + row["e"], row["S*"]
            R_t, R_star = Rotation.from_rotvec(S[3:]), Rotation.from_rotvec(S_star[3:])
            R_C = R_t * R_star.inv()  # M_t M_*^-1 = (R_t R_*^T, X - R_t R_*^T X*)
            angle.append(R_C.magnitude())
            norm.append(np.linalg.norm(S[:3] - R_C.apply(S_star[:3])))
        base = {"iteration": [r["iteration"] for r in screw], "time_s": [seconds(r["stamp"]) for r in screw]}
        tables["screw_angle"] = {**base, "angle_rad": angle}
        tables["screw_translation_norm"] = {**base, "translation_norm_m": norm}

    twist_at = first_by_stamp(twists)
    answered = [row for row in status if row["stamp"] in twist_at]
    velocity = np.array([[getattr(getattr(twist_at[row["stamp"]].twist, part), a) for part in ("linear", "angular")
                          for a in "xyz"] for row in answered])  # fig. 26-27: the speeds, not displacements
    base = {"iteration": [r["iteration"] for r in answered], "time_s": [seconds(r["stamp"]) for r in answered]}
    tables["commanded_rotation"] = {**base, **{f"omega_{a}_rad_s": velocity[:, 3 + i] for i, a in enumerate("xyz")},
                                    "max_angular_speed_rad_s": [r["limits"][1] for r in answered]}
    tables["commanded_translation"] = {**base, **{f"v_{a}_m_s": velocity[:, i] for i, a in enumerate("xyz")},
                                       "max_linear_speed_m_s": [r["limits"][0] for r in answered]}

    limits = [latest(status, stamp_ns(m.header.stamp)) for m in twists]
    tables["commanded_speeds"] = {
        "time_s": [seconds(stamp_ns(m.header.stamp)) for m in twists],
        "linear_speed_m_s": [np.linalg.norm([m.twist.linear.x, m.twist.linear.y, m.twist.linear.z]) for m in twists],
        "angular_speed_rad_s": [np.linalg.norm([m.twist.angular.x, m.twist.angular.y, m.twist.angular.z]) for m in twists],
        "max_linear_speed_m_s": [r["limits"][0] if r else np.nan for r in limits],
        "max_angular_speed_rad_s": [r["limits"][1] if r else np.nan for r in limits]}

    errors = []
    for m in estimate:
        other = true_at.get(stamp_ns(m.header.stamp))
        if other is not None:
            (R_e, t_e), (R_g, t_g) = pose(m), pose(other)
            errors.append((seconds(stamp_ns(m.header.stamp)), np.linalg.norm(t_e - t_g), (R_e.inv() * R_g).magnitude()))
    tables["perception_error"] = dict(zip(("time_s", "translation_error_m", "rotation_error_rad"), zip(*errors)))
    tables["error_decay"] = {"iteration": [r["iteration"] for r in status], "time_s": [seconds(r["stamp"]) for r in status],
                             "e_norm": [np.linalg.norm(r["e"]) for r in status]}
    return tables


# --- the tests ------------------------------------------------------------------------------------

def test_report_summary_equals_the_launch_summary(run):
    launched, folder, _ = run
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["measured_on"] == "truth"
    assert {key: summary[key] for key in OUTCOME} == {key: launched[key] for key in OUTCOME}
    assert summary["law"] == launched["law"] and summary["output"] == launched["output"]
    assert summary["detection_rate"] == 1.0  # lockstep: every frame's four LEDs are found
    assert summary["pose_rate_hz"] == pytest.approx(25.0)  # one pose per 40 ms frame of sim time


def test_launch_report_is_named_in_the_launch_summary(screw_run):
    launched, folder, bag = screw_run
    assert launched["report"] == str(folder / "index.html")
    assert launched["recording"]["bag"] == str(bag)
    page = (folder / "index.html").read_text()
    assert "<script" not in page and "http" not in page  # nothing fetched, nothing run
    assert page.count('src="data:image/png;base64,') == len(ALL_FIGURES)
    with Bag(bag) as recorded:  # --report records with zstd by default
        assert recorded.checks()[0].chunks[0].compression == "zstd"


def test_the_report_opens_in_headless_chromium_with_every_figure_and_link(run):
    """A real browser: no error logged, nothing fetched from outside the folder, every figure
    decoded, every SVG and CSV link pointing at a file, a screenshot that is not blank."""
    browser.chromium_or_skip()
    launched, folder, _ = run
    figures = json.loads((folder / "summary.json").read_text())["figures"]
    check = browser.load(folder / "index.html", full_page=True)
    assert check.problems() == []
    assert len(check.images) == len(figures) and all(image.natural_width > 100 for image in check.images)
    linked = {Path(link.href).name for link in check.links}
    assert {f"{name}.{kind}" for name in figures for kind in ("svg", "csv")} <= linked
    assert launched["law"] in check.text and not check.blank()


def test_every_csv_is_the_bag_decoded_by_rosbags(run):
    launched, folder, bag = run
    expected = expected_tables(bag)
    written = {path.stem for path in folder.glob("*.csv")}
    assert written == set(expected)
    for name, table in expected.items():
        if name == "error_decay":
            measured = read_csv(folder / "error_decay.csv")
            assert_table(folder / "error_decay.csv", {**table, "fitted": measured["fitted"], "theory": measured["theory"]})
        else:
            assert_table(folder / f"{name}.csv", table)
        assert (folder / f"{name}.png").stat().st_size > 0 and (folder / f"{name}.svg").read_text().lstrip().startswith("<?xml")


def test_the_decay_fit_is_the_least_squares_line_of_its_window(run):
    """The fitted rate, recomputed in closed form (slope = cov(t, ln|e|) / var(t)) over the window
    the summary names; the window follows its rule: the iteration before it was commanded at a speed
    limit, and it ends before |e| drops below 1 % of |e| at its start."""
    _, folder, bag = run
    summary = json.loads((folder / "summary.json").read_text())["decay"]
    table = read_csv(folder / "error_decay.csv")
    first, last = summary["window_iterations"]
    inside = (table["iteration"] >= first) & (table["iteration"] <= last)
    t, y = table["time_s"][inside], np.log(table["e_norm"][inside])
    slope = np.sum((t - t.mean()) * (y - y.mean())) / np.sum((t - t.mean()) ** 2)
    assert -slope == pytest.approx(summary["rate_fitted_per_s"], rel=1e-9)
    # the drawn line: the least-squares line itself, and the theory from |e| at the window's start
    since = t - t[0]
    intercept = y.mean() - slope * since.mean()
    np.testing.assert_allclose(table["fitted"][inside], np.exp(intercept + slope * since), rtol=1e-9)
    assert np.all(np.isnan(table["fitted"][~inside])) and np.all(np.isnan(table["theory"][~inside]))
    status = statuses(decoded(bag)["/controller/status"])
    law, gain, dt = status[-1]["law"], status[-1]["gain"], status[-1]["dt"]
    k = table["iteration"][inside] - first
    theory = (1 - gain) ** k if law == "screw" else (1 - gain * dt) ** k  # the sampled loop's factor per iteration
    np.testing.assert_allclose(table["theory"][inside], table["e_norm"][inside][0] * theory, rtol=1e-9)
    assert np.allclose(since, k * dt)  # lockstep: one iteration per sample period
    speeds = read_csv(folder / "commanded_speeds.csv")
    before = table["time_s"][table["iteration"] == first - 1]
    assert before.size and speeds["linear_speed_m_s"][speeds["time_s"] == before[0]][0] == pytest.approx(1.0, abs=1e-6)
    start = table["time_s"][table["iteration"] == first][0]  # and the window's first is below both limits
    at_start = speeds["time_s"] == start
    assert speeds["linear_speed_m_s"][at_start][0] < 1.0 - 1e-6 and speeds["angular_speed_rad_s"][at_start][0] < 1.99 - 1e-6
    e = dict(zip(table["iteration"], table["e_norm"]))
    assert e[last] >= 0.01 * e[first] and (last + 1 not in e or e[last + 1] < 0.01 * e[first])


def test_screw_run_decays_as_one_minus_lambda_per_iteration(screw_run):
    """Lockstep, the screw law makes M_t+1 = C^-1 M_t: the correction M_t M_*^-1 shrinks by exactly
    (1 - lambda) = 0.5 per iteration, up to the pose estimate's noise (~3e-4 m, ~0.02 deg here, 0.3 %
    of |e| at the window's end): 0.02 on the factor per iteration leaves room for that noise."""
    _, folder, _ = screw_run
    summary = json.loads((folder / "summary.json").read_text())
    assert SCREW_ONLY <= set(summary["figures"]) and summary["omitted"] == {}
    decay = summary["decay"]
    assert decay["factor_theory_per_iteration"] == 0.5
    assert decay["factor_fitted_per_iteration"] == pytest.approx(0.5, abs=0.02)
    angle = read_csv(folder / "screw_angle.csv")
    inside = (angle["iteration"] >= decay["window_iterations"][0]) & (angle["iteration"] <= decay["window_iterations"][1])
    ratios = angle["angle_rad"][inside][1:] / angle["angle_rad"][inside][:-1]
    assert np.median(ratios) == pytest.approx(0.5, abs=0.05)


def test_task_function_run_decays_as_one_minus_lambda_dt_per_period(task_function_run):
    """The sampled loop (the command held for dt = 40 ms) makes e shrink by (1 - lambda dt) per
    period, the rate -ln(1 - lambda dt)/dt = 1.547 1/s for lambda = 1.5, 3 % above the continuous
    exp(-lambda t): the theory the report draws is the sampled one, and the fit meets it within 1 %
    (the paper's approximate interaction matrix and the pose noise), which lambda itself would not."""
    _, folder, _, printed = task_function_run
    assert set(printed) == {"html", "figures", "omitted", "summary"}
    assert printed["html"] == str(folder / "index.html")
    assert printed["omitted"] == {name: "/controller/status with law screw" for name in SCREW_ONLY}
    assert set(printed["figures"]) == ALL_FIGURES - SCREW_ONLY
    decay = json.loads(Path(printed["summary"]).read_text())["decay"]
    assert decay["factor_theory_per_iteration"] == pytest.approx(1 - 1.5 * 0.04, rel=1e-12)
    assert decay["rate_theory_per_s"] == pytest.approx(-np.log(1 - 1.5 * 0.04) / 0.04, rel=1e-12)
    assert decay["rate_fitted_per_s"] == pytest.approx(decay["rate_theory_per_s"], rel=0.01)


def copy_topics(source: Path, target: Path, keep: dict[str, str]) -> None:
    """A bag of the topics `keep` names ({recorded: new name}), bytes as recorded."""
    with Bag(source) as bag, rosbag.BagWriter(target) as writer:
        types = {t.name: t for t in bag.topics}
        for old, new in keep.items():
            writer.add_topic(new, types[old].type, types[old].offered_qos_profiles, types[old].type_description_hash)
        for message in bag.messages(list(keep)):
            writer.write(keep[message.topic], message.data, message.log_time, message.publish_time)


def test_a_bag_of_pose_and_twist_only_in_a_namespace_leaves_out_what_needs_more(task_function_run, tmp_path):
    _, _, bag, _ = task_function_run
    robot = tmp_path / "robot"
    copy_topics(bag, robot, {"/target/pose": "/robot1/target/pose", "/cmd_twist": "/robot1/cmd_twist"})
    result = pbvs_here("report", str(robot), "--json")
    assert result.returncode == exit_status.OK, result.stderr
    printed = json.loads(result.stdout)
    assert printed["html"] == str(tmp_path / "robot_report" / "index.html")  # beside the bag by default
    assert set(printed["figures"]) == {"camera_trajectory", "sensor_position", "sensor_orientation", "target_in_camera",
                                       "commanded_speeds"}
    status = "/robot1/controller/status"
    assert printed["omitted"] == {
        "led_image_paths": "/robot1/leds/points", "screw_angle": status, "screw_translation_norm": status,
        "commanded_rotation": status, "commanded_translation": status, "error_decay": status,
        "perception_error": "/robot1/sim/target_pose_true"}
    page = (tmp_path / "robot_report" / "index.html").read_text()
    assert "perception_error</b>: needs /robot1/sim/target_pose_true" in page
    summary = json.loads(Path(printed["summary"]).read_text())
    assert summary["namespace"] == "/robot1" and summary["measured_on"] is None
    # two graphs in one bag: the namespace must be chosen
    two = tmp_path / "two"
    copy_topics(bag, two, {"/target/pose": "/a/target/pose", "/cmd_twist": "/b/cmd_twist"})
    ambiguous = pbvs_here("report", str(two))
    assert ambiguous.returncode == exit_status.USAGE and "/a, /b" in ambiguous.stderr
    chosen = pbvs_here("report", str(two), "--namespace", "b", "--json")
    assert chosen.returncode == exit_status.OK and json.loads(chosen.stdout)["figures"] == ["commanded_speeds"]


def test_a_bag_without_the_truth_measures_the_outcome_on_the_estimate(task_function_run, tmp_path):
    _, _, bag, _ = task_function_run
    estimate_only = tmp_path / "estimate_only"
    copy_topics(bag, estimate_only, {t: t for t in ("/target/pose", "/cmd_twist", "/controller/status")})
    result = pbvs_here("report", str(estimate_only), "--json")
    assert result.returncode == exit_status.OK, result.stderr
    summary = json.loads(Path(json.loads(result.stdout)["summary"]).read_text())
    assert summary["measured_on"] == "estimate" and summary["converged"] is True
    assert json.loads(result.stdout)["omitted"]["perception_error"] == "/sim/target_pose_true"


def one_line_error(result: subprocess.CompletedProcess, status: int) -> str:
    assert result.returncode == status, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
    return result.stderr


def test_bad_inputs_are_one_line_and_an_exit_status(task_function_run, tmp_path):
    _, _, bag, _ = task_function_run
    assert "no such bag" in one_line_error(pbvs_here("report", str(tmp_path / "missing")), exit_status.USAGE)
    text = tmp_path / "notes.txt"
    text.write_text("not a bag\n")
    assert "not an MCAP file" in one_line_error(pbvs_here("report", str(text)), exit_status.USAGE)
    other = tmp_path / "other"
    with rosbag.BagWriter(other) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String")
    assert "no topic of the graph" in one_line_error(pbvs_here("report", str(other)), exit_status.USAGE)
    assert "cannot write" in one_line_error(pbvs_here("report", str(bag), "-o", str(text / "report")), exit_status.USAGE)
    damaged = tmp_path / "damaged"
    shutil.copytree(bag, damaged)
    mcap = next(damaged.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a chunk of images: its CRC no longer matches
    mcap.write_bytes(bytes(data))
    assert str(mcap) in one_line_error(pbvs_here("report", str(damaged)), exit_status.FAILURE)


def status_message(stamp_s: int, e: list[str]):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    fields = {"law": "screw", "output": "twist", "iteration": "1", "stamp": f"{stamp_s}.000000000", "gain": "0.5",
              "sample_period": "0.04", "max_linear_speed": "1.0", "max_angular_speed": "1.99",
              "desired_signal": "0.0 0.0 0.75 0.2617993877991494 0.0 0.0", **{f"e{i}": v for i, v in enumerate(e)}}
    return DiagnosticStatus(name="pbvs controller", values=[KeyValue(key=k, value=v) for k, v in fields.items()])


def test_a_single_sample_and_nan_values_are_drawn_or_left_out_with_a_reason(tmp_path):
    """One frame of each topic, a pose with a NaN position, a status with a NaN error, three LED
    points: the report is written, strict JSON, every figure drawn or left out with its reason."""
    from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped, TwistStamped
    from rclpy.serialization import serialize_message

    def stamped(msg, seconds_: int):
        msg.header.stamp.sec, msg.header.frame_id = seconds_, "camera_optical_frame"
        return msg

    good = stamped(PoseStamped(), 0)
    good.pose.position.z, good.pose.orientation.w = 1.5, 1.0
    bad = stamped(PoseStamped(), 1)
    bad.pose.position.x, bad.pose.orientation.w = float("nan"), 1.0
    twist = stamped(TwistStamped(), 0)
    twist.twist.linear.z = 0.5
    points = stamped(PolygonStamped(), 0)
    points.polygon.points = [Point32(x=float(u), y=100.0, z=20.0) for u in (10, 20, 30)]
    messages = {
        "/target/pose": ("geometry_msgs/msg/PoseStamped", [good, bad]),
        "/sim/target_pose_true": ("geometry_msgs/msg/PoseStamped", [good]),
        "/cmd_twist": ("geometry_msgs/msg/TwistStamped", [twist]),
        "/leds/points": ("geometry_msgs/msg/PolygonStamped", [points]),
        "/controller/status": ("diagnostic_msgs/msg/DiagnosticStatus",
                               [status_message(0, ["0.1"] * 6), status_message(1, ["nan"] + ["0.0"] * 5)]),
    }
    bag = tmp_path / "tiny"
    with rosbag.BagWriter(bag) as writer:
        for topic, (type_name, items) in messages.items():
            writer.add_topic(topic, type_name)
            for k, msg in enumerate(items):
                writer.write(topic, serialize_message(msg), 1_000 + k)
    result = pbvs_here("report", str(bag), "--json")
    assert result.returncode == exit_status.OK and "Traceback" not in result.stderr, result.stderr
    printed = json.loads(result.stdout)
    assert set(printed["figures"]) | set(printed["omitted"]) == ALL_FIGURES
    assert set(printed["figures"]) >= {"camera_trajectory", "sensor_position", "commanded_speeds", "error_decay", "screw_angle"}

    def refuse(constant: str) -> object:
        raise ValueError(f"{constant} is not JSON")

    summary = json.loads(Path(printed["summary"]).read_text(), parse_constant=refuse)
    assert summary["dropped_messages"] == {"/target/pose": 1}
    assert summary["detection_rate"] == 0.0  # three points, not four
    assert "omitted" in summary["decay"]
    assert read_csv(Path(printed["html"]).parent / "error_decay.csv")["e_norm"][1] != read_csv(
        Path(printed["html"]).parent / "error_decay.csv")["e_norm"][1]  # NaN kept as NaN


def test_open_without_a_browser_is_a_message(task_function_run, tmp_path):
    _, folder, bag, _ = task_function_run
    # BROWSER names the browser command webbrowser runs; `false` fails like a missing one
    env = {**__import__("os").environ, "BROWSER": "false"}
    result = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "report", str(bag), "-o", str(tmp_path / "r"), "--open"],
                            cwd=rosproc.ROOT, capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == exit_status.OK and "Traceback" not in result.stderr, result.stderr
    assert "no web browser to open" in result.stderr


def test_launch_warns_when_its_report_fails(tmp_path):
    """`pbvs launch --report`'s last step on a bag that is not one: a one-line warning and False
    (the launch then exits 1 with its summary printed), and no "report" in the summary."""
    import argparse

    from pbvs_ros.commands import launch

    args = argparse.Namespace(report=str(tmp_path / "report"), namespace="/", translation_tolerance=1e-3,
                              rotation_tolerance_deg=0.2, max_iterations=200)
    summary = {"converged": True}
    assert launch.report_run(args, str(tmp_path / "no_bag"), summary) is False
    assert summary == {"converged": True}
