"""The simulator's sensors: two potentiometers read by an ADC (paper eq. 41, the calibration map
`ftsm_crane_control.core.calibration.Potentiometer`), plus ADC noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.calibration import CART_POT, SWING_POT, Potentiometer
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.errors import SimError

__all__ = ["SensorOptions", "SensorNoise"]


@dataclass(frozen=True)
class SensorOptions:
    """Measurement model of the simulator; off by default (ideal sensors, as the paper simulates)."""

    enabled: bool = False
    cart: Potentiometer = CART_POT
    swing: Potentiometer = SWING_POT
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
