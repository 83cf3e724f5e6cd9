"""Simulated crane + controller (+ recorder), with the shipped parameter files. Needs a full ROS 2 install.

    ros2 launch ftsm_crane_sim sim_controller.launch.py
    ros2 launch ftsm_crane_sim sim_controller.launch.py controller:=tsm namespace:=crane1 \\
        enabled:=true initial_target:=1.5 mode:=lockstep duration:=10 record:=true bag:=out/run1

`ftsm-crane demo` runs the same three nodes without `launch` (which is not on PyPI).
Arguments: see ARGUMENTS below or `ros2 launch ftsm_crane_sim sim_controller.launch.py --show-args`.
"""

from __future__ import annotations

import math
import os
from typing import Any

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node

from ftsm_crane_sim.rsp import robot_state_publisher
from ftsm_crane_sim.urdf import urdf_from_files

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
    ("mode", "realtime", "simulator: realtime (1 kHz wall clock) | lockstep (one step per command)"),
    ("duration", "0.0", "simulated time after which the simulator stops [s]; 0 = run until stopped"),
    ("enabled", "false", "start the controller enabled (otherwise 0 V until ~/enable)"),
    ("initial_target", ".nan", "cart target of a move started at the first state [m]; .nan = hold"),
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


def _number(name: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"launch argument {name} must be a number, got {text!r}") from None


def _nodes(context: LaunchContext, *args: Any, **kwargs: Any) -> list[Any]:
    arg = {name: context.launch_configurations[name] for name, _, _ in ARGUMENTS}
    if arg["controller"] not in CONTROLLER_FILES:
        raise ValueError(f"controller must be one of {', '.join(CONTROLLER_FILES)}, got {arg['controller']!r}")
    if arg["mode"] not in ("realtime", "lockstep"):
        raise ValueError(f"mode must be realtime or lockstep, got {arg['mode']!r}")
    controller_params = arg["controller_params"] or _config(*CONTROLLER_FILES[arg["controller"]])
    sim_params = arg["sim_params"] or _config(*SIM_FILE)
    record = _flag("record", arg["record"])
    target = _number("initial_target", arg["initial_target"])

    controller_overrides: dict[str, Any] = {
        "enabled": _flag("enabled", arg["enabled"]),
        "initial_target": target if math.isfinite(target) else math.nan,
        "reference": arg["reference"],
    }
    if arg["mode"] == "lockstep":
        controller_overrides["state_timeout"] = LOCKSTEP_STATE_TIMEOUT
    sim_overrides: dict[str, Any] = {"mode": arg["mode"], "duration": _number("duration", arg["duration"])}
    if record:
        sim_overrides["wait_for_subscribers"] = 2  # the controller and the recorder see sample 0

    sim = Node(package="ftsm_crane_sim", executable="crane_sim", name="crane_sim", namespace=arg["namespace"],
               parameters=[sim_params, sim_overrides], output="screen")
    actions: list[Any] = [
        sim,
        Node(package="ftsm_crane_control", executable="ftsm_controller", name="ftsm_controller",
             namespace=arg["namespace"], parameters=[controller_params, controller_overrides], output="screen"),
        # A run with a duration ends when the simulator does: the others get SIGINT (the bag is closed).
        RegisterEventHandler(OnProcessExit(target_action=sim, on_exit=[
            EmitEvent(event=Shutdown(reason="crane_sim finished"))])),
    ]
    if record:
        actions.append(Node(package="ftsm_crane_sim", executable="crane_recorder", name="crane_recorder",
                            namespace=arg["namespace"], parameters=[{"bag": arg["bag"]}], output="screen"))
    if _flag("rsp", arg["rsp"]):
        actions += robot_state_publisher(namespace=arg["namespace"], use_sim_time=True,
                                         robot_description=urdf_from_files(sim_params, controller_params))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)]
    )
