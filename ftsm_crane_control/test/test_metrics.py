from __future__ import annotations

import math

import numpy as np
import pytest

from ftsm_crane_control.core.metrics import compute_metrics


def test_settling_time_is_the_last_exit_from_the_2_percent_band() -> None:
    t = np.linspace(0.0, 10.0, 10001)
    x = 1.5 * (1.0 - np.exp(-t))  # enters the 0.03 m band at t = ln(50)
    m = compute_metrics(t, x, 0 * t, np.gradient(x, t), 0 * t, np.full_like(t, 1.5), start=0.0)
    assert m.settling_time == pytest.approx(math.log(50.0), abs=2e-3)
    assert m.peak_speed == pytest.approx(1.5, rel=1e-3)


def test_unsettled_run_reports_nan_and_json_none() -> None:
    t = np.linspace(0.0, 1.0, 101)
    m = compute_metrics(t, 0 * t, 0 * t, 0 * t, 0 * t, np.full_like(t, 1.0), start=0.0)
    assert math.isnan(m.settling_time)
    assert m.as_dict()["settling_time"] is None
    assert m.final_error == -1.0


def test_ise_and_itse_match_their_integrals() -> None:
    t = np.linspace(0.0, 2.0, 20001)
    th = 0.1 * np.ones_like(t)
    m = compute_metrics(t, np.zeros_like(t), th, 0 * t, 0 * t, np.ones_like(t))
    # e_x = -1, theta = 0.1: ISE = 0.5 (1 + 0.01) 2, ITSE = 0.5 (1 + 0.01) * 2^2 / 2
    assert m.ise == pytest.approx(1.01, rel=1e-9)
    assert m.itse == pytest.approx(1.01, rel=1e-9)


def test_mismatched_signals_are_refused() -> None:
    with pytest.raises(ValueError, match="equal length"):
        compute_metrics([0, 1], [0], [0, 0], [0, 0], [0, 0], [0, 0])
