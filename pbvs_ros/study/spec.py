"""A study's runs, from a YAML spec or a preset (config/studies/NAME.yaml), every key checked.

A spec is a mapping:

    name: my-study                       # optional: the file's stem
    base: {scenario: paper-exp, timeout: 300, sim.seed: 1}      # settings of every run
    grid: {law: [task_function, screw], theta_x: [15, -15], sim.command_delay_frames: [0, 1]}
    conditions: {nominal: {}, delay-1: {sim.command_delay_frames: 1}}   # each crossed with the grid
    runs: [{kinematic: true, scenario: paper-sim, noise: 0.3, law: screw, condition: noise}]

A setting is one of RUN_KEYS or a `node.param` override as `pbvs launch -p` takes it. A run is
base + a point of the grid (the full product of its axes) + a condition, or base + an entry of
`runs`. Its id is made of what tells it from the others (law, theta_x, the other grid axes'
values, the condition's name, the entry's settings), so the same spec gives the same ids and a
resumed study finds its runs. Every run is checked as it will run before any starts: a graph
run's arguments exactly as `pbvs launch` checks them (its parser, then spec_from_args, which
applies each node's own start checks), a kinematic run's settings mapped onto run_loop's.
"""
from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pbvs_ros import graph, scenario as scenarios
from pbvs_ros.commands._arguments import MAX_ITERATIONS, TIMEOUT_S
from pbvs_ros.control import laws
from pbvs_ros.control.gain_schedule import AdaptiveGain
from pbvs_ros.control.delay import check_delay_frames
from pbvs_ros.control.rate_limit import AccelerationLimits

TOP_KEYS = ("name", "description", "base", "grid", "conditions", "runs")
GRAPH_MAX_ITERATIONS = MAX_ITERATIONS  # `pbvs launch --max-iterations`' default
GRAPH_TIMEOUT = TIMEOUT_S  # [s] `pbvs launch --timeout`'s default
# [s, wall] a graph run's sim waits this long for each frame's command (sim.lockstep_timeout, 1 s in
# `pbvs launch`) unless the spec says: N graphs at once on a loaded machine answered frame 0 in
# more than 1 s, the sim went on without it, and the run took 2 iterations more
LOCKSTEP_TIMEOUT = 10.0
# a study of more runs is a typo (an axis of 100 values where 10 were meant), not a study: checking
# each run as it will run takes ~1 ms, so 10^6 runs would hang before the first starts
MAX_RUNS = 10000
# a name (study, condition) starts with a letter, digit or _: a CSV cell starting with = + - @ is a
# formula to a spreadsheet (results.csv's condition column), a folder name starting with - an option
SLUG = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._+=,%-]*")
# node parameters that the kinematic loop has: -> (run_loop's name, how the value maps)
KINEMATIC_PARAMETERS = {
    "sim.command_delay_frames": "delay_frames",
    "controller.task_function.gain": "gain",
    "controller.screw.lambda": "screw_lambda",
    "controller.task_function.gain_schedule": "gain_schedule",
    "controller.task_function.adaptive.gain_at_zero": "gain_at_zero",
    "controller.task_function.adaptive.gain_at_infinity": "gain_at_infinity",
    "controller.task_function.adaptive.slope_at_zero": "slope_at_zero",
    "controller.task_function.interaction": "interaction",
    "controller.task_function.interaction_model": "interaction_model",
    "controller.max_linear_speed": "max_linear_speed",
    "controller.max_angular_speed": "max_angular_speed",
    "controller.max_linear_acceleration": "max_linear_acceleration",
    "controller.max_angular_acceleration": "max_angular_acceleration",
}


def _text(value: Any, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{key} must be a non-empty string, got {value!r}")
    return value


def _number(value: Any, key: str, low: float = -math.inf, open_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value!r}")
    if value < low or (open_low and value == low):
        raise ValueError(f"{key} must be {'>' if open_low else '>='} {low:g}, got {value!r}")
    return float(value)


def _integer(value: Any, key: str, low: int) -> int:
    if type(value) is not int or value < low:
        raise ValueError(f"{key} must be an integer >= {low}, got {value!r}")
    return value


def _law(value: Any, key: str) -> str:
    if value not in laws.LAWS:
        raise ValueError(f"{key} must be one of {', '.join(laws.LAWS)}, got {value!r}")
    return value


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{key} must be true or false, got {value!r}")
    return value


# the settings of a run besides `node.param` overrides, each with its check
RUN_KEYS = {
    "law": _law,  # task_function | screw
    "theta_x": lambda v, k: _number(v, k),  # desired rotation about the camera x axis [deg]
    "scenario": _text,  # config/scenarios name or YAML path
    "robot": _text,
    "output": _text,  # twist | joint_velocity (pbvs launch checks it)
    "max_iterations": lambda v, k: _integer(v, k, 1),
    "timeout": lambda v, k: _number(v, k, 0.0, open_low=True),  # [s] wall time of a graph run
    "kinematic": _boolean,  # on the perfect model (run_loop), not the graph
    "composed": _boolean,  # graph runs: the four nodes in one process (pbvs launch --composed), the same results
    "noise": lambda v, k: _number(v, k, 0.0),  # kinematic: sensor-signal noise fraction (paper: 0.3)
    "seed": lambda v, k: _integer(v, k, 0),  # kinematic: seed of that noise
}


@dataclass
class Run:
    """One run of a study: its settings (RUN_KEYS' and `node.param` overrides) and its id."""

    run_id: str
    condition: str
    law: str = "task_function"
    theta_x: float | None = None
    scenario: str = "paper-exp"
    robot: str = "cartesian6"
    output: str = "twist"
    max_iterations: int = GRAPH_MAX_ITERATIONS
    timeout: float = GRAPH_TIMEOUT
    kinematic: bool = False
    composed: bool = False
    noise: float = 0.0
    seed: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)  # "node.param" -> value

    def parameters(self) -> dict[str, Any]:
        """Every setting, for result.json and the CSV."""
        return {"run_id": self.run_id, "condition": self.condition, "law": self.law, "theta_x_deg": self.theta_x,
                "scenario": self.scenario, "robot": self.robot, "output": self.output, "kinematic": self.kinematic,
                "composed": self.composed, "noise": self.noise, "seed": self.seed, "max_iterations": self.max_iterations,
                "timeout_s": self.timeout, **self.overrides}

    def launch_args(self) -> list[str]:
        """The arguments of `pbvs launch` for this run (graph runs)."""
        args = ["--scenario", self.scenario, "--law", self.law, "--output", self.output, "--robot", self.robot,
                "--max-iterations", str(self.max_iterations), "--timeout", repr(self.timeout)]
        if self.theta_x is not None:
            args += ["--theta-x", repr(self.theta_x)]
        if self.composed:
            args.append("--composed")
        for key, value in self.overrides.items():
            args += ["-p", f"{key}:={json.dumps(value)}"]
        return args


@dataclass
class Study:
    """A study: its name, its runs in order, and the spec they came from (recorded in DIR/study.yaml)."""

    name: str
    runs: list[Run]
    spec: dict[str, Any]


def studies_dir() -> Path:
    return scenarios.config_dir() / "studies"


def presets() -> list[str]:
    return sorted(p.stem for p in studies_dir().glob("*.yaml"))


class _SpecLoader(yaml.SafeLoader):
    """yaml.SafeLoader refusing a key given twice in one mapping, which it would take the last of
    silently: two conditions of one name, an axis written twice, are a typo that loses runs."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = self.construct_object(key_node)
                if key in seen:
                    raise yaml.constructor.ConstructorError("while reading a mapping", node.start_mark,
                                                            f"found the key {key!r} twice", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def read_spec(path_or_preset: str, is_preset: bool = False) -> tuple[str, dict[str, Any]]:
    """(name, the spec mapping) of a YAML file or of a preset; ValueError saying what is wrong."""
    path = studies_dir() / f"{path_or_preset}.yaml" if is_preset else Path(path_or_preset)
    if is_preset and not path.is_file():
        raise ValueError(f"unknown preset {path_or_preset!r}: choose one of {', '.join(presets())}")
    try:
        data = yaml.load(path.read_text(), Loader=_SpecLoader)
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path_or_preset}: cannot read it ({getattr(error, 'strerror', None) or error})") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{path_or_preset}: not valid YAML ({' '.join(str(error).split())})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path_or_preset}: a study spec is a mapping with base, grid, conditions, runs")
    _check_size(data, path_or_preset)
    return _slug_text(data.get("name", path.stem), "name"), data


def _check_size(data: Any, source: str, max_depth: int = 32, max_values: int = 100000) -> None:
    """ValueError for a spec nested deeper than `max_depth` (an anchor that holds its own alias) or of
    more than `max_values` values once its aliases are expanded (a YAML bomb): comparing it with the
    recorded study.yaml, or writing it there, would recurse without end or take hours."""
    stack, count = [(data, 0)], 0
    while stack:
        value, depth = stack.pop()
        count += 1
        if depth > max_depth or count > max_values:
            raise ValueError(f"{source}: the spec nests deeper than {max_depth} or holds more than {max_values} "
                             "values (an alias inside its own anchor, or anchors expanding without bound)")
        children = [*value.keys(), *value.values()] if isinstance(value, dict) else value if isinstance(value, list) else []
        stack.extend((child, depth + 1) for child in children)


def _slug_text(value: Any, key: str) -> str:
    """A name that is also a file name: a study's, a condition's."""
    if not isinstance(value, str) or not SLUG.fullmatch(value):
        raise ValueError(f"{key} must be letters, digits and . _ + - = , % only, starting with a letter, digit or _, "
                         f"got {value!r}")
    return value


def _mapping(value: Any, key: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{key} must be a mapping, got {value!r}")
    return value


def check_setting(key: Any, value: Any, where: str, extra_keys: tuple[str, ...] = ()) -> Any:
    """A setting's value checked; ValueError naming `where`.key for an unknown key or a bad value."""
    name = f"{where}.{key}" if where else str(key)
    if key in extra_keys:
        return _slug_text(value, name)
    if key in RUN_KEYS:
        if key == "theta_x" and value is None:
            return None
        return RUN_KEYS[key](value, name)
    node, dot, parameter = str(key).partition(".")
    if not isinstance(key, str) or not dot or not parameter:
        raise ValueError(f"unknown key {name}: a setting is one of {', '.join(RUN_KEYS)} or a node.param override")
    if node not in graph.NODES:
        raise ValueError(f"unknown node {node!r} in {name}: the run has {', '.join(graph.NODES)}")
    return value


def check_settings(settings: Any, where: str, extra_keys: tuple[str, ...] = ()) -> dict[str, Any]:
    return {key: check_setting(key, value, where, extra_keys) for key, value in _mapping(settings, where).items()}


def _slug(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    text = ",".join(_slug(v) for v in value) if isinstance(value, list) else str(value)
    return re.sub(r"[^A-Za-z0-9._+=,%-]", "-", text)


def _short(run_id: str, limit: int = 200) -> str:
    """The run id as its folder's name: beyond `limit` characters (a file name has 255 bytes at most;
    a scenario's long path), its head and a digest of the whole, so that it stays unique and stable."""
    if len(run_id) <= limit:
        return run_id
    return f"{run_id[:limit - 17]}-{hashlib.sha256(run_id.encode()).hexdigest()[:16]}"


def _id_parts(settings: dict[str, Any]) -> list[str]:
    parts = [settings.get("law", "task_function")]
    if settings.get("theta_x") is not None:
        parts.append(f"tx{float(settings['theta_x']):+g}")
    return parts


def load(source: str, is_preset: bool = False, kinematic: bool = False) -> Study:
    """The study of a spec file or preset, every run checked as it will run; ValueError naming the key."""
    name, spec = read_spec(source, is_preset)
    unknown = [key for key in spec if key not in TOP_KEYS]
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r}: a study spec has {', '.join(TOP_KEYS)}")
    base = check_settings(spec.get("base"), "base")
    grid = {}
    for key, values in _mapping(spec.get("grid"), "grid").items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"grid.{key} must be a non-empty list of values, got {values!r}")
        grid[key] = [check_setting(key, value, "grid") for value in values]
    conditions = {}
    for condition, settings in _mapping(spec.get("conditions"), "conditions").items():
        conditions[_slug_text(condition, f"conditions.{condition}")] = check_settings(settings, f"conditions.{condition}")
    entries = spec.get("runs") or []
    if not isinstance(entries, list):
        raise ValueError(f"runs must be a list of mappings, got {entries!r}")

    crossed = bool(grid or conditions or not entries)  # the grid's points x conditions (one run of base alone)
    count = crossed * math.prod(len(values) for values in grid.values()) * max(len(conditions), 1) + len(entries)
    if count > MAX_RUNS:
        raise ValueError(f"the spec makes {count} runs, more than {MAX_RUNS}: check the grid's axes")
    runs: list[tuple[dict[str, Any], list[str], str]] = []  # (settings, id parts, condition)
    if crossed:
        for point in itertools.product(*grid.values()):
            for condition, extra in (conditions or {"nominal": {}}).items():
                settings = {**base, **dict(zip(grid, point)), **extra}
                parts = _id_parts(settings) + [f"{key}={_slug(value)}" for key, value in zip(grid, point)
                                               if key not in ("law", "theta_x")]
                runs.append((settings, parts + ([condition] if conditions else []), condition))
    for index, entry in enumerate(entries):
        entry = check_settings(entry, f"runs[{index}]", extra_keys=("condition",))
        settings = {**base, **{k: v for k, v in entry.items() if k != "condition"}}
        parts = _id_parts(settings) + sorted(f"{key}={_slug(value)}" for key, value in entry.items()
                                             if key not in ("law", "theta_x", "kinematic", "condition"))
        runs.append((settings, parts, entry.get("condition", "extra")))

    study_runs, seen = [], {}
    for settings, parts, condition in runs:
        is_kinematic = kinematic or settings.get("kinematic", False)
        run_id = _short("_".join(parts + (["kinematic"] if is_kinematic and "kinematic" not in parts else [])))
        if run_id in seen:
            raise ValueError(f"two runs are the same run {run_id}: give them different settings")
        seen[run_id] = True
        study_runs.append(make_run(run_id, condition, settings, is_kinematic))
    recorded = {key: spec[key] for key in TOP_KEYS if key in spec}
    return Study(name=name, runs=study_runs, spec={**recorded, "name": name, "kinematic": kinematic})


def make_run(run_id: str, condition: str, settings: dict[str, Any], kinematic: bool) -> Run:
    """The Run of `settings`, checked as it will run; ValueError starting with the run's id."""
    try:
        overrides = {key: value for key, value in settings.items() if key not in RUN_KEYS}
        plain = {key: value for key, value in settings.items() if key in RUN_KEYS and key != "kinematic"}
        run = Run(run_id=run_id, condition=condition, kinematic=kinematic, overrides=overrides, **plain)
        if kinematic:
            if "max_iterations" not in settings:
                run.max_iterations = scenarios.load(run.scenario).max_iterations
            kinematic_loop_args(run)
        else:
            run.overrides.setdefault("sim.lockstep_timeout", LOCKSTEP_TIMEOUT)
            for key in ("noise", "seed"):
                if settings.get(key, 0) != 0:
                    raise ValueError(f"{key} is the kinematic loop's sensor-signal noise (kinematic: true); "
                                     "the graph's are sim.noise_stddev, sim.point_noise_px and sim.seed")
            launch_spec(run)
    except ValueError as error:
        raise ValueError(f"run {run_id}: {error}") from None
    return run


class _Parser(argparse.ArgumentParser):
    """`pbvs launch`'s parser, its errors raised instead of printed with exit 2."""

    def error(self, message: str) -> None:
        raise ValueError(message)


def launch_spec(run: Run) -> graph.RunSpec:
    """The RunSpec that `pbvs launch` makes of the run's arguments, checked as it checks them."""
    from pbvs_ros.commands import UsageError, launch

    parser = _Parser(prog="pbvs launch")
    launch.add_arguments(parser)
    args = parser.parse_args(run.launch_args())
    try:
        return launch.spec_from_args(args)
    except UsageError as error:
        raise ValueError(str(error)) from None


def kinematic_loop_args(run: Run) -> dict[str, Any]:
    """The keyword arguments of control.closed_loop.run_loop for a kinematic run.

    Node parameters that the loop has are mapped (KINEMATIC_PARAMETERS); any other is refused,
    as are a robot or output other than the defaults (the loop is the perfect camera)."""
    from pbvs_ros.nodes._start_checks import checked_values, node_checks

    for key, default in (("robot", "cartesian6"), ("output", "twist"), ("composed", False)):
        if getattr(run, key) != default:
            raise ValueError(f"{key}: {getattr(run, key)!r} has no counterpart in the kinematic loop (the perfect camera)")
    checks = node_checks()
    mapped = {}
    for key, value in run.overrides.items():
        node, _, name = key.partition(".")
        value = checked_values(node, checks[node][0], {name: value})[name]
        if key not in KINEMATIC_PARAMETERS:
            raise ValueError(f"{key} has no counterpart in the kinematic loop (it has noise, seed, "
                             f"{', '.join(KINEMATIC_PARAMETERS)}): run it through the graph")
        mapped[KINEMATIC_PARAMETERS[key]] = value
    case = scenarios.load(run.scenario)
    if run.theta_x is not None:
        case = case.with_theta_x(run.theta_x)
    config = laws.LawConfig(
        law=run.law,
        gain=mapped.get("gain", laws.LawConfig.gain),
        screw_lambda=mapped.get("screw_lambda", laws.LawConfig.screw_lambda),
        gain_schedule=mapped.get("gain_schedule", laws.LawConfig.gain_schedule),
        adaptive=AdaptiveGain(*(mapped.get(name, getattr(AdaptiveGain, name)) for name in ("gain_at_zero", "gain_at_infinity", "slope_at_zero"))),
        interaction=mapped.get("interaction", laws.LawConfig.interaction),
        interaction_model=mapped.get("interaction_model", laws.LawConfig.interaction_model),
        limits=laws.SpeedLimits(mapped.get("max_linear_speed", laws.DEFAULT_MAX_LINEAR_SPEED),
                                mapped.get("max_angular_speed", laws.DEFAULT_MAX_ANGULAR_SPEED)),
    )
    config.validate()
    delay_frames = mapped.get("delay_frames", 0)
    check_delay_frames(delay_frames)
    # the controller's 0 is "no limit"
    acceleration = AccelerationLimits(mapped.get("max_linear_acceleration", 0.0) or np.inf,
                                      mapped.get("max_angular_acceleration", 0.0) or np.inf)
    return {"c_M_o": case.c_M_o, "cd_M_o": case.cd_M_o, "config": config, "dt": case.dt,
            "iterations": run.max_iterations, "noise": run.noise, "seed": run.seed, "scenario": case.name,
            "delay_frames": delay_frames, "acceleration_limits": acceleration}
