"""The node graph: which nodes run, with which parameters, as which OS processes (no rclpy).

`pbvs launch` and `launch/pbvs.launch.py` both take their parameters from here, so that a run
started either way is the same run: config/pbvs.yaml first, then what the scenario and the
command line say. Topic names are pbvs_ros.names' relative ones: a run in a namespace
(`RunSpec.namespace`) puts every node there, its sim time on `NS/clock`.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pbvs_ros import names, netns as netns_module, scenario as scenarios
from pbvs_ros.stopping import child_environment

NODES = ("sim", "led_detector", "pose_estimator", "controller")
# the nodes but the sim, in the order a run starts them before it (the last reader of a hop first)
PIPELINE_NODES = tuple(reversed(NODES[1:]))


# relative (pbvs_ros.names): in the run's namespace
SIM_TOPICS = (names.IMAGE, names.CAMERA_INFO, names.JOINT_STATES, names.TRUE_POSE)
# published by led_detector, pose_estimator and controller, whose publishers exist before the sim:
# a recorder must subscribe to them before frame 0 (it cannot wait for them as the sim waits for it)
PIPELINE_TOPICS = (names.LED_POINTS, names.TARGET_POSE, names.CMD_TWIST, names.JOINT_COMMANDS, names.CONTROLLER_STATUS,
                   names.TASK_ERROR)
# each topic's subscribing nodes within the graph (the ground-truth monitor and a recorder aside)
GRAPH_READERS: dict[str, tuple[str, ...]] = {
    names.IMAGE: ("led_detector",),
    names.CAMERA_INFO: ("pose_estimator",),
    names.JOINT_STATES: ("controller",),
    names.TRUE_POSE: (),
    names.LED_POINTS: ("pose_estimator",),
    names.TARGET_POSE: ("controller",),
    names.CMD_TWIST: ("sim",),
    names.JOINT_COMMANDS: ("sim",),
    names.CONTROLLER_STATUS: (),
    names.TASK_ERROR: (),
}
DEFAULT_POSE_TIMEOUT = 0.2  # [s] the controller's, when config/pbvs.yaml does not set it
MONITOR_NODE = "pbvs_launch_monitor"  # `pbvs launch`'s ground-truth monitor
RECORDER_NODE = "recorder"
COMPOSED = "composed"  # the process of a composed run: the four NODES in one (pbvs_ros.nodes.composed)


@dataclass(frozen=True)
class RunSpec:
    """What a user chooses for one run of the graph."""

    scenario: str = "paper-exp"
    theta_x_deg: float | None = None
    law: str = "task_function"
    output: str = "twist"
    robot: str = "cartesian6"
    lockstep: bool = True
    record: str | None = None  # bag directory: a recorder of every topic runs too
    record_compression: str = "none"  # MCAP chunk compression of that bag: none | zstd
    monitor: bool = True  # `pbvs launch`'s ground-truth monitor reads /sim/target_pose_true (ros2 launch has none)
    extra_readers: tuple[str, ...] = ()  # TOPIC@NODE subscriptions frame 0 also waits for (a test's, a bench's)
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    namespace: str = names.ROOT  # every node in it, its clock NS/clock (pbvs_ros.names.node_ros_args)
    # NODE -> the Linux network namespace its process runs in (pbvs_ros.netns); the others run in the launcher's
    netns: dict[str, str] = field(default_factory=dict)
    composed: bool = False  # the four nodes in one process (COMPOSED), the recorder in its own

    def __post_init__(self) -> None:
        object.__setattr__(self, "namespace", names.namespace(self.namespace))  # ValueError saying what is wrong


def params_file() -> Path:
    return scenarios.config_dir() / "pbvs.yaml"


def configured(node: str, name: str, default: Any) -> Any:
    """A node's value of `name` in config/pbvs.yaml (its `/**/NODE` section), else `default`."""
    sections = yaml.safe_load(params_file().read_text()) or {}
    return ((sections.get(f"/**/{node}") or {}).get("ros__parameters") or {}).get(name, default)


def parse_override(text: str) -> tuple[str, str, Any]:
    """`node.param:=value` (value in YAML, as `ros2 param set`) -> (node, param, value)."""
    key, sep, value = text.partition(":=")
    node, dot, name = key.partition(".")
    if not sep or not dot or not name:
        raise ValueError(f"expected NODE.PARAM:=VALUE, got {text!r}")
    return node, name, yaml.safe_load(value)


def startup_readers(spec: RunSpec) -> list[str]:
    """The sim's `startup_readers` of a run: TOPIC@NODE for every subscription frame 0 must not miss.

    Relative topics and nodes, which the sim resolves in its namespace (pbvs_ros.sim.schedule).

    The pipeline's readers of the sim's topics and of each other's (frame 0's points and pose
    must not be lost to a link still being discovered, which a loaded machine starting two graphs
    showed), the monitor's of the truth, and with a recorder, its subscription to every topic, the
    pipeline's included (their publishers exist before frame 0, so the recorder could subscribe
    after their first message; `ros2 launch` has no other wait). Named by node, so that another
    subscriber on the domain (a Foxglove bridge) cannot stand in.
    """
    readers = {topic: [node for node in GRAPH_READERS[topic] if node != "sim"] + ([RECORDER_NODE] if spec.record else [])
               for topic in (*SIM_TOPICS, *PIPELINE_TOPICS)}
    if spec.monitor:
        readers[names.TRUE_POSE].append(MONITOR_NODE)
    return [f"{topic}@{node}" for topic, nodes in readers.items() for node in nodes] + list(spec.extra_readers)


def node_parameters(spec: RunSpec) -> dict[str, dict[str, Any]]:
    """Per node, the parameters set on top of config/pbvs.yaml for this run."""
    case = scenarios.load(spec.scenario)
    if spec.theta_x_deg is not None:
        case = case.with_theta_x(spec.theta_x_deg)
    params: dict[str, dict[str, Any]] = {
        "sim": {
            "scenario": spec.scenario,
            "robot": spec.robot,
            "lockstep": spec.lockstep,
            "rate_hz": 1.0 / case.dt,
            # frame 0 waits for the ground-truth monitor (and the recorder) as well as the pipeline
            "startup_readers": startup_readers(spec),
        },
        # lockstep: no frame may be lost, so the detector takes images reliably
        "led_detector": {"image_qos": "reliable"} if spec.lockstep else {},
        "pose_estimator": {},
        "controller": {
            "law": spec.law,
            "output": spec.output,
            "robot": spec.robot,
            "sample_period": case.dt,
            "desired.translation": [float(v) for v in case.desired_signal[:3]],
            "desired.rotation": [float(v) for v in case.desired_signal[3:]],
        },
    }
    if spec.record:
        # in the run's file, not as -p: config/pbvs.yaml's recorder section would outrank a -p;
        # in a namespace, the recorder records that namespace's topics (its clock included) only
        topics = {"all_topics": True} if spec.namespace == names.ROOT else {"regex": f"{re.escape(spec.namespace)}/.*"}
        params[RECORDER_NODE] = {"output": spec.record, **topics, "compression": spec.record_compression}
    for node, values in spec.overrides.items():
        if node not in params:
            recorder = f"; {RECORDER_NODE} only with a recording (--record)" if node == RECORDER_NODE else ""
            raise ValueError(f"unknown node {node!r} in an override: the run has {', '.join(params)}{recorder}")
        params[node].update(values)
    # free-running, sim time keeps pace with wall time: a clock standing still is a fault (a cut
    # link); in lockstep it stands still until each command, so the check would answer frames
    controller = params["controller"]
    if params["sim"]["lockstep"]:
        if controller.get("clock_timeout", 0.0):
            raise ValueError("controller.clock_timeout must be 0 in lockstep: the clock waits there for every command")
    else:
        controller.setdefault("clock_timeout", controller.get("pose_timeout", configured("controller", "pose_timeout",
                                                                                         DEFAULT_POSE_TIMEOUT)))
    # the controller is told the plant's delay that the run gives the sim, unless told otherwise
    if "command_delay_frames" in params["sim"]:
        params["controller"].setdefault("command_delay_frames", params["sim"]["command_delay_frames"])
    return params


def run_nodes(spec: RunSpec) -> tuple[str, ...]:
    """The processes of a run, by node: with a recording the recorder first (so it is listening
    early), then the graph's nodes, or the one process holding them all (COMPOSED)."""
    return ((RECORDER_NODE,) if spec.record else ()) + ((COMPOSED,) if spec.composed else NODES)


def write_run_params(params: dict[str, dict[str, Any]], path: Path) -> Path:
    """The run's parameters as a ROS 2 params file with one section per node, keyed `/**/NODE`.

    `/**/NODE` applies to NODE in any namespace (a plain `NODE:` only to `/NODE`). It is given
    after config/pbvs.yaml: rcl applies the sections of a node in the order their keys first
    appear across the files (`-p name:=value` joins the `/**` key), and a key repeated in a later
    file has that file's values, so the run's values win.
    """
    sections = {f"/**/{node}": {"ros__parameters": values} for node, values in params.items() if values}
    path.write_text(yaml.safe_dump(sections, sort_keys=True))
    return path


def parameter_args(params: dict[str, Any]) -> list[str]:
    """`-p name:=value` for each parameter, the value as JSON (which the ROS parameter parser reads as YAML)."""
    return [arg for name, value in params.items() for arg in ("-p", f"{name}:={json.dumps(value)}")]


def node_argv(node: str, run_params: Path | None = None, extra_args: list[str] | None = None,
              namespace: str = names.ROOT, netns: str | None = None) -> list[str]:
    """argv of one node process: its module with --ros-args, in `namespace` with its clock there,
    config/pbvs.yaml, then the run's file; with `netns`, run in that Linux network namespace."""
    argv = [sys.executable, "-m", f"pbvs_ros.nodes.{node}", "--ros-args", *names.node_ros_args(namespace),
            "--params-file", str(params_file())]
    if run_params is not None:
        argv += ["--params-file", str(run_params)]
    argv += list(extra_args or [])
    return netns_module.in_netns(netns, argv) if netns else argv


def parse_netns(texts: list[str]) -> dict[str, str]:
    """`NODE=NETNS` entries (`--netns`) -> {node: network namespace}; ValueError naming a malformed one."""
    placement: dict[str, str] = {}
    for text in texts:
        node, sep, ns = text.partition("=")
        if not sep or not node or not ns:
            raise ValueError(f"--netns: expected NODE=NETNS, got {text!r}")
        if node in placement:
            raise ValueError(f"--netns: {node} is placed twice ({placement[node]} and {ns})")
        placement[node] = ns
    return placement


def check_netns(placement: dict[str, str], nodes: tuple[str, ...]) -> None:
    """ValueError unless every NODE of `placement` is a node of the run and its namespace exists."""
    for node, ns in placement.items():
        if node not in nodes:
            raise ValueError(f"--netns {node}={ns}: no node {node!r} in the run (it has {', '.join(nodes)})")
    if placement and os.geteuid() != 0:
        raise ValueError("--netns: running a process in a network namespace (`ip netns exec`) needs root")
    missing = sorted(set(placement.values()) - set(netns_module.listed()))
    if missing:
        raise ValueError(f"--netns: no network namespace {', '.join(missing)} "
                         "(`ip netns list` shows the namespaces; `ip netns add NAME` makes one)")


def stop_process(process: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT (a node's clean shutdown), then SIGKILL after `timeout` [s]; the exit code."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


class Processes:
    """The graph's OS processes: started together, stopped together with SIGINT then SIGKILL.

    Each stops by itself (SIGTERM, pbvs_ros.stopping) when the process that started it is gone.
    """

    def __init__(self) -> None:
        self.running: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str], log: Path | None = None) -> subprocess.Popen:
        out = open(log, "w") if log else subprocess.DEVNULL
        # its own session: a Ctrl-C at the terminal reaches the launcher only, which stops the graph
        # in order; the PID in the environment makes the node stop if the launcher is killed
        self.running[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                              env=child_environment())
        return self.running[name]

    def dead(self) -> dict[str, int]:
        """Processes that exited, with their exit codes."""
        return {name: p.returncode for name, p in self.running.items() if p.poll() is not None}

    def stop(self, name: str, timeout: float = 10.0) -> int | None:
        process = self.running.pop(name, None)
        return None if process is None else stop_process(process, timeout)

    def stop_all(self) -> None:
        """Every process, the last started first (a recorder started before the graph stops last)."""
        for name in reversed(list(self.running)):
            self.stop(name)

