"""The package builds with colcon like any ament_python package and installs its executables."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from c_compiler import c_compiler_works

ROOT = Path(__file__).resolve().parents[1]
NODES = sorted(p.stem for p in (ROOT / "pbvs_ros" / "nodes").glob("*.py") if not p.stem.startswith("_"))


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    workspace = tmp_path_factory.mktemp("ws")
    source = workspace / "src" / "pbvs_ros"
    ignore = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info", "bags", "*.so")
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
    assert {p.stem for p in (colcon_install / "share" / "pbvs_ros" / "config" / "studies").glob("*.yaml")} >= {"paper", "robustness"}


def test_installed_pbvs_command_runs(colcon_install: Path):
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    result = subprocess.run(
        [sys.executable, str(colcon_install / "lib" / "pbvs_ros" / "pbvs"), "--help"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "kinematic" in result.stdout


def test_colcon_compiles_posit_and_the_installed_package_runs_it(colcon_install: Path):
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    built = bool(list((site / "pbvs_ros" / "perception").glob("_posit*.so")))
    assert built == c_compiler_works()  # optional: without a compiler colcon installs the Python steps
    probe = ("import pbvs_ros.perception.posit as p, pbvs_ros.perception.target as t; "
             "print(getattr(p._posit, '__file__', None), p.Posit(t.regular_tetrahedron()).compiled)")
    result = subprocess.run([sys.executable, "-c", probe], env=dict(os.environ, PYTHONPATH=str(site)),
                            cwd=site, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    module, compiled = result.stdout.split()
    assert compiled == str(built) and (not built or Path(module).is_relative_to(site))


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


class _Recorded:
    """A stand-in for a launch action: keeps its constructor's arguments (launch is not installable here)."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorded):
    def perform(self, context):
        return context.launch_configurations[self.args[0]]


def launch_file_nodes(monkeypatch, arguments: dict[str, str], pushed_namespace: str | None = None) -> list[dict]:
    """The Node actions of launch/pbvs.launch.py for `ros2 launch ... NAME:=VALUE`, optionally
    included under a PushRosNamespace: the file's own code, run on stand-ins of launch's classes."""
    import importlib.util
    import types

    modules = {name: types.ModuleType(name) for name in ("launch", "launch.actions", "launch.substitutions",
                                                          "launch_ros", "launch_ros.actions")}
    modules["launch"].LaunchDescription = _Recorded
    modules["launch.actions"].DeclareLaunchArgument = modules["launch.actions"].OpaqueFunction = _Recorded
    modules["launch.substitutions"].LaunchConfiguration = _LaunchConfiguration
    modules["launch_ros.actions"].Node = _Recorded
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("pbvs_launch_file", ROOT / "launch" / "pbvs.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {a.args[0]: a.kwargs["default_value"] for a in description.args[0] if "default_value" in a.kwargs}
    configurations = {**declared, **arguments}
    if pushed_namespace is not None:
        configurations["ros_namespace"] = pushed_namespace  # what PushRosNamespace sets
    opaque = description.args[0][-1]
    return [node.kwargs for node in opaque.kwargs["function"](types.SimpleNamespace(launch_configurations=configurations))]


def node_overrides(node_name: str, argv: list[str]) -> dict:
    """The parameter values a node named `node_name` takes from `--ros-args` argv, by rcl's own rules."""
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(args=["node", *argv], context=context)
    try:
        node = Node(node_name, context=context, automatically_declare_parameters_from_overrides=True,
                    start_parameter_services=False, enable_rosout=False)
        try:
            return {"namespace": node.get_namespace(), **{name: p.value for name, p in node._parameters.items()}}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def launch_argv(node: dict) -> list[str]:
    """The --ros-args launch_ros gives a Node action's process: name (none without one), namespace,
    remappings, params files."""
    argv = ["--ros-args", *(["-r", f"__node:={node['name']}"] if node["name"] else []), "-r", f"__ns:={node['namespace']}"]
    for old, new in node["remappings"]:
        argv += ["-r", f"{old}:={new}"]
    for path in node["parameters"]:
        argv += ["--params-file", path]
    return argv


@pytest.mark.parametrize("arguments,pushed,namespace", [
    ({}, None, "/"),
    ({"law": "screw", "theta_x": "-15", "record": "bag_dir"}, None, "/"),
    ({"law": "screw", "theta_x": "-15", "namespace": "robot1"}, None, "/robot1"),
    ({"law": "screw", "theta_x": "-15"}, "/robot1", "/robot1"),  # wrapped in PushRosNamespace('robot1')
    ({"law": "screw", "namespace": "arm"}, "/robot1", "/robot1/arm"),
    ({"record": "bag_dir", "namespace": "robot1"}, "/lab", "/lab/robot1"),  # the recorder records /lab/robot1/.*
    ({"namespace": "/robot9"}, "/lab", "/robot9"),  # absolute: launch_ros does not prefix it either
])
def test_launch_file_starts_the_graphs_nodes_with_its_parameters_in_any_namespace(arguments, pushed, namespace, monkeypatch):
    import yaml

    from pbvs_ros import graph, names

    spec = graph.RunSpec(law=arguments.get("law", "task_function"),
                         theta_x_deg=float(arguments["theta_x"]) if "theta_x" in arguments else None,
                         record=arguments.get("record"), monitor=False, namespace=namespace)
    nodes = launch_file_nodes(monkeypatch, arguments, pushed)
    assert [n["name"] for n in nodes] == [n["executable"] for n in nodes] == list(graph.run_nodes(spec))
    for node in nodes:
        config, run_file = node["parameters"]
        assert config == str(graph.params_file())
        # the run's parameters are those of `pbvs launch` for the same choices
        assert yaml.safe_load(Path(run_file).read_text()) == yaml.safe_load(
            graph.write_run_params(graph.node_parameters(spec), Path(run_file).with_name("expected.yaml")).read_text())
        # in the namespace with its clock there, as `pbvs launch --namespace` starts a node
        assert node["namespace"] == namespace
        ros_args = [a for old, new in node["remappings"] for a in ("-r", f"{old}:={new}")]
        assert ["-r", f"__ns:={namespace}", *ros_args] == (names.node_ros_args(namespace) or ["-r", "__ns:=/"])
    # rcl's rules: the nodes in that namespace take the run's values (a `controller:` key would not apply)
    by_name = {n["name"]: n for n in nodes}
    controller = node_overrides("controller", launch_argv(by_name["controller"]))
    assert controller["namespace"] == namespace
    assert controller.get("law") == spec.law
    assert controller.get("desired.rotation") == pytest.approx([np.deg2rad(spec.theta_x_deg or 15.0), 0.0, 0.0])
    sim = node_overrides("sim", launch_argv(by_name["sim"]))
    assert sim["lockstep"] is True and sim["use_sim_time"] is True
    assert "sim/target_pose_true@pbvs_launch_monitor" not in sim["startup_readers"]  # no monitor under ros2 launch
    if "record" in arguments:
        recorder = node_overrides("recorder", launch_argv(by_name["recorder"]))
        assert recorder["output"] == "bag_dir"
        assert (recorder.get("all_topics"), recorder.get("regex")) == \
            ((True, None) if namespace == "/" else (None, f"{namespace}/.*"))


def test_launch_file_composed_starts_one_unnamed_process_whose_nodes_take_their_sections(monkeypatch):
    from pbvs_ros import graph

    nodes = launch_file_nodes(monkeypatch, {"composed": "true", "law": "screw", "namespace": "robot1"})
    assert [n["executable"] for n in nodes] == [graph.COMPOSED]
    assert nodes[0]["name"] is None  # a name would rename each of its four nodes (-r __node:=)
    argv = launch_argv(nodes[0])
    assert node_overrides("controller", argv)["law"] == "screw"
    assert node_overrides("sim", argv)["lockstep"] is True
    assert node_overrides("sim", argv)["namespace"] == "/robot1"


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
    # the composed process's four nodes in a namespace of their own, apart from the separate ones
    namespaces = {graph.COMPOSED: "/composed"}
    for node in NODES:
        extra = extras.get(node, [])
        argv = graph.node_argv(node, extra_args=extra, namespace=namespaces.get(node, "/"))
        processes[node] = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    from rosproc import listening, stop

    spinning = [f"/composed/{node}" for node in graph.NODES] + [f"/{node}" for node in processes if node != graph.COMPOSED]
    try:
        # up and spinning, each answering its parameter service (a fixed sleep was too short for
        # cv2's import on a loaded machine, and a signal during an import is a traceback)
        with listening(name="shutdown_probe") as listener:
            up = listener.wait_spinning(spinning, 120.0)
        assert up, {node: p.poll() for node, p in processes.items()}
        for process in processes.values():
            process.send_signal(getattr(signal, signal_name))
        for node, process in processes.items():
            out, _ = process.communicate(timeout=20)
            # the exit-status table: stopped by SIGINT / SIGTERM is 130 / 143, after a clean shutdown
            assert process.returncode == getattr(exit_status, signal_name), f"{node} exited {process.returncode}:\n{out}"
            assert "Traceback" not in out, out
    finally:
        for process in processes.values():  # a failed assertion leaves no node running
            stop(process)


def test_sources_have_no_undefined_names_or_unused_imports():
    # an undefined name in a rarely taken branch (a recorder's clean stop) fails only at run time
    result = subprocess.run([sys.executable, "-m", "pyflakes", "pbvs_ros", "test", "launch"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_package_xml_declares_every_ros_package_the_code_imports():
    """rosdep installs what package.xml names: each ROS package imported by pbvs_ros/ or launch/."""
    import ast
    import xml.etree.ElementTree as ElementTree

    root = Path(__file__).resolve().parents[1]
    declared = {e.text for e in ElementTree.parse(root / "package.xml").getroot() if e.tag == "exec_depend"}
    ros = re.compile(r"(rclpy|launch|launch_ros|ament_index_python|builtin_interfaces|\w+_msgs|\w+_srvs|\w+_interfaces)\Z")
    imported = set()
    for path in [*(root / "pbvs_ros").rglob("*.py"), *(root / "launch").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            modules = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else []
            imported |= {m.split(".")[0] for m in modules if ros.match(m.split(".")[0])}
    assert imported - declared == set()
