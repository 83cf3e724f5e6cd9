"""Potentiometers read by an ADC (paper eq. 41): raw = zeta1 * q + zeta2 [counts], plus noise.

The same linear map, inverted, turns raw counts back into metres or radians on the host side;
`fit_potentiometer` finds zeta1 and zeta2 by least squares from readings at known positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.errors import SimError

__all__ = ["Potentiometer", "SensorOptions", "SensorNoise", "Fit", "fit_potentiometer"]


@dataclass(frozen=True)
class Potentiometer:
    gain: float  # zeta1 [counts per m or per rad]
    offset: float  # zeta2 [counts]
    bits: int = 12  # ADC resolution; readings clip to 0 .. 2**bits - 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0.0):
            raise SimError(f"potentiometer gain must be finite and non-zero, got {self.gain!r}")
        if not math.isfinite(self.offset):
            raise SimError(f"potentiometer offset must be finite, got {self.offset!r}")
        if not (isinstance(self.bits, int) and 1 <= self.bits <= 24):
            raise SimError(f"ADC bits must be an integer in 1..24, got {self.bits!r}")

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


@dataclass(frozen=True)
class SensorOptions:
    """Measurement model of the simulator; off by default (ideal sensors, as the paper simulates)."""

    enabled: bool = False
    cart: Potentiometer = Potentiometer(gain=1800.0, offset=200.0)  # 2 m of track over 12 bits
    swing: Potentiometer = Potentiometer(gain=869.0, offset=2048.0)  # 270-degree pot, centred
    noise_counts: float = 0.0  # standard deviation of additive ADC noise [counts]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_counts) and self.noise_counts >= 0.0):
            raise SimError(f"noise_counts must be >= 0, got {self.noise_counts!r}")

    def measure(self, x: float, theta: float, noise_x: float, noise_theta: float) -> tuple[float, float]:
        """Positions as the host reads them: through each potentiometer's ADC count and back."""
        return kernel.measure(self.packed(), float(x), float(theta), float(noise_x), float(noise_theta))

    def packed(self) -> npt.NDArray[np.float64]:
        """The sensor constants as the compiled kernel takes them (kernel.Q_* indices)."""
        Q = np.zeros(kernel.SENSOR_SIZE)
        Q[kernel.Q_ENABLED] = 1.0 if self.enabled else 0.0
        Q[kernel.Q_CART_GAIN], Q[kernel.Q_CART_OFF] = self.cart.gain, self.cart.offset
        Q[kernel.Q_CART_FS] = self.cart.full_scale
        Q[kernel.Q_SWING_GAIN], Q[kernel.Q_SWING_OFF] = self.swing.gain, self.swing.offset
        Q[kernel.Q_SWING_FS] = self.swing.full_scale
        return Q


NOISE_BLOCK = 1024  # draws per block; numpy's Generator gives the same stream as one big draw


class SensorNoise:
    """The one source of ADC noise [counts]: pairs (cart, swing) from numpy's default_rng(seed),
    drawn in this order by `simulate`, `simulate_batch`, `SampledPlant` and the virtual MCU alike,
    so a noisy run replays sample for sample through any of them."""

    def __init__(self, seed: int, sigma: float) -> None:
        self.seed = seed
        self.sigma = sigma
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._block = np.zeros((0, 2))
        self._i = 0

    def next(self) -> tuple[float, float]:
        """The pair of the next sample."""
        if self._i >= len(self._block):
            self._block = self._rng.normal(0.0, self.sigma, size=(NOISE_BLOCK, 2))
            self._i = 0
        nx, nt = self._block[self._i]
        self._i += 1
        return float(nx), float(nt)

    @staticmethod
    def block(seed: int, sigma: float, samples: int) -> npt.NDArray[np.float64]:
        """The first `samples` pairs at once, (samples, 2): the same numbers `next` returns."""
        return np.random.default_rng(seed).normal(0.0, sigma, size=(samples, 2))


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
        raise SimError(f"positions and raw readings must be 1-D and of equal length, got {q.shape} and {y.shape}")
    if q.size < 2 or np.ptp(q) == 0.0:
        raise SimError("need readings at two or more distinct positions to fit a potentiometer")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(y))):
        raise SimError("positions and raw readings must be finite numbers")
    A = np.column_stack([q, np.ones_like(q)])
    (gain, offset), *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - (gain * q + offset)
    return Fit(float(gain), float(offset), float(np.sqrt(np.mean(res**2))), float(np.max(np.abs(res))))
