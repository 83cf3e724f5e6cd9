"""The crane's URDF, parsed by yourdfpy (a URDF library that knows nothing of this project)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yourdfpy
from numpy.testing import assert_allclose

from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_control.tools.urdf import SWING_LIMIT
from ftsm_crane_sim.tools.urdf import DEFAULT_URDF, main, urdf_from_files

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "ftsm_crane_sim" / "config" / "crane_sim.yaml"
CONTROLLER_YAML = ROOT / "ftsm_crane_control" / "config" / "ftsm.yaml"
SHIPPED = ROOT / "ftsm_crane_sim" / "urdf" / DEFAULT_URDF


def _load(text: str, tmp_path: Path) -> yourdfpy.URDF:
    path = tmp_path / "crane.urdf"
    path.write_text(text)
    return yourdfpy.URDF.load(str(path))


def test_shipped_urdf_is_generated_from_the_shipped_parameter_files() -> None:
    assert SHIPPED.read_text() == urdf_from_files(SIM_YAML, CONTROLLER_YAML)


def test_joints_and_sizes_follow_the_shipped_parameters(tmp_path: Path) -> None:
    robot = yourdfpy.URDF.load(str(SHIPPED))
    sim = load_ros_params(SIM_YAML, "crane_sim")
    ctrl = load_ros_params(CONTROLLER_YAML, "ftsm_controller")
    assert robot.actuated_joint_names == [sim["cart_joint"], sim["swing_joint"]] == ["cart", "swing"]
    cart, swing = robot.joint_map["cart"], robot.joint_map["swing"]
    assert (cart.type, swing.type) == ("prismatic", "revolute")
    assert (cart.limit.lower, cart.limit.upper) == (ctrl["track_min"], ctrl["track_max"])
    assert (swing.limit.lower, swing.limit.upper) == pytest.approx((-SWING_LIMIT, SWING_LIMIT), abs=1e-8)
    assert robot.link_map["payload"].inertial.mass == sim["crane.mp"]
    assert robot.link_map["cart"].inertial.mass == sim["crane.mc"]
    rope = robot.link_map["rope"].visuals[0].geometry.cylinder
    assert rope.length == sim["crane.l"]
    # The motor's reach at full amplifier voltage: stall force a u_max, no-load speed u_max r / kb.
    a = sim["crane.kT"] / (sim["crane.Ra"] * sim["crane.r"])
    assert cart.limit.effort == pytest.approx(a * sim["plant.u_sat"])
    assert cart.limit.velocity == pytest.approx(sim["plant.u_sat"] * sim["crane.r"] / sim["crane.kb"])


@pytest.mark.parametrize(("x", "theta"), [(0.0, 0.0), (0.3, 0.2), (1.5, -0.4), (2.1, 1.2)])
def test_payload_is_where_the_model_puts_it(tmp_path: Path, x: float, theta: float) -> None:
    """model.py: payload at (x + l sin theta, -l cos theta) from the pivot (its kinetic energy says so)."""
    robot = yourdfpy.URDF.load(str(SHIPPED))
    l = load_ros_params(SIM_YAML, "crane_sim")["crane.l"]  # noqa: E741
    robot.update_cfg({"cart": x, "swing": theta})
    pivot = robot.get_transform("cart", "world")[:3, 3]
    payload = robot.get_transform("payload", "world")[:3, 3]
    assert_allclose(pivot[0], x, atol=1e-12)
    assert_allclose(payload - pivot, [l * math.sin(theta), 0.0, -l * math.cos(theta)], atol=1e-12)
    assert payload[2] > 0.0 or abs(theta) > 1.0  # hanging, the payload is above the floor


def test_another_crane_file_namespaced_keys(tmp_path: Path) -> None:
    """A `/**:` keyed file (as launch_ros users write them), other rope, payload, joints and track."""
    sim = tmp_path / "sim.yaml"
    sim.write_text("/**:\n  ros__parameters:\n    crane: {l: 0.65, mp: 0.8}\n    plant: {u_sat: 5.0}\n"
                   "    cart_joint: trolley\n    swing_joint: hoist\n")
    ctrl = tmp_path / "ctrl.yaml"
    ctrl.write_text("ftsm_controller:\n  ros__parameters:\n    track_min: 0.0\n    track_max: 1.2\n")
    robot = _load(urdf_from_files(sim, ctrl), tmp_path)
    assert robot.actuated_joint_names == ["trolley", "hoist"]
    assert (robot.joint_map["trolley"].limit.lower, robot.joint_map["trolley"].limit.upper) == (0.0, 1.2)
    assert robot.link_map["payload"].inertial.mass == 0.8
    robot.update_cfg({"trolley": 0.5, "hoist": 0.0})
    drop = robot.get_transform("cart", "world")[:3, 3] - robot.get_transform("payload", "world")[:3, 3]
    assert_allclose(drop, [0.0, 0.0, 0.65], atol=1e-12)
    # Without a controller file: the controller node's default track limits.
    default = _load(urdf_from_files(sim), tmp_path).joint_map["trolley"].limit
    assert (default.lower, default.upper) == (-0.1, 2.1)
    assert np.isfinite(default.effort) and default.effort == pytest.approx(62.5 / 2)


def test_bad_files_are_refused_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("crane_sim:\n  ros__parameters:\n    crane: {l: -1.0}\n")
    with pytest.raises(ValueError, match="crane parameter l must be a positive finite number"):
        urdf_from_files(bad)
    ctrl = tmp_path / "ctrl.yaml"
    ctrl.write_text("ftsm_controller:\n  ros__parameters:\n    track_min: 2.0\n    track_max: 1.0\n")
    with pytest.raises(ValueError, match="need finite track_min < track_max"):
        urdf_from_files(SIM_YAML, ctrl)
    assert main([str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read parameter file" in capsys.readouterr().err
    assert main([str(SIM_YAML), str(CONTROLLER_YAML)]) == 0
    assert capsys.readouterr().out == SHIPPED.read_text()
