"""Simulated crane + controller (+ recorder), with the shipped parameter files.

    ros2 launch ftsm_crane_sim sim_controller.launch.py
    ros2 launch ftsm_crane_sim sim_controller.launch.py controller:=smc namespace:=crane1 \\
        enabled:=true initial_target:=1.5 mode:=lockstep duration:=10 record:=true bag:=out/run1

Needs the `ros2` command line (a full ROS 2 install, or the upstream CLI kit in the venv: README).
`ftsm-crane demo` runs the same three nodes without `launch`.
Arguments: see ARGUMENTS below or `ros2 launch ftsm_crane_sim sim_controller.launch.py --show-args`;
an argument left at '' keeps the parameter file's value. A parameter file's section keyed
`/**:`, by the node's name or by its full name applies, whatever the namespace. A file that
cannot be read or has no section for the node stops the launch before any node starts.
"""

from __future__ import annotations

import os
from typing import Any

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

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
from ftsm_crane_sim.tools.urdf import urdf_from_files

# Default parameter files: (package, file in share/<package>/config/).
CONTROLLER_FILES = {
    "ftsm": ("ftsm_crane_control", "ftsm.yaml"),
    "tsm": ("ftsm_crane_control", "tsm.yaml"),
    "smc": ("ftsm_crane_control", "smc.yaml"),
}
SIM_FILE = ("ftsm_crane_sim", "crane_sim.yaml")
# In lockstep the simulator may pause longer than the controller's 50 ms wall-clock stale-state
# timeout; its own lockstep_timeout covers a missing command.
LOCKSTEP_STATE_TIMEOUT = 5.0  # [s]

ARGUMENTS = (
    ("controller", "ftsm", "control law whose shipped parameter file is used: ftsm | tsm | smc"),
    ("controller_params", "", "controller parameter file (ROS 2 YAML); overrides `controller`"),
    ("sim_params", "", "simulator parameter file; default: the shipped crane_sim.yaml"),
    ("namespace", "", "namespace of every node, e.g. crane1 (topics are relative)"),
    ("mode", "", "simulator: realtime (1 kHz wall clock) | lockstep (one step per command); '' = the file's"),
    ("duration", "", "simulated time after which the simulator stops [s]; 0 = run until stopped; '' = the file's"),
    ("enabled", "", "true: start the controller enabled (otherwise 0 V until ~/enable); '' = the file's (false)"),
    ("initial_target", "", "cart target of a move started at the first state [m]; .nan = hold; '' = the file's"),
    ("reference", "", "profile of that move: step | trapezoid; '' = the file's"),
    ("record", "false", "also run crane_recorder (a rosbag2 MCAP bag of the crane topics)"),
    ("bag", "", "bag directory for the recorder; '' = crane_<timestamp>"),
    ("rsp", "false", "also run robot_state_publisher with the crane's URDF (for RViz/Foxglove), if installed"),
)


def _config(package: str, name: str) -> str:
    return os.path.join(get_package_share_directory(package), "config", name)


def _nodes(context: LaunchContext, *args: Any, **kwargs: Any) -> list[Any]:
    arg = {name: context.launch_configurations[name] for name, _, _ in ARGUMENTS}
    ns = arg["namespace"]
    controller = choice("controller", arg["controller"], tuple(CONTROLLER_FILES))
    record = flag("record", arg["record"])

    ctrl_fqn = fully_qualified(ns, "ftsm_controller")
    ctrl_file = arg["controller_params"] or _config(*CONTROLLER_FILES[controller])
    ctrl = node_parameters(ctrl_file, ctrl_fqn, "controller_params" if arg["controller_params"] else "controller")
    sim_fqn = fully_qualified(ns, "crane_sim")
    sim_file = arg["sim_params"] or _config(*SIM_FILE)
    sim = node_parameters(sim_file, sim_fqn, "sim_params")
    if arg["enabled"]:
        ctrl["enabled"] = flag("enabled", arg["enabled"])
    if arg["initial_target"]:
        ctrl["initial_target"] = number("initial_target", arg["initial_target"])
    if arg["reference"]:
        ctrl["reference"] = choice("reference", arg["reference"], ("step", "trapezoid"))
    if arg["mode"]:
        sim["mode"] = choice("mode", arg["mode"], ("realtime", "lockstep"))
    if arg["duration"]:
        sim["duration"] = number("duration", arg["duration"])
    if sim.get("mode") == "lockstep":
        ctrl["state_timeout"] = max(float(ctrl.get("state_timeout", 0.0)), LOCKSTEP_STATE_TIMEOUT)
    if record and int(sim.get("wait_for_subscribers", 1)) > 0:
        sim["wait_for_subscribers"] = int(sim.get("wait_for_subscribers", 1)) + 1  # the recorder sees sample 0

    nodes = [
        Node(package="ftsm_crane_sim", executable="crane_sim", name="crane_sim", namespace=ns,
             parameters=[parameter_file(sim, sim_fqn)], output="screen"),
        Node(package="ftsm_crane_control", executable="ftsm_controller", name="ftsm_controller",
             namespace=ns, parameters=[parameter_file(ctrl, ctrl_fqn)], output="screen"),
    ]
    if record:
        nodes.append(Node(package="ftsm_crane_control", executable="crane_recorder", name="crane_recorder",
                          namespace=ns, parameters=[parameter_file({"bag": arg["bag"]}, "crane_recorder")],
                          output="screen"))
    extra: list[Any] = []
    if flag("rsp", arg["rsp"]):  # on sim time: the simulator's joint_states carry its clock's time
        extra = robot_state_publisher(namespace=ns, use_sim_time=True,
                                      robot_description=urdf_from_files(sim_file, ctrl_file))
    # One crane: when any node ends (the simulator after `duration`, or a node refusing its
    # parameters with exit 2) the others get SIGINT, so the bag is closed and nothing waits forever.
    return nodes + extra + shut_down_with_any(nodes)


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)]
    )
