"""Potentiometers read by an ADC (paper eq. 41): raw = zeta1 * q + zeta2 [counts].

The map forward plays the sensor (the simulator, the virtual MCU), the map inverted turns raw
counts back into metres or radians on the host (the serial bridge, the firmware's configuration);
`fit_potentiometer` finds zeta1 and zeta2 by least squares from readings at known positions
(`ftsm-crane calibrate`). The crane package owns it because the hardware path needs it without the
simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core import kernel
from ftsm_crane_control.errors import ControlError

__all__ = ["Potentiometer", "CART_POT", "SWING_POT", "Fit", "fit_potentiometer"]


@dataclass(frozen=True)
class Potentiometer:
    gain: float  # zeta1 [counts per m or per rad]
    offset: float  # zeta2 [counts]
    bits: int = 12  # ADC resolution; readings clip to 0 .. 2**bits - 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0.0):
            raise ControlError(f"potentiometer gain must be finite and non-zero, got {self.gain!r}")
        if not math.isfinite(self.offset):
            raise ControlError(f"potentiometer offset must be finite, got {self.offset!r}")
        if not (isinstance(self.bits, int) and 1 <= self.bits <= 24):
            raise ControlError(f"ADC bits must be an integer in 1..24, got {self.bits!r}")

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1

    def to_raw(self, q: float, noise: float = 0.0) -> int:
        """ADC count for a true position q, with additive noise in counts, rounded and clipped."""
        return int(kernel.to_raw(self.gain, self.offset, float(self.full_scale), float(q), float(noise)))

    def from_raw(self, raw: float) -> float:
        return (raw - self.offset) / self.gain

    @property
    def resolution(self) -> float:
        """One count in metres or radians."""
        return 1.0 / abs(self.gain)


# The shipped calibration: the simulator's sensors and the bridge's defaults, so the two agree.
CART_POT = Potentiometer(gain=1800.0, offset=200.0)  # 2 m of track over 12 bits
SWING_POT = Potentiometer(gain=869.0, offset=2048.0)  # 270-degree pot, centred


@dataclass(frozen=True)
class Fit:
    gain: float  # zeta1
    offset: float  # zeta2
    rms_residual: float  # [counts]
    max_residual: float  # [counts]


def fit_potentiometer(
    positions: npt.ArrayLike, raw: npt.ArrayLike
) -> Fit:
    """Least-squares fit of raw = gain * position + offset."""
    q = np.asarray(positions, dtype=float)
    y = np.asarray(raw, dtype=float)
    if q.shape != y.shape or q.ndim != 1:
        raise ControlError(
            f"positions and raw readings must be 1-D and of equal length, got {q.shape} and {y.shape}")
    if q.size < 2 or np.ptp(q) == 0.0:
        raise ControlError("need readings at two or more distinct positions to fit a potentiometer")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(y))):
        raise ControlError("positions and raw readings must be finite numbers")
    A = np.column_stack([q, np.ones_like(q)])
    (gain, offset), *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - (gain * q + offset)
    return Fit(float(gain), float(offset), float(np.sqrt(np.mean(res**2))), float(np.max(np.abs(res))))
