from __future__ import annotations

import numpy as np
import pytest

from ftsm_crane_control.core.reference import StepReference, TrapezoidReference, make_reference


def test_table3_trapezoid_reaches_1_5_m_with_the_paper_acceleration() -> None:
    ref = TrapezoidReference(0.0, 1.5)
    assert ref.accel == pytest.approx(0.2857, abs=1e-4)
    assert ref.end_time == pytest.approx(5.0)
    assert ref(5.0)[0] == pytest.approx(1.5)
    assert ref(7.0) == (1.5, 0.0, 0.0)
    assert ref(1.5)[1] == pytest.approx(0.2857 * 1.5, abs=1e-3)  # cruise speed a t1


@pytest.mark.parametrize("start, target, t0", [(0.0, 1.5, 0.0), (0.7, -0.3, 2.0), (1.0, 1.2, 0.5)])
def test_trapezoid_is_continuous_and_its_derivatives_agree(start: float, target: float, t0: float) -> None:
    ref = TrapezoidReference(start, target, t0)
    t = np.linspace(t0 - 0.5, t0 + 6.0, 13001)
    xs = np.array([ref(ti) for ti in t])
    assert np.max(np.abs(np.diff(xs[:, 0]))) < 1e-3  # no jumps in position
    assert np.max(np.abs(np.diff(xs[:, 1]))) < 1e-3  # nor in velocity
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(xs[:, 0], dt)[1:-1], xs[1:-1, 1], atol=2e-3)
    assert xs[0, 0] == start and xs[-1, 0] == pytest.approx(target)


def test_step_switches_at_t0() -> None:
    ref = StepReference(0.2, 1.0, t0=1.0)
    assert ref(0.99) == (0.2, 0.0, 0.0)
    assert ref(1.0) == (1.0, 0.0, 0.0)


def test_make_reference_refuses_unknown_kinds_and_bad_times() -> None:
    with pytest.raises(ValueError, match="reference must be one of step, trapezoid"):
        make_reference("ramp", 0.0, 1.0)  # the message lists the choices
    with pytest.raises(ValueError, match="t1"):
        TrapezoidReference(0.0, 1.0, t1=4.0, t2=3.0)
    with pytest.raises(ValueError, match="finite"):
        make_reference("step", 0.0, float("nan"))
