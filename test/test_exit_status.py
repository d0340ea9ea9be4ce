"""Hostile command lines: each is a message naming the bad argument and a status of the one table.

Every row runs a real `pbvs` process (`pbvs run NODE` execs the node itself), forked from one
that has imported the command modules (cli_forks.py: the start-up is the same for every row, and
test_every_help_shows_the_exit_status_table starts one from scratch). A row is
(id, argv, exit status, text the output must contain); `{tmp}` in an argument is the test's
temporary folder, where FILES are written first. Add a row to test another input.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

from pbvs_ros import exit_status
from pbvs_ros.cli import build_parser, command_names

from cli_forks import run_cli
from rosproc import ROOT, running_node

USAGE, FAILURE, NOT_CONVERGED = exit_status.USAGE, exit_status.FAILURE, exit_status.NOT_CONVERGED


class Row(NamedTuple):
    id: str
    argv: tuple[str, ...]
    status: int
    says: str  # the output (stdout + stderr) names this


def row(id: str, command: str, status: int, says: str, *extra: str) -> Row:
    """A row from a command line split on spaces, plus arguments that hold spaces."""
    return Row(id, (*command.split(), *extra), status, says)


# files the rows refer to as {tmp}/NAME
FILES: dict[str, bytes] = {
    "binary.yaml": b"\x00\xff\xfe\x89PNG\r\n",
    "no_initial.yaml": b"dt: 0.04\ndesired: {translation: [0, 0, 1], rotation: [0, 0, 0]}\n",
    "bad_dt.yaml": b"dt: -1\ninitial: {translation: [0, 0, 1], rotation: [0, 0, 0]}\n"
                   b"desired: {translation: [0, 0, 1], rotation: [0, 0, 0]}\n",
    "short_rotation.yaml": b"dt: 0.04\ninitial: {translation: [0, 0, 1], rotation: [0, 0, 0]}\n"
                           b"desired: {translation: [0, 0, 1], rotation: [0, 0]}\n",
    "existing/metadata.yaml": b"rosbag2_bagfile_information: {}\n",
}

ROWS: list[Row] = [
    # pbvs itself and argparse's own errors
    row("no-command", "", USAGE, "COMMAND"),
    row("unknown-command", "nope", USAGE, "nope"),
    row("launch-unknown-law", "launch --law ibvs", USAGE, "--law"),
    # pbvs launch: checked before any process starts
    row("launch-theta-x-nan", "launch --theta-x nan", USAGE, "--theta-x"),
    row("launch-theta-x-inf", "launch --theta-x inf", USAGE, "--theta-x"),
    row("launch-timeout-nan", "launch --timeout nan", USAGE, "--timeout"),
    row("launch-max-iterations-0", "launch --max-iterations 0", USAGE, "--max-iterations"),
    row("launch-timeout-0", "launch --timeout 0", USAGE, "--timeout"),
    row("launch-negative-tolerance", "launch --translation-tolerance -1", USAGE, "--translation-tolerance"),
    row("launch-unusable-log-dir", "launch --log-dir /proc/pbvs", USAGE, "--log-dir"),
    row("launch-record-existing", "launch --record {tmp}/existing", USAGE, "--record"),
    row("launch-record-bad-regex", "launch --record {tmp}/fresh -p", USAGE, "regex", "recorder.exclude_regex:=(*"),
    row("launch-record-small-split", "launch --record {tmp}/fresh -p recorder.max_bag_size:=100", USAGE, "max_bag_size"),
    row("launch-record-output-override", "launch --record {tmp}/fresh -p recorder.output:={tmp}/other", USAGE, "recorder.output"),
    row("launch-bad-namespace", "launch --namespace robot/1x", USAGE, "--namespace: namespace 'robot/1x': part '1x' must not start with a digit"),
    row("launch-namespace-trailing-slash", "launch --namespace robot1/", USAGE, "must not end with '/'"),
    row("launch-bad-wait-for", "launch --wait-for camera/image_raw=many", USAGE, "N a whole number"),
    row("launch-wait-for-bad-topic", "launch --wait-for /camera//image_raw", USAGE, "'/camera//image_raw'"),
    row("launch-wait-for-bad-node", "launch --wait-for cmd_twist@1probe", USAGE, "'cmd_twist@1probe'"),
    row("launch-unknown-scenario", "launch --scenario nope", USAGE, "nope"),
    row("launch-binary-scenario", "launch --scenario {tmp}/binary.yaml", USAGE, "binary.yaml"),
    row("launch-scenario-without-initial", "launch --scenario {tmp}/no_initial.yaml", USAGE, "initial"),
    row("launch-scenario-negative-dt", "launch --scenario {tmp}/bad_dt.yaml", USAGE, "dt"),
    row("launch-scenario-short-rotation", "launch --scenario {tmp}/short_rotation.yaml", USAGE, "desired.rotation"),
    row("launch-override-without-value", "launch -p bad", USAGE, "bad"),
    row("launch-unknown-node", "launch -p nonode.x:=1", USAGE, "nonode"),
    row("launch-unknown-parameter", "launch -p controller.typo:=5", USAGE, "controller.typo"),
    row("launch-unknown-parameter-near", "launch -p controller.screw.lamda:=0.5", USAGE, "screw.lambda"),
    row("launch-rotation-of-2", "launch -p", USAGE, "desired.rotation", "controller.desired.rotation:=[1.0, 2.0]"),
    row("launch-translation-string", "launch -p controller.desired.translation:=abc", USAGE, "desired.translation"),
    row("launch-translation-mapping", "launch -p", USAGE, "desired.translation", "controller.desired.translation:={a: 1}"),
    row("launch-translation-nan", "launch -p", USAGE, "desired.translation", "controller.desired.translation:=[0, .nan, 1]"),
    row("launch-goal-behind-camera", "launch -p", USAGE, "desired.translation", "controller.desired.translation:=[0, 0, -1]"),
    row("launch-lambda-out-of-range", "launch -p controller.screw.lambda:=2.5", USAGE, "screw.lambda"),
    row("launch-speed-nan", "launch -p controller.max_linear_speed:=.nan", USAGE, "max_linear_speed"),
    row("launch-unknown-law-param", "launch -p controller.law:=ibvs", USAGE, "law"),
    row("launch-unknown-robot", "launch --output joint_velocity -p controller.robot:=nonexistent", USAGE, "nonexistent"),
    row("launch-bool-not-bool", "launch -p controller.use_sim_time:=maybe", USAGE, "use_sim_time"),
    row("launch-sim-rate-0", "launch -p sim.rate_hz:=0", USAGE, "rate_hz"),
    row("launch-sim-unknown-scenario", "launch -p sim.scenario:=nope", USAGE, "nope"),
    row("launch-sim-empty-list", "launch -p sim.startup_readers:=[]", USAGE, "startup_readers"),
    row("launch-sim-bad-reader", "launch -p", USAGE, "whole number", "sim.startup_readers:=[camera/image_raw=two]"),
    row("launch-sim-bad-reader-name", "launch -p", USAGE, "'{x}/y'", "sim.startup_readers:=['{x}/y']"),
    row("launch-detector-float-for-int", "launch -p led_detector.threshold:=1.5", USAGE, "threshold"),
    row("launch-estimator-two-points", "launch -p", USAGE, "target.points", "pose_estimator.target.points:=[1, 2]"),
    row("launch-recorder-without-record", "launch -p recorder.chunk_size:=4096", USAGE, "--record"),
    row("launch-recorder-unknown-parameter", "launch --record {tmp}/bag -p recorder.typo:=1", USAGE, "recorder.typo"),
    row("launch-recorder-out-of-range", "launch --record {tmp}/bag -p recorder.chunk_size:=0", USAGE, "chunk_size"),
    # pbvs kinematic and demo
    row("kinematic-theta-x-nan", "kinematic --theta-x nan", USAGE, "--theta-x"),
    row("kinematic-unknown-scenario", "kinematic --scenario nope", USAGE, "nope"),
    row("kinematic-binary-scenario", "kinematic --scenario {tmp}/binary.yaml", USAGE, "binary.yaml"),
    row("kinematic-lambda-out-of-range", "kinematic --law screw --gain 5", USAGE, "screw.lambda"),
    row("kinematic-negative-seed", "kinematic --seed -1", USAGE, "--seed"),
    row("kinematic-negative-noise", "kinematic --noise -0.3", USAGE, "--noise"),
    row("kinematic-not-converged", "kinematic --iterations 3", NOT_CONVERGED, "converged"),
    row("demo-unknown-scenario", "demo --kinematic-only --scenario nope", USAGE, "nope"),
    # pbvs bench: counts, seeds and names are checked by argparse
    row("bench-negative-calls", "bench laws --calls -3", USAGE, "--calls"),
    row("bench-negative-seed", "bench perception --seed -1", USAGE, "--seed"),
    row("bench-unknown-robot", "bench sim --robot nope", USAGE, "--robot"),
    row("bench-unknown-law", "bench loop --law nope", USAGE, "--law"),
    row("bench-loop-warmup-only", "bench loop --frames 5", USAGE, "--frames"),
    row("bench-soak-baseline-beyond-the-run", "bench soak --frames 500", USAGE, "--baseline-frames"),
    # pbvs param: what is refused before any node is asked
    row("param-no-name", "param set /controller", USAGE, "parameter name"),
    row("param-no-value", "param set /controller law", USAGE, "value"),
    row("param-mapping-value", "param set /controller desired.translation", USAGE, "desired.translation", "{a: 1}"),
    row("param-nested-list", "param set /controller desired.translation [[1]]", USAGE, "desired.translation"),
    row("param-no-such-node", "param get /nonode law --timeout 0.5", FAILURE, "/nonode"),
    # a node name rcl refuses: a usage error naming it, not rclpy's traceback (exit 1)
    row("param-node-double-slash", "param get /robot1//controller law", USAGE, "'/robot1//controller'"),
    row("param-node-trailing-slash", "param get robot1/controller/ law", USAGE, "'robot1/controller/'"),
    row("param-node-digit", "param list 1robot/controller", USAGE, "must not start with a digit"),
    # nodes: refused at start, before spinning
    row("node-unparsable-override", "run controller --ros-args -p bad", USAGE, "-p bad"),
    row("node-unreadable-params-file", "run led_detector --ros-args --params-file {tmp}/binary.yaml", USAGE, "binary.yaml"),
    row("node-out-of-range", "run controller --ros-args -p screw.lambda:=5.0", USAGE, "screw.lambda"),
    row("node-int-for-double", "run controller --ros-args -p screw.lambda:=1", USAGE, "screw.lambda"),
    row("node-string-for-array", "run controller --ros-args -p desired.translation:=abc", USAGE, "desired.translation"),
    row("node-unknown-law", "run controller --ros-args -p law:=ibvs", USAGE, "law"),
    row("node-unknown-scenario", "run sim --ros-args -p scenario:=nope", USAGE, "nope"),
    row("recorder-out-of-range", "run recorder --ros-args -p chunk_size:=0", USAGE, "chunk_size"),
    row("recorder-unparsable-override", "run recorder --ros-args -p bad", USAGE, "-p bad"),
    row("recorder-existing-output", "bag record -o {tmp}/existing -a", USAGE, "exists"),
    row("recorder-nothing-to-record", "run recorder --ros-args -p output:={tmp}/empty", USAGE, "nothing to record"),
    row("node-unknown", "run nope", USAGE, "nope"),
]

# with a controller running: what the node refuses, and what `pbvs param` turns into a right value
CONTROLLER_ROWS: list[Row] = [
    row("set-unknown-parameter", "param set /controller typo 5", USAGE, "typo"),
    row("set-unknown-parameter-near", "param describe /controller lwa", USAGE, "law"),
    row("get-unknown-parameter", "param get /controller typo", USAGE, "typo"),
    row("set-out-of-range", "param set /controller screw.lambda 2.5", USAGE, "screw.lambda"),
    row("set-unknown-law", "param set /controller law ibvs", USAGE, "law"),
    row("set-rotation-of-2", "param set /controller desired.rotation", USAGE, "desired.rotation", "[1.0, 2.0]"),
    row("set-string-for-array", "param set /controller desired.translation abc", USAGE, "desired.translation"),
    row("set-int-for-double-is-a-double", "param set /controller screw.lambda 1", exit_status.OK, "successful"),
]


def run_rows(rows: list[Row], tmp: Path, workers: int = 3) -> dict[str, subprocess.CompletedProcess]:
    """Every row's process, a few at a time."""
    for name, data in FILES.items():
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp / name).write_bytes(data)
    argvs = [[a.replace("{tmp}", str(tmp)) for a in r.argv] for r in rows]
    return dict(zip((r.id for r in rows), run_cli(argvs, cwd=ROOT, workers=workers)))


def assert_row(r: Row, result: subprocess.CompletedProcess) -> None:
    output = result.stdout + result.stderr
    assert "Traceback" not in output, output
    assert result.returncode == r.status, f"{' '.join(r.argv)}: exit {result.returncode}, not {r.status}:\n{output}"
    assert r.says in output, f"{' '.join(r.argv)}: the output does not name {r.says!r}:\n{output}"


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[str, subprocess.CompletedProcess]:
    return run_rows(ROWS, tmp_path_factory.mktemp("rows"))


@pytest.mark.parametrize("r", ROWS, ids=[r.id for r in ROWS])
def test_bad_command_line_is_a_message_and_a_documented_status(r, results):
    assert_row(r, results[r.id])


@pytest.fixture(scope="module")
def controller_results(tmp_path_factory) -> dict[str, subprocess.CompletedProcess]:
    with running_node("controller"):
        # the first row waits for the node's services; the others then find them at once
        first, *rest = CONTROLLER_ROWS
        done = run_rows([first], tmp_path_factory.mktemp("first"))
        done.update(run_rows(rest, tmp_path_factory.mktemp("rows")))
        return done


@pytest.mark.dds
@pytest.mark.parametrize("r", CONTROLLER_ROWS, ids=[r.id for r in CONTROLLER_ROWS])
def test_bad_parameter_set_is_a_message_and_a_documented_status(r, controller_results):
    assert_row(r, controller_results[r.id])


def all_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """`parser` and every subcommand's parser below it (pbvs bag play, pbvs bench loop, ...)."""
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                found += all_parsers(child)
    return found


def test_every_help_shows_the_exit_status_table():
    parsers = all_parsers(build_parser())
    assert len(parsers) > len(command_names())  # the nested ones (bag record, bench loop) too
    shown = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "launch", "--help"], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert shown.returncode == exit_status.OK, shown.stderr
    for text in [shown.stdout, *(p.format_help() for p in parsers)]:
        for status in (exit_status.OK, exit_status.FAILURE, exit_status.USAGE, exit_status.NOT_CONVERGED,
                       exit_status.SIGINT, exit_status.SIGTERM):
            assert f"\n  {status} " in text, text
