"""SampledPlant (what crane_sim plays) closed with the control loop (what the controller node runs)
reproduces simulate() exactly."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.loop import ControlLoop
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sampled_plant import SampledPlant
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.core.simulator import Scenario, simulate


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
    loop = ControlLoop(sc.controller, sc.loop_config(), move=(sc.reference, sc.target))
    xs, us, s = [], [], []
    for k in range(sc.steps + 1):
        xs.append(run.state.x)
        smp = run.sample()
        assert smp.k == k and smp.stamp_ns == k * 1_000_000
        sec, nsec = divmod(smp.stamp_ns, 1_000_000_000)  # as the node reads a JointState header
        out = loop.step(sec + nsec * 1e-9, smp.x, smp.theta, smp.x_dot, smp.theta_dot)
        us.append(out.u)
        s.append(out.S)
        if k < sc.steps:
            run.step(out.u)
    expected = simulate(sc)
    assert_array_equal(np.array(xs), expected.x)
    assert_array_equal(np.array(us), expected.u)
    assert_array_equal(np.array(s), expected.S)
    assert loop.counters == expected.counters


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
