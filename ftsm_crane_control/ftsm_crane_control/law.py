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

from ftsm_crane_control.choices import as_enum
from ftsm_crane_control.errors import ControlError
from ftsm_crane_control.model import CraneParams, terms_function

__all__ = ["Law", "Switching", "Guard", "Gains", "ControllerConfig", "ControlOutput", "SlidingModeController"]


class Law(enum.Enum):
    FTSM = "ftsm"
    TSM = "tsm"
    SMC = "smc"


class Switching(enum.Enum):
    SGN = "sgn"  # eta sgn(S), as in the paper
    SAT = "sat"  # eta sat(S / phi), boundary layer against chattering


class Guard(enum.IntFlag):
    """Why the output is not the plain control law. NONE means the law was applied as is."""

    NONE = 0
    SATURATED = 1  # |u| clipped to u_max
    NONFINITE_INPUT = 2  # NaN or inf in state or reference: u = 0
    SINGULAR = 4  # |k1 b1 + k2 b2| below its margin (condition 14): u = 0
    NONFINITE_OUTPUT = 8  # arithmetic overflow: u = 0

    def names(self) -> list[str]:
        """Lower-case names of the guards set, in bit order."""
        return [str(g.name).lower() for g in _SINGLE_GUARDS if self & g]

    def describe(self) -> str:
        return "|".join(self.names()) or "ok"


_SINGLE_GUARDS = (Guard.SATURATED, Guard.NONFINITE_INPUT, Guard.SINGULAR, Guard.NONFINITE_OUTPUT)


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


_ZERO_NONFINITE = ControlOutput(0.0, 0.0, 0.0, 0.0, Guard.NONFINITE_INPUT)


class SlidingModeController:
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
