"""Today's (pre-kernel) numpy batch, kept verbatim as the benchmark baseline (commit 2c46c33).

Many closed-loop runs at once: numpy over a population of scenarios (members), in lockstep.

Each member is a `Scenario` and its trajectory is the one `ftsm_crane_sim.core.simulator.simulate`
gives for it: same model, control law (guards included), zero-order hold, RK4 substeps, input
chain (DAC, saturation, deadband), LuGre friction, disturbance pulses, potentiometers and velocity
estimate. One control period costs one pass of array operations for the whole population.

Members may differ in everything that is a number: gains (law, switching and limits too), the
controller's model, the plant's crane and options, sensors, initial state, target, noise seed,
velocity cutoff. They share the time grid (dt, duration, substeps), the reference kind and
trapezoid times, the velocity source and whether sensors are on.

Bit-for-bit agreement with the scalar code: on AVX-512 machines numpy's own `power` and `exp`
differ from libm's in the last bit, and sgn(S) turns one bit into a different voltage. So powers go
through `np.float_power` (libm `pow`, as Python's `**`) and the friction's exponentials through
`math.exp` per element. Every other operation is written in the scalar code's order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import Guard, Law, Switching
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult  # noqa: F401

__all__ = ["BatchSummary", "BatchResult", "simulate_batch", "SHARED_FIELDS"]

F64 = npt.NDArray[np.float64]

# Scenario fields every member of a batch must have in common.
SHARED_FIELDS = ("dt", "steps", "substeps", "reference", "trapezoid_t1", "trapezoid_t2", "velocity")
_SIGNALS = CSV_COLUMNS[1:]  # recorded per member; t is shared
_BIG = 1e300  # magnitudes below this cannot overflow a sum of seven
_GUARDS = (Guard.SATURATED, Guard.NONFINITE_INPUT, Guard.SINGULAR, Guard.NONFINITE_OUTPUT)


def _col(values: Sequence[float]) -> F64:
    return np.array(values, dtype=float)


def _libm_exp(a: F64) -> F64:
    """exp element by element through libm, bit-identical to `math.exp` (see module docstring)."""
    return np.fromiter(map(math.exp, a.tolist()), dtype=float, count=a.size)


class _Members:
    """Per-member constants as arrays, each computed in Python floats exactly as the scalar code does."""

    def __init__(self, scs: Sequence[Scenario]) -> None:
        cfg = [s.controller for s in scs]
        g = [c.gains for c in cfg]
        m = [c.model for c in cfg]
        # control law (SlidingModeController.__init__ / compute)
        self.a1 = _col([x.alpha1 if x.law is not Law.TSM else 0.0 for x in g])
        self.a2 = _col([x.alpha2 if x.law is not Law.TSM else 0.0 for x in g])
        b1 = [x.beta1 if x.law is not Law.SMC else 0.0 for x in g]
        b2 = [x.beta2 if x.law is not Law.SMC else 0.0 for x in g]
        r1 = [x.q1 / x.p1 for x in g]
        r2 = [x.q2 / x.p2 for x in g]
        self.A = np.stack([self.a1, self.a2])
        self.B = np.stack([_col(b1), _col(b2)])
        self.R = np.stack([_col(r1), _col(r2)])
        self.Rm1 = np.stack([_col([r - 1.0 for r in r1]), _col([r - 1.0 for r in r2])])
        self.BR = np.stack([_col([b * r for b, r in zip(b1, r1, strict=True)]),
                            _col([b * r for b, r in zip(b2, r2, strict=True)])])
        self.terminal = np.array([bool(b) for b in b1])
        self.floor = _col([c.e_floor for c in cfg])
        self.k1 = _col([x.k1 for x in g])
        self.k2 = _col([x.k2 for x in g])
        self.eta = _col([x.eta for x in g])
        self.K = _col([x.K for x in g])
        self.sat = np.array([x.switching is Switching.SAT for x in g])
        self.phi = _col([x.phi for x in g])
        self.k1l = _col([x.k1 * mm.l for x, mm in zip(g, m, strict=True)])
        self.den_min = _col([c.singularity_margin * k1l for c, k1l in zip(cfg, self.k1l.tolist(), strict=True)])
        self.u_max = _col([c.u_max for c in cfg])
        # the controller's model (ftsm_crane_control.core.model.terms_function)
        self.m_mp = _col([p.mp for p in m])
        self.m_mc = _col([p.mc for p in m])
        self.m_l = _col([p.l for p in m])
        self.m_g = _col([p.g for p in m])
        self.m_mpl = _col([p.mp * p.l for p in m])
        self.m_mpl2 = _col([p.mp * p.l * p.l for p in m])
        self.m_c1 = _col([-(p.mp * p.l * p.l) * p.c for p in m])
        self.m_c2 = _col([p.mp * (p.mp * p.l * p.l) for p in m])
        self.m_c3 = _col([p.mp * p.l * p.c for p in m])
        self.m_cg = _col([(p.mp + p.mc) * p.g for p in m])
        self.m_c4 = _col([p.mp * p.l * p.l * p.a for p in m])
        self.m_c5 = _col([-(p.mp * p.l) * p.a for p in m])
        # the plant (Plant._make_accelerations, Plant.step, Plant.motor_voltage)
        pc = [s.plant_crane for s in scs]
        po = [s.plant for s in scs]
        self.p_mp = _col([p.mp for p in pc])
        self.p_mc = _col([p.mc for p in pc])
        self.p_l = _col([p.l for p in pc])
        self.p_c = _col([p.c if o.back_emf else 0.0 for p, o in zip(pc, po, strict=True)])
        self.p_bth = _col([o.swing_damping for o in po])
        self.p_mpl = _col([p.mp * p.l for p in pc])
        self.p_mpl2 = _col([p.mp * p.l * p.l for p in pc])
        self.p_nmpgl = _col([-(p.mp * p.g * p.l) for p in pc])
        self.p_mt = _col([p.mc + p.mp for p in pc])
        self.p_a = _col([p.a for p in pc])
        self.u_sat = _col([o.u_sat for o in po])
        self.dac = np.array([o.dac_bits > 0 for o in po])
        self.dac_lsb = _col([2.0 * o.u_sat / (1 << o.dac_bits) if o.dac_bits else 1.0 for o in po])
        self.dac_lo = _col([-(1 << (o.dac_bits - 1)) if o.dac_bits else 0.0 for o in po])
        self.dac_hi = _col([(1 << (o.dac_bits - 1)) - 1 if o.dac_bits else 0.0 for o in po])
        self.db_on = np.array([o.deadband > 0.0 for o in po])
        self.db = _col([o.deadband for o in po])
        self.db_pos = _col([o.deadband_gain_pos for o in po])
        self.db_neg = _col([o.deadband_gain_neg for o in po])
        self.dist_on = np.array([o.disturbance_duration > 0.0 for o in po])
        self.dist_start = _col([o.disturbance_start for o in po])
        self.dist_end = _col([o.disturbance_start + o.disturbance_duration for o in po])
        self.dist_cart = _col([o.cart_disturbance for o in po])
        self.dist_pay = _col([o.payload_disturbance for o in po])
        self.fric_on = np.array([o.friction for o in po])
        self.fc = _col([o.friction_fc for o in po])
        self.dfs = _col([o.friction_fs - o.friction_fc for o in po])
        self.vs = _col([o.friction_vs for o in po])
        self.sigma0 = _col([o.friction_sigma0 for o in po])
        self.sigma0h = _col([o.friction_sigma0 * 0.5 for o in po])
        self.sigma1 = _col([o.friction_sigma1 for o in po])
        self.sigma2 = _col([o.friction_sigma2 for o in po])
        # sensors (Potentiometer.to_raw / from_raw) and the velocity estimate (VelocityEstimator)
        sens = [s.sensors for s in scs]
        self.cart_gain = _col([s.cart.gain for s in sens])
        self.cart_off = _col([s.cart.offset for s in sens])
        self.cart_fs = _col([s.cart.full_scale for s in sens])
        self.swing_gain = _col([s.swing.gain for s in sens])
        self.swing_off = _col([s.swing.offset for s in sens])
        self.swing_fs = _col([s.swing.full_scale for s in sens])
        self.est_gain = _col([s.dt / (1.0 / (2.0 * math.pi * s.velocity_cutoff_hz) + s.dt) for s in scs])
        # initial state and reference
        self.x0 = _col([s.x0 for s in scs])
        self.theta0 = _col([s.theta0 for s in scs])
        self.target = _col([s.target for s in scs])


@dataclass(frozen=True)
class BatchSummary:
    """Figures per member (arrays of length N), with `ftsm_crane_control.core.metrics` definitions.

    From the recorded signals when the batch records them, else accumulated while running
    (trapezoidal rule on the same grid, so equal up to rounding).
    """

    itse: F64
    ise: F64
    iae: F64
    peak_voltage: F64  # max |u| commanded [V]
    peak_swing: F64  # max |theta| [rad]
    control_effort: F64  # int u^2 dt [V^2 s]
    chattering: F64  # total variation of u, sum |u_k+1 - u_k| [V]


@dataclass(frozen=True)
class BatchResult:
    scenarios: tuple[Scenario, ...]
    t: F64  # (n + 1,) sample times [s]
    signals: dict[str, F64] | None  # CSV_COLUMNS but t, each (n + 1, N); None when not recorded
    guard_counts: dict[Guard, npt.NDArray[np.int64]]  # samples per fired guard, each (N,)
    summary: BatchSummary

    def __len__(self) -> int:
        return len(self.scenarios)

    def guards(self, i: int) -> dict[str, int]:
        """Member i's guard counts as `SimResult.guards` has them."""
        return {g.describe(): int(c[i]) for g, c in self.guard_counts.items() if c[i]}

    def member(self, i: int) -> SimResult:
        """Member i as the scalar simulator returns it."""
        if self.signals is None:
            raise ValueError("this batch ran with record=False: run it with record=True to get trajectories")
        cols = {name: self.signals[name][:, i].copy() for name in _SIGNALS}
        return SimResult(scenario=self.scenarios[i], t=self.t.copy(), guards=self.guards(i), **cols)

    def metrics(self, i: int) -> Metrics:
        r = self.member(i)
        sc = r.scenario
        return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=sc.target, start=sc.x0)


def _check_shared(scs: Sequence[Scenario]) -> None:
    if not scs:
        raise ValueError("a batch needs at least one scenario")
    first = scs[0]
    for name in SHARED_FIELDS:
        v0 = getattr(first, name)
        for i, sc in enumerate(scs):
            if getattr(sc, name) != v0:
                raise ValueError(
                    f"batch members must share {name}: member 0 has {v0!r}, member {i} has {getattr(sc, name)!r}; "
                    f"run them in separate batches"
                )
    enabled = {sc.sensors.enabled for sc in scs}
    if len(enabled) > 1:
        raise ValueError("batch members must all have sensors enabled or all disabled; run them in separate batches")


class _Reference:
    """The scalar references (ftsm_crane_control.core.reference) over all members at once; t0 = 0."""

    def __init__(self, sc: Scenario, start: F64, target: F64) -> None:
        self.kind = sc.reference
        self.start = start
        self.target = target
        self.t1 = sc.trapezoid_t1
        self.t2 = sc.trapezoid_t2
        if self.kind is ReferenceKind.TRAPEZOID:
            if not 0.0 < self.t1 <= self.t2:
                raise ValueError(f"trapezoid needs 0 < t1 <= t2, got t1={self.t1}, t2={self.t2}")
            a = _col([(tg - s) / (self.t1 * self.t2) for s, tg in zip(start.tolist(), target.tolist(), strict=True)])
            self.a = a
            self.ha = 0.5 * a
            self.at1 = a * self.t1
            self.x1 = start + self.ha * self.t1 * self.t1
            self.x2 = self.x1 + self.at1 * (self.t2 - self.t1)
        # largest |x_d|, |x_d'|, |x_d''| the reference takes [m, m/s, m/s^2]
        self.bound = float(max(np.abs(start).max(), np.abs(target).max()))
        if self.kind is ReferenceKind.TRAPEZOID:
            self.bound = max(self.bound, float(np.abs(self.x2).max()), float(np.abs(self.at1).max()),
                             float(np.abs(self.a).max()))

    def __call__(self, t: float) -> tuple[F64, F64 | None, F64 | None]:
        """(x_d, x_d', x_d''); a derivative is None where it is exactly zero for every member."""
        if self.kind is ReferenceKind.STEP:
            return self.target, None, None
        tau = t - 0.0
        t1, t2 = self.t1, self.t2
        if tau <= 0.0:
            return self.start, None, None
        if tau <= t1:
            return self.start + self.ha * tau * tau, self.a * tau, self.a
        if tau <= t2:
            return self.x1 + self.at1 * (tau - t1), self.at1, None
        if tau <= t2 + t1:
            d = tau - t2
            return self.x2 + self.at1 * d - self.ha * d * d, self.a * (t1 - d), -self.a
        return self.target, None, None


def simulate_batch(scenarios: Sequence[Scenario], *, record: bool = True) -> BatchResult:
    """Run every scenario; member i reproduces `simulate(scenarios[i])`.

    record=False keeps no trajectories (memory stays O(N)) and accumulates the summary instead,
    which is what tuning needs.
    """
    scs = tuple(scenarios)
    _check_shared(scs)
    sc0 = scs[0]
    P = _Members(scs)
    N = len(scs)
    n = sc0.steps
    dt = sc0.dt
    substeps = sc0.substeps
    h = dt / substeps
    hh = 0.5 * h
    k6 = h / 6.0
    ref = _Reference(sc0, P.x0, P.target)
    sensors = sc0.sensors.enabled
    estimate = sc0.velocity is VelocitySource.ESTIMATED
    plain = not sensors and not estimate  # the controller sees the plant's state itself
    noise: F64 | None = None
    if sensors and any(s.sensors.noise_counts for s in scs):
        noise = np.stack([np.random.default_rng(s.seed).normal(0.0, s.sensors.noise_counts, size=(n + 1, 2))
                          for s in scs], axis=1)  # (n + 1, N, 2)

    # Hot-loop constants as locals, in the operands' own shapes (broadcasting costs more than the op).
    A, B, R, Rm1, BR = P.A, P.B, P.R, P.Rm1, P.BR
    floor2 = np.stack([P.floor, P.floor])
    term2 = np.stack([P.terminal, P.terminal])
    any_terminal, all_terminal = bool(P.terminal.any()), bool(P.terminal.all())
    k1, k2, nk1, nk2, eta, K, phi = P.k1, P.k2, -P.k1, -P.k2, P.eta, P.K, P.phi
    sat_sw, any_sat, all_sat = P.sat, bool(P.sat.any()), bool(P.sat.all())
    k1l, den_min, u_max, nu_max = P.k1l, P.den_min, P.u_max, -P.u_max
    m_mp, m_mc, m_l, m_g, m_mpl, m_mpl2 = P.m_mp, P.m_mc, P.m_l, P.m_g, P.m_mpl, P.m_mpl2
    m_c1, m_c2, m_c3, m_c4, m_c5, m_cg = P.m_c1, P.m_c2, P.m_c3, P.m_c4, P.m_c5, P.m_cg
    p_mp, p_mc, p_l, p_c, p_bth = P.p_mp, P.p_mc, P.p_l, P.p_c, P.p_bth
    p_mpl, p_mpl2, p_nmpgl, p_mt, p_a = P.p_mpl, P.p_mpl2, P.p_nmpgl, P.p_mt, P.p_a
    u_sat, nu_sat = P.u_sat, -P.u_sat
    any_dac, any_db, any_fric = bool(P.dac.any()), bool(P.db_on.any()), bool(P.fric_on.any())
    any_dist = bool(P.dist_on.any())
    torque_free = not (any_dist and P.dist_pay.any()) and not P.p_bth.any()  # payload torque always 0
    ref_small = ref.bound < _BIG  # then finite states make the law's input sum finite

    # RK4 stage buffers, rows x, theta, x', theta', x'', theta'': rows 2..5 of a stage are its slope.
    W = np.zeros((4, 6, N))
    Y = W[0, 0:4]  # the state (x, theta, x_dot, theta_dot) lives in stage 0's rows
    Y[0] = P.x0
    Y[1] = P.theta0
    M = Y if plain else np.empty((4, N))  # what the controller measures
    REF = np.zeros((4, N))  # x_d, 0, x_d', 0: M - REF = (e1, e2, e1', e2'); minus 0.0 is exact
    moving_ref = ref.kind is not ReferenceKind.STEP
    REF[0] = P.target
    KK = np.stack([k1, k2])
    HH, H4, TWO, K6 = (np.full((4, N), c) for c in (hh, h, 2.0, k6))
    T4, T4b = np.empty((4, N)), np.empty((4, N))
    F = np.empty((2, N))  # f1, f2
    b_s, b_c, b_D, b_t, b_u, b_r1, b_r2, b_mc = (np.empty(N) for _ in range(8))
    mul, add, sub, div, sin, cos = np.multiply, np.add, np.subtract, np.divide, np.sin, np.cos
    z = np.zeros(N)  # LuGre bristle state
    est_last = np.zeros((2, N))
    est_have = np.zeros((2, N), dtype=bool)
    est_rate = np.zeros((2, N))
    counts = {g: np.zeros(N, dtype=np.int64) for g in _GUARDS}
    sat_count = counts[Guard.SATURATED]
    t_grid = np.array([k * dt for k in range(n + 1)])
    if record:
        rec_y = np.empty((n + 1, 4, N))
        rec_u = np.empty((n + 1, N))
        rec_xr = np.empty((n + 1, N))
        rec_s = np.empty((n + 1, 2, N))
        rec_S = np.empty((n + 1, N))
        if not moving_ref:
            rec_xr[:] = P.target
    acc_itse = np.zeros(N)
    acc_ise = np.zeros(N)
    acc_iae = np.zeros(N)
    acc_u2 = np.zeros(N)
    acc_tv = np.zeros(N)
    u_prev = np.zeros(N)
    peak_u = np.zeros(N)
    peak_th = np.zeros(N)
    zero = np.zeros(N)
    first_q = first_a = first_u2 = last_q = last_a = last_u2 = zero
    t_plant = 0.0  # the plant's own clock: accumulated substeps, as Plant.step keeps it

    with np.errstate(all="ignore"):
        for k in range(n + 1):
            t = k * dt
            # measurement, as simulate(): sensors, then the velocity source
            if not plain:
                if sensors:
                    M[0], M[1] = _measure(P, Y, None if noise is None else noise[k])
                else:
                    M[0:2] = Y[0:2]
                if estimate:
                    q = M[0:2]
                    fin = np.isfinite(q)
                    raw = (q - est_last) / dt
                    est_rate = np.where(fin & est_have, est_rate + P.est_gain * (raw - est_rate), est_rate)
                    est_last = np.where(fin, q, est_last)
                    est_have |= fin
                    M[2:4] = est_rate
                else:
                    M[2:4] = Y[2:4]
            xr, vr, ar = ref(t)
            if moving_ref:
                REF[0] = xr
                REF[2] = 0.0 if vr is None else vr

            # control law: SlidingModeController.compute, in its expression order
            ERR = M - REF
            E, DE = ERR[0:2], ERR[2:4]
            s = DE + A * E
            d = A * DE
            if any_terminal:
                ae = np.abs(E)
                s_t = s + B * np.copysign(np.float_power(ae, R), E)
                d_t = d + BR * np.float_power(np.maximum(ae, floor2), Rm1) * DE
                if all_terminal:
                    s, d = s_t, d_t
                else:
                    s = np.where(term2, s_t, s)
                    d = np.where(term2, d_t, d)
            KS = KK * s
            S = KS[0] + KS[1]
            thm, xdm, thdm = M[1], M[2], M[3]
            co = cos(thm)
            singular = np.abs(k1l - k2 * co) < den_min
            sn = sin(thm)
            D = m_mpl2 * (m_mc + m_mp * sn * sn)
            div(m_c1 * xdm + m_c2 * sn * (m_l * thdm * thdm + m_g * co), D, out=F[0])
            div(m_c3 * xdm * co - m_mpl * sn * (m_cg + m_mpl * co * thdm * thdm), D, out=F[1])
            nden = nk1 * (m_c4 / D) + nk2 * (m_c5 * co / D)  # -(k1 b1 + k2 b2), exactly
            if all_sat:
                sw = np.minimum(np.maximum(S / phi, -1.0), 1.0)
            elif any_sat:
                sw = np.where(sat_sw, np.minimum(np.maximum(S / phi, -1.0), 1.0), np.sign(S))
            else:
                sw = np.sign(S)
            FD = F + d  # f1 + d1, f2 + d2
            if ar is not None:
                FD[0] -= ar
            KF = KK * FD
            u = (KF[0] + KF[1] + eta * sw + K * S) / nden  # = -(...) / den
            u_out = np.minimum(np.maximum(u, nu_max), u_max)
            ok_out = np.isfinite(u + S)
            if plain and ref_small:
                fast = bool(np.abs(Y).max() < _BIG)
                ok_in = None
            else:
                ok_in = np.isfinite(M[0] + M[1] + M[2] + M[3] + xr + (0.0 if vr is None else vr)
                                    + (0.0 if ar is None else ar))
                fast = np.count_nonzero(ok_in) == N
            if fast and np.count_nonzero(ok_out) == N and not np.count_nonzero(singular):
                add(sat_count, u != u_out, out=sat_count)
            else:
                # The law's guards, in its order: non-finite input, singular, non-finite output.
                if ok_in is None:
                    ok_in = np.isfinite(M[0] + M[1] + M[2] + M[3] + xr + (0.0 if vr is None else vr)
                                        + (0.0 if ar is None else ar))
                bad_in = ~ok_in
                sing = singular & ok_in
                bad_out = ~ok_out & ok_in & ~sing
                zero_s = bad_in | bad_out
                s = np.where(zero_s, 0.0, s)
                S = np.where(zero_s, 0.0, S)
                u_out = np.where(zero_s | sing, 0.0, u_out)
                add(sat_count, (u != u_out) & ~(zero_s | sing), out=sat_count)
                counts[Guard.NONFINITE_INPUT] += bad_in
                counts[Guard.SINGULAR] += sing
                counts[Guard.NONFINITE_OUTPUT] += bad_out

            if record:
                rec_y[k] = Y
                rec_u[k] = u_out
                rec_s[k] = s
                rec_S[k] = S
                if moving_ref:
                    rec_xr[k] = xr
            else:
                ex = Y[0] - xr
                qv = ex * ex + Y[1] * Y[1]
                av = np.abs(ex) + np.abs(Y[1])
                u2 = u_out * u_out
                acc_itse += t * qv
                acc_ise += qv
                acc_iae += av
                acc_u2 += u2
                acc_tv += np.abs(u_out - (u_out if k == 0 else u_prev))
                u_prev = u_out
                np.maximum(peak_u, np.abs(u_out), out=peak_u)
                np.maximum(peak_th, np.abs(Y[1]), out=peak_th)
                if k == 0:
                    first_q, first_a, first_u2 = qv, av, u2
                last_q, last_a, last_u2 = qv, av, u2
            if k == n:
                break

            # plant: Plant.motor_voltage, then Plant.step's RK4 substeps with the input held
            v = u_out
            if any_dac:
                v = np.where(P.dac, np.minimum(np.maximum(np.rint(v / P.dac_lsb), P.dac_lo), P.dac_hi) * P.dac_lsb, v)
            v = np.maximum(nu_sat, np.minimum(u_sat, v))
            if any_db:
                dbv = np.where(v >= P.db, P.db_pos * v, np.where(v <= -P.db, P.db_neg * v, 0.0))
                v = np.where(P.db_on, dbv, v)
            f_motor = p_a * v
            for isub in range(substeps):
                f_ext = f_motor
                f_pay: F64 | None = None
                if any_dist:
                    active = P.dist_on & (P.dist_start <= t_plant) & (t_plant < P.dist_end)
                    if active.any():
                        f_ext = np.where(active, f_ext + P.dist_cart, f_ext)
                        f_pay = np.where(active, P.dist_pay, 0.0)
                if any_fric:
                    z_new, f_fric = _lugre(P, z, Y[2], h)
                    z = np.where(P.fric_on, z_new, z)
                    f_ext = np.where(P.fric_on, f_ext - f_fric, f_ext)
                if f_pay is not None:
                    f_ext = f_ext + f_pay
                elif not torque_free:
                    f_pay = zero
                # RK4 with f_ext held, in preallocated buffers (the hot path: four stages a substep)
                for stage in range(4):
                    Ws = W[stage]
                    xd = Ws[2]
                    thd = Ws[3]
                    if stage == 0 and isub == 0 and plain:
                        s_, c_ = sn, co  # the controller took them of this very angle
                    else:
                        s_ = sin(Ws[1], out=b_s)
                        c_ = cos(Ws[1], out=b_c)
                    mul(p_mp, s_, out=b_D)  # D = mpl2 (mc + mp s s)
                    mul(b_D, s_, out=b_D)
                    add(p_mc, b_D, out=b_D)
                    mul(p_mpl2, b_D, out=b_D)
                    mul(p_c, xd, out=b_t)  # r1 = f - c x' + mpl s th' th'
                    sub(f_ext, b_t, out=b_r1)
                    mul(p_mpl, s_, out=b_t)
                    mul(b_t, thd, out=b_t)
                    mul(b_t, thd, out=b_t)
                    add(b_r1, b_t, out=b_r1)
                    if torque_free:
                        mul(p_nmpgl, s_, out=b_r2)  # 0 - mpgl s, exactly
                    else:
                        assert f_pay is not None
                        np.copyto(b_r2, f_pay * p_l * c_ - p_bth * thd + p_nmpgl * s_)
                    mul(p_mpl, c_, out=b_mc)
                    mul(p_mpl2, b_r1, out=b_t)  # x'' = (mpl2 r1 - mpl co r2) / D
                    mul(b_mc, b_r2, out=b_u)
                    sub(b_t, b_u, out=b_t)
                    div(b_t, b_D, out=Ws[4])
                    mul(p_mt, b_r2, out=b_t)  # theta'' = (mt r2 - mpl co r1) / D
                    mul(b_mc, b_r1, out=b_u)
                    sub(b_t, b_u, out=b_t)
                    div(b_t, b_D, out=Ws[5])
                    if stage < 3:  # the next stage's state: Y + (h/2, h/2, h) slope
                        mul(HH if stage < 2 else H4, Ws[2:6], out=T4)
                        add(Y, T4, out=W[stage + 1, 0:4])
                mul(TWO, W[1, 2:6], out=T4)  # Y += h/6 (k1 + 2 k2 + 2 k3 + k4), in that order
                add(W[0, 2:6], T4, out=T4)
                mul(TWO, W[2, 2:6], out=T4b)
                add(T4, T4b, out=T4)
                add(T4, W[3, 2:6], out=T4)
                mul(K6, T4, out=T4)
                add(Y, T4, out=Y)
                t_plant += h

    sig: dict[str, F64] | None = None
    if record:
        sig = {"x": rec_y[:, 0], "theta": rec_y[:, 1], "x_dot": rec_y[:, 2], "theta_dot": rec_y[:, 3],
               "u": rec_u, "x_ref": rec_xr, "s1": rec_s[:, 0], "s2": rec_s[:, 1], "S": rec_S}
        summary = _summary_from_signals(t_grid, sig)
    else:
        # trapezoidal rule on the uniform grid: dt * (sum - (first + last) / 2)
        tn = t_grid[-1]
        itse = 0.5 * dt * (acc_itse - 0.5 * tn * last_q)
        ise = 0.5 * dt * (acc_ise - 0.5 * (first_q + last_q))
        iae = dt * (acc_iae - 0.5 * (first_a + last_a))
        effort = dt * (acc_u2 - 0.5 * (first_u2 + last_u2))
        if n == 0:
            itse, ise, iae, effort = zero, zero, zero, zero
        summary = BatchSummary(itse=itse, ise=ise, iae=iae, peak_voltage=peak_u, peak_swing=peak_th,
                               control_effort=effort, chattering=acc_tv)
    return BatchResult(scenarios=scs, t=t_grid, signals=sig, guard_counts=counts, summary=summary)


def _measure(P: _Members, Y: F64, noise: F64 | None) -> tuple[F64, F64]:
    """Potentiometer readings turned back into m and rad (Potentiometer.to_raw then from_raw)."""
    out = []
    for q, gain, off, fs, j in ((Y[0], P.cart_gain, P.cart_off, P.cart_fs, 0),
                                (Y[1], P.swing_gain, P.swing_off, P.swing_fs, 1)):
        raw = gain * q + off
        if noise is not None:
            raw = raw + noise[:, j]
        counts = np.where(np.isfinite(raw), np.clip(np.rint(raw), 0.0, fs), 0.0)
        out.append((counts - off) / gain)
    return out[0], out[1]


def _lugre(P: _Members, z: F64, v: F64, h: float) -> tuple[F64, F64]:
    """Plant._lugre for every member: exact bristle update at frozen velocity, mean force [N]."""
    gv = P.fc + P.dfs * _libm_exp(-np.float_power(v / P.vs, 2.0))
    lam = P.sigma0 * np.abs(v) / gv
    exact = lam * h > 1e-12
    z_ss = v / lam
    z_new = np.where(exact, z_ss + (z - z_ss) * _libm_exp(-lam * h), z + v * h)
    z_dot = (z_new - z) / h
    return z_new, P.sigma0h * (z + z_new) + P.sigma1 * z_dot + P.sigma2 * v


def _summary_from_signals(t: F64, sig: dict[str, F64]) -> BatchSummary:
    """`compute_metrics`' integrals and peaks, for every member at once."""

    def integral(y: F64) -> F64:
        return np.asarray(np.trapezoid(y, t, axis=0), dtype=float) if len(t) > 1 else np.zeros(y.shape[1])

    tt = t[:, None]
    th = sig["theta"]
    u = sig["u"]
    with np.errstate(all="ignore"):  # members that blew up give inf or NaN, as compute_metrics does
        ex = sig["x"] - sig["x_ref"]
        return BatchSummary(
            itse=0.5 * integral(tt * ex**2) + 0.5 * integral(tt * th**2),
            ise=0.5 * integral(ex**2 + th**2),
            iae=integral(np.abs(ex) + np.abs(th)),
            peak_voltage=np.abs(u).max(axis=0),
            peak_swing=np.abs(th).max(axis=0),
            control_effort=integral(u**2),
            chattering=np.abs(np.diff(u, axis=0)).sum(axis=0),
        )
