"""Declared parameters from the dataclasses, start-up checks, run-time changes (real rclpy nodes, no DDS traffic)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.law import Gains, Law
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.errors import ControlError
from ftsm_crane_control.nodes.controller_node import ControllerNode
from ftsm_crane_control.nodes.ros_params import (
    CONTROLLER_SCHEMA,
    CONTROLLER_SPECS,
    ControllerNodeSettings,
    LiveParameters,
    Reliability,
    build_controller,
    control_qos,
    declare_parameters,
    descriptor,
    init_rclpy,
)


@pytest.fixture
def context(monkeypatch: pytest.MonkeyPatch) -> Iterator[Context]:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=40 + os.getpid() % 20)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _node(context: Context, overrides: dict[str, Any]) -> Node:
    return Node("params_under_test", context=context, start_parameter_services=False,
                parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_every_dataclass_field_is_a_declared_parameter() -> None:
    names = {s.name for s in CONTROLLER_SPECS}
    expected = ({f.name for f in fields(Gains)} | {f"model.{f.name}" for f in fields(CraneParams)}
                | {"u_max", "theta_max", "singularity_margin", "e_floor"}
                | {f.name for f in fields(ControllerNodeSettings)})
    assert names == expected
    by_name = {s.name: s for s in CONTROLLER_SPECS}
    assert by_name["law"].choices == ("ftsm", "tsm", "smc") and by_name["law"].default == "ftsm"
    assert by_name["q1"].default == 9 and descriptor(by_name["q1"]).integer_range[0].to_value == 99
    fp = descriptor(by_name["model.l"]).floating_point_range[0]
    assert (fp.from_value, fp.to_value) == (0.0, 100.0) and "rope length [m]" in by_name["model.l"].description
    assert by_name["qos_depth"].read_only and not by_name["k1"].read_only
    assert math.isnan(by_name["initial_target"].default)  # no range: NaN would fall outside any


@pytest.mark.parametrize("name", ["ftsm", "tsm", "smc"])
def test_shipped_parameter_files_declare_and_build_the_same_config(context: Context, name: str) -> None:
    params = load_ros_params(config_path("ftsm_crane_control", f"{name}.yaml"))
    node = _node(context, params)
    try:
        values = declare_parameters(node, CONTROLLER_SCHEMA, params)
        config, settings = build_controller(values)
    finally:
        node.destroy_node()
    assert config == controller_config_from_params(params)
    assert config.gains.law is Law(name)
    # The files carry the defaults of the node settings (initial_target .nan: hold).
    assert math.isnan(settings.initial_target)
    assert settings == replace(ControllerNodeSettings(), initial_target=settings.initial_target)


def test_start_up_problems_are_reported_together(context: Context) -> None:
    given = {"k1": 7, "u_max": 500.0, "k_1": 1.0, "law": 3.0}
    node = _node(context, {})
    try:
        with pytest.raises(ControlError) as err:
            declare_parameters(node, CONTROLLER_SCHEMA, given)
    finally:
        node.destroy_node()
    text = str(err.value)
    assert "parameter k1 must be a floating-point number: write 7.0, not 7" in text
    assert "parameter u_max = 500.0 is outside its range [0, 100]" in text
    assert "unknown parameter(s) for ftsm_controller" in text and "'k_1' (did you mean 'k1'?)" in text
    assert "parameter law must be a string, one of: ftsm, tsm, smc" in text


def test_run_time_changes_are_validated_by_rebuilding(context: Context) -> None:
    node = _node(context, {})
    applied: list[Any] = []
    try:
        values = declare_parameters(node, CONTROLLER_SCHEMA, {})
        live = LiveParameters(node, values, build_controller, applied.append)
        bad = node.set_parameters([Parameter("k2", value=6.8)])[0]
        assert not bad.successful and "k1 and k2 must differ" in bad.reason
        assert node.get_parameter("k2").value == 5.4 and applied == []
        bad = node.set_parameters([Parameter("track_min", value=3.0)])[0]
        assert not bad.successful and "track_min < track_max" in bad.reason
        ro = node.set_parameters([Parameter("cart_joint", value="trolley")])[0]
        assert not ro.successful and "read-only" in ro.reason
        # Atomically, several values that are only valid together.
        ok = node.set_parameters_atomically([Parameter("law", value="smc"), Parameter("k1", value=4.2),
                                             Parameter("k2", value=2.9)])
        assert ok.successful, ok.reason
        config, _ = applied[-1]
        assert (config.gains.law, config.gains.k1, config.gains.k2) == (Law.SMC, 4.2, 2.9)
        assert live.values["k1"] == 4.2 and node.get_parameter("law").value == "smc"
        assert node.set_parameters([Parameter("state_timeout", value=0.2)])[0].successful
        assert applied[-1][1].state_timeout == 0.2
    finally:
        node.destroy_node()


@pytest.mark.parametrize(("changes", "reason"), [
    ({"velocity_cutoff_hz": 600.0, "dt": 0.001}, "below the Nyquist frequency 1/(2 dt) = 500 Hz"),
    ({"track_min": 1.0, "track_max": 1.0}, "need finite track_min < track_max"),
    ({"initial_target": 3.0}, "outside the soft track limits"),
    ({"initial_target": math.inf}, "or .nan to hold"),
    ({"state_timeout": 0.0005}, "at least one sample period"),
    ({"swing_joint": "cart"}, "must differ"),
    ({"velocity_source": "guessed"}, "velocity_source must be one of measured, estimated"),
    ({"qos_reliability": "sometimes"}, "qos_reliability must be one of reliable, best_effort"),
    ({"trapezoid_t1": 4.0}, "t1 <= t2"),
])
def test_node_settings_refuse_with_reasons(changes: dict[str, Any], reason: str) -> None:
    with pytest.raises(ValueError) as err:
        ControllerNodeSettings(**changes)
    assert reason in str(err.value)


def test_control_qos_keeps_only_the_newest_samples() -> None:
    q = control_qos(Reliability.BEST_EFFORT, 1)
    assert (q.history, q.depth, q.reliability, q.durability) == (
        HistoryPolicy.KEEP_LAST, 1, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
    assert control_qos(Reliability.RELIABLE, 5).reliability == ReliabilityPolicy.RELIABLE


@pytest.mark.parametrize("key", ["/**", "/crane2/ftsm_controller", "/*/ftsm_controller"])
def test_a_namespaced_node_takes_the_sections_that_match_it(tmp_path: Path, key: str) -> None:
    f = tmp_path / "smc.yaml"
    f.write_text(f"{key}:\n  ros__parameters:\n    law: smc\n    k1: 4.2\n    k2: 2.9\n    alpha1: 1.45\n"
                 "    alpha2: 0.05\n")
    ctx = Context()
    assert init_rclpy(["ftsm_controller", "--ros-args", "-r", "__ns:=/crane2", "--params-file", str(f)],
                      "ftsm_controller", context=ctx, domain_id=40 + os.getpid() % 20)
    try:
        node = ControllerNode(context=ctx, start_parameter_services=False)
        try:
            assert node.get_fully_qualified_name() == "/crane2/ftsm_controller"
            assert node.get_parameter("law").value == "smc" and node.get_parameter("k1").value == 4.2
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_node_refuses_what_the_tool_refuses(tmp_path: Path) -> None:
    ctx = Context()
    assert init_rclpy(["ftsm_controller", "--ros-args", "-p", "u_max:=1000.0", "-p", "q1:=5.0", "-p", "etaa:=1.0"],
                      "ftsm_controller", context=ctx, domain_id=40 + os.getpid() % 20)
    try:
        with pytest.raises(ControlError) as err:
            ControllerNode(context=ctx, start_parameter_services=False)
    finally:
        rclpy.try_shutdown(context=ctx)
    text = str(err.value)
    with pytest.raises(ControlError) as tool:
        CONTROLLER_SCHEMA.check({"u_max": 1000.0, "q1": 5.0, "etaa": 1.0})
    assert text == str(tool.value)
    assert "u_max = 1000.0 is outside its range" in text and "q1 must be an integer" in text
    assert "did you mean 'eta'?" in text
