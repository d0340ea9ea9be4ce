"""The package builds with colcon like any ament_python package and installs its executables."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODES = sorted(p.stem for p in (ROOT / "pbvs_ros" / "nodes").glob("*.py") if not p.stem.startswith("_"))


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    workspace = tmp_path_factory.mktemp("ws")
    source = workspace / "src" / "pbvs_ros"
    ignore = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info", "bags")
    shutil.copytree(ROOT, source, ignore=ignore)
    colcon = Path(sys.executable).with_name("colcon")
    result = subprocess.run(
        [str(colcon), "build", "--base-paths", "src", "--event-handlers", "console_direct-"],
        cwd=workspace, capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / "install" / "pbvs_ros"


def test_colcon_installs_every_node_executable(colcon_install: Path):
    installed = {p.name for p in (colcon_install / "lib" / "pbvs_ros").iterdir()}
    assert set(NODES) | {"pbvs"} <= installed


def test_colcon_installs_ament_marker_and_share_files(colcon_install: Path):
    assert (colcon_install / "share" / "ament_index" / "resource_index" / "packages" / "pbvs_ros").is_file()
    assert (colcon_install / "share" / "pbvs_ros" / "package.xml").is_file()
    assert (colcon_install / "share" / "pbvs_ros" / "config" / "pbvs.yaml").is_file()
    assert list((colcon_install / "share" / "pbvs_ros" / "config" / "scenarios").glob("*.yaml"))


def test_installed_pbvs_command_runs(colcon_install: Path):
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    result = subprocess.run(
        [sys.executable, str(colcon_install / "lib" / "pbvs_ros" / "pbvs"), "--help"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "kinematic" in result.stdout


def test_launch_file_parses_and_takes_its_parameters_from_the_graph_module():
    # `launch` is not installable here: only the file's structure is checked; what the processes
    # do with those parameters is test_bag_loop's launch-file test
    import ast

    from pbvs_ros import graph

    source = (ROOT / "launch" / "pbvs.launch.py").read_text()
    tree = ast.parse(source)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    assert set(graph.NODES) <= set(NODES)
    assert "graph.node_parameters" in source and "graph.write_run_params" in source
    assert "monitor=False" in source  # no ground-truth monitor there: the sim must not wait for one
    assert "graph.run_nodes(spec)" in source  # the recorder of record:= takes the run's file like the others
    # ros2 launch logs a non-zero exit as "process has died", also after its own SIGINT
    assert "stopping.SIGNAL_STOP_IS_SUCCESS_ENV" in source


@pytest.mark.dds
@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_every_node_shuts_down_cleanly_on_signal(signal_name, tmp_path):
    import signal

    from pbvs_ros import exit_status, graph

    processes = {}
    extras = {
        "recorder": ["-p", f"output:={tmp_path / 'bag'}", "-p", "all_topics:=true"],
        "player": ["-p", f"bag:={ROOT / 'bags' / 'sample_demo'}", "-p", "loop:=true"],
    }
    for node in NODES:
        extra = extras.get(node, [])
        processes[node] = subprocess.Popen(graph.node_argv(node, extra_args=extra), cwd=ROOT,
                                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    from rosproc import listening

    with listening(name="shutdown_probe") as listener:  # up and spinning, each answering its parameter service
        assert listener.wait_spinning([f"/{node}" for node in processes], 60.0)
    for process in processes.values():
        process.send_signal(getattr(signal, signal_name))
    for node, process in processes.items():
        out, _ = process.communicate(timeout=20)
        # the exit-status table: stopped by SIGINT / SIGTERM is 130 / 143, after a clean shutdown
        assert process.returncode == getattr(exit_status, signal_name), f"{node} exited {process.returncode}:\n{out}"
        assert "Traceback" not in out, out


def test_sources_have_no_undefined_names_or_unused_imports():
    # an undefined name in a rarely taken branch (a recorder's clean stop) fails only at run time
    result = subprocess.run([sys.executable, "-m", "pyflakes", "pbvs_ros", "test", "launch"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
