from __future__ import annotations

import math

import numpy as np
import pytest

from ftsm_crane_control.core.estimation import VelocityEstimator


def test_estimate_converges_to_a_constant_velocity() -> None:
    est = VelocityEstimator(1e-3, 50.0)
    rate = 0.0
    for k in range(200):
        rate = est.update(0.3 * k * 1e-3)
    assert rate == pytest.approx(0.3, rel=1e-9)


def test_low_pass_attenuates_sensor_noise() -> None:
    rng = np.random.default_rng(1)
    est = VelocityEstimator(1e-3, 20.0)
    noisy = [est.update(1e-3 * n) for n in rng.normal(size=5000)]
    raw = np.diff(1e-3 * rng.normal(size=5000)) / 1e-3
    assert np.std(noisy[100:]) < 0.3 * np.std(raw)


def test_non_finite_samples_are_skipped_and_bad_settings_refused() -> None:
    est = VelocityEstimator(1e-3, 50.0)
    est.update(0.0)
    est.update(0.001)
    before = est.update(0.002)
    assert est.update(math.nan) == before
    with pytest.raises(ValueError, match="cutoff"):
        VelocityEstimator(1e-3, 0.0)
    with pytest.raises(ValueError, match="period"):
        VelocityEstimator(-1.0, 10.0)
