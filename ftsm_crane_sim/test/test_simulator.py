"""Closed-loop simulations against what the paper reports (paper notes, section 4)."""

from __future__ import annotations

import numpy as np
import pytest

from ftsm_crane_control.core.law import ControllerConfig, Gains, Law
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.core.simulator import Scenario, SimResult, VelocitySource, simulate

TSM = ControllerConfig(gains=Gains(law=Law.TSM, beta1=0.7, k1=9.5, beta2=0.03, k2=4.4))
SMC = ControllerConfig(gains=Gains(law=Law.SMC, alpha1=1.45, alpha2=0.05, k1=4.2, k2=2.9))


def metrics(r: SimResult) -> Metrics:
    return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=r.scenario.target, start=r.scenario.x0)


@pytest.fixture(scope="module")
def headline() -> SimResult:
    return simulate(Scenario())


def test_headline_step_matches_the_paper(headline: SimResult) -> None:
    m = metrics(headline)
    for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
        assert PAPER[f"step.{name}"].agrees(getattr(m, name)), (name, m)
    assert abs(m.final_error) < 1e-3


def test_sliding_functions_converge_to_zero(headline: SimResult) -> None:
    late = headline.t > 8.0
    for s in (headline.s1, headline.s2, headline.S):
        assert np.max(np.abs(s[late])) < 0.02 * np.max(np.abs(s))
    assert np.max(np.abs(headline.S[late])) < 0.01


def test_ftsm_settles_before_tsm_and_smc() -> None:
    ftsm = metrics(simulate(Scenario())).settling_time
    tsm = metrics(simulate(Scenario(controller=TSM))).settling_time
    smc = metrics(simulate(Scenario(controller=SMC))).settling_time
    assert ftsm < tsm and ftsm < smc


def test_shorter_rope_swings_more_and_still_settles() -> None:
    short = metrics(simulate(Scenario(plant_crane=CraneParams(l=0.8))))
    nominal = metrics(simulate(Scenario()))
    assert short.peak_swing > nominal.peak_swing
    assert short.settling_time < 4.5


def test_lighter_payload_hardly_changes_the_cart() -> None:
    light = simulate(Scenario(plant_crane=CraneParams(mp=1.2)))
    nominal = simulate(Scenario())
    assert np.max(np.abs(light.x - nominal.x)) < 0.05


def test_trapezoid_keeps_the_swing_under_3_degrees() -> None:
    r = simulate(Scenario(reference=ReferenceKind.TRAPEZOID))
    assert PAPER["trapezoid.peak_swing"].agrees(float(np.max(np.abs(r.theta))))
    assert abs(r.x[-1] - 1.5) < 0.01


def test_deadband_leaves_a_small_residual_swing() -> None:
    r = simulate(Scenario(plant=PlantOptions(deadband=0.5)))
    late = r.t > 6.0
    residual = np.max(np.abs(r.theta[late]))
    assert PAPER["deadband.residual_swing"].agrees(residual)  # the paper: about 0.005 rad


@pytest.mark.parametrize("target, x0", [(0.0, 0.0), (1.5, 1.5), (0.01, 0.0), (3.0, 0.0), (-1.0, 0.5)])
def test_every_signal_stays_finite(target: float, x0: float) -> None:
    r = simulate(Scenario(target=target, x0=x0, duration=6.0))
    for name, col in r.columns().items():
        assert np.all(np.isfinite(col)), name
    assert np.max(np.abs(r.u)) <= 10.0


def test_start_at_the_target_stays_put() -> None:
    r = simulate(Scenario(target=1.5, x0=1.5, duration=2.0))
    assert np.max(np.abs(r.x - 1.5)) < 1e-9 and np.max(np.abs(r.u)) == 0.0


def test_noisy_sensors_with_estimated_velocities_still_settle_and_are_reproducible() -> None:
    sc = Scenario(sensors=SensorOptions(enabled=True, noise_counts=0.5), velocity=VelocitySource.ESTIMATED,
                  velocity_cutoff_hz=30.0, seed=3)
    a, b = simulate(sc), simulate(sc)
    assert np.array_equal(a.u, b.u)
    m = metrics(a)
    assert m.settling_time < 5.0 and abs(m.final_error) < 0.01
    other = simulate(Scenario(**{**sc.__dict__, "seed": 4}))
    assert not np.array_equal(a.u, other.u)


def test_friction_in_the_plant_is_rejected_by_the_switching_term() -> None:
    m = metrics(simulate(Scenario(plant=PlantOptions(friction=True))))
    assert 3.0 <= m.settling_time <= 4.5 and abs(m.final_error) < 0.01


def test_csv_has_the_documented_columns(tmp_path, headline: SimResult) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "run.csv"
    headline.to_csv(path)
    data = np.genfromtxt(path, delimiter=",", names=True)
    assert data.dtype.names == ("t", "x", "theta", "x_dot", "theta_dot", "u", "x_ref", "s1", "s2", "S")
    assert np.allclose(data["x"], headline.x, rtol=1e-8, atol=1e-12)
