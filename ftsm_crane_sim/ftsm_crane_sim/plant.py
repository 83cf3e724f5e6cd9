"""The simulated crane: the controller's model plus what a real crane adds.

State: x [m], theta [rad], x_dot [m/s], theta_dot [rad/s] (conventions in
ftsm_crane_control.model) and z [m], the LuGre bristle deflection of the cart friction.

Input chain, in order: commanded voltage u [V] -> DAC quantisation -> saturation at +-u_sat
-> deadband/backlash D(u) (paper eq. 36) -> motor force a D(u) - c x_dot.
Other cart forces: LuGre friction (eq. 2 with Stribeck curve), a disturbance pulse.
The payload may see a horizontal disturbance pulse and pivot damping.

Integration: fixed-step RK4 over each control period with the input held (zero-order hold),
`substeps` RK4 steps per period. The bristle state z is stiff (time constant g(v)/(sigma0 |v|),
tens of microseconds); it is advanced by its exact solution for the velocity frozen over a
substep and its force held over that substep, which is stable for any step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from ftsm_crane_control.model import CraneParams
from ftsm_crane_sim.errors import SimError

__all__ = ["PlantOptions", "Plant", "PlantState"]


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


class Plant:
    """Crane integrated one control period at a time."""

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
        self.state = state if state is not None else PlantState()
        self.t = 0.0
        self.applied_voltage = 0.0  # voltage reaching the motor after DAC, saturation, deadband [V]
        self._acc = self._make_accelerations()
        self._a = crane.a
        self._ideal_input = not options.dac_bits and options.deadband <= 0.0
        self._disturbed = options.disturbance_duration > 0.0

    def _make_accelerations(self) -> Callable[[float, float, float, float, float], tuple[float, float]]:
        """(x'', theta'') for a held cart force and payload force: the model's equations with the
        back-EMF and pivot damping added, constants bound once (this is the simulator's hot path)."""
        p, o = self.crane, self.options
        mp, mc, l, g = p.mp, p.mc, p.l, p.g
        c = p.c if o.back_emf else 0.0
        bth = o.swing_damping
        mpl, mpl2, mpgl, mt = mp * l, mp * l * l, mp * g * l, mc + mp
        sin, cos = math.sin, math.cos

        def acc(th: float, xd: float, thd: float, force: float, f_pay: float) -> tuple[float, float]:
            s = sin(th)
            co = cos(th)
            D = mpl2 * (mc + mp * s * s)
            r1 = force - c * xd + mpl * s * thd * thd
            r2 = f_pay * l * co - bth * thd - mpgl * s
            return (mpl2 * r1 - mpl * co * r2) / D, (-mpl * co * r1 + mt * r2) / D

        return acc

    def reset(self, state: PlantState | None = None, t: float = 0.0) -> None:
        self.state = state if state is not None else PlantState()
        self.t = t
        self.applied_voltage = 0.0

    def motor_voltage(self, u: float) -> float:
        """The voltage the motor really sees for a command u [V]; non-finite commands give 0 V."""
        o = self.options
        if not math.isfinite(u):
            return 0.0
        if self._ideal_input:
            return u_sat if u > (u_sat := o.u_sat) else (-u_sat if u < -u_sat else u)
        if o.dac_bits:
            lsb = 2.0 * o.u_sat / (1 << o.dac_bits)
            code = round(u / lsb)
            half = 1 << (o.dac_bits - 1)
            u = max(-half, min(half - 1, code)) * lsb
        u = max(-o.u_sat, min(o.u_sat, u))
        if o.deadband > 0.0:
            if u >= o.deadband:
                u = o.deadband_gain_pos * u
            elif u <= -o.deadband:
                u = o.deadband_gain_neg * u
            else:
                u = 0.0
        return u

    def step(self, u: float) -> PlantState:
        """Advance one control period with command u held constant; returns the new state."""
        o = self.options
        v_motor = self.motor_voltage(u)
        self.applied_voltage = v_motor
        f_motor = self._a * v_motor
        friction = o.friction
        h = self.dt / self.substeps
        st = self.state
        x, th, xd, thd, z = st.x, st.theta, st.x_dot, st.theta_dot, st.z
        t = self.t
        acc = self._acc
        for _ in range(self.substeps):
            f_ext = f_motor
            f_pay = 0.0
            if self._disturbed and o.disturbance_start <= t < o.disturbance_start + o.disturbance_duration:
                f_ext += o.cart_disturbance
                f_pay = o.payload_disturbance
            if friction:
                z, f_fric = self._lugre(z, xd, h)
                f_ext -= f_fric
            f_ext += f_pay  # a horizontal payload force also acts on the x coordinate
            # RK4 on (x, th, xd, thd) with f_ext held; back-EMF and pivot damping depend on the state.
            a1, b1 = acc(th, xd, thd, f_ext, f_pay)
            xd2, thd2 = xd + 0.5 * h * a1, thd + 0.5 * h * b1
            a2, b2 = acc(th + 0.5 * h * thd, xd2, thd2, f_ext, f_pay)
            xd3, thd3 = xd + 0.5 * h * a2, thd + 0.5 * h * b2
            a3, b3 = acc(th + 0.5 * h * thd2, xd3, thd3, f_ext, f_pay)
            xd4, thd4 = xd + h * a3, thd + h * b3
            a4, b4 = acc(th + h * thd3, xd4, thd4, f_ext, f_pay)
            k = h / 6.0
            x += k * (xd + 2.0 * xd2 + 2.0 * xd3 + xd4)
            th += k * (thd + 2.0 * thd2 + 2.0 * thd3 + thd4)
            xd += k * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            thd += k * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            t += h
        self.t = t
        self.state = PlantState(x, th, xd, thd, z)
        return self.state

    def _lugre(self, z: float, v: float, h: float) -> tuple[float, float]:
        """Exact bristle update over h at frozen velocity v; returns (z_new, mean friction force [N])."""
        o = self.options
        gv = o.friction_fc + (o.friction_fs - o.friction_fc) * math.exp(-((v / o.friction_vs) ** 2))
        lam = o.friction_sigma0 * abs(v) / gv  # z' = v - lam z
        if lam * h > 1e-12:
            z_ss = v / lam
            z_new = z_ss + (z - z_ss) * math.exp(-lam * h)
        else:
            z_new = z + v * h
        z_dot = (z_new - z) / h
        return z_new, o.friction_sigma0 * 0.5 * (z + z_new) + o.friction_sigma1 * z_dot + o.friction_sigma2 * v

    def energy(self) -> float:
        """Mechanical energy [J], zero with the payload hanging at rest (for invariance checks)."""
        p = self.crane
        st = self.state
        kin = 0.5 * (p.mc + p.mp) * st.x_dot**2 + p.mp * p.l * math.cos(st.theta) * st.x_dot * st.theta_dot
        kin += 0.5 * p.mp * p.l**2 * st.theta_dot**2
        return kin + p.mp * p.g * p.l * (1.0 - math.cos(st.theta))
