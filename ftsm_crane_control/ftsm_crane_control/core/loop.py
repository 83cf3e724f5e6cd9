"""The control loop: one object that turns a stamped sample into a voltage and its status.

It owns the velocity estimate, the move start (a pending move starts from the first plausible
position), the reference, the law and every guard around it, and the counters. No ROS: the
controller node converts a JointState to numbers, calls `step`, and publishes what it returns;
`ftsm_crane_sim.simulate` runs the same compiled step (`kernel.loop_step`) on the same packed
constants, so a lockstep run and `simulate` agree by construction.

Guards (each gives 0 V and a `law.Guard` bit, and clears by itself with the next sane sample):
a stamp not newer than the previous one or not finite (BAD_STATE), a stamp more than
`stamp_jump_limit` ahead (STAMP_JUMP: refused without moving the loop's clock, so one state
stamped far in the future locks nothing out), |theta| beyond `swing_limit`, |x_dot| or |theta_dot|
beyond what the crane can do (SWING_LIMIT, VELOCITY_LIMIT), NaN/inf and condition (14) inside the
law, the cart outside the soft track limits (TRACK_LIMIT), disabled (DISABLED); stale states
(STALE) and states without the joints (BAD_STATE) are reported by the node through `stale()` and
`bad_state()`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core import kernel as _k
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Guard, pack_law
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.errors import ControlError

__all__ = ["LoopConfig", "LoopOutput", "ControlLoop", "COUNTER_NAMES", "warm_up"]

COUNTER_NAMES = _k.COUNTER_NAMES
warm_up = _k.warm_up
_GUARD_OF = tuple(Guard(g) for g in range(_k.GUARD_COMBINATIONS))  # an index is cheaper than Guard(g)


@dataclass(frozen=True)
class LoopConfig:
    """Everything the loop needs besides the law: timing, velocity source, limits, trapezoid times."""

    dt: float = 1e-3  # nominal sample period [s]
    velocity: VelocitySource = VelocitySource.MEASURED
    velocity_cutoff_hz: float = 50.0  # low-pass cutoff of the velocity estimate [Hz]
    track_min: float = -math.inf  # soft track limits: outside them 0 V [m]
    track_max: float = math.inf
    swing_limit: float = 1.0  # working swing range [rad]; a potentiometer gone wild reads beyond it
    x_dot_limit: float = 5.0  # cart speed the crane cannot reach (no-load speed at 10 V is 2 m/s) [m/s]
    theta_dot_limit: float = 10.0  # swing rate the crane cannot reach (about 3 rad/s at 1 rad, l = 1 m) [rad/s]
    stamp_jump_limit: float = 10.0  # a stamp further ahead than this is refused [s]
    trapezoid_t1: float = 1.5  # [s] (Table 3)
    trapezoid_t2: float = 3.5  # [s] (Table 3)

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", as_enum(VelocitySource, self.velocity, "velocity_source"))
        for name in ("dt", "velocity_cutoff_hz", "swing_limit", "x_dot_limit", "theta_dot_limit",
                     "stamp_jump_limit", "trapezoid_t1", "trapezoid_t2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise ControlError(f"loop setting {name} must be a positive finite number, got {v!r}")
        if not self.track_min < self.track_max:
            raise ControlError(f"need track_min < track_max, got {self.track_min} and {self.track_max} m")
        if self.trapezoid_t1 > self.trapezoid_t2:
            raise ControlError(f"trapezoid needs t1 <= t2, got t1={self.trapezoid_t1}, t2={self.trapezoid_t2}")
        if self.stamp_jump_limit < self.dt:
            raise ControlError(f"stamp_jump_limit={self.stamp_jump_limit} s must be at least dt={self.dt} s")


def pack_loop(c: LoopConfig) -> npt.NDArray[np.float64]:
    """The loop's constants as the compiled kernel takes them (kernel.C_* indices)."""
    C = np.zeros(_k.LOOP_SIZE)
    C[_k.C_DT] = c.dt
    C[_k.C_ESTIMATED] = 1.0 if c.velocity is VelocitySource.ESTIMATED else 0.0
    C[_k.C_TAU] = 1.0 / (2.0 * math.pi * c.velocity_cutoff_hz)
    C[_k.C_TRACK_MIN], C[_k.C_TRACK_MAX] = c.track_min, c.track_max
    C[_k.C_SWING], C[_k.C_XDOT], C[_k.C_THDOT] = c.swing_limit, c.x_dot_limit, c.theta_dot_limit
    C[_k.C_JUMP] = c.stamp_jump_limit
    C[_k.C_T1], C[_k.C_T2] = c.trapezoid_t1, c.trapezoid_t2
    return C


def ref_code(kind: ReferenceKind) -> float:
    return _k.REF_STEP if kind is ReferenceKind.STEP else _k.REF_TRAPEZOID


class LoopOutput(NamedTuple):
    u: float  # commanded voltage [V], finite, within +-u_max
    s1: float
    s2: float
    S: float
    guard: Guard  # status bits; Guard.NONE = the law as is
    x_ref: float  # [m], NaN before the first move starts
    x_ref_dot: float  # [m/s]


class ControlLoop:
    """Estimator, move start, reference, law, guards and counters for one controller."""

    def __init__(self, config: ControllerConfig, settings: LoopConfig = LoopConfig(), *, enabled: bool = True,
                 move: tuple[ReferenceKind, float] | None = None) -> None:
        """`move`: the first move, started from the first plausible position; None holds that position."""
        self.config = config
        self.settings = settings
        self._L = pack_law(config)
        self._C = pack_loop(settings)
        self._counts = np.zeros(len(COUNTER_NAMES), dtype=np.int64)
        if move is None:
            self._st = _k.new_state(enabled, _k.PENDING_HOLD, _k.REF_STEP, 0.0)
        else:
            self._st = _k.new_state(enabled, _k.PENDING_MOVE, ref_code(move[0]), float(move[1]))
        self._step = _k.loop_step

    # --- the control step ------------------------------------------------------------------------

    def step(self, stamp: float, x: float, theta: float, x_dot: float = math.nan,
             theta_dot: float = math.nan) -> LoopOutput:
        """One sample: stamp [s], positions [m, rad], velocities [m/s, rad/s] (ignored when estimated)."""
        u, s1, s2, S, g, xr, vr = self._step(self._L, self._C, self._st, self._counts, float(stamp), float(x),
                                             float(theta), float(x_dot), float(theta_dot))
        return LoopOutput(u, s1, s2, S, _GUARD_OF[g], xr, vr)

    def stale(self) -> LoopOutput:
        """No state for too long (the node watches the wall clock): 0 V, counted."""
        self._counts[_k.N_STALE] += 1
        return LoopOutput(0.0, 0.0, 0.0, 0.0, Guard.STALE, math.nan, 0.0)

    def bad_state(self) -> LoopOutput:
        """A state that cannot be read (joints missing): 0 V, counted."""
        self._counts[_k.N_BAD] += 1
        return LoopOutput(0.0, 0.0, 0.0, 0.0, Guard.BAD_STATE, math.nan, 0.0)

    # --- commands --------------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        return bool(self._st[_k.S_ENABLED])

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self._st[_k.S_ENABLED] = 1.0 if on else 0.0

    def move(self, kind: ReferenceKind, target: float) -> None:
        """Start a move to target [m] from the position of the next plausible state."""
        self._st[_k.S_PENDING] = _k.PENDING_MOVE
        self._st[_k.S_PEND_KIND] = ref_code(kind)
        self._st[_k.S_PEND_TARGET] = float(target)

    def reset(self) -> None:
        """Forget the estimator and the last stamp (a restarted clock is accepted); hold the next position."""
        enabled = self.enabled
        self._st[:] = _k.new_state(enabled, _k.PENDING_HOLD, _k.REF_STEP, 0.0)

    def reconfigure(self, config: ControllerConfig, settings: LoopConfig) -> None:
        """New law and settings from the next sample on; the estimator restarts if its filter changed."""
        old = self.settings
        self.config, self.settings = config, settings
        self._L = pack_law(config)
        self._C = pack_loop(settings)
        if (old.dt, old.velocity, old.velocity_cutoff_hz) != (settings.dt, settings.velocity,
                                                               settings.velocity_cutoff_hz):
            self._st[_k.S_EX_HAVE:_k.S_ET_RATE + 1] = 0.0

    # --- what it knows ---------------------------------------------------------------------------

    @property
    def counters(self) -> dict[str, int]:
        return dict(zip(COUNTER_NAMES, (int(v) for v in self._counts), strict=True))

    @property
    def pending(self) -> tuple[ReferenceKind, float] | None:
        """The move waiting for its first position, (STEP, nan) for a hold; None when none waits."""
        st = self._st
        if st[_k.S_PENDING] == _k.PENDING_NONE:
            return None
        if st[_k.S_PENDING] == _k.PENDING_HOLD:
            return ReferenceKind.STEP, math.nan
        kind = ReferenceKind.STEP if st[_k.S_PEND_KIND] == _k.REF_STEP else ReferenceKind.TRAPEZOID
        return kind, float(st[_k.S_PEND_TARGET])

    @property
    def moves(self) -> int:
        """Moves started so far (holds not counted)."""
        return int(self._counts[_k.N_MOVES])

    @property
    def reference(self) -> tuple[float, float]:
        """(start, target) [m] of the active reference, NaN before the first one starts."""
        if not self._st[_k.S_REF]:
            return math.nan, math.nan
        return float(self._st[_k.S_REF_START]), float(self._st[_k.S_REF_TARGET])

    @property
    def reference_kind(self) -> ReferenceKind:
        """Profile of the active reference (a hold is a step to where the cart was)."""
        return ReferenceKind.STEP if self._st[_k.S_REF_KIND] == _k.REF_STEP else ReferenceKind.TRAPEZOID

    @property
    def last_stamp(self) -> float:
        """The last accepted stamp [s], NaN before the first."""
        return float(self._st[_k.S_LAST]) if self._st[_k.S_HAVE] else math.nan
