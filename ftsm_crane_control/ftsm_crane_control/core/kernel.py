"""The compiled control kernel: the crane's equations, the three laws, the references, the velocity
estimate and the control-loop step, each written once (numba, `cache=True`).

Everything here works on float64 arrays of packed constants (built by `pack_law`, `pack_loop`) and
plain floats, so the same functions run inside the simulator's compiled loop, inside the batch's
parallel loop, and behind the Python objects the nodes use (`law.SlidingModeController`,
`loop.ControlLoop`). No fastmath: IEEE arithmetic in source order, so a batch member, a single run
and a node's answer are equal bit for bit.

State conventions: ftsm_crane_control.core.model. Guard bits: ftsm_crane_control.core.law.Guard (the
integer constants below are its values, checked by the tests).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt
from numba.misc.appdirs import AppDirs

__all__ = ["jit", "cache_dir", "warm_up", "crane_accel", "crane_terms_k", "law_eval", "reference_eval",
           "estimator_update", "loop_step", "new_state", "to_raw", "LAW_SIZE", "LOOP_SIZE", "STATE_SIZE",
           "COUNTER_NAMES", "GUARD_COMBINATIONS", "C_DT", "PENDING_MOVE"]

F = TypeVar("F", bound=Callable[..., Any])
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


def cache_dir() -> str:
    """Where the compiled kernel is cached: NUMBA_CACHE_DIR when set, else beside the sources
    (__pycache__), else numba's per-user cache (~/.cache/numba, for a read-only ROS install),
    else a per-user folder in the temporary directory (set here, so caching never fails)."""
    config: Any = numba.config  # its attributes are set at run time, unknown to mypy
    if config.CACHE_DIR:
        return str(config.CACHE_DIR)
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")
    if _writable(here):
        return here
    user = AppDirs(appname="numba", appauthor=False).user_cache_dir  # type: ignore[no-untyped-call]
    if _writable(user):
        return str(user)
    config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"ftsm-crane-numba-{os.getuid()}")
    return str(config.CACHE_DIR)


def jit(fn: F) -> F:
    """numba's njit with an on-disk cache (see `cache_dir`): compiled once per machine, loaded after."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))


CACHE_DIR = cache_dir()

# --- guard bits (the values of law.Guard; written here as plain ints for the compiled code) --------
G_SATURATED = 1
G_NONFINITE_INPUT = 2
G_SINGULAR = 4
G_NONFINITE_OUTPUT = 8
G_DISABLED = 16
G_STALE = 32
G_TRACK_LIMIT = 64
G_BAD_STATE = 128
G_SWING_LIMIT = 256
G_UNCONFIGURED = 512  # the firmware's (ftsm_law.h); the host loop never sets it
G_STAMP_JUMP = 1024
G_VELOCITY_LIMIT = 2048
GUARD_COMBINATIONS = 4096  # every combination of the bits above indexes a counter table

# --- law constants, pack_law ------------------------------------------------------------------
L_A1, L_A2, L_B1, L_B2, L_R1, L_R2, L_K1, L_K2, L_ETA, L_KS, L_PHI, L_SAT = range(12)
L_K1L, L_DEN_MIN, L_E_FLOOR, L_U_MAX = range(12, 16)
L_MP, L_MC, L_L, L_G, L_A, L_C = range(16, 22)  # the controller's crane model
LAW_SIZE = 22

# --- loop constants, pack_loop ------------------------------------------------------------------
C_DT, C_ESTIMATED, C_TAU, C_TRACK_MIN, C_TRACK_MAX, C_SWING, C_XDOT, C_THDOT, C_JUMP, C_T1, C_T2 = range(11)
LOOP_SIZE = 11

# --- loop state ------------------------------------------------------------------------------
S_HAVE, S_LAST = 0, 1  # a stamp accepted before, and that stamp [s]
S_EX_HAVE, S_EX_LAST, S_EX_RATE, S_ET_HAVE, S_ET_LAST, S_ET_RATE = range(2, 8)  # estimators x, theta
S_PENDING, S_PEND_KIND, S_PEND_TARGET = 8, 9, 10  # pending: 0 none, 1 hold, 2 move to target
S_REF, S_REF_KIND, S_REF_START, S_REF_TARGET, S_REF_T0 = range(11, 16)  # active reference
S_ENABLED = 16
STATE_SIZE = 17
PENDING_NONE, PENDING_HOLD, PENDING_MOVE = 0.0, 1.0, 2.0
REF_STEP, REF_TRAPEZOID = 0.0, 1.0

# --- loop counters ----------------------------------------------------------------------------
COUNTER_NAMES = ("samples", "late", "missed", "saturated", "singular", "nonfinite", "stale", "track_limit",
                 "bad_state", "stamp_backwards", "moves", "stamp_jump", "swing_limit", "velocity_limit")
(N_SAMPLES, N_LATE, N_MISSED, N_SATURATED, N_SINGULAR, N_NONFINITE, N_STALE, N_TRACK, N_BAD, N_BACKWARDS,
 N_MOVES, N_JUMP, N_SWING, N_VELOCITY) = range(len(COUNTER_NAMES))


@jit
def crane_accel(mp: float, mc: float, l: float, g: float, s: float, co: float, theta_dot: float,  # noqa: E741
                force: float, torque: float) -> tuple[float, float]:
    """(x'' [m/s^2], theta'' [rad/s^2]) of the Lagrange equations (model.py) for the net cart force
    [N] and generalised swing torque [N m], with s = sin(theta), co = cos(theta)."""
    mpl = mp * l
    D = mpl * l * (mc + mp * s * s)  # mass-matrix determinant, > 0
    r1 = force + mpl * s * theta_dot * theta_dot  # cart row: force + centripetal reaction
    r2 = torque - mp * g * l * s  # swing row: torque + gravity
    return (mpl * l * r1 - mpl * co * r2) / D, (-mpl * co * r1 + (mc + mp) * r2) / D


@jit
def crane_terms_k(mp: float, mc: float, l: float, g: float, a: float, c: float,  # noqa: E741
                  theta: float, x_dot: float, theta_dot: float) -> tuple[float, float, float, float]:
    """(f1, f2, b1, b2) of x'' = f1 + b1 u, theta'' = f2 + b2 u (paper eq. 25, corrected): the
    accelerations at u = 0, and the input column a * (first column of the inverse mass matrix)."""
    s = math.sin(theta)
    co = math.cos(theta)
    f1, f2 = crane_accel(mp, mc, l, g, s, co, theta_dot, -c * x_dot, 0.0)
    mpl = mp * l
    D = mpl * l * (mc + mp * s * s)
    return f1, f2, mpl * l * a / D, -mpl * co * a / D


@jit
def law_eval(L: F64, x: float, theta: float, x_dot: float, theta_dot: float, x_ref: float, x_ref_dot: float,
             x_ref_ddot: float) -> tuple[float, float, float, float, int]:
    """(u [V], s1, s2, S, guard bits) of the hierarchical sliding-mode law (law.py) with its guards."""
    # One check for all inputs: a sum is finite only if every term is (sums beyond 1e308 count too).
    if not math.isfinite(x + theta + x_dot + theta_dot + x_ref + x_ref_dot + x_ref_ddot):
        return 0.0, 0.0, 0.0, 0.0, G_NONFINITE_INPUT
    k1 = L[L_K1]
    k2 = L[L_K2]
    a1 = L[L_A1]
    a2 = L[L_A2]
    e1 = x - x_ref
    de1 = x_dot - x_ref_dot
    e2 = theta
    de2 = theta_dot
    s1 = de1 + a1 * e1
    s2 = de2 + a2 * e2
    d1 = a1 * de1
    d2 = a2 * de2
    b1 = L[L_B1]
    if b1 != 0.0:  # FTSM and TSM: the terminal terms, |e| floored inside |e|^(q/p - 1)
        b2 = L[L_B2]
        r1 = L[L_R1]
        r2 = L[L_R2]
        ae1 = abs(e1)
        ae2 = abs(e2)
        p1 = ae1**r1
        p2 = ae2**r2
        s1 += b1 * math.copysign(p1, e1)
        s2 += b2 * math.copysign(p2, e2)
        floor = L[L_E_FLOOR]
        # |e|^(r - 1) = |e|^r / |e| above the floor: one pow per error instead of two
        d1 += b1 * r1 * (p1 / ae1 if ae1 > floor else floor ** (r1 - 1.0)) * de1
        d2 += b2 * r2 * (p2 / ae2 if ae2 > floor else floor ** (r2 - 1.0)) * de2
    S = k1 * s1 + k2 * s2
    # k1 b1 + k2 b2 = a mp l (k1 l - k2 cos theta) / D with a positive factor: guard the bracket.
    if abs(L[L_K1L] - k2 * math.cos(theta)) < L[L_DEN_MIN]:
        return 0.0, s1, s2, S, G_SINGULAR
    f1, f2, g1, g2 = crane_terms_k(L[L_MP], L[L_MC], L[L_L], L[L_G], L[L_A], L[L_C], theta, x_dot, theta_dot)
    if L[L_SAT] != 0.0:
        sw = S / L[L_PHI]
        sw = 1.0 if sw > 1.0 else (-1.0 if sw < -1.0 else sw)
    else:
        sw = 1.0 if S > 0.0 else (-1.0 if S < 0.0 else 0.0)
    u = -(k1 * (f1 + d1 - x_ref_ddot) + k2 * (f2 + d2) + L[L_ETA] * sw + L[L_KS] * S) / (k1 * g1 + k2 * g2)
    if not math.isfinite(u + S):
        return 0.0, 0.0, 0.0, 0.0, G_NONFINITE_OUTPUT
    u_max = L[L_U_MAX]
    if u > u_max:
        return u_max, s1, s2, S, G_SATURATED
    if u < -u_max:
        return -u_max, s1, s2, S, G_SATURATED
    return u, s1, s2, S, 0


@jit
def reference_eval(kind: float, start: float, target: float, t0: float, t1: float, t2: float,
                   t: float) -> tuple[float, float, float]:
    """(x_d [m], x_d' [m/s], x_d'' [m/s^2]) at time t of a step or the trapezoid of Table 3 (reference.py)."""
    if kind == REF_STEP:
        return (target if t >= t0 else start), 0.0, 0.0
    a = (target - start) / (t1 * t2)
    tau = t - t0
    if tau <= 0.0:
        return start, 0.0, 0.0
    if tau <= t1:
        return start + 0.5 * a * tau * tau, a * tau, a
    if tau <= t2:
        return start + 0.5 * a * t1 * t1 + a * t1 * (tau - t1), a * t1, 0.0
    if tau <= t2 + t1:
        d = tau - t2
        return start + 0.5 * a * t1 * t1 + a * t1 * (t2 - t1) + a * t1 * d - 0.5 * a * d * d, a * (t1 - d), -a
    return target, 0.0, 0.0


@jit
def estimator_update(st: F64, i: int, q: float, h: float, tau: float) -> float:
    """Backward difference over h [s] then a first-order low-pass of time constant tau [s]
    (estimation.py); st[i:i+3] holds (have last, last q, filtered rate). Non-finite q is skipped."""
    if not math.isfinite(q):
        return float(st[i + 2])
    if st[i] == 0.0:
        st[i] = 1.0
        st[i + 1] = q
        return 0.0
    raw = (q - st[i + 1]) / h
    st[i + 1] = q
    # Backward-Euler discretisation of tau y' + y = raw: stable for any cutoff and step.
    st[i + 2] += h / (tau + h) * (raw - st[i + 2])
    return float(st[i + 2])


@jit
def loop_step(L: F64, C: F64, st: F64, n: I64, stamp: float, x: float, theta: float, x_dot: float,
              theta_dot: float) -> tuple[float, float, float, float, int, float, float]:
    """One control period (loop.py): guards on the stamp, the velocity estimate, the move start,
    the reference, plausibility, the law, track limits and enable. Returns (u [V], s1, s2, S,
    guard bits, x_ref [m], x_ref' [m/s]); updates the state st and the counters n."""
    nan = math.nan
    if not math.isfinite(stamp):
        n[N_BAD] += 1
        return 0.0, 0.0, 0.0, 0.0, G_BAD_STATE, nan, 0.0
    dt = C[C_DT]
    have = st[S_HAVE] != 0.0
    last = st[S_LAST]
    if have and not stamp > last:  # replayed, duplicated or reordered: refused, nothing learnt from it
        n[N_BACKWARDS] += 1
        return 0.0, 0.0, 0.0, 0.0, G_BAD_STATE, nan, 0.0
    if have and stamp - last > C[C_JUMP]:  # refused without moving the clock, so no lock-out
        n[N_JUMP] += 1
        return 0.0, 0.0, 0.0, 0.0, G_STAMP_JUMP, nan, 0.0
    h = dt
    if have:
        h = stamp - last
        if h > 1.5 * dt:
            n[N_LATE] += 1
            missed = int(round(h / dt)) - 1
            if missed > 0:
                n[N_MISSED] += missed
    st[S_HAVE] = 1.0
    st[S_LAST] = stamp
    n[N_SAMPLES] += 1
    if C[C_ESTIMATED] != 0.0:
        tau = C[C_TAU]
        x_dot = estimator_update(st, S_EX_HAVE, x, h, tau)
        theta_dot = estimator_update(st, S_ET_HAVE, theta, h, tau)
    guard = 0
    if math.isfinite(x + theta + x_dot + theta_dot):  # NaN and inf are the law's NONFINITE_INPUT
        if abs(theta) > C[C_SWING]:
            guard |= G_SWING_LIMIT
        if abs(x_dot) > C[C_XDOT] or abs(theta_dot) > C[C_THDOT]:
            guard |= G_VELOCITY_LIMIT
    if st[S_PENDING] != PENDING_NONE and guard == 0 and math.isfinite(x):
        if st[S_PENDING] == PENDING_HOLD:
            st[S_REF_KIND] = REF_STEP
            st[S_REF_TARGET] = x
        else:
            st[S_REF_KIND] = st[S_PEND_KIND]
            st[S_REF_TARGET] = st[S_PEND_TARGET]
            n[N_MOVES] += 1
        st[S_REF] = 1.0
        st[S_REF_START] = x
        st[S_REF_T0] = stamp
        st[S_PENDING] = PENDING_NONE
    xr = nan
    vr = 0.0
    ar = 0.0
    if st[S_REF] != 0.0:
        xr, vr, ar = reference_eval(st[S_REF_KIND], st[S_REF_START], st[S_REF_TARGET], st[S_REF_T0], C[C_T1],
                                    C[C_T2], stamp)
    if guard != 0:  # implausible: the law is not evaluated on it
        if guard & G_SWING_LIMIT:
            n[N_SWING] += 1
        if guard & G_VELOCITY_LIMIT:
            n[N_VELOCITY] += 1
        u = 0.0
        s1 = s2 = S = 0.0
    else:
        u, s1, s2, S, guard = law_eval(L, x, theta, x_dot, theta_dot, xr, vr, ar)
        if guard & G_SATURATED:
            n[N_SATURATED] += 1
        if guard & G_SINGULAR:
            n[N_SINGULAR] += 1
        if guard & (G_NONFINITE_INPUT | G_NONFINITE_OUTPUT):
            n[N_NONFINITE] += 1
    if math.isfinite(x) and not C[C_TRACK_MIN] <= x <= C[C_TRACK_MAX]:
        n[N_TRACK] += 1
        u = 0.0
        guard |= G_TRACK_LIMIT
    if st[S_ENABLED] == 0.0:
        u = 0.0
        guard |= G_DISABLED
    return u, s1, s2, S, guard, xr, vr


@jit
def to_raw(gain: float, offset: float, full_scale: float, q: float, noise: float) -> float:
    """ADC count of a potentiometer (eq. 41) for a true position q, noise in counts; rounded, clipped."""
    raw = gain * q + offset + noise
    if not math.isfinite(raw):
        return 0.0
    raw = np.rint(raw)
    return 0.0 if raw < 0.0 else (full_scale if raw > full_scale else raw)


@jit
def new_state(enabled: bool, pending: float, kind: float, target: float) -> F64:
    """A fresh loop state: no stamp yet, estimators empty, a `pending` move (PENDING_*) of `kind`
    (REF_*) to `target` [m]."""
    st = np.zeros(STATE_SIZE)
    st[S_PENDING] = pending
    st[S_PEND_KIND] = kind
    st[S_PEND_TARGET] = target
    st[S_ENABLED] = 1.0 if enabled else 0.0
    return st


def warm_up() -> None:
    """Load (or compile, the first time on this machine) the loop step, so that no control period
    pays for it; the other functions load at their first call. The nodes call it before their first
    sample."""
    L = np.zeros(LAW_SIZE)
    L[[L_K1, L_PHI, L_U_MAX, L_MP, L_MC, L_L, L_G, L_A, L_K1L]] = 1.0
    L[L_K2] = 0.5
    C = np.zeros(LOOP_SIZE)
    C[[C_DT, C_TAU, C_TRACK_MAX, C_SWING, C_XDOT, C_THDOT, C_JUMP, C_T1, C_T2]] = 1.0
    st = new_state(True, PENDING_HOLD, REF_STEP, 0.0)
    loop_step(L, C, st, np.zeros(len(COUNTER_NAMES), dtype=np.int64), 0.0, 0.0, 0.0, 0.0, 0.0)
