"""The metrics added for run comparison: IAE, overshoot, control effort, chattering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftsm_crane_control.core.metrics import Metrics, compute_metrics


def _run(x: np.ndarray, u: np.ndarray, t: np.ndarray, theta: np.ndarray | None = None) -> Metrics:
    th = np.zeros_like(t) if theta is None else theta
    return compute_metrics(t, x, th, np.gradient(x, t), u, np.full_like(t, 1.0), start=0.0)


def test_iae_and_control_effort_match_their_integrals() -> None:
    t = np.linspace(0.0, 2.0, 20001)
    theta = 0.1 * np.sin(np.pi * t)  # int_0^2 |0.1 sin(pi t)| dt = 0.4 / pi
    u = 3.0 * np.ones_like(t)
    m = _run(np.zeros_like(t), u, t, theta)  # e_x = -1 throughout
    assert m.iae == pytest.approx(2.0 + 0.4 / math.pi, rel=1e-6)
    assert m.control_effort == pytest.approx(9.0 * 2.0, rel=1e-12)


def test_overshoot_is_the_travel_beyond_the_target_in_the_move_direction() -> None:
    t = np.linspace(0.0, 10.0, 10001)
    x = 1.0 - np.exp(-t) * np.cos(2.0 * t)  # peaks above 1 once, then settles
    m = _run(x, np.zeros_like(t), t)
    assert m.overshoot == pytest.approx(float(np.max(x) - 1.0), rel=1e-12)
    assert m.overshoot > 0.1
    creep = _run(1.0 - np.exp(-t), np.zeros_like(t), t)
    assert creep.overshoot == 0.0
    # moving towards -x, going below the target is the overshoot
    down = compute_metrics(t, -x, 0 * t, 0 * t, 0 * t, np.full_like(t, -1.0), start=0.0)
    assert down.overshoot == pytest.approx(m.overshoot, rel=1e-12)


def test_chattering_is_the_total_variation_of_u() -> None:
    t = np.linspace(0.0, 1.0, 101)
    u = np.where(np.arange(101) % 2 == 0, 1.0, -1.0)  # 100 jumps of 2 V
    m = _run(np.ones_like(t), u, t)
    assert m.chattering == pytest.approx(200.0)
    smooth = _run(np.ones_like(t), np.linspace(0.0, 5.0, 101), t)
    assert smooth.chattering == pytest.approx(5.0)


def test_the_new_fields_come_last_and_older_constructions_still_work() -> None:
    names = list(Metrics.__dataclass_fields__)
    assert names[:8] == ["settling_time", "peak_speed", "peak_swing", "residual_swing", "peak_voltage",
                         "final_error", "ise", "itse"]
    assert names[8:] == ["iae", "overshoot", "control_effort", "chattering"]
    old = Metrics(1.0, 1.0, 0.1, 0.01, 8.0, 0.0, 0.5, 0.3)
    assert old.as_dict()["chattering"] is None
