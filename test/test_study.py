"""`pbvs study` through the command line: a graph study killed and resumed, a kinematic study
against the closed loop called on its own, the spec's checks, and failed runs recorded."""
import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest

import browser
from pbvs_ros import scenario
from pbvs_ros.control import laws, se3
from pbvs_ros.control.closed_loop import run_loop
from rosproc import pbvs_here, wait_until

ROOT = Path(__file__).resolve().parents[1]
PAPER_ITERATIONS = {"task_function_tx+15": 110, "screw_tx+15": 27}  # `make demo`'s, `pbvs launch --theta-x 15`'s


def study_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "pbvs_ros.cli", "study", *args]


def pbvs_study(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(study_argv(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@contextlib.contextmanager
def domains_held(but: int | None = None):
    """Every usable ROS_DOMAIN_ID's study lock held by this process (but `but`), as other studies would hold them."""
    import fcntl

    from pbvs_ros.study.runner import domain_locks, usable_domains

    held = []
    try:
        for domain in usable_domains():
            if domain == but:
                continue
            fd = os.open(domain_locks() / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held.append(fd)
            except BlockingIOError:  # held by a study going on meanwhile
                os.close(fd)
        yield
    finally:
        for fd in held:
            os.close(fd)


def write_spec(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path) as stream:
        return list(csv.DictReader(stream))


def results(study_dir: Path) -> dict[str, dict]:
    return {p.parent.name: json.loads(p.read_text()) for p in (study_dir / "runs").glob("*/result.json")}


def attempts(study_dir: Path) -> dict[str, int]:
    return {p.parent.name: len(p.read_text().splitlines()) for p in (study_dir / "runs").glob("*/attempts.log")}


def processes_naming(text: str) -> dict[int, str]:
    """Live processes whose command line holds `text` (a run's --log-dir, a node's --params-file)."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError):
            continue
        if state != "Z" and text in cmdline:
            found[int(entry)] = cmdline
    return found


def error_lines(stderr: str) -> list[str]:
    """stderr without the banner PyBullet prints at import."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith("pybullet build time")]


@pytest.mark.dds
def test_a_study_killed_after_its_first_result_resumes_without_running_a_run_twice(tmp_path):
    spec = write_spec(tmp_path / "four.yaml", "name: four\ngrid:\n  law: [task_function, screw]\n  theta_x: [15, -15]\n")
    study_dir = tmp_path / "four"
    argv = study_argv(str(spec), "-j", "2", "-o", str(study_dir), "--json")
    with open(tmp_path / "killed.out", "w") as out, open(tmp_path / "killed.err", "w") as err:
        study = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=err)
        try:
            assert wait_until(lambda: results(study_dir), timeout=240), (tmp_path / "killed.err").read_text()
        finally:
            study.send_signal(signal.SIGKILL)
            study.wait()
    before_results = {run_id: (study_dir / "runs" / run_id / "result.json").read_bytes() for run_id in results(study_dir)}
    before_attempts = attempts(study_dir)
    assert before_results and len(before_results) < 4, before_results
    assert set(before_attempts) - set(before_results), before_attempts  # a run was killed half-way
    # the runs going on took the study's death as SIGTERM: they stop their nodes, nothing outlives them
    assert wait_until(lambda: not processes_naming(str(study_dir)), timeout=60), processes_naming(str(study_dir))

    resumed = pbvs_study(str(spec), "-j", "2", "-o", str(study_dir), "--json")
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads(resumed.stdout)
    assert set(summary) == {"runs", "converged", "failed", "wall_time_s", "sum_run_wall_time_s", "csv", "html"}
    assert (summary["runs"], summary["converged"], summary["failed"]) == (4, 4, 0)
    done = results(study_dir)
    assert sorted(done) == sorted(["task_function_tx+15", "task_function_tx-15", "screw_tx+15", "screw_tx-15"])
    after_attempts = attempts(study_dir)
    for run_id in done:
        if run_id in before_results:  # ended before the kill: not run again, its result untouched
            assert after_attempts[run_id] == before_attempts[run_id] == 1, run_id
            assert (study_dir / "runs" / run_id / "result.json").read_bytes() == before_results[run_id]
        else:  # killed mid-way (one attempt before) or not started: exactly one more attempt, which ended it
            assert after_attempts[run_id] == before_attempts.get(run_id, 0) + 1, run_id
    for run_id, result in done.items():
        assert result["outcome"]["status"] == "converged" and result["outcome"]["exit_status"] == 0, result
        assert result["parameters"]["law"] == run_id.split("_tx")[0]
        assert result["outcome"]["ros_domain_id"] != int(os.environ["ROS_DOMAIN_ID"])  # never the caller's
        assert Path(result["outcome"]["log_dir"], "sim.log").is_file()
    for run_id, iterations in PAPER_ITERATIONS.items():
        assert done[run_id]["outcome"]["iterations"] == iterations, run_id

    rows = csv_rows(Path(summary["csv"]))
    assert [row["run_id"] for row in rows] == ["task_function_tx+15", "task_function_tx-15", "screw_tx+15", "screw_tx-15"]
    for row in rows:
        result = done[row["run_id"]]
        for key, value in {**result["parameters"], **result["outcome"]}.items():
            expected = "" if value is None else ("true" if value is True else "false" if value is False else str(value))
            assert row[key] == expected, (row["run_id"], key)
    assert summary["sum_run_wall_time_s"] == pytest.approx(sum(float(row["wall_time_s"]) for row in rows))

    page = Path(summary["html"]).read_text()
    images = re.findall(r'<img src="([^"]+)"', page)
    assert len(images) == 5 and all(src.startswith("data:image/png;base64,") for src in images)
    links = re.findall(r'href="([^"]+)"', page)
    assert "runs/screw_tx-15/logs/" in links
    assert all((study_dir / unquote(link)).exists() for link in links), links  # relative, nothing from a network
    assert "<tr><td>tx+15</td><td>110</td><td>27</td></tr>" in page  # iterations per law and theta_x
    # each graph run's own report, the killed one's written afresh by its second attempt, linked from the page
    for run_id, result in done.items():
        assert f"runs/{run_id}/report/index.html" in {unquote(link) for link in links}
        report = json.loads((study_dir / "runs" / run_id / "report" / "summary.json").read_text())
        assert report["iterations"] == result["outcome"]["iterations"] and report["law"] == result["parameters"]["law"]
    browser.chromium_or_skip()
    check = browser.load(Path(summary["html"]), full_page=True)
    assert check.problems() == [] and len(check.images) == 5 and not check.blank()


def test_a_kinematic_study_is_the_closed_loop_run_on_its_own(tmp_path):
    spec = write_spec(tmp_path / "sweep.yaml", """
grid:
  law: [task_function, screw]
  theta_x: [10, -20]
  controller.screw.lambda: [0.5, 0.8]
conditions:
  nominal: {}
  delay-1: {sim.command_delay_frames: 1}
runs:
  - {law: task_function, scenario: paper-sim, noise: 0.3, condition: noise}
  - {law: screw, scenario: paper-sim, noise: 0.3, seed: 3, condition: noise}
""")
    done = pbvs_here("study", str(spec), "--kinematic", "-o", str(tmp_path / "sweep"), "--json")
    assert done.returncode == 0, done.stderr
    rows = csv_rows(Path(json.loads(done.stdout)["csv"]))
    assert len(rows) == 2 * 2 * 2 * 2 + 2
    for row in rows:
        case = scenario.load(row["scenario"])
        if row["theta_x_deg"]:
            case = case.with_theta_x(float(row["theta_x_deg"]))
        config = laws.LawConfig(law=row["law"], screw_lambda=float(row.get("controller.screw.lambda") or 0.5))
        delay = int(row.get("sim.command_delay_frames") or 0)
        assert int(row["max_iterations"]) == case.max_iterations  # the scenario's, as `pbvs kinematic`
        result = run_loop(case.c_M_o, case.cd_M_o, config, case.dt, case.max_iterations, noise=float(row["noise"]),
                          seed=int(row["seed"]), delay_frames=delay)
        expected = result.summary()
        assert row["kinematic"] == "true"
        assert int(row["iterations"]) == expected["iterations"], row["run_id"]
        assert row["converged"] == str(expected["converged"]).lower(), row["run_id"]
        for key in ("final_translation_error_m", "final_rotation_error_rad", "max_linear_speed", "max_angular_speed"):
            assert float(row[key]) == expected[key], (row["run_id"], key)
        centres = np.array([se3.inverse(c_M_o)[:3, 3] for c_M_o in result.poses])
        assert float(row["path_length_m"]) == pytest.approx(np.sum(np.linalg.norm(np.diff(centres, axis=0), axis=1)), rel=1e-12)
        if row["condition"] != "noise":
            assert row["converged"] == "true", row["run_id"]
    # the paper's simulation with 30 % noise still converges: S ends within the noise bound
    # |e| <= sigma |S*| / (1 - sigma) (test_closed_loop's), far from where it started
    case = scenario.load("paper-sim")
    for row in (r for r in rows if r["condition"] == "noise"):
        assert row["run_id"] in ("task_function_noise=0.3_scenario=paper-sim_kinematic", "screw_noise=0.3_scenario=paper-sim_seed=3_kinematic")
        assert float(row["final_translation_error_m"]) <= 0.3 * np.linalg.norm(case.desired_signal[:3]) / 0.7
        assert float(row["final_translation_error_m"]) < 0.05 * np.linalg.norm(case.initial_signal[:3] - case.desired_signal[:3])
        assert float(row["final_rotation_error_rad"]) < 0.1 * se3.pose_error(case.c_M_o, case.cd_M_o)[1]


@pytest.mark.parametrize("spec,message", [
    ("grid: {law: [screw]}\nbase: {theta_x: 15}\nbogus: 1\n", "unknown key 'bogus'"),
    ("grid: {law: [screw], sim.bogus_param: [1]}\n", "unknown parameter sim.bogus_param"),
    ("grid: {law: [screw], nosuch.param: [1]}\n", "unknown node 'nosuch'"),
    ("grid: {law: [screw], sim.camera_info_error.focal: [0.02, 0.9]}\n", "camera_info_error.focal must be within [-0.5, 0.5], got 0.9"),
    ("grid: {law: [screw, bogus]}\n", "grid.law must be one of task_function, screw, got 'bogus'"),
    ("base: {timeout: 0}\ngrid: {law: [screw]}\n", "base.timeout must be > 0"),
    ("grid: {law: [screw]}\nruns: [{law: screw, kinematic: true, sim.robot_dynamics: dynamic}]\n",
     "sim.robot_dynamics has no counterpart in the kinematic loop"),
    ("grid: {law: [screw], noise: [0.3]}\n", "noise is the kinematic loop's"),
    ("grid: {law: [screw]}\nruns: [{law: task_function, kinematic: true, composed: true}]\n",
     "composed: True has no counterpart in the kinematic loop"),
    ("grid: {law: [screw]}\nconditions: {a: {}, a b: {}}\n", "conditions.a b must be letters"),
    # a spreadsheet opening results.csv would take the condition column's =1+2 for a formula
    ("grid: {law: [screw]}\nconditions: {a: {}, =1+2: {}}\n", "conditions.=1+2 must be letters"),
    # YAML aliases: an anchor holding its own alias, and a billion laughs (9^8 values from 80)
    ("description: &a [*a]\ngrid: {law: [screw]}\n", "the spec nests deeper than 32"),
    ("description:\n  a: &a [x, x, x, x, x, x, x, x, x]\n"
     + "".join(f"  {b}: &{b} [{', '.join(['*' + a] * 9)}]\n" for a, b in zip("abcdefg", "bcdefgh"))
     + "grid: {law: [screw]}\n", "or holds more than 100000 values"),
    # a key given twice: YAML would take the last one and lose the first condition's runs
    ("grid: {law: [screw]}\nconditions:\n  delay: {sim.command_delay_frames: 1}\n  delay: {sim.command_delay_frames: 2}\n",
     "found the key 'delay' twice"),
    # a typo's grid of 2 x 100^3 runs is refused at once, before each run is checked
    ("grid: {law: [task_function, screw], theta_x: [%s], controller.screw.lambda: [%s], sim.seed: [%s]}\n"
     % ((", ".join(str(v) for v in range(100)),) * 3), "the spec makes 2000000 runs, more than 10000"),
])
def test_a_bad_spec_is_one_line_naming_the_key_and_exit_2(tmp_path, spec, message):
    done = pbvs_here("study", str(write_spec(tmp_path / "bad.yaml", spec)), "-o", str(tmp_path / "out"))
    assert done.returncode == 2, done.stderr
    lines = error_lines(done.stderr)
    assert len(lines) == 1 and lines[0].startswith("pbvs study: ") and message in lines[0], done.stderr
    assert not (tmp_path / "out").exists()  # nothing ran


def test_an_unknown_preset_and_a_changed_spec_are_usage_errors(tmp_path):
    done = pbvs_here("study", "--preset", "nope")
    assert done.returncode == 2 and error_lines(done.stderr) == ["pbvs study: unknown preset 'nope': choose one of paper, robustness"]
    first = pbvs_here("study", str(write_spec(tmp_path / "a.yaml", "grid: {law: [screw], theta_x: [15]}\n")), "--kinematic",
                       "-o", str(tmp_path / "out"), "--json")
    assert first.returncode == 0, first.stderr
    changed = pbvs_here("study", str(write_spec(tmp_path / "a.yaml", "grid: {law: [screw], theta_x: [10]}\n")), "--kinematic",
                         "-o", str(tmp_path / "out"))
    assert changed.returncode == 2 and "holds another study" in error_lines(changed.stderr)[0] and "grid" in changed.stderr


@pytest.mark.dds
def test_a_failed_run_is_recorded_with_its_exit_status_and_the_study_goes_on(tmp_path):
    # sim.max_frames: the sim stops by itself after 5 frames, a node exit for pbvs launch (1);
    # timeout 1 s: the wall-time limit before the iteration limit; then a run that ends (3 iterations)
    spec = write_spec(tmp_path / "fail.yaml", """
base: {law: screw, theta_x: 15}
runs:
  - {sim.max_frames: 5}
  - {law: task_function, timeout: 1}
  - {max_iterations: 3}
""")
    done = pbvs_study(str(spec), "-j", "3", "--no-reports", "-o", str(tmp_path / "fail"), "--json")
    assert done.returncode == 1, done.stderr
    summary = json.loads(done.stdout)
    assert (summary["runs"], summary["failed"], summary["converged"]) == (3, 2, 0)
    found = results(tmp_path / "fail")
    died, slow, short = found["screw_tx+15_sim.max_frames=5"], found["task_function_tx+15_timeout=1"], found["screw_tx+15_max_iterations=3"]
    assert (died["outcome"]["status"], died["outcome"]["exit_status"]) == ("failed", 1)
    assert "exited" in (Path(died["outcome"]["log_dir"]) / "launch.log").read_text()
    assert (slow["outcome"]["status"], slow["outcome"]["exit_status"]) == ("timeout", 3)
    assert (short["outcome"]["status"], short["outcome"]["iterations"], short["outcome"]["converged"]) == ("not_converged", 3, False)


@pytest.mark.dds
def test_a_study_stopped_by_sigterm_stops_its_runs_leaves_no_result_and_exits_143(tmp_path):
    spec = write_spec(tmp_path / "one.yaml", "grid: {law: [task_function], theta_x: [15]}\n")
    study_dir = tmp_path / "one"
    with open(tmp_path / "study.out", "w") as out:
        study = subprocess.Popen(study_argv(str(spec), "-o", str(study_dir), "--json"), cwd=ROOT, stdout=out,
                                 stderr=subprocess.DEVNULL)
        try:  # the run's graph is up: its sim logs
            assert wait_until(lambda: (study_dir / "runs" / "task_function_tx+15" / "logs" / "sim.log").is_file(), timeout=120)
        finally:
            study.send_signal(signal.SIGTERM)
            assert study.wait(timeout=60) == 143
    assert not processes_naming(str(study_dir))  # the study waited for its run to stop its nodes
    assert attempts(study_dir) == {"task_function_tx+15": 1} and results(study_dir) == {}
    summary = json.loads((tmp_path / "study.out").read_text())
    assert (summary["runs"], summary["failed"]) == (0, 0) and csv_rows(Path(summary["csv"])) == []


def test_a_second_study_into_a_directory_in_use_is_refused_and_a_killed_study_frees_it(tmp_path):
    # a kinematic run of 100000 iterations (noise: never within 1e-4) keeps the first study going;
    # SIGSTOP holds it there, whatever the machine's speed, once its run has begun (attempts.log)
    long = write_spec(tmp_path / "long.yaml", "runs: [{law: screw, scenario: paper-sim, noise: 0.3, max_iterations: 100000}]\n")
    study_dir = tmp_path / "out"
    first = subprocess.Popen(study_argv(str(long), "--kinematic", "-o", str(study_dir), "--json"), cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: attempts(study_dir), timeout=60)
        first.send_signal(signal.SIGSTOP)
        second = pbvs_here("study", str(long), "--kinematic", "-o", str(study_dir))
        assert second.returncode == 2, second.stderr
        assert error_lines(second.stderr) == [f"pbvs study: -o {study_dir}: another study (pid {first.pid}) is running into it"]
        assert attempts(study_dir) == {"screw_max_iterations=100000_noise=0.3_scenario=paper-sim_kinematic": 1}
    finally:
        first.kill()
        first.wait()
    # the lock went with the killed study: the next one is told what DIR holds, not that it is in use
    other = pbvs_here("study", str(write_spec(tmp_path / "other.yaml", "grid: {law: [screw]}\n")), "--kinematic",
                       "-o", str(study_dir))
    assert other.returncode == 2 and "holds another study" in other.stderr, other.stderr


def test_a_studys_files_have_the_mode_of_any_file_the_user_writes(tmp_path):
    umask = os.umask(0o022)
    try:
        done = pbvs_here("study", str(write_spec(tmp_path / "a.yaml", "grid: {law: [screw]}\n")), "--kinematic",
                          "-o", str(tmp_path / "out"))
    finally:
        os.umask(umask)
    assert done.returncode == 0, done.stderr
    for name in ("study.yaml", "results.csv", "index.html", "runs/screw_kinematic/result.json"):
        assert (tmp_path / "out" / name).stat().st_mode & 0o777 == 0o644, name  # readable by a web server


def test_a_retried_run_has_no_result_until_its_new_attempt_ends(tmp_path):
    # --retry-failed begins a failed run again; killed then, the old result must not stand for it
    from pbvs_ros.study.results import ResultsDir

    results_dir = ResultsDir(tmp_path)
    results_dir.begin("screw_tx+15")
    results_dir.record("screw_tx+15", {"law": "screw"}, {"status": "failed", "exit_status": 1})
    assert results_dir.result("screw_tx+15")["outcome"]["status"] == "failed"
    results_dir.begin("screw_tx+15")
    assert results_dir.result("screw_tx+15") is None and results_dir.attempts("screw_tx+15") == 2


def test_a_run_with_a_long_id_gets_a_folder_name_that_stays_the_same(tmp_path):
    # a scenario's path of 250 characters is part of the run's id: more than a file name may hold
    deep = tmp_path / ("d" * 120) / ("e" * 120)
    deep.mkdir(parents=True)
    (deep / "case.yaml").write_text((ROOT / "config" / "scenarios" / "paper-exp.yaml").read_text())
    spec = write_spec(tmp_path / "long.yaml", f"runs: [{{law: screw, scenario: {deep / 'case.yaml'}}}, {{law: screw}}]\n")
    for attempt in (1, 2):  # the second finds both results
        done = pbvs_here("study", str(spec), "--kinematic", "-o", str(tmp_path / "out"), "--json")
        assert done.returncode == 0, done.stderr
    assert len(results(tmp_path / "out")) == 2 and set(attempts(tmp_path / "out").values()) == {1}
    assert all(len(name) <= 200 for name in results(tmp_path / "out"))


def test_two_studies_choosing_a_domain_at_once_get_different_ones():
    # a run's graph binds its DDS ports a second or so after its domain is chosen: a second study
    # choosing meanwhile (consecutive PIDs: the same start) must not take the same domain
    from pbvs_ros.study.runner import free_domain

    start = os.getpid()
    domain, lock = free_domain(set(), start)
    try:
        other = subprocess.run([sys.executable, "-c", "import sys; from pbvs_ros.study.runner import free_domain; "
                                "print(free_domain(set(), int(sys.argv[1]))[0])", str(start)],
                               cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
        assert int(other.stdout) != domain
        assert domain != int(os.environ["ROS_DOMAIN_ID"]) != int(other.stdout)  # never the caller's
    finally:
        os.close(lock)


def test_a_replaced_spec_runs_again_the_runs_whose_settings_changed_under_the_same_id(tmp_path):
    # base settings are not part of a run's id: screw_tx+15 of lambda 0.5 is not that of lambda 0.8
    out = tmp_path / "out"
    for lambda_ in (0.5, 0.8):
        spec = write_spec(tmp_path / "s.yaml", f"base: {{controller.screw.lambda: {lambda_}}}\ngrid: {{law: [screw], theta_x: [15]}}\n")
        done = pbvs_here("study", str(spec), "--kinematic", "--replace-spec", "-o", str(out), "--json")
        assert done.returncode == 0, done.stderr
    assert attempts(out) == {"screw_tx+15_kinematic": 2}
    (row,) = csv_rows(Path(json.loads(done.stdout)["csv"]))
    case = scenario.load("paper-exp").with_theta_x(15)
    expected = run_loop(case.c_M_o, case.cd_M_o, laws.LawConfig(law="screw", screw_lambda=0.8), case.dt, case.max_iterations)
    assert (row["controller.screw.lambda"], int(row["iterations"])) == ("0.8", expected.summary()["iterations"])


def test_retry_failed_runs_again_the_failed_runs_only(tmp_path):
    spec = write_spec(tmp_path / "s.yaml", "grid: {law: [task_function, screw], theta_x: [15]}\n")
    out = tmp_path / "out"
    assert pbvs_here("study", str(spec), "--kinematic", "-o", str(out)).returncode == 0
    # a kinematic run cannot fail: its result is made a failed one's, as a graph run's would be
    path = out / "runs" / "screw_tx+15_kinematic" / "result.json"
    failed = json.loads(path.read_text())
    failed["outcome"].update(status="failed", exit_status=1, converged=None, iterations=None)
    path.write_text(json.dumps(failed))
    resumed = pbvs_here("study", str(spec), "--kinematic", "-o", str(out), "--json")
    assert resumed.returncode == 1 and json.loads(resumed.stdout)["failed"] == 1, resumed.stderr
    assert attempts(out) == {"task_function_tx+15_kinematic": 1, "screw_tx+15_kinematic": 1}  # a failed run is a result
    retried = pbvs_here("study", str(spec), "--kinematic", "-o", str(out), "--json", "--retry-failed")
    assert retried.returncode == 0 and json.loads(retried.stdout)["failed"] == 0, retried.stderr
    assert attempts(out) == {"task_function_tx+15_kinematic": 1, "screw_tx+15_kinematic": 2}
    assert results(out)["screw_tx+15_kinematic"]["outcome"]["status"] == "converged"


def test_the_csv_quotes_a_condition_with_a_comma_and_has_every_column_in_every_row(tmp_path):
    spec = write_spec(tmp_path / "s.yaml", "grid: {law: [screw], theta_x: [15]}\n"
                                           "conditions: {'x,y': {}, 'd=1,2%': {sim.command_delay_frames: 1}}\n")
    done = pbvs_here("study", str(spec), "--kinematic", "-o", str(tmp_path / "out"), "--json")
    assert done.returncode == 0, done.stderr
    with open(json.loads(done.stdout)["csv"], newline="") as stream:
        table = list(csv.reader(stream))
    header, body = table[0], table[1:]
    assert [len(row) for row in body] == [len(header)] * 2  # the delay column in both rows, empty in the first
    rows = [dict(zip(header, row)) for row in body]
    assert [(row["condition"], row["sim.command_delay_frames"]) for row in rows] == [("x,y", ""), ("d=1,2%", "1")]


def test_a_runs_domain_has_no_port_in_the_ephemeral_range():
    # the kernel hands those ports to any outgoing socket; ROS 2's docs: 0..101 on Linux's default
    from pbvs_ros.study.runner import free_domain

    low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    for start in range(0, 232, 3):
        domain, lock = free_domain(set(), start)
        os.close(lock)
        assert 7400 + 250 * domain + 249 < low or 7400 + 250 * domain > high, (start, domain)


def test_a_directory_that_holds_other_files_and_no_study_is_refused_untouched(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "index.html").write_text("<p>the user's own page</p>")
    done = pbvs_here("study", str(write_spec(tmp_path / "a.yaml", "grid: {law: [screw]}\n")), "--kinematic", "-o", str(site))
    assert done.returncode == 2 and error_lines(done.stderr) == [
        f"pbvs study: -o {site}: it holds files (index.html, ...) and no study (study.yaml): give a new or empty DIR"], done.stderr
    assert [p.name for p in site.iterdir()] == ["index.html"] and (site / "index.html").read_text() == "<p>the user's own page</p>"


@pytest.mark.parametrize("damage", [b"[", b"[1]\n", b"\xff\n"])
def test_a_damaged_study_yaml_is_a_usage_error_and_replace_spec_mends_it(tmp_path, damage):
    spec, out = write_spec(tmp_path / "a.yaml", "grid: {law: [screw]}\n"), tmp_path / "out"
    assert pbvs_here("study", str(spec), "--kinematic", "-o", str(out)).returncode == 0
    (out / "study.yaml").write_bytes(damage)
    done = pbvs_here("study", str(spec), "--kinematic", "-o", str(out))
    assert done.returncode == 2 and error_lines(done.stderr) == [
        f"pbvs study: -o {out}: its study.yaml is not a study's spec: give another -o DIR, or --replace-spec to run this one into it"]
    mended = pbvs_here("study", str(spec), "--kinematic", "--replace-spec", "-o", str(out))
    assert mended.returncode == 0 and attempts(out) == {"screw_kinematic": 1}, mended.stderr  # its result kept


@pytest.mark.parametrize("damage", ["[1]", "{}", '{"parameters": {}, "outcome": 1}'])
def test_a_damaged_result_json_is_no_result_and_its_run_is_run_again(tmp_path, damage):
    spec, out = write_spec(tmp_path / "a.yaml", "grid: {law: [screw]}\n"), tmp_path / "out"
    assert pbvs_here("study", str(spec), "--kinematic", "-o", str(out)).returncode == 0
    (out / "runs" / "screw_kinematic" / "result.json").write_text(damage)
    done = pbvs_here("study", str(spec), "--kinematic", "-o", str(out), "--json")
    assert done.returncode == 0 and json.loads(done.stdout)["converged"] == 1, done.stderr
    assert attempts(out) == {"screw_kinematic": 2}


@pytest.mark.dds
@pytest.mark.slow  # two graph runs for a rare case (make test-all runs it)
def test_runs_wait_for_a_domain_when_every_other_one_is_held(tmp_path):
    # other studies (here: this test) hold every usable ROS_DOMAIN_ID but one: -j 2 runs one at a time
    from pbvs_ros.study.runner import free_domain

    free, lock = free_domain(set(), 0)
    os.close(lock)
    with domains_held(but=free):
        spec = write_spec(tmp_path / "two.yaml", "base: {max_iterations: 3}\ngrid: {law: [task_function, screw], theta_x: [15]}\n")
        done = pbvs_study(str(spec), "-j", "2", "--no-reports", "-o", str(tmp_path / "two"), "--json")
    assert done.returncode == 0, done.stderr
    found = results(tmp_path / "two")
    assert {run_id: result["outcome"]["ros_domain_id"] for run_id, result in found.items()} == {
        "task_function_tx+15": free, "screw_tx+15": free}
    assert all(result["outcome"]["status"] == "not_converged" for result in found.values())


def test_a_graph_study_with_every_domain_held_is_one_line_and_exit_1(tmp_path):
    with domains_held():
        done = pbvs_study(str(write_spec(tmp_path / "a.yaml", "grid: {law: [screw], theta_x: [15]}\n")),
                          "-o", str(tmp_path / "out"), "--json", timeout=120)
    assert done.returncode == 1 and error_lines(done.stderr) == [
        "pbvs study: no ROS_DOMAIN_ID is free: every usable one is held by another study's runs"], done.stderr
    assert results(tmp_path / "out") == {} and attempts(tmp_path / "out") == {}  # the run was not begun


def test_a_composed_graph_study_launches_each_run_composed(tmp_path):
    from pbvs_ros.study import spec

    study = spec.load(str(write_spec(tmp_path / "c.yaml", "base: {composed: true}\ngrid: {law: [screw, task_function]}\n")))
    assert [run.composed for run in study.runs] == [True, True]
    assert all("--composed" in run.launch_args() and run.parameters()["composed"] is True for run in study.runs)
    # the same results composed or not (test_composed): the same run, the same id
    plain = spec.load(str(write_spec(tmp_path / "p.yaml", "grid: {law: [screw, task_function]}\n")))
    assert [run.run_id for run in study.runs] == [run.run_id for run in plain.runs]
    assert not any("--composed" in run.launch_args() for run in plain.runs)


def test_a_result_recorded_before_the_composed_setting_is_the_result_of_the_same_separate_run(tmp_path):
    # results.json of a study run before `composed` was a setting lack it: those runs were separate
    from pbvs_ros.study import spec
    from pbvs_ros.study.results import ResultsDir

    run = spec.load(str(write_spec(tmp_path / "s.yaml", "grid: {law: [screw]}\n"))).runs[0]
    results = ResultsDir(tmp_path / "out")
    older = {key: value for key, value in run.parameters().items() if key != "composed"}
    results.record(run.run_id, older, {"status": 0})
    assert results.result(run.run_id, run.parameters()) is not None
    assert results.result(run.run_id, {**run.parameters(), "composed": True}) is None  # not the composed run's
