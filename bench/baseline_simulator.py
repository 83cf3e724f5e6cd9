"""Today's (pre-kernel) pure-Python closed loop, kept verbatim as the benchmark baseline.

Copied from commit 2c46c33: model.terms_function, law.SlidingModeController.compute, plant.Plant.step,
estimation.VelocityEstimator, reference.StepReference/TrapezoidReference and simulator.simulate. Not
used by the project; bench_core.py times it in the same run as the compiled kernel.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Guard, Law, Switching
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.plant import PlantOptions, PlantState
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario


def terms_function(p: CraneParams) -> Callable[[float, float, float], tuple[float, float, float, float]]:
    """`crane_terms` with the constants of `p` bound once, for per-sample use in control loops."""
    mp, mc, l, g = p.mp, p.mc, p.l, p.g
    a, c = p.a, p.c
    mpl, mpl2, mt = mp * l, mp * l * l, mp + mc
    sin, cos = math.sin, math.cos

    def terms(theta: float, x_dot: float, theta_dot: float) -> tuple[float, float, float, float]:
        s = sin(theta)
        co = cos(theta)
        D = mpl2 * (mc + mp * s * s)
        f1 = (-mpl2 * c * x_dot + mp * mpl2 * s * (l * theta_dot * theta_dot + g * co)) / D
        f2 = (mpl * c * x_dot * co - mpl * s * (mt * g + mpl * co * theta_dot * theta_dot)) / D
        return f1, f2, mpl2 * a / D, -mpl * a * co / D

    return terms


class VelocityEstimator:
    """q' ~ (q(t) - q(t - Ts)) / Ts, filtered by a discrete first-order low-pass of cutoff fc."""

    def __init__(self, ts: float, cutoff_hz: float) -> None:
        if not (math.isfinite(ts) and ts > 0.0):
            raise ValueError(f"sample period must be > 0 s, got {ts!r}")
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"velocity filter cutoff must be > 0 Hz, got {cutoff_hz!r}")
        self.ts = ts
        self._tau = 1.0 / (2.0 * math.pi * cutoff_hz)  # filter time constant [s]
        self._last: float | None = None
        self._rate = 0.0

    def reset(self) -> None:
        self._last = None
        self._rate = 0.0

    def update(self, q: float, dt: float | None = None) -> float:
        """Feed one sample; dt overrides Ts when samples are irregular. Returns the filtered rate."""
        if not math.isfinite(q):
            return self._rate
        if self._last is None:
            self._last = q
            return 0.0
        h = self.ts if dt is None or not dt > 0.0 else dt
        raw = (q - self._last) / h
        self._last = q
        # Backward-Euler discretisation of tau y' + y = raw: stable for any cutoff and step.
        self._rate += h / (self._tau + h) * (raw - self._rate)
        return self._rate

class ControlOutput(NamedTuple):
    u: float  # commanded voltage [V], always finite and within +-u_max
    s1: float
    s2: float
    S: float
    guard: Guard


_ZERO_NONFINITE = ControlOutput(0.0, 0.0, 0.0, 0.0, Guard.NONFINITE_INPUT)


class SlidingModeController:  # baseline copy
    """Stateless evaluation of the hierarchical sliding-mode law for one sample."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        g = config.gains
        self._law = g.law
        self._r1 = g.q1 / g.p1
        self._r2 = g.q2 / g.p2
        self._a1 = g.alpha1 if g.law is not Law.TSM else 0.0
        self._a2 = g.alpha2 if g.law is not Law.TSM else 0.0
        self._b1 = g.beta1 if g.law is not Law.SMC else 0.0
        self._b2 = g.beta2 if g.law is not Law.SMC else 0.0
        self._sat = g.switching is Switching.SAT
        self._k1, self._k2, self._eta, self._K, self._phi = g.k1, g.k2, g.eta, g.K, g.phi
        self._k1l = g.k1 * config.model.l
        self._den_min = config.singularity_margin * self._k1l
        self._e_floor = config.e_floor
        self._u_max = config.u_max
        self._terms = terms_function(config.model)

    def compute(
        self,
        x: float,
        theta: float,
        x_dot: float,
        theta_dot: float,
        x_ref: float,
        x_ref_dot: float = 0.0,
        x_ref_ddot: float = 0.0,
    ) -> ControlOutput:
        """Voltage for the measured state and the cart reference (position, velocity, acceleration)."""
        # One check for all inputs: a sum is finite only if every term is (sums beyond 1e308 count too).
        if not math.isfinite(x + theta + x_dot + theta_dot + x_ref + x_ref_dot + x_ref_ddot):
            return _ZERO_NONFINITE
        k1, k2 = self._k1, self._k2
        e1 = x - x_ref
        de1 = x_dot - x_ref_dot
        e2 = theta
        de2 = theta_dot
        s1 = de1 + self._a1 * e1
        s2 = de2 + self._a2 * e2
        d1 = self._a1 * de1
        d2 = self._a2 * de2
        if self._b1:
            ae1 = abs(e1)
            ae2 = abs(e2)
            s1 += self._b1 * math.copysign(ae1**self._r1, e1)
            s2 += self._b2 * math.copysign(ae2**self._r2, e2)
            floor = self._e_floor
            d1 += self._b1 * self._r1 * max(ae1, floor) ** (self._r1 - 1.0) * de1
            d2 += self._b2 * self._r2 * max(ae2, floor) ** (self._r2 - 1.0) * de2
        S = k1 * s1 + k2 * s2
        # k1 b1 + k2 b2 = a mp l (k1 l - k2 cos theta) / D with a positive factor: guard the bracket.
        if abs(self._k1l - k2 * math.cos(theta)) < self._den_min:
            return ControlOutput(0.0, s1, s2, S, Guard.SINGULAR)
        f1, f2, b1, b2 = self._terms(theta, x_dot, theta_dot)
        if self._sat:
            sw = S / self._phi
            sw = 1.0 if sw > 1.0 else (-1.0 if sw < -1.0 else sw)
        else:
            sw = 1.0 if S > 0.0 else (-1.0 if S < 0.0 else 0.0)
        u = -(k1 * (f1 + d1 - x_ref_ddot) + k2 * (f2 + d2) + self._eta * sw + self._K * S) / (k1 * b1 + k2 * b2)
        if not math.isfinite(u + S):
            return ControlOutput(0.0, 0.0, 0.0, 0.0, Guard.NONFINITE_OUTPUT)
        u_max = self._u_max
        if u > u_max:
            return ControlOutput(u_max, s1, s2, S, Guard.SATURATED)
        if u < -u_max:
            return ControlOutput(-u_max, s1, s2, S, Guard.SATURATED)
        return ControlOutput(u, s1, s2, S, Guard.NONE)

@dataclass(frozen=True)
class StepReference:
    start: float  # position before t0 [m]
    target: float  # position from t0 on [m]
    t0: float = 0.0  # time of the step [s]

    def __call__(self, t: float) -> tuple[float, float, float]:
        return (self.target if t >= self.t0 else self.start), 0.0, 0.0

    @property
    def end_time(self) -> float:
        return self.t0


@dataclass(frozen=True)
class TrapezoidReference:
    """Velocity ramps up for t1, cruises until t2, ramps down for t1 again (continuous x, x')."""

    start: float  # [m]
    target: float  # [m]
    t0: float = 0.0  # [s]
    t1: float = 1.5  # end of acceleration, relative to t0 [s] (Table 3)
    t2: float = 3.5  # start of deceleration, relative to t0 [s] (Table 3); ends at t2 + t1

    def __post_init__(self) -> None:
        for name in ("start", "target", "t0", "t1", "t2"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"trapezoid {name} must be finite, got {getattr(self, name)!r}")
        if not 0.0 < self.t1 <= self.t2:
            raise ValueError(f"trapezoid needs 0 < t1 <= t2, got t1={self.t1}, t2={self.t2}")

    @property
    def accel(self) -> float:
        """Signed acceleration [m/s^2]; Table 3's a = 0.2857 for 1.5 m."""
        return (self.target - self.start) / (self.t1 * self.t2)

    @property
    def end_time(self) -> float:
        return self.t0 + self.t2 + self.t1

    def __call__(self, t: float) -> tuple[float, float, float]:
        a, t1, t2 = self.accel, self.t1, self.t2
        tau = t - self.t0
        if tau <= 0.0:
            return self.start, 0.0, 0.0
        if tau <= t1:
            return self.start + 0.5 * a * tau * tau, a * tau, a
        if tau <= t2:
            return self.start + 0.5 * a * t1 * t1 + a * t1 * (tau - t1), a * t1, 0.0
        tf = t2 + t1
        if tau <= tf:
            d = tau - t2
            x = self.start + 0.5 * a * t1 * t1 + a * t1 * (t2 - t1) + a * t1 * d - 0.5 * a * d * d
            return x, a * (t1 - d), -a
        return self.target, 0.0, 0.0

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
            raise ValueError(f"plant step dt must be > 0 s, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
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

def simulate(sc: Scenario) -> dict[str, np.ndarray]:
    """Run the scenario; deterministic for a given scenario (noise from `seed`)."""
    ctrl = SlidingModeController(sc.controller)
    plant = Plant(sc.plant_crane, sc.plant, dt=sc.dt, substeps=sc.substeps,
                  state=PlantState(x=sc.x0, theta=sc.theta0))
    ref = (StepReference(sc.x0, sc.target) if sc.reference is ReferenceKind.STEP
           else TrapezoidReference(sc.x0, sc.target, 0.0, sc.trapezoid_t1, sc.trapezoid_t2))
    n = sc.steps
    sens = sc.sensors
    if sens.enabled:
        noise = np.random.default_rng(sc.seed).normal(0.0, sens.noise_counts, size=(n + 1, 2)).tolist()
    est_x = VelocityEstimator(sc.dt, sc.velocity_cutoff_hz)
    est_th = VelocityEstimator(sc.dt, sc.velocity_cutoff_hz)
    estimate = sc.velocity is VelocitySource.ESTIMATED
    rows: list[tuple[float, ...]] = []
    guard_counts: dict[Guard, int] = {}
    dt = sc.dt
    for k in range(n + 1):
        t = k * dt
        st = plant.state
        if sens.enabled:
            xm, thm = sens.measure(st.x, st.theta, *noise[k])
        else:
            xm, thm = st.x, st.theta
        if estimate:
            xdm, thdm = est_x.update(xm), est_th.update(thm)
        else:
            xdm, thdm = st.x_dot, st.theta_dot
        xr, vr, ar = ref(t)
        out = ctrl.compute(xm, thm, xdm, thdm, xr, vr, ar)
        if out.guard:
            guard_counts[out.guard] = guard_counts.get(out.guard, 0) + 1
        rows.append((t, st.x, st.theta, st.x_dot, st.theta_dot, out.u, xr, out.s1, out.s2, out.S))
        if k < n:
            plant.step(out.u)
    data = np.array(rows, dtype=float)
    cols = {name: data[:, i].copy() for i, name in enumerate(CSV_COLUMNS)}
    return cols
