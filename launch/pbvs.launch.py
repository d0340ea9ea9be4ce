"""`ros2 launch pbvs_ros pbvs.launch.py [scenario:=paper-exp] [theta_x:=15] [law:=screw] [output:=twist] [record:=BAG_DIR] [namespace:=NS] [composed:=true]`.

The same graph as `pbvs launch`: the parameters come from pbvs_ros.graph, on top of
config/pbvs.yaml, so both ways of starting a run start the same run. `namespace:=NS` (nested in a
namespace pushed by an including launch file, `PushRosNamespace`) puts every node in NS and
remaps its /clock to NS/clock, as `pbvs launch --namespace NS` does; the run's parameter file
is keyed `/**/NODE`, so its values apply in any namespace. `composed:=true` starts the executable
`composed` (the four nodes in one process, as `pbvs launch --composed`) without a node name, which
would rename each of its nodes.
"""
import tempfile
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from pbvs_ros import graph, names, stopping

ARGUMENTS = {
    "scenario": ("paper-exp", "scenario name in config/scenarios"),
    "theta_x": ("", "desired rotation about the camera x axis [deg]; empty: the scenario's"),
    "law": ("task_function", "task_function | screw"),
    "output": ("twist", "twist | joint_velocity"),
    "robot": ("cartesian6", "cartesian6 | panda"),
    "lockstep": ("true", "true: the sim waits for each command; false: free-running"),
    "record": ("", "bag directory to record every topic to; empty: no recording"),
    "namespace": ("", "namespace of every node (its sim time on NAMESPACE/clock); empty: the including file's, or none"),
    "composed": ("false", "true: sim, led_detector, pose_estimator and controller in one process (the executable composed)"),
}
PUSHED_NAMESPACE = "ros_namespace"  # the launch configuration launch_ros' PushRosNamespace sets


def nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    namespace = names.within(context.launch_configurations.get(PUSHED_NAMESPACE) or names.ROOT, value["namespace"])
    spec = graph.RunSpec(
        scenario=value["scenario"],
        theta_x_deg=float(value["theta_x"]) if value["theta_x"] else None,
        law=value["law"],
        output=value["output"],
        robot=value["robot"],
        lockstep=value["lockstep"].lower() == "true",
        record=value["record"] or None,
        monitor=False,  # no ground-truth monitor here: the sim does not wait for one
        namespace=namespace,
        composed=value["composed"].lower() == "true",
    )
    # one section per node in a file of its own: launch_ros writes a dict under /**, which the
    # nodes' sections in config/pbvs.yaml would outrank
    run_params = graph.write_run_params(graph.node_parameters(spec), Path(tempfile.mkdtemp(prefix="pbvs-")) / "run.yaml")
    # the clock of the graph's own sim (pbvs_ros.names.node_ros_args), none at the root
    remappings = [(names.CLOCK, names.clock_topic(namespace))] if namespace != names.ROOT else []
    # launch stops its processes with SIGINT: they then exit 0 ("process has finished cleanly"), as
    # rclcpp nodes do, not 130 (pbvs_ros.stopping); the recorder's values are in the run's file too
    return [
        Node(package="pbvs_ros", executable=name, name=None if name == graph.COMPOSED else name, namespace=namespace, output="screen",
             parameters=[str(graph.params_file()), str(run_params)], remappings=remappings,
             additional_env={stopping.SIGNAL_STOP_IS_SUCCESS_ENV: "1"})
        for name in graph.run_nodes(spec)
    ]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=nodes)]
    )
