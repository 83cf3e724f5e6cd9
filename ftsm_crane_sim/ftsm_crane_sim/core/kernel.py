"""The compiled plant kernel: input chain, LuGre friction, RK4 with zero-order hold, sensors and ADC,
and the closed loop (sensors -> `ftsm_crane_control.core.kernel.loop_step` -> plant), each written once.

`run_member` is one closed-loop run; `simulate` calls it, and `run_batch` is a parallel loop
(numba prange) over members calling the same function, so a batch member equals the single run bit
for bit. `Plant`, `SampledPlant` and the virtual MCU call `plant_step`, `motor_voltage`, `to_raw`.
Constants are packed float64 arrays (`pack_plant`, `pack_sensors`, indices P_*, Q_*).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.kernel import (
    C_DT,
    COUNTER_NAMES,
    GUARD_COMBINATIONS,
    PENDING_MOVE,
    crane_accel,
    jit,
    loop_step,
    new_state,
    to_raw,
)

__all__ = ["plant_step", "motor_voltage", "dac_quantise", "to_raw", "measure", "run_member", "run_batch",
           "warm_up", "counter_array", "stamp_seconds", "GUARD_COMBINATIONS", "PLANT_SIZE", "SENSOR_SIZE",
           "STATE_SIZE", "OUT_COLUMNS", "SUMMARY_SIZE"]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

# --- plant constants, pack_plant ----------------------------------------------------------------
(P_MP, P_MC, P_L, P_G, P_A, P_C, P_BTH, P_USAT, P_DAC_BITS, P_DB, P_DB_POS, P_DB_NEG, P_FRICTION, P_FC, P_FS,
 P_VS, P_SIGMA0, P_SIGMA1, P_SIGMA2, P_DIST_START, P_DIST_END, P_DIST_CART, P_DIST_PAY, P_DT, P_SUBSTEPS,
 P_DIST_ON) = range(26)
PLANT_SIZE = 26
# --- plant state: x, theta, x_dot, theta_dot, z (LuGre bristles), t (plant clock) ----------------
X_X, X_TH, X_XD, X_THD, X_Z, X_T = range(6)
STATE_SIZE = 6
# --- sensors, pack_sensors ------------------------------------------------------------------------
Q_ENABLED, Q_CART_GAIN, Q_CART_OFF, Q_CART_FS, Q_SWING_GAIN, Q_SWING_OFF, Q_SWING_FS = range(7)
SENSOR_SIZE = 7
# --- per-member set-up of run_member: initial state and the first move ----------------------------
I_X0, I_TH0, I_KIND, I_TARGET = range(4)
OUT_COLUMNS = 10  # t, x, theta, x_dot, theta_dot, u, x_ref, s1, s2, S (simulator.CSV_COLUMNS)
# --- summary accumulated when trajectories are not recorded ---------------------------------------
SUMMARY_SIZE = 7  # itse, ise, iae, peak |u|, peak |theta|, int u^2, total variation of u


@jit
def dac_quantise(u: float, u_sat: float, bits: float) -> float:
    """Nearest code of a `bits` DAC over [-u_sat, u_sat) [V] (round half to even, as Python's round)."""
    lsb = 2.0 * u_sat / 2.0**bits
    half = 2.0 ** (bits - 1.0)
    code = np.rint(u / lsb)
    code = -half if code < -half else (half - 1.0 if code > half - 1.0 else code)
    return float(code * lsb)


@jit
def motor_voltage(P: F64, u: float) -> float:
    """What the motor sees for a command u [V]: DAC, saturation at +-u_sat, deadband (eq. 36); NaN/inf -> 0 V."""
    if not math.isfinite(u):
        return 0.0
    u_sat = P[P_USAT]
    if P[P_DAC_BITS] > 0.0:
        u = dac_quantise(u, u_sat, P[P_DAC_BITS])
    u = u_sat if u > u_sat else (-u_sat if u < -u_sat else u)
    db = P[P_DB]
    if db > 0.0:
        if u >= db:
            u = P[P_DB_POS] * u
        elif u <= -db:
            u = P[P_DB_NEG] * u
        else:
            u = 0.0
    return u


@jit
def lugre(P: F64, z: float, v: float, h: float) -> tuple[float, float]:
    """Exact bristle update over h [s] at frozen velocity v [m/s]; (z_new [m], mean friction [N])."""
    fc = P[P_FC]
    gv = fc + (P[P_FS] - fc) * math.exp(-((v / P[P_VS]) ** 2.0))  # Stribeck curve
    sigma0 = P[P_SIGMA0]
    lam = sigma0 * abs(v) / gv  # z' = v - lam z
    if lam * h > 1e-12:
        z_ss = v / lam
        z_new = z_ss + (z - z_ss) * math.exp(-lam * h)
    else:
        z_new = z + v * h
    z_dot = (z_new - z) / h
    return z_new, sigma0 * 0.5 * (z + z_new) + P[P_SIGMA1] * z_dot + P[P_SIGMA2] * v


@jit
def plant_accel(P: F64, th: float, xd: float, thd: float, force: float, f_pay: float) -> tuple[float, float]:
    """The crane's equations with back-EMF and pivot damping: held cart force and payload force [N]."""
    s = math.sin(th)
    co = math.cos(th)
    return crane_accel(P[P_MP], P[P_MC], P[P_L], P[P_G], s, co, thd, force - P[P_C] * xd,
                       f_pay * P[P_L] * co - P[P_BTH] * thd)


@jit
def plant_step(P: F64, X: F64, u: float) -> float:
    """Advance X one control period with command u [V] held (zero-order hold), `substeps` RK4 steps;
    friction force and disturbances held over each substep. Returns the voltage the motor saw [V]."""
    v_motor = motor_voltage(P, u)
    f_motor = P[P_A] * v_motor
    n_sub = int(P[P_SUBSTEPS])
    h = P[P_DT] / n_sub
    x, th, xd, thd, z, t = X[X_X], X[X_TH], X[X_XD], X[X_THD], X[X_Z], X[X_T]
    for _ in range(n_sub):
        f_ext = f_motor
        f_pay = 0.0
        if P[P_DIST_ON] != 0.0 and P[P_DIST_START] <= t < P[P_DIST_END]:
            f_ext += P[P_DIST_CART]
            f_pay = P[P_DIST_PAY]
        if P[P_FRICTION] != 0.0:
            z, f_fric = lugre(P, z, xd, h)
            f_ext -= f_fric
        f_ext += f_pay  # a horizontal payload force also acts on the x coordinate
        a1, b1 = plant_accel(P, th, xd, thd, f_ext, f_pay)
        xd2, thd2 = xd + 0.5 * h * a1, thd + 0.5 * h * b1
        a2, b2 = plant_accel(P, th + 0.5 * h * thd, xd2, thd2, f_ext, f_pay)
        xd3, thd3 = xd + 0.5 * h * a2, thd + 0.5 * h * b2
        a3, b3 = plant_accel(P, th + 0.5 * h * thd2, xd3, thd3, f_ext, f_pay)
        xd4, thd4 = xd + h * a3, thd + h * b3
        a4, b4 = plant_accel(P, th + h * thd3, xd4, thd4, f_ext, f_pay)
        k = h / 6.0
        x += k * (xd + 2.0 * xd2 + 2.0 * xd3 + xd4)
        th += k * (thd + 2.0 * thd2 + 2.0 * thd3 + thd4)
        xd += k * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        thd += k * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        t += h
    X[X_X], X[X_TH], X[X_XD], X[X_THD], X[X_Z], X[X_T] = x, th, xd, thd, z, t
    return v_motor


@jit
def measure(Q: F64, x: float, theta: float, noise_x: float, noise_theta: float) -> tuple[float, float]:
    """Positions as the host reads them [m, rad]: each potentiometer's count turned back."""
    cx = to_raw(Q[Q_CART_GAIN], Q[Q_CART_OFF], Q[Q_CART_FS], x, noise_x)
    ct = to_raw(Q[Q_SWING_GAIN], Q[Q_SWING_OFF], Q[Q_SWING_FS], theta, noise_theta)
    return (cx - Q[Q_CART_OFF]) / Q[Q_CART_GAIN], (ct - Q[Q_SWING_OFF]) / Q[Q_SWING_GAIN]


@jit
def stamp_seconds(stamp_ns: int) -> float:
    """A stamp in whole ns as a node reads it from a message: sec + nanosec * 1e-9 [s]."""
    return float(stamp_ns // 1_000_000_000) + float(stamp_ns % 1_000_000_000) * 1e-9


@jit
def run_member(L: F64, C: F64, P: F64, Q: F64, init: F64, n: int, dt_ns: int, noise: F64, record: bool,
               out: F64, summary: F64, counts: I64, guards: I64) -> None:
    """One closed-loop run of n periods: sample k at k dt_ns, measured by the sensors (noise[k] in
    counts when given), answered by the loop, and that voltage held over the period. Fills out
    ((n + 1, OUT_COLUMNS)) when record, and summary (SUMMARY_SIZE figures, trapezoidal rule on the
    grid) always; counts: the loop's counters; guards[g]: samples with guard bits g."""
    X = np.zeros(STATE_SIZE)
    X[X_X] = init[I_X0]
    X[X_TH] = init[I_TH0]
    st = new_state(True, PENDING_MOVE, init[I_KIND], init[I_TARGET])
    sensors = Q[Q_ENABLED] != 0.0
    noisy = noise.shape[0] > 0
    acc_itse = acc_ise = acc_iae = acc_u2 = acc_tv = 0.0
    peak_u = peak_th = 0.0
    first_q = first_a = first_u2 = last_q = last_a = last_u2 = 0.0
    u_prev = 0.0
    dt = C[C_DT]
    for k in range(n + 1):
        t = stamp_seconds(k * dt_ns)
        xm = X[X_X]
        thm = X[X_TH]
        if sensors:
            nx = noise[k, 0] if noisy else 0.0
            nt = noise[k, 1] if noisy else 0.0
            xm, thm = measure(Q, xm, thm, nx, nt)
        u, s1, s2, S, g, xr, _vr = loop_step(L, C, st, counts, t, xm, thm, X[X_XD], X[X_THD])
        if g != 0:
            guards[g] += 1
        if record:
            row = out[k]
            row[0], row[1], row[2], row[3], row[4] = t, X[X_X], X[X_TH], X[X_XD], X[X_THD]
            row[5], row[6], row[7], row[8], row[9] = u, xr, s1, s2, S
        ex = X[X_X] - xr
        th = X[X_TH]
        qv = ex * ex + th * th
        av = abs(ex) + abs(th)
        u2 = u * u
        acc_itse += t * qv
        acc_ise += qv
        acc_iae += av
        acc_u2 += u2
        acc_tv += abs(u - (u if k == 0 else u_prev))
        u_prev = u
        peak_u = max(peak_u, abs(u))
        peak_th = max(peak_th, abs(th))
        if k == 0:
            first_q, first_a, first_u2 = qv, av, u2
        last_q, last_a, last_u2 = qv, av, u2
        if k < n:
            plant_step(P, X, u)
    # trapezoidal rule on the uniform grid: dt * (sum - (first + last) / 2)
    tn = n * dt
    if n == 0:
        summary[0] = summary[1] = summary[2] = summary[5] = 0.0
    else:
        summary[0] = 0.5 * dt * (acc_itse - 0.5 * tn * last_q)
        summary[1] = 0.5 * dt * (acc_ise - 0.5 * (first_q + last_q))
        summary[2] = dt * (acc_iae - 0.5 * (first_a + last_a))
        summary[5] = dt * (acc_u2 - 0.5 * (first_u2 + last_u2))
    summary[3] = peak_u
    summary[4] = peak_th
    summary[6] = acc_tv


@numba.njit(cache=True, parallel=True)
def run_batch(L: F64, C: F64, P: F64, Q: F64, init: F64, n: int, dt_ns: int, noise: F64, record: bool,
              out: F64, summary: F64, counts: I64, guards: I64) -> None:
    """run_member for every row (member) of the arrays, members spread over the cores."""
    for i in numba.prange(L.shape[0]):
        run_member(L[i], C[i], P[i], Q[i], init[i], n, dt_ns, noise[i], record, out[i], summary[i], counts[i],
                   guards[i])


def counter_array(members: int | None = None) -> I64:
    shape = (len(COUNTER_NAMES),) if members is None else (members, len(COUNTER_NAMES))
    return np.zeros(shape, dtype=np.int64)


def warm_up(*, batch: bool = False) -> None:
    """Load (or compile, the first time on this machine) the plant functions, and the batch if asked."""
    from ftsm_crane_control.core.kernel import warm_up as warm_control

    warm_control()
    P = np.zeros(PLANT_SIZE)
    P[[P_MP, P_MC, P_L, P_G, P_A, P_USAT, P_FC, P_FS, P_VS, P_SIGMA0, P_DT, P_SUBSTEPS]] = 1.0
    plant_step(P, np.zeros(STATE_SIZE), 0.0)
    dac_quantise(0.0, 1.0, 12.0)
    Q = np.ones(SENSOR_SIZE)
    measure(Q, 0.0, 0.0, 0.0, 0.0)
    to_raw(1.0, 0.0, 1.0, 0.0, 0.0)
    if batch:
        from ftsm_crane_control.core.kernel import LAW_SIZE, LOOP_SIZE

        L = np.ones((1, LAW_SIZE))
        C = np.ones((1, LOOP_SIZE))
        run_batch(L, C, P[None], Q[None], np.zeros((1, 4)), 1, 1000, np.zeros((1, 0, 2)), False,
                  np.zeros((1, 0, OUT_COLUMNS)), np.zeros((1, SUMMARY_SIZE)), counter_array(1),
                  np.zeros((1, GUARD_COMBINATIONS), dtype=np.int64))
