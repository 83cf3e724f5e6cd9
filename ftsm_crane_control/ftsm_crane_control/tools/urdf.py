"""A URDF of the gantry crane, sized from the parameter files, for robot_state_publisher.

No rclpy at import: only a controller file without track limits makes it read the controller
node's defaults (ftsm_crane_control.nodes.ros_params).

    world ─(fixed)─ rail ─(prismatic `cart`, +x)─ cart ─(revolute `swing`)─ rope ─(fixed)─ payload

The joints carry the names and conventions of `joint_states` (ftsm_crane_control.core.model): `cart` is
x [m] along the rail, `swing` is theta [rad] from the vertical, the payload at (x + l sin theta,
-l cos theta) from the pivot, so its axis is -y in a z-up frame. The rope is l long (rigid and
massless, as in the model), the payload a point mass mp shown as a sphere, the cart mc. Limits:
the soft track limits of the controller, a swing of ±90° (a rope holds the payload below the rail
only), effort and speed of the motor at the amplifier's full voltage.

    python -m ftsm_crane_control.tools.urdf SIM_YAML [CONTROLLER_YAML] > crane.urdf
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from ftsm_crane_control.core.config import MODEL_PREFIX, load_ros_params
from ftsm_crane_control.core.interface import CART_JOINT, SWING_JOINT
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.config import CRANE_PREFIX, plant_from_params
from ftsm_crane_sim.errors import SimError

__all__ = ["CraneGeometry", "crane_urdf", "urdf_from_files", "urdf_from_controller_file", "DEFAULT_URDF", "SWING_LIMIT"]

SWING_LIMIT = math.pi / 2  # [rad]
DEFAULT_URDF = "crane.urdf"  # shipped in share/ftsm_crane_sim/urdf/, from the shipped parameter files
CLEARANCE = 0.3  # payload above the floor when hanging [m]
RAIL_OVERHANG = 0.15  # rail beyond each soft track limit [m]
PAYLOAD_RADIUS = 0.05  # sphere drawn for the point mass [m]
CART_SIZE = (0.2, 0.12, 0.08)  # [m]


@dataclass(frozen=True)
class CraneGeometry:
    """What the URDF needs: the crane, the track limits [m], the drive's reach and the joint names."""

    crane: CraneParams
    track_min: float  # [m]
    track_max: float  # [m]
    u_max: float = 10.0  # amplifier range [V]: sets the joint effort and velocity limits
    cart_joint: str = CART_JOINT
    swing_joint: str = SWING_JOINT

    def __post_init__(self) -> None:
        if not (math.isfinite(self.track_min) and math.isfinite(self.track_max) and self.track_min < self.track_max):
            raise SimError(f"need finite track_min < track_max, got {self.track_min} and {self.track_max} m")
        if not (math.isfinite(self.u_max) and self.u_max > 0.0):
            raise SimError(f"u_max must be a positive voltage, got {self.u_max}")
        if not self.cart_joint.strip() or not self.swing_joint.strip() or self.cart_joint == self.swing_joint:
            raise SimError(f"need two different joint names, got {self.cart_joint!r} and {self.swing_joint!r}")

    @property
    def max_force(self) -> float:
        """Stall force at u_max [N]."""
        return self.crane.a * self.u_max

    @property
    def max_speed(self) -> float:
        """No-load cart speed at u_max, where back-EMF equals the voltage [m/s]."""
        return self.u_max * self.crane.r / self.crane.kb

    @property
    def rail_height(self) -> float:
        """Pivot height above the floor [m]."""
        return self.crane.l + PAYLOAD_RADIUS + CLEARANCE


def _num(v: float) -> str:
    return f"{v:.9g}"


def _xyz(*v: float) -> str:
    return " ".join(_num(c) for c in v)


def _sub(parent: ET.Element, tag: str, **attrib: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrib)


def _link(robot: ET.Element, name: str, *, shape: tuple[str, dict[str, str]] | None = None, at: str = "0 0 0",
          rgba: str = "", mass: float = 0.0, inertia: float = 0.0) -> None:
    link = _sub(robot, "link", name=name)
    if shape is not None:
        visual = _sub(link, "visual")
        _sub(visual, "origin", xyz=at, rpy="0 0 0")
        _sub(_sub(visual, "geometry"), shape[0], **shape[1])
        _sub(_sub(visual, "material", name=f"{name}_color"), "color", rgba=rgba)
    if mass > 0.0:
        inertial = _sub(link, "inertial")
        _sub(inertial, "origin", xyz=at, rpy="0 0 0")
        _sub(inertial, "mass", value=_num(mass))
        i = _num(inertia)
        _sub(inertial, "inertia", ixx=i, ixy="0", ixz="0", iyy=i, iyz="0", izz=i)


def _joint(robot: ET.Element, name: str, kind: str, parent: str, child: str, *, xyz: str = "0 0 0",
           axis: str = "", limit: dict[str, str] | None = None) -> None:
    joint = _sub(robot, "joint", name=name, type=kind)
    _sub(joint, "parent", link=parent)
    _sub(joint, "child", link=child)
    _sub(joint, "origin", xyz=xyz, rpy="0 0 0")
    if axis:
        _sub(joint, "axis", xyz=axis)
    if limit is not None:
        _sub(joint, "limit", **limit)


def crane_urdf(geo: CraneGeometry) -> str:
    """The URDF text of the crane."""
    p = geo.crane
    robot = ET.Element("robot", name="gantry_crane")
    robot.append(ET.Comment(
        f" generated by ftsm_crane_control.tools.urdf: l={_num(p.l)} m, mp={_num(p.mp)} kg, mc={_num(p.mc)} kg, "
        f"track [{_num(geo.track_min)}, {_num(geo.track_max)}] m "))
    h = geo.rail_height
    lo, hi = geo.track_min - RAIL_OVERHANG, geo.track_max + RAIL_OVERHANG
    _link(robot, "world")
    _link(robot, "rail", shape=("box", {"size": _xyz(hi - lo, 0.04, 0.04)}), at=_xyz((lo + hi) / 2, 0, 0.04),
          rgba="0.6 0.6 0.6 1")
    _joint(robot, "rail_mount", "fixed", "world", "rail", xyz=_xyz(0, 0, h))
    cx, cy, cz = CART_SIZE
    _link(robot, "cart", shape=("box", {"size": _xyz(cx, cy, cz)}), at=_xyz(0, 0, 0), rgba="0.1 0.3 0.8 1",
          mass=p.mc, inertia=p.mc * (cx**2 + cz**2) / 12)
    _joint(robot, geo.cart_joint, "prismatic", "rail", "cart", axis="1 0 0", limit={
        "lower": _num(geo.track_min), "upper": _num(geo.track_max),
        "effort": _num(geo.max_force), "velocity": _num(geo.max_speed)})
    _link(robot, "rope", shape=("cylinder", {"radius": "0.005", "length": _num(p.l)}), at=_xyz(0, 0, -p.l / 2),
          rgba="0.1 0.1 0.1 1")
    # Payload at (l sin theta, -l cos theta) from the pivot: a rotation by theta about -y.
    # Passive joint (no effort); speed: the rate at the bottom after a release from horizontal.
    _joint(robot, geo.swing_joint, "revolute", "cart", "rope", axis="0 -1 0", limit={
        "lower": _num(-SWING_LIMIT), "upper": _num(SWING_LIMIT), "effort": "0",
        "velocity": _num(math.sqrt(2 * p.g / p.l))})
    _link(robot, "payload", shape=("sphere", {"radius": _num(PAYLOAD_RADIUS)}), rgba="0.9 0.5 0.1 1",
          mass=p.mp, inertia=0.4 * p.mp * PAYLOAD_RADIUS**2)
    _joint(robot, "payload_mount", "fixed", "rope", "payload", xyz=_xyz(0, 0, -p.l))
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def urdf_from_files(sim_params: str | Path, controller_params: str | Path | None = None) -> str:
    """The URDF of the crane in a crane_sim parameter file, with the track limits of a controller file.

    The rope, masses, amplifier range and joint names come from the simulator's file (the plant,
    which may differ from the controller's model); track_min/track_max from the controller's file,
    or the controller's defaults where it has none.
    """
    sim = load_ros_params(sim_params, "crane_sim")
    crane, plant = plant_from_params({k: v for k, v in sim.items() if k.startswith(CRANE_PREFIX) or
                                      k.startswith("plant.")})
    track = _default_track()
    if controller_params is not None:
        ctrl = load_ros_params(controller_params, "ftsm_controller")
        track = (float(ctrl.get("track_min", track[0])), float(ctrl.get("track_max", track[1])))
    return crane_urdf(CraneGeometry(crane, *track, u_max=plant.u_sat,
                                    cart_joint=str(sim.get("cart_joint", CART_JOINT)),
                                    swing_joint=str(sim.get("swing_joint", SWING_JOINT))))


def urdf_from_controller_file(controller_params: str | Path) -> str:
    """The URDF of the crane a controller file models (the real crane on the bridge: no simulator file).

    Rope and masses from its `model.*`, track limits, u_max and joint names from the same file.
    """
    ctrl = load_ros_params(controller_params, "ftsm_controller")
    crane = CraneParams.from_mapping(ctrl, prefix=MODEL_PREFIX)
    track = _default_track()
    return crane_urdf(CraneGeometry(
        crane, float(ctrl.get("track_min", track[0])), float(ctrl.get("track_max", track[1])),
        u_max=float(ctrl.get("u_max", CraneGeometry.u_max)), cart_joint=str(ctrl.get("cart_joint", CART_JOINT)),
        swing_joint=str(ctrl.get("swing_joint", SWING_JOINT))))


def _default_track() -> tuple[float, float]:
    # The controller node's defaults; its settings module imports rclpy, so only when needed.
    from ftsm_crane_control.nodes.ros_params import ControllerNodeSettings

    return ControllerNodeSettings.track_min, ControllerNodeSettings.track_max


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not 1 <= len(args) <= 2:
        print("usage: python -m ftsm_crane_control.tools.urdf SIM_YAML [CONTROLLER_YAML] > crane.urdf", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(urdf_from_files(*args))
    except ValueError as exc:
        print(f"ftsm_crane_control.tools.urdf: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
