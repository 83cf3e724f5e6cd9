"""SampledPlant (what crane_sim plays) closed with the law reproduces simulate() exactly."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from ftsm_crane_control.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.law import SlidingModeController
from ftsm_crane_control.reference import make_reference
from ftsm_crane_sim.plant import PlantOptions
from ftsm_crane_sim.sampled_plant import SampledPlant
from ftsm_crane_sim.sensors import SensorOptions
from ftsm_crane_sim.simulator import Scenario, simulate


@pytest.mark.parametrize("scenario", [
    Scenario(duration=2.0),
    Scenario(duration=2.5, sensors=SensorOptions(enabled=True, noise_counts=1.5), seed=3,
             velocity=VelocitySource.ESTIMATED, plant=PlantOptions(friction=True, deadband=0.5), x0=0.2,
             theta0=0.03, target=1.0, reference="trapezoid", substeps=2),
], ids=["paper", "sensors-friction-trapezoid"])
def test_the_sample_then_hold_loop_is_simulate(scenario: Scenario) -> None:
    sc = scenario
    run = SampledPlant(sc.plant_crane, sc.plant, sc.sensors, dt=sc.dt, substeps=sc.substeps, x0=sc.x0,
                       theta0=sc.theta0, seed=sc.seed)
    law = SlidingModeController(sc.controller)
    ref = make_reference(sc.reference, sc.x0, sc.target, 0.0, t1=sc.trapezoid_t1, t2=sc.trapezoid_t2)
    est = (VelocityEstimator(sc.dt, sc.velocity_cutoff_hz), VelocityEstimator(sc.dt, sc.velocity_cutoff_hz))
    xs, us = [], []
    for k in range(sc.steps + 1):
        xs.append(run.state.x)
        smp = run.sample()
        assert smp.k == k and smp.stamp_ns == k * 1_000_000
        if sc.velocity is VelocitySource.ESTIMATED:
            vx, vth = est[0].update(smp.x), est[1].update(smp.theta)
        else:
            vx, vth = smp.x_dot, smp.theta_dot
        u = law.compute(smp.x, smp.theta, vx, vth, *ref(k * sc.dt)).u
        us.append(u)
        if k < sc.steps:
            run.step(u)
    expected = simulate(sc)
    assert_array_equal(np.array(xs), expected.x)
    assert_array_equal(np.array(us), expected.u)


def test_reset_replays_the_same_noise() -> None:
    run = SampledPlant(Scenario().plant_crane, PlantOptions(), SensorOptions(enabled=True, noise_counts=3.0),
                       dt=0.001, x0=0.5, seed=11)
    first = []
    for _ in range(1500):  # past one noise block
        first.append(run.sample())
        run.step(2.0)
    run.reset()
    again = []
    for _ in range(1500):
        again.append(run.sample())
        run.step(2.0)
    assert first == again and run.k == 1500 and first[0].stamp_ns == 0


@pytest.mark.parametrize("dt", [0.0, 1e-7, 0.0010000005])
def test_dt_must_be_whole_nanoseconds(dt: float) -> None:
    with pytest.raises(ValueError, match="whole number of nanoseconds"):
        SampledPlant(Scenario().plant_crane, PlantOptions(), SensorOptions(), dt=dt)
