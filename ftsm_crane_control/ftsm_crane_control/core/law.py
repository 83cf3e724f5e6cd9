"""Hierarchical sliding-mode control law (paper eq. 12-15, 37-40, corrected).

Errors: e1 = x - x_d, e2 = theta (theta_d = 0); sig(e)^r = sign(e) |e|^r.
First layer, one of
    FTSM  s_i = e_i' + beta_i sig(e_i)^(q_i/p_i) + alpha_i e_i
    TSM   s_i = e_i' + beta_i sig(e_i)^(q_i/p_i)
    SMC   s_i = e_i' + alpha_i e_i
Second layer S = k1 s1 + k2 s2, and
    u = -(u1 + u2 + u3) / (k1 b1 + k2 b2)
    u1 = k1 (f1 + d1 - x_d''),  u2 = k2 (f2 + d2),  u3 = eta sw(S) + K S
where d_i is the time derivative of the non-e_i' part of s_i and sw is sgn or sat(S/phi).

Choices where the paper is silent (documented in README):
- |e|^(q/p - 1) is unbounded at e = 0; |e| is floored at `e_floor` in that factor only.
- TSM uses the q_i, p_i fields for the paper's nu_i, rho_i.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core import kernel as _k
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.errors import ControlError

__all__ = ["Law", "Switching", "Guard", "Gains", "ControllerConfig", "ControlOutput", "SlidingModeController",
           "pack_law"]


class Law(enum.Enum):
    FTSM = "ftsm"
    TSM = "tsm"
    SMC = "smc"


class Switching(enum.Enum):
    SGN = "sgn"  # eta sgn(S), as in the paper
    SAT = "sat"  # eta sat(S / phi), boundary layer against chattering


class Guard(enum.IntFlag):
    """Why the output is not the plain control law (the status bits of every controller output,
    defined here once). NONE means the law was applied as is; every other bit but SATURATED means 0 V."""

    NONE = 0
    SATURATED = 1  # |u| clipped to u_max
    NONFINITE_INPUT = 2  # NaN or inf in state or reference: u = 0
    SINGULAR = 4  # |k1 b1 + k2 b2| below its margin (condition 14): u = 0
    NONFINITE_OUTPUT = 8  # arithmetic overflow: u = 0
    # bits of the control loop (loop.ControlLoop) around the law
    DISABLED = 16  # controller disabled: 0 V
    STALE = 32  # no state within state_timeout (wall clock): 0 V
    TRACK_LIMIT = 64  # cart outside the soft track limits: 0 V
    BAD_STATE = 128  # stamp not newer than the previous one (or not finite), or joints missing: 0 V
    SWING_LIMIT = 256  # |theta| beyond the working range (a broken potentiometer?): 0 V (firmware too)
    UNCONFIGURED = 512  # firmware only: no valid configuration yet: 0 V
    STAMP_JUMP = 1024  # stamp further ahead of the previous one than stamp_jump_limit: refused, 0 V
    VELOCITY_LIMIT = 2048  # |x_dot| or |theta_dot| beyond what the crane can do: 0 V

    def names(self) -> list[str]:
        """Lower-case names of the guards set, in bit order."""
        return [str(g.name).lower() for g in _SINGLE_GUARDS if self & g]

    def describe(self) -> str:
        return "|".join(self.names()) or "ok"


_SINGLE_GUARDS = tuple(Guard(1 << i) for i in range(12))
_LAW_GUARD_OF = tuple(Guard(g) for g in range(16))  # the law sets bits 1..8 only; an index beats Guard(g)


def _is_odd_positive_int(v: float) -> bool:
    return float(v).is_integer() and int(v) > 0 and int(v) % 2 == 1


@dataclass(frozen=True)
class Gains:
    """Controller gains. Defaults: the paper's Table 1 (FTSM)."""

    law: Law = Law.FTSM
    alpha1: float = 1.75  # linear term of s1 [1/s]         (FTSM, SMC)
    alpha2: float = 0.01  # linear term of s2 [1/s]         (FTSM, SMC)
    beta1: float = 0.8  # terminal term of s1 [m^(1-q/p)/s] (FTSM, TSM)
    beta2: float = 0.4  # terminal term of s2                 (FTSM, TSM)
    q1: int = 9  # odd, q1 < p1                               (FTSM, TSM)
    p1: int = 11
    q2: int = 7
    p2: int = 9
    k1: float = 6.8  # weight of s1 in S
    k2: float = 5.4  # weight of s2 in S
    eta: float = 0.5  # switching gain
    K: float = 1.0  # proportional reaching gain [1/s]
    switching: Switching = Switching.SGN
    phi: float = 0.05  # boundary-layer width for sat(S/phi)

    def __post_init__(self) -> None:
        law = as_enum(Law, self.law, "law")
        object.__setattr__(self, "law", law)
        object.__setattr__(self, "switching", as_enum(Switching, self.switching, "switching"))
        for f in fields(self):
            if f.name in ("law", "switching"):
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ControlError(f"gain {f.name} must be a finite number, got {v!r}")
        uses_alpha = law in (Law.FTSM, Law.SMC)
        uses_beta = law in (Law.FTSM, Law.TSM)
        positive = ["k1", "k2", "eta", "K", "phi"]
        positive += ["alpha1", "alpha2"] if uses_alpha else []
        positive += ["beta1", "beta2"] if uses_beta else []
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ControlError(f"gain {name} must be > 0 for law {law.value}, got {getattr(self, name)!r}")
        if uses_beta:
            for q, p in (("q1", "p1"), ("q2", "p2")):
                qv, pv = getattr(self, q), getattr(self, p)
                if not (_is_odd_positive_int(qv) and _is_odd_positive_int(pv)):
                    raise ControlError(
                        f"{q}={qv!r} and {p}={pv!r} must be positive odd integers (e.g. {q}=9, {p}=11)"
                    )
                if not qv < pv:
                    raise ControlError(f"{q}={qv} must be smaller than {p}={pv} so that {q}/{p} < 1")
                object.__setattr__(self, q, int(qv))
                object.__setattr__(self, p, int(pv))
        if self.k1 == self.k2:
            raise ControlError(f"k1 and k2 must differ (paper eq. 13 requires k1 != k2), both are {self.k1}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Gains:
        names = {f.name for f in fields(cls)}
        return cls(**{n: values[n] for n in names if n in values})

    def replace(self, **changes: Any) -> Gains:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ControlError(f"unknown gain(s) {sorted(unknown)}; known: {[f.name for f in fields(self)]}")
        return Gains(**{**self.__dict__, **changes})


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the control law needs besides the measured state and the reference."""

    gains: Gains = Gains()
    model: CraneParams = CraneParams()  # the controller's nominal crane, not necessarily the plant
    u_max: float = 10.0  # output limit [V]
    theta_max: float = 1.0  # working swing range over which condition (14) must hold [rad]
    singularity_margin: float = 0.05  # min |k1 l - k2 cos(theta)| / (k1 l) accepted (condition 14)
    e_floor: float = 1e-5  # floor of |e| inside |e|^(q/p-1) [m or rad]

    def __post_init__(self) -> None:
        for name in ("u_max", "theta_max", "e_floor"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0.0:
                raise ControlError(f"{name} must be a positive finite number, got {v!r}")
        if not 0.0 < self.theta_max < math.pi / 2:
            raise ControlError(f"theta_max must be in (0, pi/2) rad, got {self.theta_max}")
        if not 0.0 <= self.singularity_margin < 1.0:
            raise ControlError(f"singularity_margin must be in [0, 1), got {self.singularity_margin}")
        k1, k2, l = self.gains.k1, self.gains.k2, self.model.l  # noqa: E741
        # k1 b1 + k2 b2 = a mp l (k1 l - k2 cos theta) / D, monotonic in |theta| on [0, pi/2).
        ends = (k1 * l - k2, k1 * l - k2 * math.cos(self.theta_max))
        worst = min(abs(ends[0]), abs(ends[1])) if ends[0] * ends[1] > 0 else 0.0
        if worst < self.singularity_margin * k1 * l:
            raise ControlError(
                f"condition (14) fails: k1*l - k2*cos(theta) comes within {worst:.3g} of zero for "
                f"|theta| <= {self.theta_max} rad (k1={k1}, k2={k2}, model l={l} m; need at least "
                f"{self.singularity_margin} * k1 * l = {self.singularity_margin * k1 * l:.3g}). "
                f"Choose k1 * l clearly above k2, e.g. k1 > {k2 / l * (1 + 2 * self.singularity_margin):.3g}"
            )


class ControlOutput(NamedTuple):
    u: float  # commanded voltage [V], always finite and within +-u_max
    s1: float
    s2: float
    S: float
    guard: Guard


def pack_law(config: ControllerConfig) -> npt.NDArray[np.float64]:
    """The law's constants as the compiled kernel takes them (kernel.L_* indices)."""
    g = config.gains
    m = config.model
    L = np.zeros(_k.LAW_SIZE)
    L[_k.L_A1] = g.alpha1 if g.law is not Law.TSM else 0.0
    L[_k.L_A2] = g.alpha2 if g.law is not Law.TSM else 0.0
    L[_k.L_B1] = g.beta1 if g.law is not Law.SMC else 0.0
    L[_k.L_B2] = g.beta2 if g.law is not Law.SMC else 0.0
    L[_k.L_R1] = g.q1 / g.p1
    L[_k.L_R2] = g.q2 / g.p2
    L[_k.L_K1], L[_k.L_K2], L[_k.L_ETA], L[_k.L_KS], L[_k.L_PHI] = g.k1, g.k2, g.eta, g.K, g.phi
    L[_k.L_SAT] = 1.0 if g.switching is Switching.SAT else 0.0
    L[_k.L_K1L] = g.k1 * m.l
    L[_k.L_DEN_MIN] = config.singularity_margin * (g.k1 * m.l)
    L[_k.L_E_FLOOR] = config.e_floor
    L[_k.L_U_MAX] = config.u_max
    L[_k.L_MP], L[_k.L_MC], L[_k.L_L], L[_k.L_G], L[_k.L_A], L[_k.L_C] = m.mp, m.mc, m.l, m.g, m.a, m.c
    return L


class SlidingModeController:
    """Stateless evaluation of the hierarchical sliding-mode law for one sample (kernel.law_eval)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.packed = pack_law(config)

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
        u, s1, s2, S, guard = _k.law_eval(self.packed, float(x), float(theta), float(x_dot), float(theta_dot),
                                          float(x_ref), float(x_ref_dot), float(x_ref_ddot))
        return ControlOutput(u, s1, s2, S, _LAW_GUARD_OF[guard])
