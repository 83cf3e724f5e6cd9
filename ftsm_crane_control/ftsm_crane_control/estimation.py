"""Velocity from sampled positions: backward difference then a first-order low-pass (paper sec. 5.1)."""

from __future__ import annotations

import enum
import math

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
