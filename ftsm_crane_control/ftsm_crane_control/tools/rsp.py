"""robot_state_publisher for the launch files (`rsp:=true`): the crane's URDF, moved by joint_states.

Started only where it is installed (a full ROS 2 install: `apt install ros-jazzy-robot-state-publisher`);
elsewhere the launch logs why and goes on without it. launch and launch_ros are imported when called,
so this module imports without them.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["PACKAGE", "robot_state_publisher"]

PACKAGE = "robot_state_publisher"


def robot_state_publisher(*, namespace: str, robot_description: str, use_sim_time: bool = False) -> list[Any]:
    """Launch actions: the node in `namespace`, or a log line saying why it is not started.

    Relative `joint_states` follows the namespace; the TF frames get the namespace as prefix, so
    two cranes side by side do not publish the same `world` -> `payload` frames. `use_sim_time`
    for the simulator, whose joint_states carry its /clock time.
    """
    ament = importlib.import_module("ament_index_python.packages")
    actions = importlib.import_module("launch.actions")
    try:
        ament.get_package_share_directory(PACKAGE)
    except ament.PackageNotFoundError:
        return [actions.LogInfo(msg=f"rsp:=true but {PACKAGE} is not installed (a full ROS 2 install has it: "
                                    f"apt install ros-jazzy-robot-state-publisher); the crane runs without it")]
    ns = namespace.strip("/")
    node = importlib.import_module("launch_ros.actions").Node(
        package=PACKAGE, executable=PACKAGE, name=PACKAGE, namespace=namespace, output="screen",
        parameters=[{"robot_description": robot_description, "frame_prefix": f"{ns}/" if ns else "",
                     "use_sim_time": use_sim_time}],
        # a namespaced simulator publishes its time on <namespace>/clock (ftsm_crane_control.core.interface.CLOCK)
        remappings=[("/clock", f"/{ns}/clock")] if use_sim_time and ns else [])
    return [node]
