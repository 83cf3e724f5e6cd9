from __future__ import annotations

import numpy as np
import pytest

from ftsm_crane_control.core.calibration import Potentiometer, fit_potentiometer


def test_reading_rounds_clips_and_inverts() -> None:
    pot = Potentiometer(gain=1800.0, offset=200.0)
    assert pot.to_raw(1.0) == 2000
    assert pot.to_raw(-5.0) == 0 and pot.to_raw(5.0) == 4095
    assert pot.from_raw(pot.to_raw(0.7531)) == pytest.approx(0.7531, abs=pot.resolution / 2)
    assert pot.to_raw(float("nan")) == 0


def test_least_squares_recovers_gain_and_offset() -> None:
    rng = np.random.default_rng(0)
    q = np.linspace(-0.5, 0.5, 41)
    raw = 869.0 * q + 2048.0 + rng.normal(0.0, 1.0, q.size)
    fit = fit_potentiometer(q, raw)
    assert fit.gain == pytest.approx(869.0, rel=5e-3)
    assert fit.offset == pytest.approx(2048.0, abs=1.0)
    assert 0.5 < fit.rms_residual < 1.5


@pytest.mark.parametrize(
    "q, raw, message",
    [([1.0, 1.0], [3.0, 4.0], "distinct"), ([0.0], [1.0], "two or more"),
     ([0.0, 1.0], [1.0], "equal length"), ([0.0, 1.0], [1.0, np.nan], "finite")],
)
def test_fit_refuses_unusable_data(q: list[float], raw: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fit_potentiometer(q, raw)


def test_zero_gain_is_refused() -> None:
    with pytest.raises(ValueError, match="gain"):
        Potentiometer(gain=0.0, offset=0.0)
