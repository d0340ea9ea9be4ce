"""The floor of `pbvs bench loop` is the graph without its work, not some other graph.

Each stand-in of pbvs_ros.bench._floor must have the endpoints of the real node it stands in for,
as DDS discovers them: every subscription and every publisher with its topic, type, reliability and
durability, so that the floor's messages take the paths of the real graph's. The real nodes run as
the bench runs them (config/pbvs.yaml and the bench's run parameters: lockstep, the detector's
reliable image) in one namespace, the stand-ins with the bench's options in another, and a third
node reads both graphs from discovery; composed, the four real nodes in one process
(pbvs_ros.nodes.composed) against the four stand-ins in one.
"""
import contextlib
import subprocess
import sys
import time

import pytest

from pbvs_ros import graph, names
from rosproc import ROOT, listening, stop

pytestmark = pytest.mark.dds

# published only while a reader is matched (the controller's publish_status), none in the bench;
# ROS's own topics of every node
NOT_IN_THE_LOOP = {"controller/status", "controller/task_error", "rosout", "parameter_events"}


def endpoints(node, namespace: str) -> dict[str, set]:
    """Per node name in `namespace`: its (kind, topic relative to the namespace, type, reliability, durability)."""
    found: dict[str, set] = {}
    for topic, _ in node.get_topic_names_and_types():
        relative = topic[len(namespace) + 1:] if topic.startswith(namespace + "/") else topic
        if relative in NOT_IN_THE_LOOP or topic in ("/rosout", "/parameter_events"):
            continue
        for kind, infos in (("pub", node.get_publishers_info_by_topic(topic)), ("sub", node.get_subscriptions_info_by_topic(topic))):
            for info in infos:
                if info.node_namespace != namespace:
                    continue
                found.setdefault(info.node_name, set()).add(
                    (kind, relative, info.topic_type, info.qos_profile.reliability, info.qos_profile.durability))
    return found


@pytest.mark.parametrize("composed", [False, True], ids=["separate", "composed"])
def test_each_stand_in_has_the_endpoints_of_its_real_node(tmp_path, composed):
    real_ns, floor_ns = "/real", "/floor"
    spec = graph.RunSpec(composed=composed)
    run_params = graph.write_run_params(graph.node_parameters(spec), tmp_path / "run.yaml")
    reliable_image = graph.node_parameters(spec)["led_detector"].get("image_qos") == "reliable"
    assert reliable_image  # what the bench's lockstep run gives the detector
    with contextlib.ExitStack() as stack:
        processes = []
        for name in graph.run_nodes(spec):
            argv = graph.node_argv(name, run_params, ["-p", "startup_timeout:=0.0"] if name == "sim" else [], namespace=real_ns)
            processes.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            argv = [sys.executable, "-m", "pbvs_ros.bench._floor", name, "--frames", "0",
                    *(["--reliable-image"] if name in ("led_detector", graph.COMPOSED) else []),
                    "--ros-args", *names.node_ros_args(floor_ns)]
            processes.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for process in processes:
            stack.callback(stop, process)
        listener = stack.enter_context(listening(name="floor_check"))

        def both() -> tuple[dict, dict]:
            return endpoints(listener.node, real_ns), endpoints(listener.node, floor_ns)

        deadline = time.monotonic() + 60
        real, floor = both()
        # discovery settles when all eight nodes are seen (in two processes when composed) and two readings a second apart agree
        while time.monotonic() < deadline:
            time.sleep(1.0)
            again = both()
            if again == (real, floor) and len(real) == 4 and len(floor) == 4:
                break
            real, floor = again
        assert all(process.poll() is None for process in processes), [p.args for p in processes if p.poll() is not None]
    assert set(real) == set(graph.NODES), real
    for name in graph.NODES:
        assert floor.get(f"pbvs_bench_floor_{name}") == real[name], name
