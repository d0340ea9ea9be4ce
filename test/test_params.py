"""Parameters have one source, each node's PARAMS: config/pbvs.yaml is written from them, its
sections apply under any namespace, and every declared range is exactly what the node takes."""
from __future__ import annotations

import importlib
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

import pbvs_ros.nodes
from pbvs_ros import graph
from pbvs_ros.nodes._params_file import EVERY_NODE, NODES, node_params
from pbvs_ros.nodes._ros import Param
from pbvs_ros.nodes._start_checks import check_run_parameters, node_checks

from rosproc import ROOT, listening, stop

CONFIG = Path(ROOT) / "config" / "pbvs.yaml"
# `    name: value  # description`, or `    # name: value  # description` for a per-run one
ENTRY = re.compile(r"^    (?P<commented># )?(?P<name>[\w.]+): (?P<value>.+?) +# (?P<description>.+)$")


def every_param() -> list[tuple[str, Param]]:
    return [(node, p) for node in NODES for p in node_params(node)]


def ranged_params() -> list[tuple[str, Param]]:
    return [(node, p) for node, p in every_param() if p.ranged]


# --- config/pbvs.yaml is generated -----------------------------------------------------------


def test_config_pbvs_yaml_is_what_pbvs_param_defaults_writes():
    # `make params-file` runs this command; a PARAMS change without it fails here
    written = subprocess.run([sys.executable, "-m", "pbvs_ros.cli", "param", "defaults"], cwd=ROOT,
                             capture_output=True, timeout=60)
    assert written.returncode == 0, written.stderr
    assert written.stdout == CONFIG.read_bytes(), "config/pbvs.yaml is stale: run `make params-file`"


def test_every_node_with_parameters_has_a_section():
    modules = [m.name for m in pkgutil.iter_modules(pbvs_ros.nodes.__path__) if not m.name.startswith("_")]
    with_params = {name for name in modules if hasattr(importlib.import_module(f"pbvs_ros.nodes.{name}"), "PARAMS")}
    assert with_params == set(NODES)
    assert set(node_checks()) == set(NODES)
    assert list(yaml.safe_load(CONFIG.read_text())) == ["/**", *(f"/**/{node}" for node in NODES)]


def test_config_lists_every_declared_parameter_with_its_default_and_description_and_nothing_else():
    text = CONFIG.read_text()
    loaded = yaml.safe_load(text)
    assert loaded["/**"] == {"ros__parameters": {name: value for name, (value, _) in EVERY_NODE.items()}}
    assert loaded["/**"]["ros__parameters"]["use_sim_time"] is True
    sections = dict(re.findall(r"^(/\*\*/\w+):\n(.*?)(?=^\S|\Z)", text, re.MULTILINE | re.DOTALL))
    for node in NODES:
        params = node_params(node)
        set_values = loaded[f"/**/{node}"]["ros__parameters"]
        assert set_values == {p.name: p.default for p in params if not p.per_run}, node
        entries = {m["name"]: m for m in map(ENTRY.match, sections[f"/**/{node}"].splitlines()) if m}
        assert set(entries) == {p.name for p in params}, node
        for p in params:
            found = entries[p.name]
            assert bool(found["commented"]) == p.per_run, p.name  # per run: a comment, so -p can set it
            assert yaml.safe_load(found["value"]) == p.default, p.name
            assert found["description"].startswith(p.descriptor().description), p.name
            if p.ranged:
                assert p.interval() in found["description"], p.name


@pytest.mark.parametrize("node,param", every_param(), ids=lambda v: getattr(v, "name", v))
def test_every_number_has_a_unit(node, param):
    number = type(param.default) in (int, float) or (isinstance(param.default, list) and param.default
                                                     and type(param.default[0]) in (int, float))
    if number:
        assert re.search(r"\[[^\]]+\]", param.description), f"{node}.{param.name}: no [unit] in {param.description!r}"


def test_what_pbvs_launch_sets_per_run_is_a_comment_in_the_file():
    # a node's section would outrank the -p of a user starting the node by hand with the same value
    specs = [graph.RunSpec(lockstep=True, record="bag"), graph.RunSpec(lockstep=False)]
    per_run = {node: {p.name for p in node_params(node) if p.per_run} for node in NODES}
    for spec in specs:
        for node, values in graph.node_parameters(spec).items():
            assert set(values) <= per_run[node], node


def test_pbvs_launch_checks_a_run_on_top_of_the_files_any_namespace_sections(tmp_path):
    config = tmp_path / "pbvs.yaml"
    # valid alone, refused with the file's /**/controller section (lower must stay below hard_stop)
    config.write_text(yaml.safe_dump({"/**/controller": {"ros__parameters": {"lower_singularity_threshold": 300.0}}}))
    with pytest.raises(ValueError, match="lower_singularity_threshold must be below"):
        check_run_parameters(graph.node_parameters(graph.RunSpec()), str(config))
    check_run_parameters(graph.node_parameters(graph.RunSpec()), str(CONFIG))


@pytest.mark.parametrize("key,refused_in", [
    ("controller", {"/"}),                 # rcl: a plain key is the node at the root only
    ("/controller", {"/"}),
    ("/robot1/controller", {"/robot1"}),   # the fully qualified name, in its namespace only
    ("/**/controller", {"/", "/robot1", "/robot2"}),
])
def test_the_pre_start_check_reads_the_sections_rcl_gives_the_node_in_its_namespace(tmp_path, key, refused_in):
    # as test_a_params_file_section_applies_under_a_namespace_as_keyed shows with a real node
    config = tmp_path / "pbvs.yaml"
    config.write_text(yaml.safe_dump({key: {"ros__parameters": {"lower_singularity_threshold": 300.0}}}))
    for namespace in ("/", "/robot1", "/robot2"):
        run = graph.node_parameters(graph.RunSpec(namespace=namespace))
        if namespace in refused_in:
            with pytest.raises(ValueError, match="lower_singularity_threshold must be below"):
                check_run_parameters(run, str(config), namespace)
        else:
            check_run_parameters(run, str(config), namespace)


def test_pbvs_launch_refuses_physics_below_240_hz_before_the_sim_starts():
    # the sim's world refuses it at construction: a launch would start the graph and lose the sim
    spec = graph.RunSpec(overrides={"sim": {"physics_substeps": 2}})
    with pytest.raises(ValueError, match="sim: physics at 50 Hz"):
        check_run_parameters(graph.node_parameters(spec), str(CONFIG))


# --- sections apply under any namespace ------------------------------------------------------


@pytest.mark.dds
@pytest.mark.parametrize("key,namespace,applies", [
    ("/**/controller", "/robot1", True),
    ("/**/controller", "", True),
    # the old keying: rcl matches a plain `controller` to /controller only, so under /robot1 it is
    # silently ignored (issue 11)
    ("controller", "/robot1", False),
    ("controller", "", True),
])
def test_a_params_file_section_applies_under_a_namespace_as_keyed(key, namespace, applies, tmp_path):
    extra = tmp_path / "extra.yaml"
    extra.write_text(yaml.safe_dump({key: {"ros__parameters": {"screw.lambda": 0.7, "law": "screw"}}}))
    argv = [sys.executable, "-m", "pbvs_ros.nodes.controller", "--ros-args", "--params-file", str(CONFIG),
            "--params-file", str(extra)]
    if namespace:
        argv += ["-r", f"__ns:={namespace}"]
    process = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        with listening(name="params_reader") as listener:
            client = AsyncParameterClient(listener.node, f"{namespace}/controller")
            assert client.wait_for_services(timeout_sec=20.0)
            future = client.get_parameters(["screw.lambda", "law", "use_sim_time"])
            assert listener.wait_for(future.done, 10.0)
            values = [parameter_value_to_python(v) for v in future.result().values]
    finally:
        assert stop(process) in (0, 130)
    assert values[:2] == ([0.7, "screw"] if applies else [0.5, "task_function"])
    assert values[2] is True  # config/pbvs.yaml's `/**` section, in every case


# --- every range is what the node takes ------------------------------------------------------

# parameters checked against another one (min_area <= max_area, ...): that one is set to its own
# bound for the probe, so that the probed parameter's range is what is tested
COMPANIONS = {
    ("controller", "lower_singularity_threshold"): ("hard_stop_singularity_threshold", "high"),
    ("controller", "hard_stop_singularity_threshold"): ("lower_singularity_threshold", "low"),
    ("controller", "task_function.adaptive.gain_at_zero"): ("task_function.adaptive.gain_at_infinity", "low"),
    ("controller", "task_function.adaptive.gain_at_infinity"): ("task_function.adaptive.gain_at_zero", "high"),
    ("led_detector", "min_area"): ("max_area", "high"),
    ("led_detector", "max_area"): ("min_area", "low"),
    ("sim", "rate_hz"): ("physics_substeps", "high"),
    ("sim", "physics_substeps"): ("rate_hz", "high"),
}


def declared(node: str, name: str) -> Param:
    return next(p for p in node_params(node) if p.name == name)


def companions(node: str, param: Param) -> dict:
    if (node, param.name) not in COMPANIONS:
        return {}
    name, end = COMPANIONS[(node, param.name)]
    other = declared(node, name)
    return {name: getattr(other, end)}


def step(bound: float, integer: bool) -> float:
    """Just beyond rclpy's tolerance at a bound (relative 1e-6 for a double)."""
    return 1 if integer else (1e-5 * abs(bound) if bound else 1e-9)


def probes(param: Param) -> list[tuple[float, bool]]:
    """(value, whether the node must take it): each end, just inside and just outside, and `off`."""
    integer = isinstance(param.default, int)
    cast = int if integer else float
    found = []
    for bound, inward, is_open in ((param.low, 1, param.open_low), (param.high, -1, param.open_high)):
        d = step(bound, integer)
        found += [(cast(bound), not is_open), (cast(bound + inward * d), True), (cast(bound - inward * d), False)]
    if param.off is not None:
        found += [(cast(param.off), True), (cast(param.off - step(param.off, integer)), False),
                  (cast(param.off + step(param.off, integer)), param.low <= param.off + step(param.off, integer))]
    return found


@pytest.fixture(scope="module")
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


def rclpy_takes(context, param: Param, value) -> bool:
    """Whether rclpy declares `param` with `value` as an override, as at the node's start."""
    node = rclpy.create_node("range_probe", context=context, parameter_overrides=[Parameter(param.name, value=value)])
    try:
        node.declare_parameter(param.name, param.default, param.descriptor())
        return True
    except InvalidParameterValueException:
        return False
    finally:
        node.destroy_node()


def node_takes(context, node: str, values: dict) -> bool:
    """Whether the node takes `values` on top of its defaults: rclpy's range check of every
    descriptor, then the node's own check of the whole set (what its constructor and its
    on-set callback run)."""
    if not all(rclpy_takes(context, declared(node, name), value) for name, value in values.items()):
        return False
    params, check = node_checks()[node]
    full = {p.name: p.default for p in params}
    full.update(values)
    if check is not None:
        try:
            check(full)
        except (ValueError, KeyError, TypeError, FileNotFoundError):
            return False
    return True


@pytest.mark.parametrize("node,param", ranged_params(), ids=lambda v: getattr(v, "name", v))
def test_the_node_takes_exactly_the_declared_range(node, param, context):
    for value, taken in probes(param):
        assert node_takes(context, node, {param.name: value, **companions(node, param)}) == taken, \
            f"{node}.{param.name} = {value!r}: {'refused' if taken else 'taken'}, declared {param.interval()}"


@pytest.mark.parametrize("node,param", ranged_params(), ids=lambda v: getattr(v, "name", v))
def test_the_description_says_where_the_descriptor_range_is_open(node, param):
    description = param.descriptor().description
    (low, high), = [(r.from_value, r.to_value) for r in [*param.descriptor().floating_point_range,
                                                          *param.descriptor().integer_range]]
    # the declared bounds, widened to the value that turns the feature off
    bounds = [param.low, param.high] + ([param.off] if param.off is not None else [])
    assert (low, high) == (min(bounds), max(bounds))
    if param.open_low or param.open_high or param.off is not None:
        assert param.interval() in description  # the descriptor's closed range cannot say it
    # an open end is written as the ISO interval brackets it in words the user reads: ]low or high[
    def number(v: float) -> str:
        return str(v) if isinstance(v, int) else f"{v:g}"

    if param.open_low:
        assert f"]{number(param.low)}," in description, description
    if param.open_high:
        assert f", {number(param.high)}[" in description, description
    if param.off is not None:
        assert f"{number(param.off)} or [" in description, description


def test_screw_lambda_is_the_papers_open_interval():
    # eq. 24 converges for lambda in ]0, 2[: 0 stands still, 2 oscillates between two poses
    lam = declared("controller", "screw.lambda")
    assert (lam.low, lam.high, lam.open_low, lam.open_high) == (0.0, 2.0, True, True)
    assert "]0, 2[" in lam.descriptor().description


def settable_ranged(node: str) -> list[Param]:
    return [p for p in node_params(node) if p.ranged and not p.read_only]


@pytest.mark.dds
@pytest.mark.parametrize("node,params", [
    ("controller", {}),
    ("led_detector", {}),
    ("pose_estimator", {}),
    # no image subscriber: the sim waits before frame 0 (answering its parameter services)
    ("sim", {"startup_timeout": 3600.0}),
])
def test_a_running_node_takes_exactly_the_declared_range_over_its_parameter_service(node, params, tmp_path):
    assert settable_ranged(node)
    argv = [sys.executable, "-m", f"pbvs_ros.nodes.{node}", "--ros-args"]
    argv += [arg for name, value in params.items() for arg in ("-p", f"{name}:={value}")]
    with open(tmp_path / "node.log", "w") as log:
        process = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        with listening(name=f"{node}_range_setter") as listener:
            client = AsyncParameterClient(listener.node, f"/{node}")
            assert client.wait_for_services(timeout_sec=30.0)

            def set_atomically(values: dict) -> bool:
                future = client.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
                assert listener.wait_for(future.done, 10.0)
                return future.result().result.successful

            for param in settable_ranged(node):
                partner = companions(node, param)
                for value, taken in probes(param):
                    values = {param.name: value, **partner}
                    assert set_atomically(values) == taken, \
                        f"{node}.{param.name} = {value!r}: {'refused' if taken else 'taken'}, declared {param.interval()}"
                    if taken:
                        assert set_atomically({name: declared(node, name).default for name in values})
    finally:
        stop(process)
