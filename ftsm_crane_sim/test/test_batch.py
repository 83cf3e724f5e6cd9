"""The batch simulator against the scalar one: every member's trajectory, guards and figures, exactly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Gains, Law, Switching
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.batch import simulate_batch
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult, simulate

TSM = ControllerConfig(gains=Gains(law=Law.TSM, beta1=0.7, k1=9.5, beta2=0.03, k2=4.4))
SMC = ControllerConfig(gains=Gains(law=Law.SMC, alpha1=1.45, alpha2=0.05, k1=4.2, k2=2.9))
SAT = ControllerConfig(gains=Gains(switching=Switching.SAT, phi=0.05))
TSM_SAT = ControllerConfig(gains=TSM.gains.replace(switching=Switching.SAT, phi=0.2))
# Condition (14) holds up to theta_max = 0.1 rad but fails near 0.39 rad: the run-time guard fires.
NEAR_SINGULAR = ControllerConfig(gains=Gains(k1=5.0, k2=5.4), theta_max=0.1)

# Each case is one batch: members that differ in law, plant, input chain, guards or sensors.
CASES = {
    "laws and switching": [{}, {"controller": TSM}, {"controller": SMC}, {"controller": SAT},
                           {"controller": TSM_SAT}],
    "plant variations": [{"plant_crane": CraneParams(l=0.8)}, {"plant_crane": CraneParams(l=1.2, mp=1.2)},
                         {"plant_crane": CraneParams(mc=3.5), "controller": SMC},
                         {"plant": PlantOptions(back_emf=False, swing_damping=0.02)}],
    "deadband, DAC, saturation": [{"plant": PlantOptions(deadband=0.5)},
                                  {"plant": PlantOptions(deadband=1.5, deadband_gain_pos=1.2)},
                                  {"plant": PlantOptions(deadband=1.0, deadband_gain_pos=1.1,
                                                         deadband_gain_neg=0.9, dac_bits=12, u_sat=7.0),
                                   "x0": 1.5, "target": 0.0},
                                  {"controller": ControllerConfig(u_max=4.0)},
                                  {"controller": replace(TSM, u_max=3.0), "plant": PlantOptions(dac_bits=8)}],
    "friction and disturbances": [{"plant": PlantOptions(friction=True)},
                                  {"plant": PlantOptions(friction=True, friction_sigma2=0.5), "controller": SAT},
                                  {"plant": PlantOptions(cart_disturbance=3.0, payload_disturbance=-1.0,
                                                         disturbance_start=0.5, disturbance_duration=0.3)},
                                  {}],
    "guards": [{"controller": NEAR_SINGULAR, "theta0": 0.35},
               {"x0": 1e308, "target": 1e308},  # the law's input sum overflows: non-finite input
               {"x0": 1e308, "target": -1e308},  # x - x_ref overflows: non-finite output
               {"theta0": 0.2, "x0": -0.5}],
}
REFERENCES = {  # kind, duration [s], dt [s]: the trapezoid runs through all its phases
    "step": (ReferenceKind.STEP, 2.5, 1e-3),
    "trapezoid": (ReferenceKind.TRAPEZOID, 5.5, 2e-3),
}


def _scenarios(case: str, ref: str) -> list[Scenario]:
    kind, duration, dt = REFERENCES[ref]
    base = Scenario(reference=kind, duration=duration, dt=dt)
    return [replace(base, **changes) for changes in CASES[case]]


def _assert_same(batch_member: SimResult, scalar: SimResult) -> None:
    """Bit for bit: the batch runs the scalar kernel per member, so nothing may differ."""
    for name in CSV_COLUMNS:
        a, b = getattr(batch_member, name), getattr(scalar, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a.view(np.int64), b.view(np.int64)), name  # also NaN payloads and -0.0
    assert batch_member.guards == scalar.guards
    assert batch_member.counters == scalar.counters


@pytest.mark.parametrize("ref", sorted(REFERENCES))
@pytest.mark.parametrize("case", sorted(CASES))
def test_every_member_reproduces_the_scalar_simulator(case: str, ref: str) -> None:
    scs = _scenarios(case, ref)
    batch = simulate_batch(scs)
    assert len(batch) == len(scs)
    for i, sc in enumerate(scs):
        _assert_same(batch.member(i), simulate(sc))


def test_the_guard_cases_really_fire_each_guard() -> None:
    batch = simulate_batch(_scenarios("guards", "step") + _scenarios("deadband, DAC, saturation", "step")[3:4])
    fired = [batch.guards(i) for i in range(len(batch))]
    assert fired[0].get("singular", 0) > 0
    assert fired[1] == {"nonfinite_input": batch.t.size}  # (x, target) = 1e308 m: the track is unlimited
    assert fired[2] == {"nonfinite_output": batch.t.size}
    assert fired[3] == {} or set(fired[3]) == {"saturated"}
    assert fired[4].get("saturated", 0) > 0  # u_max = 4 V


def test_substeps_sensors_and_estimated_velocity() -> None:
    base = Scenario(duration=2.0, substeps=3, velocity=VelocitySource.ESTIMATED,
                    sensors=SensorOptions(enabled=True, noise_counts=1.5))
    scs = [replace(base, seed=s, velocity_cutoff_hz=fc) for s, fc in ((0, 50.0), (1, 20.0), (2, 80.0))]
    scs.append(replace(base, sensors=SensorOptions(enabled=True), plant=PlantOptions(friction=True)))
    batch = simulate_batch(scs)
    for i, sc in enumerate(scs):
        _assert_same(batch.member(i), simulate(sc))


def test_summary_without_recording_equals_the_metrics_of_the_trajectory() -> None:
    scs = _scenarios("laws and switching", "trapezoid")[:3] + _scenarios("deadband, DAC, saturation", "trapezoid")[3:4]
    summary = simulate_batch(scs, record=False).summary
    for i, sc in enumerate(scs):
        r = simulate(sc)
        m = compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=sc.target, start=sc.x0)
        for name in ("itse", "ise", "iae", "peak_voltage", "peak_swing", "control_effort", "chattering"):
            assert getattr(summary, name)[i] == pytest.approx(getattr(m, name), rel=1e-9, abs=1e-12), name


def test_recorded_summary_equals_the_metrics_too() -> None:
    scs = _scenarios("plant variations", "step")[:2]
    batch = simulate_batch(scs)
    for i in range(len(scs)):
        m = batch.metrics(i)
        assert batch.summary.itse[i] == pytest.approx(m.itse, rel=1e-12)
        assert batch.summary.control_effort[i] == pytest.approx(m.control_effort, rel=1e-12)
        assert batch.summary.chattering[i] == pytest.approx(m.chattering, rel=1e-12)


def test_members_must_share_the_time_grid() -> None:
    with pytest.raises(ValueError, match="share dt"):
        simulate_batch([Scenario(duration=1.0), Scenario(duration=1.0, dt=2e-3)])
    with pytest.raises(ValueError, match="share steps"):
        simulate_batch([Scenario(duration=1.0), Scenario(duration=2.0)])
    with pytest.raises(ValueError, match="at least one"):
        simulate_batch([])


def test_members_may_differ_in_sensors_reference_and_velocity_source() -> None:
    base = Scenario(duration=1.5, dt=2e-3, substeps=2)
    scs = [base, replace(base, sensors=SensorOptions(enabled=True, noise_counts=2.0), seed=3),
           replace(base, reference=ReferenceKind.TRAPEZOID, velocity=VelocitySource.ESTIMATED),
           replace(base, theta0=1.2)]  # beyond the working swing range: the loop refuses it
    batch = simulate_batch(scs)
    for i, sc in enumerate(scs):
        _assert_same(batch.member(i), simulate(sc))
    assert batch.member(3).counters["swing_limit"] > 0


def test_trajectories_need_record() -> None:
    batch = simulate_batch([Scenario(duration=0.2)], record=False)
    with pytest.raises(ValueError, match="record=True"):
        batch.member(0)
