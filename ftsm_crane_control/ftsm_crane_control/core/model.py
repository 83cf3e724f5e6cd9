"""Gantry crane model: cart on a rail, point-mass payload on a rigid rope, DC motor drive.

State conventions (used everywhere in the project):
    x          cart position along the rail [m], positive in the direction of travel
    theta      swing angle of the rope from the vertical [rad], 0 = hanging straight down,
               positive when the payload lags behind a cart moving in +x
    x_dot      cart velocity [m/s]
    theta_dot  swing rate [rad/s]
    u          motor armature voltage [V]

Equations of motion (Lagrange, friction left out; see docs and shared paper notes):
    (mc + mp) x'' + mp l cos(theta) theta'' - mp l sin(theta) theta'^2 = F
    mp l cos(theta) x'' + mp l^2 theta''  + mp g l sin(theta)         = 0
    F = a u - c x',   a = kT / (Ra r) [N/V],   c = kT kb / (Ra r^2) [N s/m]

Solved as x'' = f1 + b1 u, theta'' = f2 + b2 u with
D = mp l^2 (mc + mp sin^2 theta).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from ftsm_crane_control.core import kernel
from ftsm_crane_control.errors import ControlError

__all__ = ["CraneParams", "crane_terms", "terms_function", "accelerations"]


@dataclass(frozen=True)
class CraneParams:
    """Physical constants of the crane. Defaults: Table 1 of the paper + documented motor choice."""

    mp: float = 2.24  # payload mass [kg]
    mc: float = 2.7  # cart mass [kg]
    l: float = 1.0  # rope length, pivot to payload centre [m]  # noqa: E741
    g: float = 9.8065  # gravity [m/s^2]
    kT: float = 0.05  # motor torque constant [N m/A]
    kb: float = 0.05  # motor back-EMF constant [V s/rad]
    Ra: float = 0.8  # armature resistance [ohm]
    r: float = 0.01  # pinion radius [m]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ControlError(f"crane parameter {f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0.0:
                raise ControlError(
                    f"crane parameter {f.name} must be a positive finite number, got {value!r}"
                )
            object.__setattr__(self, f.name, float(value))

    @property
    def a(self) -> float:
        """Force per volt at stall [N/V]."""
        return self.kT / (self.Ra * self.r)

    @property
    def c(self) -> float:
        """Back-EMF damping seen at the cart [N s/m]."""
        return self.kT * self.kb / (self.Ra * self.r * self.r)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], *, prefix: str = "") -> CraneParams:
        """Build from a flat mapping; unknown keys are ignored, missing keys take defaults."""
        names = {f.name for f in fields(cls)}
        picked = {n: values[prefix + n] for n in names if prefix + n in values}
        return cls(**picked)

    def replace(self, **changes: float) -> CraneParams:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ControlError(
                f"unknown crane parameter(s) {sorted(unknown)}; "
                f"known: {[f.name for f in fields(self)]}"
            )
        return CraneParams(**{**self.__dict__, **changes})


def terms_function(p: CraneParams) -> Callable[[float, float, float], tuple[float, float, float, float]]:
    """`crane_terms` with the constants of `p` bound once, for per-sample use in control loops."""
    mp, mc, l, g, a, c = p.mp, p.mc, p.l, p.g, p.a, p.c  # noqa: E741
    terms_k = kernel.crane_terms_k

    def terms(theta: float, x_dot: float, theta_dot: float) -> tuple[float, float, float, float]:
        return terms_k(mp, mc, l, g, a, c, float(theta), float(x_dot), float(theta_dot))

    return terms


def crane_terms(
    p: CraneParams, theta: float, x_dot: float, theta_dot: float
) -> tuple[float, float, float, float]:
    """Return (f1, f2, b1, b2) of x'' = f1 + b1 u, theta'' = f2 + b2 u (paper eq. 25, corrected)."""
    return terms_function(p)(theta, x_dot, theta_dot)


def accelerations(
    p: CraneParams, theta: float, x_dot: float, theta_dot: float, force: float, torque: float = 0.0
) -> tuple[float, float]:
    """(x'', theta'') for a net cart force [N] and a generalised swing torque [N m], motor excluded."""
    th = float(theta)
    return kernel.crane_accel(p.mp, p.mc, p.l, p.g, math.sin(th), math.cos(th), float(theta_dot), float(force),
                              float(torque))
