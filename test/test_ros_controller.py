"""ftsm_controller as a real process: parameter validation, guards, enable/disable/reset, targets.

The test publishes JointStates itself and reads the answers on controller_state (stamp, x_ref, u,
guard bits), checking them against the control law evaluated here.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.law import Guard, SlidingModeController
from ftsm_crane_control.core.reference import make_reference
from ftsm_crane_control.core.resources import config_path

pytestmark = [pytest.mark.ros]

FTSM_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
COL = {name: i for i, name in enumerate(itf.CONTROLLER_STATE_LAYOUT)}
NODE = "/ftsm_controller"


def _law() -> SlidingModeController:
    return SlidingModeController(controller_config_from_params(load_ros_params(FTSM_YAML)))


class Loop:
    """Publishes JointStates to the controller and pairs each with its controller_state answer."""

    def __init__(self, probe: Any, ctrl: Any) -> None:
        self.probe = probe
        self.ctrl = ctrl
        self.pub = probe.node.create_publisher(JointState, itf.JOINT_STATES, QoSProfile(depth=10))
        self.states: list[Float64MultiArray] = probe.collect(Float64MultiArray, itf.CONTROLLER_STATE)
        self.volts: list[Float64] = probe.collect(Float64, itf.VOLTAGE_CMD)
        self.diags: list[DiagnosticArray] = probe.collect(DiagnosticArray, itf.DIAGNOSTICS, 100)
        probe.spin_until(
            lambda: self.pub.get_subscription_count() >= 1
            and probe.node.count_publishers(itf.CONTROLLER_STATE) >= 1
            and probe.node.count_publishers(itf.VOLTAGE_CMD) >= 1,
            15.0, "the controller's topics to match", ctrl.describe)

    def send(self, t: float, x: float, theta: float = 0.0, x_dot: float = 0.0, theta_dot: float = 0.0,
             names: tuple[str, str] = (itf.CART_JOINT, itf.SWING_JOINT)) -> list[float]:
        """Publish one state stamped t [s]; returns the controller_state row that answers it."""
        msg = JointState()
        ns = round(t * 1e9)
        msg.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        msg.name = list(names)
        msg.position = [x, theta]
        msg.velocity = [x_dot, theta_dot]
        before = len(self.states)
        self.pub.publish(msg)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

        def answer() -> list[float] | None:
            # The row stamped with this state (a stale-state row in between carries an older stamp).
            for st in self.states[before:]:
                if st.data[COL["stamp"]] == stamp:
                    return list(st.data)
            return None

        self.probe.spin_until(lambda: answer() is not None, 5.0, f"the answer to the state at t={t}",
                              self.ctrl.describe)
        row = answer()
        assert row is not None
        return row


def _start(start_node: Any, **params: object) -> Any:
    return start_node("ftsm_controller", params_file=FTSM_YAML, params=params)


def _bad_file(tmp_path: Path, **changes: object) -> Path:
    doc = yaml.safe_load(FTSM_YAML.read_text())
    (section,) = (v["ros__parameters"] for v in doc.values())  # the one node section, whatever its key
    for key, value in changes.items():
        if key.startswith("model."):
            section["model"][key[len("model."):]] = value
        else:
            section[key] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("changes", "reason"), [
    ({"p1": 10}, "must be positive odd integers"),
    ({"k1": 5.4}, "k1 and k2 must differ"),
    ({"model.l": 0.8}, "condition (14) fails"),
    ({"k1": 7}, "write 7.0, not 7"),
    ({"law": "pid"}, "law must be one of ftsm, tsm, smc"),
    ({"u_max": 500.0}, "outside its range"),
    ({"k_1": 1.0}, "unknown parameter(s) for ftsm_controller: 'k_1' (did you mean 'k1'?)"),
])
def test_bad_parameter_file_is_refused_at_start(start_node: Any, tmp_path: Path, changes: dict[str, object],
                                                reason: str) -> None:
    proc = start_node("ftsm_controller", params_file=_bad_file(tmp_path, **changes))
    rc = proc.wait(20.0)
    assert rc == 2, proc.describe()
    assert reason in proc.output, proc.describe()


def _set(probe: Any, **values: Any) -> Any:
    """`ros2 param set` for one or several parameters at once (atomically)."""
    req = SetParametersAtomically.Request()
    req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    return probe.call(SetParametersAtomically, f"{NODE}/set_parameters_atomically", req).result


def _get(probe: Any, name: str) -> Any:
    req = GetParameters.Request()
    req.names = [name]
    value = probe.call(GetParameters, f"{NODE}/get_parameters", req).values[0]
    return Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value


@pytest.mark.timeout(60)
def test_runtime_parameter_changes_are_validated_and_take_effect(start_node: Any, probe: Any) -> None:
    ctrl = _start(start_node, enabled=True, initial_target=1.5)
    loop = Loop(probe, ctrl)
    law = _law()
    row = loop.send(0.0, 0.0)
    expect = law.compute(0.0, 0.0, 0.0, 0.0, 1.5).u
    assert row[COL["u"]] == pytest.approx(expect, rel=1e-12) and 6.0 < expect < 10.0

    for change, reason in (({"k1": 5.4}, "k1 and k2 must differ"), ({"model.l": 0.8}, "condition (14) fails"),
                           ({"q1": 8}, "must be positive odd integers")):
        result = _set(probe, **change)
        assert not result.successful and reason in result.reason, result
        name = next(iter(change))
        assert _get(probe, name) == {"k1": 6.8, "model.l": 1.0, "q1": 9}[name]
    assert loop.send(0.001, 0.0)[COL["u"]] == pytest.approx(expect, rel=1e-12)  # old gains still in force

    result = _set(probe, qos_depth=5)
    assert not result.successful and "read-only" in result.reason

    assert _set(probe, u_max=2.0).successful
    assert _get(probe, "u_max") == 2.0
    row = loop.send(0.002, 0.0)
    assert row[COL["u"]] == 2.0 and int(row[COL["guard"]]) & int(Guard.SATURATED)

    assert _set(probe, law="smc", k1=4.2, k2=2.9, alpha1=1.45, alpha2=0.05, u_max=10.0).successful
    smc = SlidingModeController(controller_config_from_params(
        {**load_ros_params(FTSM_YAML), "law": "smc", "k1": 4.2, "k2": 2.9, "alpha1": 1.45, "alpha2": 0.05}))
    row = loop.send(0.003, 0.01, 0.02, 0.1, 0.05)
    assert row[COL["u"]] == pytest.approx(smc.compute(0.01, 0.02, 0.1, 0.05, 1.5).u, rel=1e-12)


def _set_one(probe: Any, name: str, value: Any) -> Any:
    """`ros2 param set`: one parameter per request, not atomic."""
    req = SetParameters.Request()
    req.parameters = [Parameter(name, value=value).to_parameter_msg()]
    return probe.call(SetParameters, f"{NODE}/set_parameters", req).results[0]


@pytest.mark.timeout(60)
def test_a_law_switch_must_bring_the_new_laws_gains(start_node: Any, probe: Any) -> None:
    ctrl = _start(start_node, enabled=True, initial_target=1.5)
    loop = Loop(probe, ctrl)
    ftsm = _law()
    state = (0.01, 0.02, 0.1, 0.05)
    # law alone (`ros2 param set /ftsm_controller law smc`): SMC would run on FTSM's Table 1 gains
    result = _set_one(probe, "law", "smc")
    assert not result.successful and "set law together with alpha1, alpha2, k1, k2" in result.reason, result
    assert _get(probe, "law") == "ftsm"
    row = loop.send(0.0, *state)
    assert row[COL["u"]] == pytest.approx(ftsm.compute(*state, 1.5).u, rel=1e-12)
    # atomically, but without every gain the new law reads
    result = _set(probe, law="tsm", beta1=0.7, beta2=0.03, k1=9.5, k2=4.4)
    assert not result.successful and "q1, p1, q2, p2" in result.reason, result
    assert _get(probe, "law") == "ftsm" and _get(probe, "k1") == 6.8
    # law with all its gains, from smc.yaml, in one request: SMC with Table 2 gains
    smc_file = load_ros_params(config_path("ftsm_crane_control", "smc.yaml"))
    gains = {k: smc_file[k] for k in ("law", "alpha1", "alpha2", "k1", "k2")}
    assert _set(probe, **gains).successful
    smc = SlidingModeController(controller_config_from_params({**load_ros_params(FTSM_YAML), **gains}))
    row = loop.send(0.001, *state)
    assert row[COL["u"]] == pytest.approx(smc.compute(*state, 1.5).u, rel=1e-12)
    assert row[COL["u"]] != pytest.approx(ftsm.compute(*state, 1.5).u, rel=1e-3)
    assert _set_one(probe, "eta", 0.6).successful  # other changes still go one by one


@pytest.mark.timeout(60)
def test_guards_give_zero_volts(start_node: Any, probe: Any) -> None:
    timeout = 0.3
    ctrl = _start(start_node, enabled=True, initial_target=1.5, state_timeout=timeout, diagnostics_period=0.2)
    loop = Loop(probe, ctrl)
    law = _law()
    t = 0.0
    for k in range(5):
        t = k * 0.001
        row = loop.send(t, 0.001 * k, -0.001 * k, 0.2, -0.1)
        assert row[COL["u"]] == pytest.approx(law.compute(0.001 * k, -0.001 * k, 0.2, -0.1, 1.5).u, rel=1e-12)
        assert row[COL["u"]] > 1.0 and row[COL["guard"]] == 0

    def expect_zero(row: list[float], bit: int) -> None:
        assert row[COL["u"]] == 0.0 and int(row[COL["guard"]]) & bit, row

    expect_zero(loop.send(t + 0.001, math.nan, 0.0), int(Guard.NONFINITE_INPUT))
    expect_zero(loop.send(t + 0.002, 0.1, math.inf), int(Guard.NONFINITE_INPUT))
    expect_zero(loop.send(t + 0.003, 2.5, 0.0), itf.GUARD_TRACK_LIMIT)
    expect_zero(loop.send(t + 0.004, -0.5, 0.0), itf.GUARD_TRACK_LIMIT)
    expect_zero(loop.send(t + 0.001, 0.1, 0.0), itf.GUARD_BAD_STATE)  # stamp went backwards
    expect_zero(loop.send(t + 0.005, 0.1, 0.0, names=("trolley", "swing")), itf.GUARD_BAD_STATE)
    row = loop.send(t + 0.005, 0.1, 0.0)  # rejected states leave the stamp sequence as it was
    assert row[COL["u"]] == pytest.approx(law.compute(0.1, 0.0, 0.0, 0.0, 1.5).u, rel=1e-12)
    assert int(row[COL["guard"]]) == 0

    # Stop publishing: one 0 V command and a stale guard, then an ERROR diagnostic.
    n_volts, n_diag = len(loop.volts), len(loop.diags)
    probe.spin_until(lambda: any(int(s.data[COL["guard"]]) & itf.GUARD_STALE for s in loop.states[-2:]),
                     timeout + 5.0, "the stale-state guard", ctrl.describe)
    probe.spin_for(0.1)
    assert loop.volts[-1].data == 0.0 and len(loop.volts) > n_volts

    def stale_diag() -> bool:
        return any(st.level == bytes([2]) and "stale" in st.message
                   for d in loop.diags[n_diag:] for st in d.status if st.name == NODE)

    probe.spin_until(stale_diag, 5.0, "an ERROR diagnostic about the stale state", ctrl.describe)
    last = [st for d in loop.diags for st in d.status if st.name == NODE][-1]
    values = {kv.key: kv.value for kv in last.values}
    assert int(values["stale_total"]) >= 1 and int(values["nonfinite_total"]) == 2
    assert int(values["track_limit_total"]) == 2 and int(values["stamp_backwards_total"]) == 1
    assert int(values["bad_state_total"]) == 1 and values["enabled"] == "true"

    row = loop.send(t + 0.5, 0.1, 0.0)  # states again: the loop resumes
    assert row[COL["u"]] > 1.0
    # t + 0.5 s after t + 0.005 s: the one late sample of this run
    probe.spin_until(lambda: any(
        {kv.key: kv.value for kv in st.values}.get("late_total") == "1"
        for d in loop.diags[-1:] for st in d.status if st.name == NODE), 5.0, "late_total = 1", ctrl.describe)


@pytest.mark.timeout(60)
def test_enable_disable_reset_and_targets(start_node: Any, probe: Any) -> None:
    ctrl = _start(start_node, initial_target=1.5)  # starts disabled
    loop = Loop(probe, ctrl)
    law = _law()
    row = loop.send(0.0, 0.0)
    assert row[COL["u"]] == 0.0 and int(row[COL["guard"]]) & itf.GUARD_DISABLED
    assert row[COL["x_ref"]] == 1.5  # the initial move starts at the first state even while disabled

    assert probe.call(SetBool, f"{NODE}/enable", SetBool.Request(data=True)).success
    row = loop.send(0.001, 0.0)
    assert row[COL["u"]] == pytest.approx(law.compute(0.0, 0.0, 0.0, 0.0, 1.5).u, rel=1e-12)
    assert row[COL["guard"]] == 0

    assert probe.call(SetBool, f"{NODE}/enable", SetBool.Request(data=False)).success
    row = loop.send(0.002, 0.0)
    assert row[COL["u"]] == 0.0 and int(row[COL["guard"]]) & itf.GUARD_DISABLED
    assert probe.call(SetBool, f"{NODE}/enable", SetBool.Request(data=True)).success

    # Reset: the reference holds the next position, and a restarted clock is accepted.
    assert probe.call(Trigger, f"{NODE}/reset", Trigger.Request()).success
    row = loop.send(0.0, 0.7, 0.01)
    assert row[COL["x_ref"]] == 0.7 and row[COL["guard"]] == 0
    assert row[COL["u"]] == pytest.approx(law.compute(0.7, 0.01, 0.0, 0.0, 0.7).u, rel=1e-12)

    # A step target starts at the next state, from its position.
    pub_step = probe.node.create_publisher(Float64, itf.TARGET_STEP, 10)
    pub_trap = probe.node.create_publisher(Float64, itf.TARGET_TRAPEZOID, 10)
    probe.spin_until(lambda: pub_step.get_subscription_count() >= 1 and pub_trap.get_subscription_count() >= 1,
                     10.0, "the target topics to match", ctrl.describe)
    pub_step.publish(Float64(data=1.2))
    probe.spin_until(lambda: "target 1.2 m (step) accepted" in ctrl.output, 10.0, "the step target", ctrl.describe)
    row = loop.send(0.001, 0.7)
    assert row[COL["x_ref"]] == 1.2

    pub_trap.publish(Float64(data=0.2))
    probe.spin_until(lambda: "target 0.2 m (trapezoid) accepted" in ctrl.output, 10.0, "the trapezoid target",
                     ctrl.describe)
    loop.send(0.002, 0.8)  # the move starts here, from 0.8 m
    trap = make_reference("trapezoid", 0.8, 0.2, 0.002, t1=1.5, t2=3.5)
    for t in (0.5, 2.0, 4.0, 6.0):
        row = loop.send(t, 0.8)
        xr, vr, _ = trap(t)
        assert row[COL["x_ref"]] == pytest.approx(xr, abs=1e-12) and row[COL["x_ref_dot"]] == pytest.approx(vr)

    pub_step.publish(Float64(data=5.0))  # beyond the soft track limits: refused, the reference stays
    probe.spin_until(lambda: "target 5.0 m refused" in ctrl.output, 10.0, "the refusal", ctrl.describe)
    assert loop.send(6.001, 0.2)[COL["x_ref"]] == pytest.approx(0.2)


@pytest.mark.timeout(120)
def test_implausible_states_and_stamp_jumps_give_zero_and_clear(start_node: Any, probe: Any) -> None:
    """Issue 13, items 4, 5 and 7: a broken potentiometer, absurd velocities, a state stamped 1e6 s
    ahead and a NaN flood each give 0 V with a named guard and lock nothing out."""
    ctrl = _start(start_node, enabled=True, initial_target=1.5, diagnostics_period=0.2)
    loop = Loop(probe, ctrl)
    law = _law()
    expect = law.compute(0.0, 0.0, 0.0, 0.0, 1.5).u

    def expect_zero(row: list[float], guard: Guard) -> None:
        assert row[COL["u"]] == 0.0 and int(row[COL["guard"]]) == int(guard), row

    def expect_law(row: list[float]) -> None:
        assert row[COL["u"]] == pytest.approx(expect, rel=1e-12) and row[COL["guard"]] == 0, row

    expect_law(loop.send(0.0, 0.0))
    expect_zero(loop.send(1e6, 0.0), Guard.STAMP_JUMP)
    expect_law(loop.send(0.001, 0.0))  # the next normal state is taken: no lock-out
    expect_zero(loop.send(0.002, 0.0, 2.357), Guard.SWING_LIMIT)  # swing pot broken (default calibration)
    expect_zero(loop.send(0.003, 0.0, 0.0, 1e6), Guard.VELOCITY_LIMIT)
    expect_law(loop.send(0.004, 0.0))

    flood = 300
    t0 = time.monotonic()
    for k in range(flood):
        expect_zero(loop.send(0.005 + 0.001 * k, math.nan, math.nan), Guard.NONFINITE_INPUT)
    seconds = time.monotonic() - t0
    expect_law(loop.send(0.005 + 0.001 * flood, 0.0))
    # The flood's warnings are throttled to one a second (their text is built only then).
    assert ctrl.output.count("non-finite state") <= seconds + 2, ctrl.describe()

    def totals() -> dict[str, str] | None:
        for d in reversed(loop.diags):
            for st in d.status:
                if st.name == NODE:
                    values = {kv.key: kv.value for kv in st.values}
                    return values if values.get("samples_total") == str(6 + flood) else None
        return None

    probe.spin_until(lambda: totals() is not None, 5.0, "diagnostics with every sample counted", ctrl.describe)
    values = totals()
    assert values is not None
    assert (values["stamp_jump_total"], values["swing_limit_total"], values["velocity_limit_total"]) == ("1", "1", "1")
    assert values["missed_total"] == "0" and values["late_total"] == "0"
    assert values["nonfinite_total"] == str(flood)
