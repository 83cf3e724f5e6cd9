"""Velocity from sampled positions: backward difference then a first-order low-pass (paper sec. 5.1)."""

from __future__ import annotations

import enum
import math

import numpy as np

from ftsm_crane_control.core import kernel
from ftsm_crane_control.errors import ControlError

__all__ = ["VelocityEstimator", "VelocitySource"]


class VelocitySource(enum.Enum):
    """Where the controller's velocities come from."""

    MEASURED = "measured"  # the plant's true velocities (ideal tachometers, the paper's simulation)
    ESTIMATED = "estimated"  # finite difference + low-pass of the measured positions (hardware)


class VelocityEstimator:
    """q' ~ (q(t) - q(t - Ts)) / Ts, filtered by a discrete first-order low-pass of cutoff fc."""

    def __init__(self, ts: float, cutoff_hz: float) -> None:
        if not (math.isfinite(ts) and ts > 0.0):
            raise ControlError(f"sample period must be > 0 s, got {ts!r}")
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ControlError(f"velocity filter cutoff must be > 0 Hz, got {cutoff_hz!r}")
        self.ts = ts
        self._tau = 1.0 / (2.0 * math.pi * cutoff_hz)  # filter time constant [s]
        self._st = np.zeros(3)  # have last, last q, filtered rate (kernel.estimator_update)

    def reset(self) -> None:
        self._st[:] = 0.0

    def update(self, q: float, dt: float | None = None) -> float:
        """Feed one sample; dt overrides Ts when samples are irregular. Returns the filtered rate."""
        h = self.ts if dt is None or not dt > 0.0 else dt
        return float(kernel.estimator_update(self._st, 0, float(q), float(h), self._tau))
