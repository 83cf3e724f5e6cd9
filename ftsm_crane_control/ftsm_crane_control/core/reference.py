"""Cart references: a step, and the trapezoidal-velocity profile of the paper's Table 3.

Each reference is evaluated at absolute time t [s] and returns (x_d [m], x_d' [m/s], x_d'' [m/s^2]).
Both start from any position `start` at time `t0`; before t0 they hold `start`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ftsm_crane_control.core import kernel
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.errors import ControlError

__all__ = ["ReferenceKind", "StepReference", "TrapezoidReference", "Reference", "make_reference"]


class ReferenceKind(enum.Enum):
    STEP = "step"
    TRAPEZOID = "trapezoid"


@dataclass(frozen=True)
class StepReference:
    start: float  # position before t0 [m]
    target: float  # position from t0 on [m]
    t0: float = 0.0  # time of the step [s]

    kind = ReferenceKind.STEP

    def __call__(self, t: float) -> tuple[float, float, float]:
        return kernel.reference_eval(kernel.REF_STEP, self.start, self.target, self.t0, 1.0, 1.0, float(t))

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
                raise ControlError(f"trapezoid {name} must be finite, got {getattr(self, name)!r}")
        if not 0.0 < self.t1 <= self.t2:
            raise ControlError(f"trapezoid needs 0 < t1 <= t2, got t1={self.t1}, t2={self.t2}")

    @property
    def accel(self) -> float:
        """Signed acceleration [m/s^2]; Table 3's a = 0.2857 for 1.5 m."""
        return (self.target - self.start) / (self.t1 * self.t2)

    @property
    def end_time(self) -> float:
        return self.t0 + self.t2 + self.t1

    kind = ReferenceKind.TRAPEZOID

    def __call__(self, t: float) -> tuple[float, float, float]:
        return kernel.reference_eval(kernel.REF_TRAPEZOID, self.start, self.target, self.t0, self.t1, self.t2,
                                     float(t))


Reference = StepReference | TrapezoidReference


def make_reference(
    kind: ReferenceKind | str, start: float, target: float, t0: float = 0.0, *, t1: float = 1.5, t2: float = 3.5
) -> Reference:
    kind = as_enum(ReferenceKind, kind, "reference")
    if not (math.isfinite(start) and math.isfinite(target)):
        raise ControlError(f"reference start and target must be finite, got {start!r}, {target!r}")
    if kind is ReferenceKind.STEP:
        return StepReference(start, target, t0)
    return TrapezoidReference(start, target, t0, t1, t2)
