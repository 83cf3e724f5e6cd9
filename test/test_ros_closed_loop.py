"""crane_sim + ftsm_controller as separate processes over real DDS, closed loop.

Lockstep reproduces the in-process `simulate` sample for sample; real time meets the paper's
bounds; two cranes in their own namespaces share one domain without crosstalk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA
from ftsm_crane_sim.core.sampled_plant import SampledPlant
from ftsm_crane_sim.core.simulator import Scenario, simulate

pytestmark = [pytest.mark.ros]

CTRL_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
SIM_YAML = config_path("ftsm_crane_sim", "crane_sim.yaml")
COL = {name: i for i, name in enumerate(itf.CONTROLLER_STATE_LAYOUT)}
# The shipped sample period, integrated at the shipped dt: what simulate must be given to match.
_SIM_PARAMS = SIM_SCHEMA.read_file(SIM_YAML)
PERIOD = float(_SIM_PARAMS["control_period"])
SUBSTEPS = round(PERIOD / float(_SIM_PARAMS["dt"])) * int(_SIM_PARAMS["substeps"])
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)


def _rows(states: list[JointState]) -> np.ndarray:
    """t, x, theta, x_dot, theta_dot per received sample."""
    return np.array([(_stamp(m), m.position[0], m.position[1], m.velocity[0], m.velocity[1]) for m in states])


def _start_pair(start_node: Any, probe: Any | None, *, mode: str, duration: float, target: float,
                namespace: str | None = None, ctrl: dict[str, object] | None = None,
                sim: dict[str, object] | None = None) -> tuple[Any, Any]:
    """Controller first; the simulator once the probe hears the controller, so no answer is lost.

    The simulator's clock then starts when the controller and the probe (if any) subscribe to joint_states.
    """
    lockstep = mode == "lockstep"
    prefix = f"{namespace}/" if namespace else ""
    ctrl_node = start_node("ftsm_controller", params_file=CTRL_YAML, namespace=namespace, params={
        "enabled": True, "initial_target": target, "reference": "step", "qos_depth": 1000,
        # lockstep: sim time may pause while a process waits for a CPU; 0 V on a stall would break determinism
        "state_timeout": 5.0 if lockstep else 0.05, **(ctrl or {})})
    if probe is not None:
        probe.spin_until(lambda: probe.matched(prefix + itf.CONTROLLER_STATE) >= 1, 15.0,
                         "the controller's controller_state", ctrl_node.describe)
    sim_node = start_node("crane_sim", params_file=SIM_YAML, namespace=namespace, params={
        "mode": mode, "duration": duration, "wait_for_subscribers": 1 if probe is None else 2,
        "qos_depth": 1000, "lockstep_timeout": 5.0, **(sim or {})})
    return sim_node, ctrl_node


def _sim_diagnostics(diags: list[Any], name: str = "/crane_sim") -> dict[str, str]:
    last = [st for d in diags for st in d.status if st.name == name]
    return {kv.key: kv.value for kv in last[-1].values} if last else {}


def _wait_done(probe: Any, sim: Any, ctrl: Any, states: list[JointState], n: int, timeout: float) -> None:
    probe.spin_until(lambda: len(states) >= n + 1 or not sim.running(), timeout,
                     f"{n + 1} joint_states", lambda: sim.describe() + ctrl.describe())
    probe.spin_for(0.3)  # the last answers
    assert sim.wait(10.0) == 0, sim.describe()
    assert ctrl.running(), ctrl.describe()


@pytest.mark.timeout(40)
@pytest.mark.parametrize(("velocity", "duration"), [(VelocitySource.MEASURED, 5.0),
                                                    (VelocitySource.ESTIMATED, 3.0)])
def test_lockstep_reproduces_the_in_process_simulation(start_node: Any, probe: Any, velocity: VelocitySource,
                                                       duration: float) -> None:
    states = probe.collect(JointState, itf.JOINT_STATES, DEEP)
    answers = probe.collect(Float64MultiArray, itf.CONTROLLER_STATE, DEEP)
    sim, ctrl = _start_pair(start_node, probe, mode="lockstep", duration=duration, target=1.5,
                            ctrl={"velocity_source": velocity.value})
    ref = simulate(Scenario(duration=duration, target=1.5, velocity=velocity, dt=PERIOD, substeps=SUBSTEPS))
    n = len(ref.t) - 1
    _wait_done(probe, sim, ctrl, states, n, 30.0)

    got = _rows(states)
    assert len(got) == n + 1, f"received {len(got)} of {n + 1} samples"
    assert_allclose(got[:, 0], ref.t, atol=1e-9)
    assert_allclose(got[:, 1], ref.x, rtol=0, atol=1e-6)
    assert_allclose(got[:, 2], ref.theta, rtol=0, atol=1e-6)
    assert_allclose(got[:, 3], ref.x_dot, rtol=0, atol=1e-6)
    # The controller's answers: the voltage and sliding variables of the in-process run.
    by_stamp = {round(a.data[COL["stamp"]] / PERIOD): a.data for a in answers}
    k = np.array(sorted(by_stamp))
    assert len(k) >= 0.99 * (n + 1)
    u = np.array([by_stamp[i][COL["u"]] for i in k])
    S = np.array([by_stamp[i][COL["S"]] for i in k])
    assert_allclose(u, ref.u[k], rtol=0, atol=1e-6)
    assert_allclose(S, ref.S[k], rtol=0, atol=1e-6)
    assert 8.0 < np.max(np.abs(u)) <= 10.0 and got[-1, 1] > 1.3  # a real move happened


@pytest.mark.timeout(40)
def test_realtime_closed_loop_holds_each_command_and_makes_the_move(start_node: Any, tmp_path: Path) -> None:
    # Only the two nodes run (no test-side subscriber adding load); the simulator writes its trace.
    trace = tmp_path / "trace.csv"
    duration = 5.0
    sim, ctrl = _start_pair(start_node, None, mode="realtime", duration=duration, target=1.5,
                            sim={"trace_file": str(trace), "qos_depth": 1})
    assert sim.wait(duration + 25.0) == 0, sim.describe()
    assert ctrl.running(), ctrl.describe()
    rows = np.genfromtxt(trace, delimiter=",", names=True)
    n = round(duration / PERIOD)
    assert len(rows) == n + 1
    assert_allclose(rows["t"], np.arange(n + 1) * PERIOD, atol=1e-9)
    answered = float(np.mean(rows["fresh"]))
    m = compute_metrics(rows["t"], rows["x"], rows["theta"], rows["x_dot"], rows["u"], np.full(n + 1, 1.5),
                        target=1.5, start=0.0)
    print(f"realtime: {answered:.1%} of the samples answered before the next one; {m}")
    # Whatever the machine's load: the crane held each recorded command over its period (zero-order
    # hold on the sample grid), exactly as the same plant in this process does with those commands.
    sc = Scenario(dt=PERIOD, substeps=SUBSTEPS)
    twin = SampledPlant(sc.plant_crane, sc.plant, sc.sensors, dt=PERIOD, substeps=SUBSTEPS)
    states = []
    for u in rows["u"]:
        st = twin.state
        states.append((st.x, st.theta, st.x_dot, st.theta_dot))
        twin.step(float(u))
    got = np.column_stack([rows["x"], rows["theta"], rows["x_dot"], rows["theta_dot"]])
    assert_allclose(got, np.array(states), rtol=0, atol=1e-12)
    assert rows["x"][-1] > 1.3 and m.peak_voltage > 6.0, m  # the controller drove a real move
    if answered >= 0.999:  # answered in time (the real-time goal): the paper's transient
        assert abs(m.final_error) < 0.03 and m.residual_swing < 0.03, m
        for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
            assert PAPER[f"step.{name}"].agrees(getattr(m, name)), (name, m)


@pytest.mark.timeout(40)
def test_two_cranes_in_namespaces_do_not_cross_talk(start_node: Any, probe: Any) -> None:
    duration = 3.0
    targets = {"/crane1": 1.0, "/crane2": 0.4}
    states = {ns: probe.collect(JointState, f"{ns}/{itf.JOINT_STATES}", DEEP) for ns in targets}
    for ns in targets:
        probe.collect(Float64MultiArray, f"{ns}/{itf.CONTROLLER_STATE}", DEEP)
    pairs = {ns: _start_pair(start_node, probe, mode="lockstep", duration=duration, target=t, namespace=ns)
             for ns, t in targets.items()}
    n = round(duration / PERIOD)
    for ns, (sim, ctrl) in pairs.items():
        _wait_done(probe, sim, ctrl, states[ns], n, 30.0)
    topics = {name for name, _ in probe.node.get_topic_names_and_types()}
    assert {"/crane1/joint_states", "/crane2/joint_states", "/crane1/voltage_cmd", "/crane2/voltage_cmd",
            "/crane1/controller_state", "/crane2/controller_state"} <= topics
    assert "/joint_states" not in topics and "/voltage_cmd" not in topics
    for ns, target in targets.items():
        # Any message from the other crane would have changed this trajectory.
        ref = simulate(Scenario(duration=duration, target=target, dt=PERIOD, substeps=SUBSTEPS))
        got = _rows(states[ns])
        assert len(got) == n + 1, f"{ns}: received {len(got)} of {n + 1} samples"
        assert_allclose(got[:, 1], ref.x, rtol=0, atol=1e-6, err_msg=ns)
        assert_allclose(got[:, 2], ref.theta, rtol=0, atol=1e-6, err_msg=ns)
        assert abs(got[-1, 1] - target) < 0.05 * target, f"{ns} ended at {got[-1, 1]} m, not near {target} m"
