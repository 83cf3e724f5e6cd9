"""`rsp:=true` in both launch files: robot_state_publisher with the crane's URDF where it is installed.

Needs `launch`/`launch_ros` (a full ROS 2 install, or ../shared/ros2-cli/install.sh in .venv); the
launch descriptions are evaluated as `ros2 launch` does, without starting processes.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest
import yaml

pytest.importorskip("launch_ros", reason="launch_ros is not installed: run ../shared/ros2-cli/install.sh .venv")

from launch import LaunchContext  # noqa: E402
from launch.actions import LogInfo  # noqa: E402
from launch_ros.actions import Node  # noqa: E402

from ftsm_crane_control.tools.rsp import robot_state_publisher  # noqa: E402
from ftsm_crane_control.tools.urdf import urdf_from_controller_file  # noqa: E402
from ftsm_crane_sim.tools.urdf import urdf_from_files  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIM_YAML = ROOT / "ftsm_crane_sim" / "config" / "crane_sim.yaml"
SMC_YAML = ROOT / "ftsm_crane_control" / "config" / "smc.yaml"
BRIDGE_YAML = ROOT / "ftsm_crane_bridge" / "config" / "serial_bridge.yaml"
LAUNCH = {"sim": ROOT / "ftsm_crane_sim" / "launch" / "sim_controller.launch.py",
          "bridge": ROOT / "ftsm_crane_bridge" / "launch" / "bridge_controller.launch.py"}


@pytest.fixture
def rsp_installed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An ament prefix that holds robot_state_publisher, as a full ROS 2 install does."""
    (tmp_path / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (tmp_path / "share" / "ament_index" / "resource_index" / "packages" / "robot_state_publisher").touch()
    (tmp_path / "share" / "robot_state_publisher").mkdir()
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))


@pytest.fixture
def rsp_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))


def _parameters(node: Node, context: LaunchContext) -> dict[str, Any]:
    """The parameters the process would get: launch_ros writes them to --params-file files."""
    node._perform_substitutions(context)  # what launch does before it starts the process
    out: dict[str, Any] = {}
    for path, is_file in node._Node__expanded_parameter_arguments:  # type: ignore[attr-defined]
        assert is_file
        for section in yaml.safe_load(Path(path).read_text()).values():
            out.update(section["ros__parameters"])
    return out


def _actions(which: str, **arguments: str) -> tuple[list[Any], LaunchContext]:
    spec = importlib.util.spec_from_file_location(f"launch_{which}", LAUNCH[which])
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    context = LaunchContext()
    for name, default, _ in module.ARGUMENTS:
        context.launch_configurations[name] = arguments.get(name, default)
    context.launch_configurations["initial_target"] = "nan"  # the default is being fixed in issue 8 item 1
    return module._nodes(context), context


def _rsp_nodes(actions: list[Any]) -> list[Node]:
    return [a for a in actions if isinstance(a, Node) and a.node_package == "robot_state_publisher"]


def test_started_with_the_urdf_of_the_files_in_use(rsp_installed: None) -> None:
    actions, context = _actions("sim", rsp="true", namespace="crane1", sim_params=str(SIM_YAML),
                                controller_params=str(SMC_YAML))
    (node,) = _rsp_nodes(actions)
    assert node.node_executable == "robot_state_publisher"
    params = _parameters(node, context)
    assert params["robot_description"] == urdf_from_files(SIM_YAML, SMC_YAML)
    assert params["frame_prefix"] == "crane1/"  # two cranes, two sets of TF frames
    assert params["use_sim_time"] is True  # the simulator's joint_states carry its /clock time
    assert node.expanded_node_namespace == "/crane1"  # so it reads /crane1/joint_states

    actions, context = _actions("bridge", rsp="true", controller_params=str(SMC_YAML), bridge_params=str(BRIDGE_YAML))
    (node,) = _rsp_nodes(actions)
    params = _parameters(node, context)
    assert params["robot_description"] == urdf_from_controller_file(SMC_YAML)
    assert (params["frame_prefix"], params["use_sim_time"]) == ("", False)  # the bridge stamps ROS time


@pytest.mark.parametrize("which", sorted(LAUNCH))
def test_off_by_default(rsp_installed: None, which: str) -> None:
    actions, _ = _actions(which, sim_params=str(SIM_YAML), controller_params=str(SMC_YAML),
                          bridge_params=str(BRIDGE_YAML))
    assert not _rsp_nodes(actions)


def test_skipped_with_a_reason_where_not_installed(rsp_missing: None) -> None:
    (action,) = robot_state_publisher(namespace="", robot_description="<robot/>")
    assert isinstance(action, LogInfo)
    text = "".join(str(s.text) for s in action.msg)
    assert "robot_state_publisher is not installed" in text and "apt install" in text
    actions, _ = _actions("sim", rsp="true", sim_params=str(SIM_YAML), controller_params=str(SMC_YAML))
    assert not _rsp_nodes(actions) and any(isinstance(a, LogInfo) for a in actions)
