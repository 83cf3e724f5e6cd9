"""The simulated crane: the controller's model plus what a real crane adds.

State: x [m], theta [rad], x_dot [m/s], theta_dot [rad/s] (conventions in
ftsm_crane_control.core.model) and z [m], the LuGre bristle deflection of the cart friction.

Input chain, in order: commanded voltage u [V] -> DAC quantisation -> saturation at +-u_sat
-> deadband/backlash D(u) (paper eq. 36) -> motor force a D(u) - c x_dot.
Other cart forces: LuGre friction (eq. 2 with Stribeck curve), a disturbance pulse.
The payload may see a horizontal disturbance pulse and pivot damping.

The arithmetic is ftsm_crane_sim.core.kernel (compiled, shared with the simulator and the batch).
Integration: fixed-step RK4 over each control period with the input held (zero-order hold),
`substeps` RK4 steps per period. The bristle state z is stiff (time constant g(v)/(sigma0 |v|),
tens of microseconds); it is advanced by its exact solution for the velocity frozen over a
substep and its force held over that substep, which is stable for any step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.errors import SimError

__all__ = ["PlantOptions", "Plant", "PlantState", "pack_plant"]


@dataclass(frozen=True)
class PlantOptions:
    """Non-ideal effects of the simulated crane; each one off by default (the paper's simulation)."""

    friction: bool = False  # LuGre cart friction
    friction_fc: float = 0.4  # Coulomb level [N]
    friction_fs: float = 0.5  # stiction level [N]
    friction_vs: float = 0.01  # Stribeck velocity [m/s]
    friction_sigma0: float = 1.0e4  # bristle stiffness [N/m]
    friction_sigma1: float = 100.0  # bristle damping [N s/m]
    friction_sigma2: float = 0.0  # viscous friction beyond back-EMF [N s/m]
    deadband: float = 0.0  # Delta of eq. 36 [V]; 0 = off
    deadband_gain_pos: float = 1.0  # gamma1 of eq. 36
    deadband_gain_neg: float = 1.0  # gamma2 of eq. 36
    u_sat: float = 10.0  # amplifier / DAC range [V]
    dac_bits: int = 0  # DAC resolution over [-u_sat, u_sat]; 0 = ideal (AD5726: 12)
    back_emf: bool = True  # False removes the -c x_dot term (for energy checks)
    swing_damping: float = 0.0  # pivot viscous damping [N m s/rad]
    cart_disturbance: float = 0.0  # cart force pulse [N]
    payload_disturbance: float = 0.0  # horizontal force pulse on the payload [N]
    disturbance_start: float = 1.0  # [s]
    disturbance_duration: float = 0.0  # [s]; 0 = off

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SimError(f"plant option {f.name} must be a finite number, got {v!r}")
        for name in ("friction_fc", "friction_vs", "friction_sigma0", "u_sat"):
            if getattr(self, name) <= 0.0:
                raise SimError(f"plant option {name} must be > 0, got {getattr(self, name)}")
        for name in ("friction_fs", "friction_sigma1", "friction_sigma2", "deadband", "swing_damping",
                     "disturbance_duration", "deadband_gain_pos", "deadband_gain_neg"):
            if getattr(self, name) < 0.0:
                raise SimError(f"plant option {name} must be >= 0, got {getattr(self, name)}")
        if self.friction_fs < self.friction_fc:
            raise SimError(
                f"friction_fs ({self.friction_fs} N) must be >= friction_fc ({self.friction_fc} N)"
            )
        if not (float(self.dac_bits).is_integer() and 0 <= self.dac_bits <= 24):
            raise SimError(f"dac_bits must be an integer in 0..24 (0 = ideal), got {self.dac_bits}")
        object.__setattr__(self, "dac_bits", int(self.dac_bits))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> PlantOptions:
        names = {f.name for f in fields(cls)}
        return cls(**{n: values[n] for n in names if n in values})

    def replace(self, **changes: Any) -> PlantOptions:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise SimError(f"unknown plant option(s) {sorted(unknown)}")
        return PlantOptions(**{**self.__dict__, **changes})


@dataclass(slots=True)
class PlantState:
    x: float = 0.0
    theta: float = 0.0
    x_dot: float = 0.0
    theta_dot: float = 0.0
    z: float = 0.0  # LuGre bristle deflection [m]


def pack_plant(crane: CraneParams, options: PlantOptions, dt: float, substeps: int) -> npt.NDArray[np.float64]:
    """The plant's constants as the compiled kernel takes them (kernel.P_* indices)."""
    o = options
    P = np.zeros(kernel.PLANT_SIZE)
    P[kernel.P_MP], P[kernel.P_MC], P[kernel.P_L], P[kernel.P_G] = crane.mp, crane.mc, crane.l, crane.g
    P[kernel.P_A] = crane.a
    P[kernel.P_C] = crane.c if o.back_emf else 0.0
    P[kernel.P_BTH] = o.swing_damping
    P[kernel.P_USAT] = o.u_sat
    P[kernel.P_DAC_BITS] = o.dac_bits
    P[kernel.P_DB], P[kernel.P_DB_POS], P[kernel.P_DB_NEG] = o.deadband, o.deadband_gain_pos, o.deadband_gain_neg
    P[kernel.P_FRICTION] = 1.0 if o.friction else 0.0
    P[kernel.P_FC], P[kernel.P_FS], P[kernel.P_VS] = o.friction_fc, o.friction_fs, o.friction_vs
    P[kernel.P_SIGMA0], P[kernel.P_SIGMA1], P[kernel.P_SIGMA2] = o.friction_sigma0, o.friction_sigma1, o.friction_sigma2
    P[kernel.P_DIST_ON] = 1.0 if o.disturbance_duration > 0.0 else 0.0
    P[kernel.P_DIST_START] = o.disturbance_start
    P[kernel.P_DIST_END] = o.disturbance_start + o.disturbance_duration
    P[kernel.P_DIST_CART], P[kernel.P_DIST_PAY] = o.cart_disturbance, o.payload_disturbance
    P[kernel.P_DT], P[kernel.P_SUBSTEPS] = dt, substeps
    return P


class Plant:
    """Crane integrated one control period at a time (kernel.plant_step)."""

    def __init__(
        self,
        crane: CraneParams | None = None,
        options: PlantOptions | None = None,
        *,
        dt: float = 1e-3,
        substeps: int = 1,
        state: PlantState | None = None,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise SimError(f"plant step dt must be > 0 s, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise SimError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.crane = crane = crane if crane is not None else CraneParams()
        self.options = options = options if options is not None else PlantOptions()
        self.dt = dt
        self.substeps = substeps
        self.packed = pack_plant(crane, options, dt, substeps)
        self._X = np.zeros(kernel.STATE_SIZE)  # x, theta, x_dot, theta_dot, z, t
        self.state = state if state is not None else PlantState()
        self.applied_voltage = 0.0  # voltage reaching the motor after DAC, saturation, deadband [V]

    @property
    def state(self) -> PlantState:
        X = self._X
        return PlantState(float(X[0]), float(X[1]), float(X[2]), float(X[3]), float(X[4]))

    @state.setter
    def state(self, st: PlantState) -> None:
        self._X[:5] = (st.x, st.theta, st.x_dot, st.theta_dot, st.z)

    @property
    def t(self) -> float:
        """The plant's clock: accumulated substeps [s]."""
        return float(self._X[kernel.X_T])

    @t.setter
    def t(self, value: float) -> None:
        self._X[kernel.X_T] = value

    @property
    def raw_state(self) -> npt.NDArray[np.float64]:
        """The kernel's state array (x, theta, x_dot, theta_dot, z, t), shared, not a copy."""
        return self._X

    def reset(self, state: PlantState | None = None, t: float = 0.0) -> None:
        self.state = state if state is not None else PlantState()
        self.t = t
        self.applied_voltage = 0.0

    def motor_voltage(self, u: float) -> float:
        """The voltage the motor really sees for a command u [V]; non-finite commands give 0 V."""
        return float(kernel.motor_voltage(self.packed, float(u)))

    def step(self, u: float) -> PlantState:
        """Advance one control period with command u held constant; returns the new state."""
        self.applied_voltage = kernel.plant_step(self.packed, self._X, float(u))
        return self.state

    def energy(self) -> float:
        """Mechanical energy [J], zero with the payload hanging at rest (for invariance checks)."""
        p = self.crane
        st = self.state
        kin = 0.5 * (p.mc + p.mp) * st.x_dot**2 + p.mp * p.l * math.cos(st.theta) * st.x_dot * st.theta_dot
        kin += 0.5 * p.mp * p.l**2 * st.theta_dot**2
        return kin + p.mp * p.g * p.l * (1.0 - math.cos(st.theta))
