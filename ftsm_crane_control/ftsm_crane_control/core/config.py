"""The controller's parameters: its node settings and its schema, read without ROS.

`CONTROLLER_SCHEMA` is the one definition of the `ftsm_controller` parameters (names, types,
ranges, descriptions, from the dataclasses Gains, CraneParams, ControllerConfig and
ControllerNodeSettings); the node declares from it and the command-line tool parses files with
it. Nested keys flatten with dots, exactly as rclpy names them (`model: {l: 1.0}` -> `model.l`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.interface import CART_JOINT, CONTROL_PERIOD, SWING_JOINT
from ftsm_crane_control.core.law import ControllerConfig, Gains
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.core.schema import (
    NODE_COMMON_TABLE,
    ParamSpec,
    Range,
    Reliability,
    Schema,
    check_joint_names,
    check_node_common,
    file_sections,
    flatten,
    labelled,
    section_for,
    specs_from_dataclass,
)
from ftsm_crane_control.errors import ControlError

__all__ = [
    "flatten",
    "load_ros_params",
    "controller_config_from_params",
    "controller_params_to_yaml",
    "ControllerNodeSettings",
    "CONTROLLER_SPECS",
    "CONTROLLER_SCHEMA",
    "CRANE_TABLE",
    "build_controller",
    "LIMIT_NAMES",
    "MODEL_PREFIX",
]

MODEL_PREFIX = "model."
LIMIT_NAMES = ("u_max", "theta_max", "singularity_margin", "e_floor")


def load_ros_params(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of one node from a ROS 2 parameter file, unchecked (`Schema.read_file` checks).

    With node_name None the file must hold exactly one section.
    """
    if node_name is None:
        sections = file_sections(path)
        if len(sections) != 1:
            raise ControlError(f"parameter file {path} holds several nodes {[k for k, _ in sections]}; name one")
        return sections[0][1]
    return section_for(path, node_name)


def _config_from_checked(params: Mapping[str, Any]) -> ControllerConfig:
    gains = Gains.from_mapping(params)
    model = CraneParams.from_mapping(params, prefix=MODEL_PREFIX)
    limits = {n: float(params[n]) for n in LIMIT_NAMES if n in params}
    return ControllerConfig(gains=gains, model=model, **limits)


def controller_config_from_params(params: Mapping[str, Any]) -> ControllerConfig:
    """The validated control-law configuration from flat `ftsm_controller` parameters, checked
    by the schema (unknown names, types, ranges) as the node checks them; ControlError if not."""
    return CONTROLLER_SCHEMA.load(params)[0]


def controller_params_to_yaml(cfg: ControllerConfig, node_name: str = "ftsm_controller") -> str:
    """A parameter file that reproduces `cfg` (used by tuning to write its result)."""
    g = cfg.gains
    params: dict[str, Any] = {}
    for name, value in g.__dict__.items():
        params[name] = value.value if hasattr(value, "value") else value
    params["model"] = dict(cfg.model.__dict__)
    for name in LIMIT_NAMES:
        params[name] = getattr(cfg, name)
    for key, value in list(params.items()):
        if isinstance(value, float) and not math.isfinite(value):
            raise ControlError(f"cannot write non-finite parameter {key}={value}")
    return yaml.safe_dump({node_name: {"ros__parameters": params}}, sort_keys=False)


@dataclass(frozen=True)
class ControllerNodeSettings:
    """What the controller node needs besides the control law (units in the comments)."""

    enabled: bool = False  # start enabled; at run time use the ~/enable service
    cart_joint: str = CART_JOINT
    swing_joint: str = SWING_JOINT
    velocity_source: VelocitySource = VelocitySource.MEASURED
    velocity_cutoff_hz: float = 50.0  # low-pass of the estimated velocities [Hz]
    dt: float = CONTROL_PERIOD  # nominal sample period [s]: gaps above 1.5 dt count as late samples
    state_timeout: float = 0.05  # wall-clock time without a state before 0 V [s]
    track_min: float = -0.1  # soft track limits: outside them the output is 0 V [m]
    track_max: float = 2.1
    initial_target: float = math.nan  # move started at the first state [m]; NaN = hold position
    reference: ReferenceKind = ReferenceKind.STEP  # profile of the initial move
    trapezoid_t1: float = 1.5  # trapezoid ramp time [s] (Table 3), also for target/trapezoid
    trapezoid_t2: float = 3.5  # trapezoid deceleration start [s] (Table 3)
    qos_reliability: Reliability = Reliability.RELIABLE
    qos_depth: int = 1
    diagnostics_period: float = 1.0  # [s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_source", as_enum(VelocitySource, self.velocity_source, "velocity_source"))
        object.__setattr__(self, "reference", as_enum(ReferenceKind, self.reference, "reference"))
        check_node_common(self)
        check_joint_names(self.cart_joint, self.swing_joint)
        for name in ("velocity_cutoff_hz", "dt", "state_timeout", "trapezoid_t1", "trapezoid_t2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ControlError(f"{name} must be a positive number, got {v!r}")
        if self.velocity_cutoff_hz >= 0.5 / self.dt:
            raise ControlError(
                f"velocity_cutoff_hz={self.velocity_cutoff_hz} must be below the Nyquist frequency "
                f"1/(2 dt) = {0.5 / self.dt:g} Hz"
            )
        if self.state_timeout < self.dt:
            raise ControlError(
                f"state_timeout={self.state_timeout} s must be at least one sample period dt={self.dt} s")
        if not (math.isfinite(self.track_min) and math.isfinite(self.track_max) and self.track_min < self.track_max):
            raise ControlError(f"need finite track_min < track_max, got {self.track_min} and {self.track_max} m")
        if math.isinf(self.initial_target):
            raise ControlError("initial_target must be a position in m, or .nan to hold the first position")
        if math.isfinite(self.initial_target) and not self.track_min <= self.initial_target <= self.track_max:
            raise ControlError(
                f"initial_target={self.initial_target} m is outside the soft track limits "
                f"[{self.track_min}, {self.track_max}] m"
            )
        if self.trapezoid_t1 > self.trapezoid_t2:
            raise ControlError(f"trapezoid needs t1 <= t2, got t1={self.trapezoid_t1}, t2={self.trapezoid_t2}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> ControllerNodeSettings:
        return cls(**{f.name: values[f.name] for f in fields(cls) if f.name in values})


_GAINS_TABLE: dict[str, Range | str] = {
    "law": "control law: ftsm (eq. 13), tsm (eq. 37) or smc (eq. 38)",
    "alpha1": (0.0, 100.0, "linear term of s1 [1/s] (ftsm, smc)"),
    "alpha2": (0.0, 100.0, "linear term of s2 [1/s] (ftsm, smc)"),
    "beta1": (0.0, 100.0, "terminal term of s1 (ftsm, tsm)"),
    "beta2": (0.0, 100.0, "terminal term of s2 (ftsm, tsm)"),
    "q1": (1, 99, "numerator of the s1 exponent q1/p1, odd, q1 < p1 (ftsm, tsm)"),
    "p1": (1, 99, "denominator of the s1 exponent, odd"),
    "q2": (1, 99, "numerator of the s2 exponent q2/p2, odd, q2 < p2 (ftsm, tsm)"),
    "p2": (1, 99, "denominator of the s2 exponent, odd"),
    "k1": (0.0, 1000.0, "weight of s1 in S = k1 s1 + k2 s2; k1 != k2"),
    "k2": (0.0, 1000.0, "weight of s2 in S"),
    "eta": (0.0, 1000.0, "switching gain of eta sw(S)"),
    "K": (0.0, 1000.0, "proportional reaching gain of K S [1/s]"),
    "switching": "sw(S): sgn (the paper) or sat (S/phi, against chattering)",
    "phi": (0.0, 100.0, "boundary-layer width of sat(S/phi)"),
}
CRANE_TABLE: dict[str, Range | str] = {  # ranges and units of CraneParams, for every node that has one
    "mp": (0.0, 1000.0, "payload mass [kg]"),
    "mc": (0.0, 1000.0, "cart mass [kg]"),
    "l": (0.0, 100.0, "rope length [m]"),
    "g": (0.0, 100.0, "gravity [m/s^2]"),
    "kT": (0.0, 100.0, "motor torque constant [N m/A]"),
    "kb": (0.0, 100.0, "back-EMF constant [V s/rad]"),
    "Ra": (0.0, 10000.0, "armature resistance [ohm]"),
    "r": (0.0, 10.0, "pinion radius [m]"),
}


_MODEL_TABLE = labelled(CRANE_TABLE, "controller model: ")

_LIMITS_TABLE: dict[str, Range | str] = {
    "u_max": (0.0, 100.0, "output voltage limit |u| <= u_max [V]"),
    "theta_max": (0.0, 1.5707963, "swing range over which condition (14) must hold [rad]"),
    "singularity_margin": (0.0, 0.999, "min |k1 l - k2 cos(theta)| / (k1 l) accepted"),
    "e_floor": (0.0, 1.0, "floor of |e| inside |e|^(q/p-1) [m or rad]"),
}
_NODE_TABLE: dict[str, Range | str] = {
    "enabled": "start enabled (otherwise 0 V until ~/enable true)",
    "cart_joint": "JointState name of the cart [m, m/s]",
    "swing_joint": "JointState name of the swing [rad, rad/s]",
    "velocity_source": "measured (JointState velocities) or estimated (difference + low-pass of positions)",
    "velocity_cutoff_hz": (0.0, 100000.0, "low-pass cutoff of the estimated velocities [Hz]"),
    "dt": (0.0, 1.0, "nominal sample period [s]; stamp gaps above 1.5 dt count as late"),
    "state_timeout": (0.0, 10.0, "wall-clock time without a new state before 0 V is commanded [s]"),
    "track_min": (-1000.0, 1000.0, "soft track limit, lower end [m]; beyond it 0 V"),
    "track_max": (-1000.0, 1000.0, "soft track limit, upper end [m]; beyond it 0 V"),
    "initial_target": "cart target of a move started at the first state [m]; .nan = hold position",
    "reference": "profile of the initial move: step or trapezoid",
    "trapezoid_t1": (0.0, 1000.0, "trapezoid: end of acceleration after the move starts [s]"),
    "trapezoid_t2": (0.0, 1000.0, "trapezoid: start of deceleration after the move starts [s]"),
    **NODE_COMMON_TABLE,
}
_NODE_READ_ONLY = ("enabled", "cart_joint", "swing_joint", "initial_target", "reference", "qos_reliability",
                   "qos_depth", "diagnostics_period")

CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    specs_from_dataclass(Gains, _GAINS_TABLE)
    + specs_from_dataclass(CraneParams, _MODEL_TABLE, prefix=MODEL_PREFIX)
    + specs_from_dataclass(ControllerConfig, _LIMITS_TABLE, only=LIMIT_NAMES)
    + specs_from_dataclass(ControllerNodeSettings, _NODE_TABLE, read_only=_NODE_READ_ONLY)
)


def build_controller(values: Mapping[str, Any]) -> tuple[ControllerConfig, ControllerNodeSettings]:
    """The validated control-law configuration and node settings; ControlError names what is wrong."""
    return _config_from_checked(values), ControllerNodeSettings.from_mapping(values)


CONTROLLER_SCHEMA: Schema[tuple[ControllerConfig, ControllerNodeSettings]] = Schema(
    "ftsm_controller", CONTROLLER_SPECS, build_controller)


