"""How processes stop (pbvs_ros/stopping.py): real `pbvs launch` and node processes, real signals.

SIGINT / SIGTERM give 130 / 143 after a clean stop, 0 under ros2 launch's variable; `pbvs launch`
stops its nodes in order and still reports; no node outlives a SIGKILLed launcher; a node whose
parent did not ask to be watched (a shell, ros2 run) is not stopped by that parent's end.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from rosgraph_msgs.msg import Clock

from pbvs_ros import exit_status, graph, stopping

from rosproc import ROOT, alive, child_processes, listening, node_command, stop

pytestmark = pytest.mark.dds
NODE_MODULE = "pbvs_ros.nodes."


def start_launch(tmp_path, *extra: str) -> subprocess.Popen:
    """`pbvs launch` free-running without an end of its own (no convergence within the test)."""
    argv = [sys.executable, "-m", "pbvs_ros.cli", "launch", "--realtime", "--max-iterations", "1000000", "--json",
            "--log-dir", str(tmp_path / "logs"), *extra]
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_nodes(launch: subprocess.Popen, names: tuple[str, ...], timeout: float = 60.0) -> dict[str, int]:
    """name -> PID of each node process of the launcher, once all of them run."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and launch.poll() is None:
        found = {name: pid for pid, argv in child_processes(launch.pid).items() for name in names
                 if f"{NODE_MODULE}{name} " in argv}
        if set(found) == set(names):
            return found
        time.sleep(0.1)
    raise AssertionError(f"the launcher did not start {names}: {child_processes(launch.pid)}")


def wait_gone(pids, timeout: float) -> list[int]:
    """The PIDs still alive after `timeout` [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(pid) for pid in pids):
        time.sleep(0.05)
    return [pid for pid in pids if alive(pid)]


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_pbvs_launch_stops_its_nodes_and_reports_on_a_signal(signal_name, tmp_path):
    with listening([("/clock", Clock)], name="stopping_probe") as listener:
        launch = start_launch(tmp_path)
        try:
            nodes = wait_for_nodes(launch, graph.NODES)
            # running: frames go round the loop
            assert len(listener.wait_for_count("/clock", 10, 60.0)) >= 10
            launch.send_signal(getattr(signal, signal_name))
            out, err = launch.communicate(timeout=60)
        finally:
            stop(launch)
    assert launch.returncode == getattr(exit_status, signal_name), err
    assert "Traceback" not in err, err
    summary = json.loads(out)  # the run's own report, as at its end
    assert summary["converged"] is False and summary["iterations"] > 0
    assert wait_gone(nodes.values(), 1.0) == []
    for name in graph.NODES:  # each node was stopped, in order, not killed
        log = (tmp_path / "logs" / f"{name}.log").read_text()
        assert "Traceback" not in log, log


def start_from_a_shell(node: str) -> int:
    """PID of `node` started as `cmd &` from a shell that exits at once (as from a terminal, or ros2 run)."""
    env = {k: v for k, v in os.environ.items() if k != stopping.PARENT_PID_ENV}
    command = " ".join(node_command(node)) + " >/dev/null 2>&1 & echo $!"
    shell = subprocess.run(["sh", "-c", command], cwd=ROOT, env=env, capture_output=True, text=True, timeout=30)
    return int(shell.stdout.split()[0])


def test_no_node_outlives_a_sigkilled_pbvs_launch_but_one_from_a_shell_outlives_its_shell(tmp_path):
    # the shell's node has no PBVS_PARENT_PID: its parent's end is not its own; the ROS wheels'
    # bootstrapper re-executes every node in place (execve), keeping its PID and parent
    standalone = start_from_a_shell("led_detector")
    launch = start_launch(tmp_path, "--record", str(tmp_path / "bag"))
    nodes = {}
    try:
        nodes = wait_for_nodes(launch, (*graph.NODES, graph.RECORDER_NODE))
        with listening(name="orphan_probe") as listener:  # every node spinning, its stop handlers set
            assert listener.wait_spinning([f"/{name}" for name in nodes], 60.0)
        launch.kill()
        launch.wait(10)
        left = wait_gone(nodes.values(), 5.0)
        assert alive(standalone), "the node started from a shell stopped with that shell"
    finally:
        stop(launch)
        for pid in [*nodes.values(), standalone]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert left == [], f"orphans: {[name for name, pid in nodes.items() if pid in left]}"
    # they stopped as on SIGTERM, not killed: the recorder closed its bag
    assert (tmp_path / "bag" / "metadata.yaml").is_file()


@pytest.mark.parametrize("node", ["led_detector", "recorder"])
def test_a_node_stopped_by_sigint_exits_130_and_0_under_ros2_launch(node, tmp_path):
    # ros2 launch logs any non-zero exit as "process has died"; its launch file sets the variable
    processes = {}
    for expected, extra in ((exit_status.SIGINT, {}), (exit_status.OK, {stopping.SIGNAL_STOP_IS_SUCCESS_ENV: "1"})):
        params = {"output": str(tmp_path / f"bag{expected}"), "all_topics": True} if node == "recorder" else None
        # a node name each (the same node twice otherwise), so that the wait below sees both
        remaps = {"__node": f"{node}_{expected}"}
        processes[expected] = subprocess.Popen(node_command(node, params=params, remaps=remaps), cwd=ROOT,
                                               env={**os.environ, **extra}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with listening(name="sigint_probe") as listener:  # both spinning, their signal handlers set
            assert listener.wait_spinning([f"/{node}_{expected}" for expected in processes], 60.0)
        for process in processes.values():
            process.send_signal(signal.SIGINT)
        for expected, process in processes.items():
            out, _ = process.communicate(timeout=20)
            assert process.returncode == expected, out
            assert "Traceback" not in out
    finally:  # a failed attempt leaves no node on the worker's domain for the tests after it
        for process in processes.values():
            stop(process)


PARAM_CLIENT_NODE = "pbvs_param_client"
# after its node shows in the graph: the first of its client's wait (and, on a slower discovery,
# its rclpy.init and create_node before it), the window a Ctrl-C right after starting falls in
SIGNAL_DELAYS_AFTER_NODE = (0.0, 0.3)


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_waiting_pbvs_command_exits_130_or_143_on_a_signal(signal_name):
    # `pbvs param` waiting for a node that is not there: the signal ends the wait, not rclpy's context
    argv = [sys.executable, "-m", "pbvs_ros.cli", "param", "get", "/pbvs_test_absent_node", "x", "--timeout", "60"]
    with listening(name="param_signal_probe") as listener:
        for delay in SIGNAL_DELAYS_AFTER_NODE:
            process = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            try:
                assert listener.wait_for(lambda: PARAM_CLIENT_NODE in listener.node.get_node_names(), 60.0), \
                    f"{PARAM_CLIENT_NODE} never in the graph"
                time.sleep(delay)  # the swept time of the signal, not a settle
                process.send_signal(getattr(signal, signal_name))
                out, _ = process.communicate(timeout=20)
            finally:
                stop(process)
            assert process.returncode == getattr(exit_status, signal_name), (delay, out)
            assert "Traceback" not in out, (delay, out)
            # gone from the graph before the next start, so that the wait above sees the next one
            assert listener.wait_for(lambda: PARAM_CLIENT_NODE not in listener.node.get_node_names(), 30.0)


# a real signal sent to the process itself the moment `pbvs bag`'s arguments import the rosbag
# package, while pbvs builds its argument parser (the first ~0.2 s of every command, when a Ctrl-C is typical)
SIGNAL_WHILE_PARSING = """
import os, signal, sys
def hook(event, args):
    if event == "import" and args[0] == "pbvs_ros.rosbag":
        os.kill(os.getpid(), signal.{name})
sys.addaudithook(hook)
from pbvs_ros import cli
sys.exit(cli.main(["bag", "info", "bags/sample_demo"]))
"""


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_signal_while_pbvs_builds_its_parser_exits_130_or_143_without_a_traceback(signal_name):
    argv = [sys.executable, "-c", SIGNAL_WHILE_PARSING.format(name=signal_name)]
    process = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert process.returncode == getattr(exit_status, signal_name), process.stderr
    assert "Traceback" not in process.stderr, process.stderr


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_pbvs_demo_stopped_during_a_graph_run_reports_it_and_exits_130_or_143(signal_name, tmp_path):
    # a KeyboardInterrupt used to leave the monitor's spin thread inside rclpy: at times an abort
    # ("terminate called without an active exception", exit -6) and never a table
    argv = [sys.executable, "-m", "pbvs_ros.cli", "demo", "--log-dir", str(tmp_path)]
    demo = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sim_log = tmp_path / "task_function" / "sim.log"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "following /controller" not in (sim_log.read_text() if sim_log.exists() else ""):
            time.sleep(0.05)
        demo.send_signal(getattr(signal, signal_name))
        out, _ = demo.communicate(timeout=60)
    finally:
        stop(demo)
    assert demo.returncode == getattr(exit_status, signal_name), out
    assert "Traceback" not in out and "terminate called" not in out, out
    assert "node graph over DDS" in out and "task_function" in out, out
    assert "perfect robot, perfect poses" not in out, out  # interrupted: the rest of the demo does not run


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_a_signal_held_during_a_step_is_raised_once_it_is_done(signal_name):
    # a real signal to this process: not raised inside the block (an import, rclpy.init), raised after it
    number = getattr(signal, signal_name)

    class Raised(Exception):
        pass

    def raise_it(received: int, frame: object) -> None:
        raise Raised(received)

    previous = signal.signal(number, raise_it)
    steps = []
    try:
        with pytest.raises(Raised) as raised:
            with stopping.held_signals():
                os.kill(os.getpid(), number)
                steps.append("after the signal")
                os.kill(os.getpid(), signal.SIGINT if number == signal.SIGTERM else signal.SIGTERM)  # not the first
                steps.append("block done")
        assert signal.getsignal(number) is raise_it  # the handlers in place are back
    finally:
        signal.signal(number, previous)
    assert steps == ["after the signal", "block done"]
    assert raised.value.args == (number,)


def test_two_signals_at_once_are_one_request_and_a_later_one_a_second():
    """Ctrl-C under ros2 launch: the terminal's SIGINT and launch's come together (one request to
    stop); one half a second or more after the first asks to hurry (a drain is cut short)."""
    import signal as signals

    from pbvs_ros.stopping import REPEAT_AFTER, StopSignals

    stopped = StopSignals()
    stopped._record(signals.SIGINT, None)
    first = stopped.first_ns
    stopped._record(signals.SIGINT, None)
    assert stopped.count == 2 and not stopped.repeated() and stopped.first_ns == first
    stopped.last_at = stopped.first_at + REPEAT_AFTER  # as if the second came that much later
    assert stopped.repeated() and stopped.received == signals.SIGINT
