"""The hierarchical sliding-mode law: validation, the paper's closed form, reaching law, guards."""

from __future__ import annotations

import math

import pytest

from ftsm_crane_control.core.law import ControllerConfig, Gains, Guard, Law, SlidingModeController, Switching
from ftsm_crane_control.core.model import CraneParams, crane_terms

TABLE1 = ControllerConfig()
TSM = Gains(law=Law.TSM, beta1=0.7, k1=9.5, beta2=0.03, k2=4.4)
SMC = Gains(law=Law.SMC, alpha1=1.45, alpha2=0.05, k1=4.2, k2=2.9)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"p1": 10}, "odd"),
        ({"q2": 9, "p2": 9}, "smaller"),
        ({"q1": 13}, "smaller"),
        ({"q1": 9.5}, "odd"),
        ({"k1": 5.4}, "differ"),
        ({"eta": 0.0}, "eta"),
        ({"alpha1": -1.0}, "alpha1"),
        ({"beta2": 0.0}, "beta2"),
        ({"K": float("nan")}, "K"),
        ({"law": "pid"}, "ftsm, tsm, smc"),
        ({"switching": "tanh"}, "sgn, sat"),
    ],
)
def test_bad_gains_are_refused_with_the_reason(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Gains(**changes)  # type: ignore[arg-type]


def test_tsm_ignores_alpha_and_smc_ignores_beta_and_exponents() -> None:
    Gains(law=Law.TSM, alpha1=0.0, alpha2=0.0)
    Gains(law=Law.SMC, beta1=0.0, p1=10)


def test_condition_14_rejects_a_model_rope_near_k2_over_k1() -> None:
    with pytest.raises(ValueError, match=r"condition \(14\)"):
        ControllerConfig(model=CraneParams(l=0.8))
    ControllerConfig(model=CraneParams(l=1.2))


def test_condition_14_accepts_a_consistently_negative_denominator() -> None:
    # k1 l < k2 cos(theta_max): the law still has a well-defined, never-zero denominator.
    ControllerConfig(gains=Gains(k1=1.0, k2=5.0), theta_max=0.5)
    with pytest.raises(ValueError, match=r"condition \(14\)"):
        ControllerConfig(gains=Gains(k1=1.0, k2=5.0), theta_max=1.4)


def test_first_voltage_of_the_paper_step_is_the_closed_form() -> None:
    # At rest, f1 = f2 = 0 and d_i = 0, so u = -(eta sgn S + K S) / (k1 b1 + k2 b2) (paper notes).
    g = TABLE1.gains
    out = SlidingModeController(TABLE1).compute(0.0, 0.0, 0.0, 0.0, 1.5)
    s1 = g.beta1 * -(1.5 ** (9 / 11)) + g.alpha1 * -1.5
    S = g.k1 * s1
    _, _, b1, b2 = crane_terms(TABLE1.model, 0.0, 0.0, 0.0)
    assert out.S == pytest.approx(S)
    assert out.u == pytest.approx(-(g.eta * -1.0 + g.K * S) / (g.k1 * b1 + g.k2 * b2))
    assert 7.5 < out.u < 8.5  # the paper's ~8 V peak
    assert out.guard == Guard.NONE


@pytest.mark.parametrize("gains", [Gains(), TSM, SMC, Gains(switching=Switching.SAT, phi=0.5)])
@pytest.mark.parametrize("state", [(0.2, 0.1, 0.3, -0.4), (1.4, -0.05, 0.8, 0.6), (1.49, 0.01, 0.0, 0.02)])
def test_reaching_law_holds_on_the_nominal_model(gains: Gains, state: tuple[float, float, float, float]) -> None:
    """With the plant equal to the model, dS/dt = -eta sw(S) - K S exactly (eq. 19 with sigma = 0)."""
    cfg = ControllerConfig(gains=gains, u_max=1e6)
    ctrl = SlidingModeController(cfg)
    x, th, xd, thd = state
    out = ctrl.compute(x, th, xd, thd, 1.5)
    f1, f2, b1, b2 = crane_terms(cfg.model, th, xd, thd)
    xdd, thdd = f1 + b1 * out.u, f2 + b2 * out.u
    h = 1e-7  # S along the exact tangent of the trajectory
    later = ctrl.compute(x + h * xd, th + h * thd, xd + h * xdd, thd + h * thdd, 1.5)
    S_dot = (later.S - out.S) / h
    sw = math.copysign(1.0, out.S) if gains.switching is Switching.SGN else max(-1.0, min(1.0, out.S / gains.phi))
    assert S_dot == pytest.approx(-gains.eta * sw - gains.K * out.S, rel=1e-4, abs=1e-4)


@pytest.mark.parametrize(
    "state",
    [
        (math.nan, 0.0, 0.0, 0.0, 1.5),
        (0.0, math.inf, 0.0, 0.0, 1.5),
        (0.0, 0.0, 0.0, -math.inf, 1.5),
        (0.0, 0.0, 0.0, 0.0, math.nan),
    ],
)
def test_non_finite_input_gives_zero_volts_and_says_why(state: tuple[float, ...]) -> None:
    out = SlidingModeController(TABLE1).compute(*state)
    assert out.u == 0.0
    assert out.guard == Guard.NONFINITE_INPUT
    assert out.guard.describe() == "nonfinite_input"


@pytest.mark.parametrize("gains", [Gains(), TSM, SMC])
def test_zero_error_is_finite(gains: Gains) -> None:
    ctrl = SlidingModeController(ControllerConfig(gains=gains))
    for state in [(1.5, 0.0, 0.0, 0.0), (1.5, 0.0, 0.3, -0.2), (1.5 + 1e-300, -1e-300, 1e-3, 0.0)]:
        out = ctrl.compute(*state, 1.5)
        assert all(map(math.isfinite, out[:4]))
        assert abs(out.u) <= 10.0


def test_huge_errors_saturate_instead_of_overflowing() -> None:
    ctrl = SlidingModeController(TABLE1)
    for x in (1e6, -1e300):
        out = ctrl.compute(x, 0.0, 0.0, 0.0, 0.0)
        assert abs(out.u) == 10.0 or out.guard == Guard.NONFINITE_OUTPUT
        assert math.isfinite(out.u)
    out = ctrl.compute(0.0, 0.0, 1e200, 0.0, 0.0)
    assert math.isfinite(out.u) and abs(out.u) <= 10.0


def test_swing_beyond_the_working_range_trips_the_singularity_guard() -> None:
    # Validated for |theta| <= 0.5 rad, where k1 l - k2 cos(theta) < 0; it crosses zero at 1.369 rad.
    cfg = ControllerConfig(gains=Gains(k1=1.0, k2=5.0), theta_max=0.5)
    assert SlidingModeController(cfg).compute(0.0, 0.3, 0.0, 0.0, 1.0).guard == Guard.NONE
    out = SlidingModeController(cfg).compute(0.0, 1.37, 0.0, 0.0, 1.0)
    assert out.guard == Guard.SINGULAR and out.u == 0.0


def test_sat_switching_is_linear_inside_the_boundary_layer() -> None:
    g = Gains(switching=Switching.SAT, phi=1.0)
    cfg = ControllerConfig(gains=g)
    ctrl = SlidingModeController(cfg)
    # At rest f1 = f2 = d1 = d2 = 0, so u = -(eta sat(S/phi) + K S) / (k1 b1 + k2 b2): inside the
    # layer |S| < phi that is u = slope * S, the same slope for every S.
    _, _, b1, b2 = crane_terms(cfg.model, 0.0, 0.0, 0.0)
    slope = -(g.eta / g.phi + g.K) / (g.k1 * b1 + g.k2 * b2)
    for e in (1e-4, 2e-4, 4e-3):
        out = ctrl.compute(1.5 - e, 0.0, 0.0, 0.0, 1.5)
        assert 0.0 < abs(out.S) < g.phi
        assert out.u == pytest.approx(slope * out.S, rel=1e-9)
    # Outside the layer sat(S/phi) = sgn(S): the paper's voltage.
    sgn = SlidingModeController(ControllerConfig(gains=g.replace(switching=Switching.SGN)))
    wide, paper = ctrl.compute(0.0, 0.0, 0.0, 0.0, 1.5), sgn.compute(0.0, 0.0, 0.0, 0.0, 1.5)
    assert abs(wide.S) > g.phi and wide.u == pytest.approx(paper.u, rel=1e-12)
