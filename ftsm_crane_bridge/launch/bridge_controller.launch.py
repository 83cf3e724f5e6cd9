"""The real crane: serial bridge to its microcontroller + controller (+ recorder).

    ros2 launch ftsm_crane_bridge bridge_controller.launch.py port:=/dev/ttyACM0
    ros2 launch ftsm_crane_bridge bridge_controller.launch.py port:=/dev/ttyACM0 bridge_params:=calib.yaml \\
        record:=true bag:=out/crane_run1

Needs the `ros2` command line (a full ROS 2 install, or the upstream CLI kit in the venv: README).
The controller starts disabled (0 V) on hardware: enable it and start a move by hand,
    ros2 service call /ftsm_controller/enable std_srvs/srv/SetBool "{data: true}"
    ros2 topic pub --once target/step std_msgs/msg/Float64 "{data: 1.5}"
or pass enabled:=true initial_target:=1.5 to move at the first sample.
Arguments: see ARGUMENTS below or `ros2 launch ftsm_crane_bridge bridge_controller.launch.py --show-args`;
an argument left at '' keeps the parameter file's value. Parameter files follow the node as in
sim_controller.launch.py; one that cannot be read stops the launch before any node starts.
"""

from __future__ import annotations

import os
from typing import Any

import lifecycle_msgs.msg
from ament_index_python.packages import get_package_share_directory
from launch import Action, LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.events import matches_action
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState

from ftsm_crane_control.tools.launch_support import (
    choice,
    flag,
    fully_qualified,
    node_parameters,
    number,
    parameter_file,
    shut_down_with_any,
)
from ftsm_crane_control.tools.rsp import robot_state_publisher
from ftsm_crane_control.tools.urdf import urdf_from_controller_file

# Default parameter files: (package, file in share/<package>/config/).
CONTROLLER_FILES = {
    "ftsm": ("ftsm_crane_control", "ftsm.yaml"),
    "tsm": ("ftsm_crane_control", "tsm.yaml"),
    "smc": ("ftsm_crane_control", "smc.yaml"),
}
BRIDGE_FILE = ("ftsm_crane_bridge", "serial_bridge.yaml")

ARGUMENTS = (
    ("controller", "ftsm", "control law whose shipped parameter file is used: ftsm | tsm | smc"),
    ("controller_params", "", "controller parameter file (ROS 2 YAML); overrides `controller`"),
    ("bridge_params", "", "serial bridge parameter file (calibration); default: the shipped serial_bridge.yaml"),
    ("port", "", "serial device or pyserial URL; '' = the one in the bridge parameter file"),
    ("namespace", "", "namespace of every node, e.g. crane1 (topics are relative)"),
    ("enabled", "", "true: start the controller enabled (otherwise 0 V until ~/enable); '' = the file's (false)"),
    ("initial_target", "", "cart target of a move started at the first sample [m]; .nan = hold; '' = the file's"),
    ("reference", "", "profile of that move: step | trapezoid; '' = the file's"),
    ("record", "false", "also run crane_recorder (a rosbag2 MCAP bag of the crane topics)"),
    ("bag", "", "bag directory for the recorder; '' = crane_<timestamp>"),
    ("rsp", "false", "also run robot_state_publisher with the crane's URDF (for RViz/Foxglove), if installed"),
)


def _config(package: str, name: str) -> str:
    return os.path.join(get_package_share_directory(package), "config", name)


def _bring_up(bridge: LifecycleNode) -> list[Action]:
    """serial_bridge is a managed node: configure it at once, activate it when it is inactive."""
    def change(transition: int) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(bridge), transition_id=transition))

    return [
        RegisterEventHandler(OnStateTransition(target_lifecycle_node=bridge, start_state="configuring",
                                               goal_state="inactive",
                                               entities=[change(lifecycle_msgs.msg.Transition.TRANSITION_ACTIVATE)])),
        change(lifecycle_msgs.msg.Transition.TRANSITION_CONFIGURE),
    ]


def _nodes(context: LaunchContext, *args: Any, **kwargs: Any) -> list[Any]:
    arg = {name: context.launch_configurations[name] for name, _, _ in ARGUMENTS}
    ns = arg["namespace"]
    controller = choice("controller", arg["controller"], tuple(CONTROLLER_FILES))
    record = flag("record", arg["record"])

    ctrl_fqn = fully_qualified(ns, "ftsm_controller")
    ctrl_file = arg["controller_params"] or _config(*CONTROLLER_FILES[controller])
    ctrl = node_parameters(ctrl_file, ctrl_fqn, "controller_params" if arg["controller_params"] else "controller")
    bridge_fqn = fully_qualified(ns, "serial_bridge")
    bridge = node_parameters(arg["bridge_params"] or _config(*BRIDGE_FILE), bridge_fqn, "bridge_params")
    if arg["port"]:
        bridge["port"] = arg["port"]
    bridge["autostart"] = False  # the launch file drives the lifecycle itself; autostart would race it
    if arg["enabled"]:
        ctrl["enabled"] = flag("enabled", arg["enabled"])
    if arg["initial_target"]:
        ctrl["initial_target"] = number("initial_target", arg["initial_target"])
    if arg["reference"]:
        ctrl["reference"] = choice("reference", arg["reference"], ("step", "trapezoid"))

    bridge_node = LifecycleNode(package="ftsm_crane_bridge", executable="serial_bridge", name="serial_bridge",
                                namespace=ns, parameters=[parameter_file(bridge, bridge_fqn)], output="screen")
    nodes: list[Any] = [
        bridge_node,
        Node(package="ftsm_crane_control", executable="ftsm_controller", name="ftsm_controller",
             namespace=ns, parameters=[parameter_file(ctrl, ctrl_fqn)], output="screen"),
    ]
    if record:
        nodes.append(Node(package="ftsm_crane_control", executable="crane_recorder", name="crane_recorder",
                          namespace=ns, parameters=[parameter_file({"bag": arg["bag"]}, "crane_recorder")],
                          output="screen"))
    extra: list[Any] = _bring_up(bridge_node)
    if flag("rsp", arg["rsp"]):
        extra += robot_state_publisher(namespace=ns, robot_description=urdf_from_controller_file(ctrl_file))
    # A node that ends (e.g. refusing its parameters with exit 2) takes the others down with it.
    return nodes + extra + shut_down_with_any(nodes)


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)]
    )
