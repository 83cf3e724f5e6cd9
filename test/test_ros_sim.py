"""crane_sim as a real process, driven by the test acting as the controller."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from numpy.testing import assert_allclose, assert_array_equal
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA, plant_from_params, sensors_from_params
from ftsm_crane_sim.core.sampled_plant import SampledPlant

pytestmark = [pytest.mark.ros]

SIM_YAML = config_path("ftsm_crane_sim", "crane_sim.yaml")
NODE = "/crane_sim"
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def _stamp(msg: JointState) -> float:
    return float(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)


def command(t: float) -> float:
    """The test's stand-in controller: a voltage that exercises the deadband and the DAC [V]."""
    return 3.0 * math.sin(5.0 * t) + 0.3


class Driver:
    """Answers every joint_states sample with command(t), as the controller node would."""

    def __init__(self, probe: Any, answer: bool = True) -> None:
        self.probe = probe
        self.states: list[JointState] = []
        self.pub = probe.node.create_publisher(Float64, itf.VOLTAGE_CMD, QoSProfile(depth=1000))
        self.answer = answer

        def on_state(msg: JointState) -> None:
            self.states.append(msg)
            if self.answer:
                self.pub.publish(Float64(data=command(_stamp(msg))))

        probe.node.create_subscription(JointState, itf.JOINT_STATES, on_state, DEEP)
        self.diags: list[DiagnosticArray] = probe.collect(DiagnosticArray, itf.DIAGNOSTICS, 100)

    def diag(self) -> dict[str, str]:
        last = [st for d in self.diags for st in d.status if st.name == NODE]
        return {kv.key: kv.value for kv in last[-1].values} if last else {}


PERIOD = float(SIM_SCHEMA.read_file(SIM_YAML)["control_period"])
PLANT = {"crane.l": 0.8, "crane.mp": 1.2, "plant.deadband": 0.5, "plant.dac_bits": 12, "plant.friction": True,
         "sensors.enabled": True, "sensors.noise_counts": 2.0, "seed": 7, "initial.x": 0.3, "initial.theta": 0.05,
         "substeps": 2, "control_period": 0.002}  # integrated at 0.5 ms (dt 1 ms, 2 RK4 steps), sampled at 2 ms


@pytest.mark.timeout(60)
def test_lockstep_plays_the_configured_plant_and_sensors(start_node: Any, probe: Any) -> None:
    duration = 1.0
    drv = Driver(probe)
    clocks = probe.collect(Clock, itf.CLOCK, DEEP)
    sim = start_node("crane_sim", params_file=SIM_YAML, params={
        "mode": "lockstep", "duration": duration, "qos_depth": 100, "lockstep_timeout": 5.0, **PLANT})
    assert probe.wait_exit(sim, 30.0) == 0, sim.describe()
    probe.spin_for(0.3)

    # The same plant and sensors in this process, driven by the same commands.
    params = {**PLANT, "crane.l": 0.8}
    crane, options = plant_from_params({k: v for k, v in params.items() if k.startswith(("crane.", "plant."))})
    assert crane == CraneParams(l=0.8, mp=1.2) and options.friction and options.deadband == 0.5
    twin = SampledPlant(crane, options, sensors_from_params(params), dt=0.002, substeps=4, x0=0.3, theta0=0.05,
                        seed=7)
    expected, true_x = [], []
    for _ in range(round(duration / 0.002) + 1):
        true_x.append(twin.state.x)
        smp = twin.sample()
        expected.append((smp.stamp_ns * 1e-9, smp.x, smp.theta, smp.x_dot, smp.theta_dot))
        twin.step(command(smp.stamp_ns * 1e-9))
    exp = np.array(expected)
    got = np.array([(_stamp(m), *m.position, *m.velocity) for m in drv.states])
    assert got.shape == exp.shape, sim.describe()
    assert list(drv.states[0].name) == [itf.CART_JOINT, itf.SWING_JOINT]
    assert_allclose(got[:, 0], exp[:, 0], atol=1e-12)
    assert_array_equal(got[:, 1:], exp[:, 1:])  # bit for bit: the same arithmetic in both places
    counts = got[:, 1] * 1800.0 + 200.0  # the cart potentiometer's ADC counts
    assert_allclose(counts, np.round(counts), atol=1e-6)  # quantised
    # Over the first samples the cart creeps by far less than a count, yet the counts vary: ADC noise.
    assert np.ptp(true_x[:10]) * 1800.0 < 0.1 and np.ptp(counts[:10]) >= 1.0  # the first 20 ms
    assert_allclose([c.clock.sec + c.clock.nanosec * 1e-9 for c in clocks], exp[:, 0], atol=1e-12)


@pytest.mark.timeout(60)
def test_pause_and_reset(start_node: Any, probe: Any) -> None:
    drv = Driver(probe)
    sim = start_node("crane_sim", params_file=SIM_YAML, params={
        "mode": "lockstep", "start_paused": True, "initial.x": 0.2, "qos_depth": 100, "lockstep_timeout": 5.0})
    probe.spin_until(lambda: len(drv.states) >= 1, 15.0, "sample 0", sim.describe)
    probe.spin_for(0.3)
    assert len(drv.states) == 1  # paused: sample 0 is out, its answer is held back
    assert probe.call(SetBool, f"{NODE}/pause", SetBool.Request(data=False)).success
    probe.spin_until(lambda: len(drv.states) >= 300, 15.0, "300 samples after resuming", sim.describe)
    t_paused = _pause(probe, drv, sim.describe)
    n_paused = len(drv.states)
    probe.spin_for(0.3)
    assert len(drv.states) == n_paused and _stamp(drv.states[-1]) == pytest.approx(t_paused)  # nothing while paused
    stamps = np.array([_stamp(m) for m in drv.states])
    assert_allclose(np.diff(stamps), PERIOD, atol=1e-9)  # one period per step, none skipped
    assert drv.states[-1].position[0] != 0.2  # the cart moved

    resp = probe.call(Trigger, f"{NODE}/reset", Trigger.Request())
    assert resp.success and "restarts at 0" in resp.message
    probe.spin_until(lambda: len(drv.states) > n_paused, 10.0, "the new sample 0", sim.describe)
    first = drv.states[n_paused]  # while paused, the reset publishes the new sample 0 at once
    assert _stamp(first) == 0.0 and list(first.position) == [0.2, 0.0] and list(first.velocity) == [0.0, 0.0]
    assert probe.call(SetBool, f"{NODE}/pause", SetBool.Request(data=False)).success
    probe.spin_until(lambda: len(drv.states) >= n_paused + 100, 15.0, "samples after the reset", sim.describe)
    after = np.array([_stamp(m) for m in drv.states[n_paused:]])
    assert_allclose(after[:100], np.arange(100) * PERIOD, atol=1e-9)
    assert_allclose([m.position[0] for m in drv.states[n_paused:n_paused + 100]],
                    [m.position[0] for m in drv.states[:100]], atol=1e-12)  # the same run again
    assert sim.stop() == 0, sim.describe()


@pytest.mark.timeout(60)
def test_lockstep_timeout_reuses_the_last_command(start_node: Any, probe: Any) -> None:
    drv = Driver(probe, answer=False)  # a voltage publisher that stays silent
    sim = start_node("crane_sim", params_file=SIM_YAML, params={
        "mode": "lockstep", "lockstep_timeout": 0.02, "diagnostics_period": 0.2})
    probe.spin_until(lambda: len(drv.states) >= 10, 15.0, "steps taken on timeouts", sim.describe)
    probe.spin_until(lambda: int(drv.diag().get("steps_total", 0)) >= 5, 5.0, "diagnostics", sim.describe)
    d = drv.diag()
    assert d["timeouts_total"] == d["steps_total"] == d["missed_total"], d
    assert all(m.position[0] == 0.0 for m in drv.states)  # 0 V held: the crane stays put


def _pause(probe: Any, drv: Driver, describe: Any) -> float:
    """Pause the sim, spin until the last sample it sent has arrived (a slow reader lags); its stamp."""
    resp = probe.call(SetBool, f"{NODE}/pause", SetBool.Request(data=True))
    assert resp.success and resp.message.startswith("paused at t = "), resp.message
    t = float(resp.message.removeprefix("paused at t = ").removesuffix(" s"))
    probe.spin_until(lambda: bool(drv.states) and _stamp(drv.states[-1]) >= t - 1e-9, 15.0,
                     "the samples sent before the pause", describe)
    return t


@pytest.mark.timeout(60)
def test_bad_commands_are_applied_safely_and_reported(start_node: Any, probe: Any) -> None:
    """NaN, inf and 1e9 V: the plant applies 0 V or u_sat, and the diagnostics say how many came."""
    bad = iter([math.nan, 1e9, math.inf, -1e9, -math.inf] + [0.0] * 100000)
    drv = Driver(probe, answer=False)
    probe.node.create_subscription(JointState, itf.JOINT_STATES,
                                   lambda msg: drv.pub.publish(Float64(data=next(bad))), DEEP)
    sim = start_node("crane_sim", params_file=SIM_YAML, params={
        "mode": "lockstep", "lockstep_timeout": 5.0, "diagnostics_period": 0.2})
    probe.spin_until(lambda: int(drv.diag().get("commands_total", 0)) >= 20, 20.0, "commands answered",
                     sim.describe)
    d = drv.diag()
    assert d["commands_nonfinite_total"] == "3" and d["commands_beyond_u_sat_total"] == "2", d
    status = [st for a in drv.diags for st in a.status if st.name == NODE][-1]
    assert status.level == bytes([1]) and "3 not finite" in status.message and "2 beyond u_sat" in status.message
    assert all(math.isfinite(m.position[0]) and abs(m.position[0]) < 0.1 for m in drv.states), \
        "the crane moved at most by u_sat for two steps"


@pytest.mark.timeout(60)
def test_realtime_runs_its_duration_and_pauses(start_node: Any, probe: Any) -> None:
    drv = Driver(probe)
    duration = 1.5
    # A history deeper than the run's 1500 samples: a reliable writer then never overwrites one that a
    # probe stalled by a loaded machine has not taken yet, so the count below does not depend on scheduling.
    sim = start_node("crane_sim", params_file=SIM_YAML, params={"duration": duration, "qos_depth": 2000})
    probe.spin_until(lambda: len(drv.states) >= 0.2 * duration / PERIOD, 15.0, "samples", sim.describe)
    t_paused = _pause(probe, drv, sim.describe)
    n_paused = len(drv.states)
    probe.spin_for(0.3)
    assert len(drv.states) == n_paused and _stamp(drv.states[-1]) == pytest.approx(t_paused)
    assert probe.call(SetBool, f"{NODE}/pause", SetBool.Request(data=False)).success
    assert probe.wait_exit(sim, 20.0) == 0, sim.describe()
    probe.spin_until(lambda: _stamp(drv.states[-1]) >= duration - 1e-9, 10.0, "the last sample", sim.describe)
    stamps = np.array([_stamp(m) for m in drv.states])
    assert stamps[-1] == pytest.approx(duration)  # the pause froze sim time: it ran its full duration
    assert np.all(np.diff(stamps) > 0) and len(stamps) > 0.9 * (duration / PERIOD)
    probe.spin_until(lambda: drv.diag().get("state") == "finished", 5.0, "the final diagnostics", sim.describe)
    assert int(drv.diag()["steps_total"]) == round(duration / PERIOD)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("params", "reason"), [
    ({"plant.friction_fs": 0.1}, "friction_fs (0.1 N) must be >= friction_fc"),
    ({"mode": "fast"}, "mode must be one of realtime, lockstep"),
    ({"initial.theta": 2.0}, "outside its range"),
    ({"dt": 0.0010000005}, "whole number of nanoseconds"),
])
def test_bad_parameters_are_refused_at_start(start_node: Any, params: dict[str, object], reason: str) -> None:
    sim = start_node("crane_sim", params_file=SIM_YAML, params=params)
    assert sim.wait(20.0) == 2, sim.describe()
    assert reason in sim.output, sim.describe()
