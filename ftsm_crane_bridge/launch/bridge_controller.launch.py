"""The real crane: serial bridge to its microcontroller + controller (+ recorder). Needs a full ROS 2 install.

    ros2 launch ftsm_crane_bridge bridge_controller.launch.py port:=/dev/ttyACM0
    ros2 launch ftsm_crane_bridge bridge_controller.launch.py port:=/dev/ttyACM0 bridge_params:=calib.yaml \\
        record:=true bag:=out/crane_run1

The controller starts disabled (0 V) on hardware: enable it and start a move by hand,
    ros2 service call /ftsm_controller/enable std_srvs/srv/SetBool "{data: true}"
    ros2 topic pub --once target/step std_msgs/msg/Float64 "{data: 1.5}"
or pass enabled:=true initial_target:=1.5 to move at the first sample.
Arguments: see ARGUMENTS below or `ros2 launch ftsm_crane_bridge bridge_controller.launch.py --show-args`.
"""

from __future__ import annotations

import math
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

from ftsm_crane_sim.rsp import robot_state_publisher
from ftsm_crane_sim.urdf import urdf_from_controller_file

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
    ("enabled", "false", "start the controller enabled (otherwise 0 V until ~/enable)"),
    ("initial_target", ".nan", "cart target of a move started at the first sample [m]; .nan = hold"),
    ("reference", "step", "profile of that move: step | trapezoid"),
    ("record", "false", "also run crane_recorder (a rosbag2 MCAP bag of the crane topics)"),
    ("bag", "", "bag directory for the recorder; '' = crane_<timestamp>"),
    ("rsp", "false", "also run robot_state_publisher with the crane's URDF (for RViz/Foxglove), if installed"),
)


def _config(package: str, name: str) -> str:
    return os.path.join(get_package_share_directory(package), "config", name)


def _flag(name: str, text: str) -> bool:
    value = text.strip().lower()
    if value not in ("true", "false"):
        raise ValueError(f"launch argument {name} must be true or false, got {text!r}")
    return value == "true"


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
    if arg["controller"] not in CONTROLLER_FILES:
        raise ValueError(f"controller must be one of {', '.join(CONTROLLER_FILES)}, got {arg['controller']!r}")
    controller_params = arg["controller_params"] or _config(*CONTROLLER_FILES[arg["controller"]])
    bridge_params = arg["bridge_params"] or _config(*BRIDGE_FILE)
    try:
        target = float(arg["initial_target"])
    except ValueError:
        raise ValueError(f"launch argument initial_target must be a number, got {arg['initial_target']!r}") from None
    # The launch file drives the lifecycle itself; autostart would race it.
    bridge_overrides: dict[str, Any] = {"autostart": False, **({"port": arg["port"]} if arg["port"] else {})}
    controller_overrides: dict[str, Any] = {
        "enabled": _flag("enabled", arg["enabled"]),
        "initial_target": target if math.isfinite(target) else math.nan,
        "reference": arg["reference"],
    }
    bridge = LifecycleNode(package="ftsm_crane_bridge", executable="serial_bridge", name="serial_bridge",
                           namespace=arg["namespace"], parameters=[bridge_params, bridge_overrides], output="screen")
    nodes: list[Action] = [
        bridge,
        *_bring_up(bridge),
        Node(package="ftsm_crane_control", executable="ftsm_controller", name="ftsm_controller",
             namespace=arg["namespace"], parameters=[controller_params, controller_overrides], output="screen"),
    ]
    if _flag("record", arg["record"]):
        nodes.append(Node(package="ftsm_crane_sim", executable="crane_recorder", name="crane_recorder",
                          namespace=arg["namespace"], parameters=[{"bag": arg["bag"]}], output="screen"))
    if _flag("rsp", arg["rsp"]):
        nodes += robot_state_publisher(namespace=arg["namespace"],
                                       robot_description=urdf_from_controller_file(controller_params))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)]
    )
