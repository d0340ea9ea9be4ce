"""Names and namespaces: pbvs_ros/names.py resolves as rcl does, and two robots side by side.

`pbvs launch --namespace robot1` and `--namespace robot2` run at the same time on one domain, real
processes over real DDS: each graph keeps to its namespace, every topic of one has exactly that
graph's publishers and subscribers, nothing is left at the root (no /cmd_twist, no /clock), and
neither sim's clock reaches the other graph. Both converge in the iterations of a run alone.
"""
import json
import subprocess
import sys

import pytest
import rclpy
from mcap.reader import make_reader
from geometry_msgs.msg import PoseStamped
from rclpy.exceptions import InvalidNamespaceException, InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.validate_full_topic_name import validate_full_topic_name
from rclpy.validate_namespace import validate_namespace
from rosgraph_msgs.msg import Clock

from pbvs_ros import exit_status, names

from rosproc import ROOT, Listener, listening, running_node, stop, wait_until

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
PROBE = "namespace_probe"  # this test's graph-introspection node, at the root
RELEASE = "namespace_release"  # its node whose subscription lets both sims start, at the root
ROBOTS = {"robot1": "task_function", "robot2": "screw"}
RECORDED = "robot2"  # its recorder records its own graph's topics, not the other's
# lockstep iterations of the default scenario (paper-exp) alone, without a namespace (test_loop,
# `pbvs launch --json`): a namespace and a second graph on the domain change nothing
ITERATIONS = {"task_function": 110, "screw": 27}
GRAPH_NODES = ("sim", "led_detector", "pose_estimator", "controller", "pbvs_launch_monitor")
USE_SIM_TIME = ("sim", "led_detector", "pose_estimator", "controller")  # config/pbvs.yaml's /** use_sim_time
# docs/design.md's graph: topic -> (publishing nodes, subscribing nodes), names relative to the robot's namespace
TOPICS = {
    "camera/image_raw": (("sim",), ("led_detector",)),
    "camera/camera_info": (("sim",), ("pose_estimator",)),
    "joint_states": (("sim",), ("controller",)),
    "sim/target_pose_true": (("sim",), ("pbvs_launch_monitor", f"/{PROBE}")),
    "leds/points": (("led_detector",), ("pose_estimator",)),
    "target/pose": (("pose_estimator",), ("controller",)),
    "cmd_twist": (("controller",), ("sim",)),
    "joint_velocity_controller/commands": (("controller",), ("sim",)),
    "controller/status": (("controller",), ()),
    "controller/task_error": (("controller",), ()),
    "clock": (("sim",), (*USE_SIM_TIME, f"/{PROBE}")),
}
NODE_TOPICS = ("/rosout", "/parameter_events")  # every node's own, absolute by ROS


def full(namespace: str, node: str) -> str:
    return node if node.startswith("/") else f"/{namespace}/{node}"


def endpoints(node, topic: str) -> tuple[list[str], list[str]]:
    """(publishing nodes, subscribing nodes) of `topic` as the graph shows them, fully qualified, sorted."""
    def names(infos) -> list[str]:
        return sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)

    return names(node.get_publishers_info_by_topic(topic)), names(node.get_subscriptions_info_by_topic(topic))


def expected_graph() -> dict[str, tuple[list[str], list[str]]]:
    """Every topic of both graphs; a recorder subscribes every topic of its own graph, the clock twice
    (the recording, and its node clock: a use_sim_time node)."""
    graph = {}
    for ns in ROBOTS:
        for topic, (pubs, subs) in TOPICS.items():
            if ns == RECORDED:
                subs = (*subs, "recorder", *(("recorder",) if topic == "clock" else ()))
            graph[f"/{ns}/{topic}"] = (sorted(full(ns, n) for n in pubs), sorted(full(ns, n) for n in subs))
    return graph


GRAPH_NAMES = [value for key, value in vars(names).items() if key.isupper() and isinstance(value, str)
               and key not in ("ROOT",)]
SERVICE_NAMES = {value for key, value in vars(names).items() if key.startswith(("RECORDER_", "PLAYER_", "LEARN_"))}


@pytest.fixture
def rcl_node():
    """A node in a namespace, with the clock remap of a graph there: rcl's own name resolution."""
    made = []

    def make(namespace: str, name: str = "recorder") -> Node:
        context = rclpy.Context()
        rclpy.init(args=["node", "--ros-args", *names.node_ros_args(namespace)], context=context)
        node = Node(name, context=context, start_parameter_services=False, enable_rosout=False)
        made.append((node, context))
        return node

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("namespace", ["/", "/robot1", "/lab/robot_2"])
def test_names_resolve_as_rcl_resolves_them(namespace, rcl_node):
    node = rcl_node(namespace)
    assert node.get_namespace() == namespace
    assert len(GRAPH_NAMES) >= 19  # every topic and service name of the graph
    for name in GRAPH_NAMES:
        expected = node.resolve_service_name(name) if name in SERVICE_NAMES else node.resolve_topic_name(name, only_expand=True)
        assert names.resolve(name, namespace, "recorder") == expected, name
    # outside a namespace, the names docs/design.md gives
    if namespace == "/":
        assert [names.resolve(n) for n in (names.IMAGE, names.CMD_TWIST, names.TARGET_POSE, names.TRUE_POSE)] == \
            ["/camera/image_raw", "/cmd_twist", "/target/pose", "/sim/target_pose_true"]
    # /clock is absolute; the graph's remap puts it in the namespace
    assert node.resolve_topic_name(names.CLOCK) == names.clock_topic(namespace) == ("/clock" if namespace == "/" else f"{namespace}/clock")


@pytest.mark.parametrize("text", ["robot1", "/robot1", "/a/b_2", "_x", "/", "", "/1robot", "robot1/", "//a", "a//b",
                                  "a b", "a-b", "~/a", "a/{x}", "ä", "/" + "a" * 244, "/" + "a" * 245])
def test_namespaces_are_refused_as_rcl_refuses_them(text):
    full = text if text.startswith("/") else "/" + text
    try:
        validate_namespace(full)
        valid = True
    except InvalidNamespaceException:
        valid = False
    if valid:
        assert names.namespace(text) == full
    else:
        with pytest.raises(ValueError, match="namespace"):
            names.namespace(text)


@pytest.mark.parametrize("full", ["/cmd_twist", "/a/b_2/c", "/_x", "/1x", "/a/", "//a", "/a//b", "/a b", "/a-b", "/a=1",
                                  "/{x}", "/~/a", "/ä", "/" + "a" * 246, "/" + "a" * 247])
def test_full_topic_names_are_refused_as_rcl_refuses_them(full):
    # the startup readers' check (pbvs_ros.sim.schedule), so that the sim's graph queries take them
    try:
        validate_full_topic_name(full)
        valid = True
    except InvalidTopicNameException:
        valid = False
    if valid:
        assert names.checked_full_name(full, "topic") == full
    else:
        with pytest.raises(ValueError, match="^topic"):
            names.checked_full_name(full, "topic")


def test_a_nested_namespace_is_appended_to_the_pushed_one_unless_absolute():
    assert names.within("/", "robot1") == "/robot1"
    assert names.within("/lab", "robot1") == "/lab/robot1"
    assert names.within("/lab", "/robot1") == "/robot1"
    assert names.within("/lab", "") == "/lab"
    with pytest.raises(ValueError):
        names.within("/lab", "1x")


@pytest.mark.dds
def test_two_namespaced_graphs_share_a_domain_without_crossing(tmp_path):
    launches = {}
    release = None
    with listening(name=PROBE) as probe:
        node = probe.node
        try:
            for ns, law in ROBOTS.items():
                # frame 0 of each waits for the probe and then for RELEASE, which subscribes once
                # the probe has seen both whole graphs: a run of a few hundred frames can end
                # within a second of frame 0, before the graph could be looked at; both graphs
                # then run at the same time
                argv = [sys.executable, "-m", "pbvs_ros.cli", "launch", "--namespace", ns, "--law", law, "--json",
                        "--log-dir", str(tmp_path / ns), "--wait-for", f"sim/target_pose_true@/{PROBE}",
                        "--wait-for", f"sim/target_pose_true@/{RELEASE}"]
                if ns == RECORDED:
                    argv += ["--record", str(tmp_path / "bag")]
                launches[ns] = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            up = {(ns, n) for ns in ROBOTS for n in GRAPH_NODES}
            assert probe.wait_for(lambda: up <= {(ns.lstrip("/"), n) for n, ns in node.get_node_names_and_namespaces()}, 60.0), \
                node.get_node_names_and_namespaces()
            for ns in ROBOTS:
                probe.subscribe(f"/{ns}/sim/target_pose_true", PoseStamped, RELIABLE)
                probe.subscribe(f"/{ns}/clock", Clock, RELIABLE)
            # every node of both graphs is in the graph, each sim waiting for RELEASE before frame 0
            expected = expected_graph()
            seen = {}

            def as_expected() -> bool:
                seen.update({topic: endpoints(node, topic) for topic in expected})
                return seen == expected and not set(dict(node.get_topic_names_and_types())) - set(expected) - set(NODE_TOPICS)

            probe.wait_for(as_expected, 10.0)
            topics = set(dict(node.get_topic_names_and_types()))
            release = Listener(RELEASE)
            for ns in ROBOTS:
                release.subscribe(f"/{ns}/sim/target_pose_true", PoseStamped, RELIABLE)
            assert probe.wait_for(lambda: all(probe.received(f"/{ns}/clock") for ns in ROBOTS), 60.0)
            # each topic has exactly its own graph's publishers and subscribers
            for topic in expected:
                assert seen[topic] == expected[topic], topic
            # nothing at the root: no un-namespaced /cmd_twist, /camera/image_raw, ... and nobody on /clock
            assert topics - set(expected) <= set(NODE_TOPICS), sorted(topics)
            assert node.count_publishers("/clock") == 0 and node.count_subscribers("/clock") == 0
            assert node.count_publishers("/cmd_twist") == 0
            results = {}
            for ns, process in launches.items():
                out, err = process.communicate(timeout=180)
                assert process.returncode == exit_status.OK, f"{ns}: exit {process.returncode}\n{err}"
                results[ns] = json.loads(out)
        finally:
            for process in launches.values():
                stop(process)
            if release is not None:
                release.close()
        # each sim's clock is its own: frame k at k * 40 ms on its own topic, from 0, once per frame
        for ns in ROBOTS:
            stamps = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in probe.received(f"/{ns}/clock")]
            assert stamps == [k * 40_000_000 for k in range(len(stamps))], (ns, stamps[:10])
    for ns, law in ROBOTS.items():
        summary = results[ns]
        assert (summary["namespace"], summary["law"], summary["converged"]) == (f"/{ns}", law, True), summary
        assert summary["iterations"] == ITERATIONS[law], summary
    # the bag of robot2 holds its topics, named as in the graph, and none of robot1's
    assert results[RECORDED]["recording"]["ok"], results[RECORDED]
    (mcap_file,) = (tmp_path / "bag").glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        recorded = {c.topic for c in make_reader(stream).get_summary().channels.values()}
    assert recorded == {f"/{RECORDED}/{topic}" for topic in TOPICS}


@pytest.mark.dds
def test_a_namespaced_node_names_its_own_topics_in_its_warnings(tmp_path):
    # a refused pose is logged under the topic the node really subscribes, not the root name
    log = tmp_path / "controller.log"
    with running_node("controller", log_path=str(log), remaps={"__ns": "/robot1"}), \
            listening(name="namespaced_pose_source") as source:
        assert source.wait_spinning(["/robot1/controller"], 60.0)
        publish = source.publisher("/robot1/target/pose", PoseStamped)
        pose = PoseStamped()
        pose.header.frame_id = "not_the_camera"
        pose.pose.orientation.w = 1.0

        def logged() -> bool:
            publish.publish(pose)
            return "/robot1/target/pose refused" in log.read_text()

        assert wait_until(logged, 30.0, period=0.2), log.read_text()
    assert "/target/pose refused" not in log.read_text().replace("/robot1/target/pose refused", "")
