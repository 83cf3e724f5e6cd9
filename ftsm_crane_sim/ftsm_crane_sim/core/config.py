"""The simulator's parameters (`crane_sim`, and the virtual MCU's file): settings and schema.

Layout (flattened): `crane.<name>` plant crane constants (defaults: the controller's model),
`plant.<option>` non-ideal effects, `sensors.*` the potentiometer/ADC model, and the node's own
settings (`dt`, `substeps`, `initial.x`, ...). `SIM_SCHEMA` defines them once: the node declares
from it, the command-line tool and the virtual MCU parse files and `--set` with it. The checks of
the sample period, the substeps and the initial state are written here once, for every reader.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.config import CRANE_TABLE
from ftsm_crane_control.core.interface import CART_JOINT, CONTROL_PERIOD, SWING_JOINT
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.schema import (
    NODE_COMMON_TABLE,
    ParamSpec,
    Range,
    Reliability,
    Schema,
    check_joint_names,
    check_node_common,
    labelled,
    specs_from_dataclass,
)
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.errors import SimError

__all__ = [
    "CRANE_PREFIX",
    "PLANT_PREFIX",
    "SENSOR_PREFIX",
    "PLANT_OPTION_NAMES",
    "SENSOR_SPECS",
    "SENSOR_NAMES",
    "check_period",
    "check_substeps",
    "check_initial",
    "plant_from_params",
    "sensors_from_params",
    "SimMode",
    "SimNodeSettings",
    "SimConfig",
    "SIM_SPECS",
    "SIM_SCHEMA",
    "build_sim",
]

CRANE_PREFIX = "crane."
PLANT_PREFIX = "plant."
SENSOR_PREFIX = "sensors."
PLANT_OPTION_NAMES = tuple(f.name for f in fields(PlantOptions))


def check_period(dt: Any) -> None:
    """A sample period [s] the stamps k * dt represent exactly: in [1e-6, 0.1], whole nanoseconds."""
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and 1e-6 <= dt <= 0.1):
        raise SimError(f"dt must be in [1e-6, 0.1] s, got {dt!r}")
    if abs(dt * 1e9 - round(dt * 1e9)) > 1e-3:
        raise SimError(f"dt must be a whole number of nanoseconds (stamps are k * dt exactly), got {dt!r} s")


def check_substeps(substeps: Any) -> None:
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 1000:
        raise SimError(f"substeps must be an integer in 1..1000 (RK4 steps per period), got {substeps!r}")


def check_initial(x0: Any, theta0: Any) -> None:
    """The initial cart position [m] and swing [rad]: finite, the swing within (-pi/2, pi/2)."""
    for name, v in (("initial.x", x0), ("initial.theta", theta0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SimError(f"{name} must be a finite number, got {v!r}")
    if abs(theta0) >= math.pi / 2:
        raise SimError(f"initial.theta must be within (-pi/2, pi/2) rad, got {theta0}")


_S = SensorOptions()
SENSOR_SPECS = (  # the flat sensors.* parameters of SensorOptions (two potentiometers, one ADC)
    ParamSpec("sensors.enabled", _S.enabled, "potentiometers + ADC (eq. 41); false = exact positions"),
    ParamSpec("sensors.adc_bits", _S.cart.bits, "ADC resolution [bits]", 1, 24),
    ParamSpec("sensors.cart_gain", _S.cart.gain, "zeta1 of the cart pot [counts/m]", -1e9, 1e9),
    ParamSpec("sensors.cart_offset", _S.cart.offset, "zeta2 of the cart pot [counts]", -1e9, 1e9),
    ParamSpec("sensors.swing_gain", _S.swing.gain, "zeta1 of the swing pot [counts/rad]", -1e9, 1e9),
    ParamSpec("sensors.swing_offset", _S.swing.offset, "zeta2 of the swing pot [counts]", -1e9, 1e9),
    ParamSpec("sensors.noise_counts", _S.noise_counts, "ADC noise standard deviation [counts]", 0.0, 1e6),
)
SENSOR_NAMES = tuple(s.name[len(SENSOR_PREFIX):] for s in SENSOR_SPECS)


def plant_from_params(params: Mapping[str, Any]) -> tuple[CraneParams, PlantOptions]:
    """Plant crane and options from the `crane.*` and `plant.*` values (other keys ignored)."""
    crane = CraneParams.from_mapping(params, prefix=CRANE_PREFIX)
    opts = {k[len(PLANT_PREFIX):]: v for k, v in params.items() if k.startswith(PLANT_PREFIX)}
    unknown = set(opts) - set(PLANT_OPTION_NAMES)
    if unknown:
        raise SimError(f"unknown plant option(s) {sorted(unknown)}; known: {list(PLANT_OPTION_NAMES)}")
    return crane, PlantOptions.from_mapping(opts)


def sensors_from_params(params: Mapping[str, Any]) -> SensorOptions:
    """The sensor model from the `sensors.*` values (missing ones: SENSOR_SPECS defaults)."""
    v = {s.name[len(SENSOR_PREFIX):]: params.get(s.name, s.default) for s in SENSOR_SPECS}
    return SensorOptions(
        enabled=v["enabled"],
        cart=Potentiometer(v["cart_gain"], v["cart_offset"], v["adc_bits"]),
        swing=Potentiometer(v["swing_gain"], v["swing_offset"], v["adc_bits"]),
        noise_counts=v["noise_counts"],
    )


class SimMode(enum.Enum):
    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


@dataclass(frozen=True)
class SimNodeSettings:
    """How the node plays the crane (units in the comments)."""

    dt: float = 0.001  # integration step [s]
    substeps: int = 1  # RK4 steps per dt
    control_period: float = CONTROL_PERIOD  # joint_states period = control period [s], a multiple of dt; 0 = dt
    initial_x: float = 0.0  # initial cart position [m] (parameter initial.x)
    initial_theta: float = 0.0  # initial swing [rad] (parameter initial.theta)
    seed: int = 0  # sensor-noise seed
    cart_joint: str = CART_JOINT
    swing_joint: str = SWING_JOINT
    mode: SimMode = SimMode.REALTIME
    lockstep_timeout: float = 0.5  # wait for the answering command before using the last one [s]
    duration: float = 0.0  # stop after this sim time [s]; 0 = run until stopped
    wait_for_subscribers: int = 1  # joint_states subscribers to wait for before the clock starts
    start_delay: float = 0.25  # wall time between the match and the first sample [s]
    start_paused: bool = False
    publish_clock: bool = True
    qos_reliability: Reliability = Reliability.RELIABLE
    qos_depth: int = 1
    diagnostics_period: float = 1.0  # [s]
    trace_file: str = ""  # CSV of every step (TRACE_COLUMNS), written when the node stops; "" = none

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", as_enum(SimMode, self.mode, "mode"))
        check_node_common(self)
        check_period(self.dt)
        if not (math.isfinite(self.control_period) and 0.0 <= self.control_period <= 1.0):
            raise SimError(f"control_period must be in [0, 1] s (0 = dt), got {self.control_period!r}")
        if self.control_period and (self.control_period < self.dt * (1 - 1e-9) or abs(
                self.control_period / self.dt - round(self.control_period / self.dt)) > 1e-6):
            raise SimError(f"control_period {self.control_period!r} s must be a whole multiple of the "
                           f"integration step dt {self.dt!r} s")
        check_substeps(self.substeps)
        check_initial(self.initial_x, self.initial_theta)
        if not (math.isfinite(self.lockstep_timeout) and self.lockstep_timeout > 0.0):
            raise SimError(f"lockstep_timeout must be > 0 s, got {self.lockstep_timeout!r}")
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            raise SimError(f"duration must be >= 0 s (0 = run until stopped), got {self.duration!r}")
        if not (math.isfinite(self.start_delay) and 0.0 <= self.start_delay <= 60.0):
            raise SimError(f"start_delay must be in [0, 60] s, got {self.start_delay!r}")
        if self.wait_for_subscribers < 0:
            raise SimError(f"wait_for_subscribers must be >= 0, got {self.wait_for_subscribers}")
        check_joint_names(self.cart_joint, self.swing_joint)

    @property
    def period(self) -> float:
        """Control period = joint_states period [s]."""
        return self.control_period or self.dt

    @property
    def steps_per_sample(self) -> int:
        """Integration steps dt per control period."""
        return int(round(self.period / self.dt))

    @property
    def steps(self) -> int:
        """Samples of a run with a duration (0 = unlimited)."""
        return int(round(self.duration / self.period))


@dataclass(frozen=True)
class SimConfig:
    crane: CraneParams
    plant: PlantOptions
    sensors: SensorOptions
    settings: SimNodeSettings


_RENAME = {"initial_x": "initial.x", "initial_theta": "initial.theta"}

_CRANE_TABLE = labelled(CRANE_TABLE, "plant: ")
_PLANT_TABLE: dict[str, Range | str] = {
    "friction": "LuGre cart friction (paper eq. 2)",
    "friction_fc": (0.0, 1000.0, "Coulomb friction [N]"),
    "friction_fs": (0.0, 1000.0, "stiction [N], >= friction_fc"),
    "friction_vs": (0.0, 10.0, "Stribeck velocity [m/s]"),
    "friction_sigma0": (0.0, 1e9, "bristle stiffness [N/m]"),
    "friction_sigma1": (0.0, 1e6, "bristle damping [N s/m]"),
    "friction_sigma2": (0.0, 1e6, "viscous friction beyond back-EMF [N s/m]"),
    "deadband": (0.0, 100.0, "input deadband Delta of eq. 36 [V]; 0 = off"),
    "deadband_gain_pos": (0.0, 100.0, "gamma1 of eq. 36"),
    "deadband_gain_neg": (0.0, 100.0, "gamma2 of eq. 36"),
    "u_sat": (0.0, 1000.0, "amplifier / DAC range [V]"),
    "dac_bits": (0, 24, "DAC resolution over [-u_sat, u_sat]; 0 = ideal (AD5726: 12)"),
    "back_emf": "motor back-EMF damping (false only for energy checks)",
    "swing_damping": (0.0, 1000.0, "pivot viscous damping [N m s/rad]"),
    "cart_disturbance": (-1e4, 1e4, "cart force pulse [N]"),
    "payload_disturbance": (-1e4, 1e4, "horizontal force pulse on the payload [N]"),
    "disturbance_start": (0.0, 1e6, "start of the disturbance pulse [s]"),
    "disturbance_duration": (0.0, 1e6, "length of the disturbance pulse [s]; 0 = off"),
}
_NODE_TABLE: dict[str, Range | str] = {
    "dt": (1e-6, 0.1, "integration step [s]"),
    "substeps": (1, 1000, "RK4 steps per dt"),
    "control_period": (0.0, 1.0, "joint_states period = control period [s], a whole multiple of dt; 0 = dt"),
    "initial_x": (-1000.0, 1000.0, "initial cart position [m]"),
    "initial_theta": (-1.57, 1.57, "initial swing [rad]"),
    "seed": (0, 2**31 - 1, "sensor-noise seed"),
    "cart_joint": "JointState name of the cart",
    "swing_joint": "JointState name of the swing",
    "mode": "realtime (wall clock at dt) or lockstep (one step per command)",
    "lockstep_timeout": (0.0, 60.0, "lockstep: wait this long for the command, then reuse the last one [s]"),
    "duration": (0.0, 1e6, "stop by itself after this sim time [s]; 0 = run until stopped"),
    "wait_for_subscribers": (0, 1000, "joint_states subscribers to wait for before the clock starts"),
    "start_delay": (0.0, 60.0, "wall time from the subscribers' match to the first sample, for the readers' "
                               "side of discovery to finish [s]"),
    "start_paused": "start paused (resume with ~/pause false)",
    "publish_clock": "publish the sim time on clock (relative: /clock at the root, <namespace>/clock in a namespace)",
    **NODE_COMMON_TABLE,
    "trace_file": "CSV of every step (t, true state, applied command, measurements), written at exit; '' = none",
}
_NODE_LIVE = ("lockstep_timeout", "duration")  # node settings that may change at run time

SIM_SPECS: tuple[ParamSpec, ...] = (
    specs_from_dataclass(CraneParams, _CRANE_TABLE, prefix=CRANE_PREFIX)
    + specs_from_dataclass(PlantOptions, _PLANT_TABLE, prefix=PLANT_PREFIX)
    + SENSOR_SPECS
    + tuple(
        ParamSpec(_RENAME.get(s.name, s.name), s.default, s.description, s.lo, s.hi, s.choices,
                  s.name not in _NODE_LIVE)
        for s in specs_from_dataclass(SimNodeSettings, _NODE_TABLE)
    )
)


def build_sim(values: Mapping[str, Any]) -> SimConfig:
    """The validated simulator configuration from checked flat values (SimError names the problem)."""
    crane, plant = plant_from_params(values)
    sensors = sensors_from_params(values)
    names = {f.name for f in fields(SimNodeSettings)}
    settings = SimNodeSettings(**{n: values[_RENAME.get(n, n)] for n in names if _RENAME.get(n, n) in values})
    return SimConfig(crane, plant, sensors, settings)


SIM_SCHEMA: Schema[SimConfig] = Schema("crane_sim", SIM_SPECS, build_sim)
