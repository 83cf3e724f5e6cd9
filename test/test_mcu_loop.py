"""control_on: mcu over a real pseudo-terminal: virtual_mcu --law firmware <-pty-> serial_bridge, ROS observing.

The compiled MCU (firmware/ftsm_mcu.c with its law; and, as the reference, --law python) closes the
loop; the bridge configures it from the controller's parameter file, starts the paper's 1.5 m step
(enabled: true, initial_target: 1.5), publishes what the MCU computed on the host controller's
topics, and confirms a run-time parameter change with the MCU's ACK. Assertions on physics from the
MCU's own tick log; waits are for conditions (MCU time in that log, log lines), with deadlines, never
for a duration of wall time: a loaded machine stalls the MCU process, and a stall past the bridge's
sample_timeout makes it handshake again, which is legitimate as long as it is reported.
"""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import SetBool

from ftsm_crane_bridge.core.bridge_core import mcu_configuration
from ftsm_crane_bridge.core.mcu_control import config_crc
from ftsm_crane_bridge.core.protocol import StatusFlags
from ftsm_crane_bridge.nodes.bridge_node import BRIDGE_SCHEMA
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.resources import config_path

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

FTSM_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
BRIDGE_YAML = config_path("ftsm_crane_bridge", "serial_bridge.yaml")
TARGET = 1.5  # [m]
ENABLED = int(StatusFlags.ENABLED)
SETTLE_MCU_S = 7.0  # [s] of MCU time observed after the target: the move settles in about 3.5 s
SWING_LIMIT = 0.9  # [rad] the run-time change of mcu_swing_limit
CONFIRMED = re.compile(r"MCU confirmed configuration v(\d+) \(CRC (0x[0-9a-f]{8})\)")
HANDSHAKE = re.compile(r"\]: connected: MCU protocol v")  # the bridge's log line of every handshake


def mcu_time(log: Path) -> float:
    """The MCU's time [s] in the last complete row of its tick log; -inf before the first row."""
    try:
        with open(log, "rb") as fh:
            size = fh.seek(0, os.SEEK_END)
            fh.seek(max(size - 4096, 0))
            lines = fh.read().split(b"\n")[:-1]  # the piece after the last newline may be half a row
    except FileNotFoundError:
        return -math.inf
    for line in reversed(lines):
        try:
            return float(line.split(b",", 1)[0])
        except ValueError:  # the header
            continue
    return -math.inf


def asked_crc(port: Path, ctrl: Path, swing_limit: float) -> int:
    """CRC-32 of the configuration the bridge asks for (what the MCU's ACK must echo), computed here."""
    values = BRIDGE_SCHEMA.read_file(BRIDGE_YAML)
    values.update(port=str(port), control_on="mcu", controller_params=str(ctrl), mcu_swing_limit=swing_limit)
    core, _ = BRIDGE_SCHEMA.load(values)
    return config_crc(mcu_configuration(core, str(ctrl), swing_limit)[0])


def set_param(probe: Any, name: str, value: ParameterValue) -> Any:
    req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
    return probe.call(SetParameters, "/serial_bridge/set_parameters", req).results[0]


@pytest.mark.parametrize("law", ["firmware", "python"])  # the compiled MCU, and the Python one it is checked against
def test_the_mcu_closes_the_loop_and_ros_observes(start_node: Any, probe: Any, tmp_path: Path, law: str) -> None:
    from test_hardware_path import VirtualMcu  # the program on a pty, with its tick log

    mcu = VirtualMcu(tmp_path, "--law", law, "--epoch", "boot", run=60.0)
    js = probe.collect(JointState, "joint_states")
    cmd = probe.collect(Float64, "voltage_cmd")
    state = probe.collect(Float64MultiArray, "controller_state")
    ctrl = tmp_path / "ctrl.yaml"
    ctrl.write_text(FTSM_YAML.read_text())
    try:
        # auto_rearm: an MCU process stalled past sample_timeout (a loaded machine) is a link loss, whose
        # shipped latch (test_hardware_path) would end the move; here the move must survive that
        # legitimate re-handshake, and the bridge must report it (checked at the end).
        bridge = start_node("serial_bridge", params_file=BRIDGE_YAML, params={
            "port": str(mcu.link), "autostart": True, "control_on": "mcu", "controller_params": str(ctrl),
            "auto_rearm": True})
        probe.spin_until(lambda: len(state) > 0, 30.0, "controller_state from the bridge", lambda: bridge.output)
        # the move: the controller file's defaults are enabled false; enable through the bridge, then a target
        assert probe.call(SetBool, "/serial_bridge/enable", SetBool.Request(data=True)).success
        probe.spin_for(0.05)
        pub = probe.node.create_publisher(Float64, "target/step", 10)
        probe.spin_until(lambda: pub.get_subscription_count() > 0, 10.0, "the bridge on target/step")
        pub.publish(Float64(data=TARGET))
        probe.spin_until(lambda: len(state) > 0 and abs(state[-1].data[1] - TARGET) < 1e-6, 10.0,
                         "x_ref = 1.5 m on controller_state", lambda: bridge.output)
        n0 = len(js)
        t_target = mcu_time(mcu.log_path)  # the MCU had taken the target by then (x_ref is from its state)
        probe.spin_until(lambda: mcu_time(mcu.log_path) >= t_target + SETTLE_MCU_S, 90.0,
                         f"{SETTLE_MCU_S} s of MCU time after the target", lambda: bridge.output)
        assert len(js) - n0 > 1000 and len(cmd) > 1000, "ROS observes every tick it can"
        last = state[-1].data
        assert len(last) == 8 and abs(last[1] - TARGET) < 1e-9
        # a run-time change reaches the MCU and is confirmed: accepted ...
        ok = set_param(probe, "mcu_swing_limit", ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                                  double_value=SWING_LIMIT))
        assert ok.successful, ok.reason
        probe.spin_until(lambda: CONFIRMED.search(bridge.output) is not None, 10.0,
                         "the bridge to log the MCU's confirmation", lambda: bridge.output)
        # ... of exactly the numbers asked: the ACK echoes the CRC of what the MCU staged and applied
        found = CONFIRMED.search(bridge.output)
        assert found is not None and int(found[2], 16) == asked_crc(mcu.link, ctrl, SWING_LIMIT), bridge.output
        # ... and one the MCU would refuse (u_max above the handshake's 10 V) is refused, old value kept
        ctrl.write_text(FTSM_YAML.read_text().replace("u_max: 10.0", "u_max: 12.0"))
        bad = set_param(probe, "controller_params", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                     string_value=str(ctrl)))
        assert not bad.successful and "u_max" in bad.reason
    finally:
        mcu.stop()
    # Each handshake configures the MCU anew (v1 the first) and the change is one more version, so a
    # version past v2 means re-handshakes (a stall past sample_timeout), each of which the bridge must
    # have logged: at least those before the confirmation, at most all it logged by now.
    log = bridge.output
    version = int(found[1])
    assert 1 + len(HANDSHAKE.findall(log[:found.start()])) <= version <= 1 + len(HANDSHAKE.findall(log)), log
    # Before the physics, so a run whose bridge was silent past the MCU's host timeout says so (the
    # MCU then stops its law and latches, as it must: that run's move says nothing about the law).
    stats = mcu.stats()
    assert stats["host_silent_trips"] == 0, f"the MCU stopped its law: no host frame for 250 ms of MCU time; {stats}"
    assert stats["law_ticks"] > 6500 and stats["commands"] == 0, stats
    with open(mcu.log_path) as fh:
        rows = list(csv.DictReader(fh))
    col = {k: np.array([float(r[k]) for r in rows]) for k in ("t", "x", "theta", "x_dot", "applied_v", "flags")}
    moving = np.nonzero((col["flags"].astype(np.int64) & ENABLED) & (np.abs(col["applied_v"]) > 0.5))[0]
    assert len(moving), "the MCU law never drove the motor"
    i = int(moving[0])
    t = col["t"][i:] - col["t"][i]
    end = np.searchsorted(t, 6.5)
    m = compute_metrics(t[:end], col["x"][i:i + end], col["theta"][i:i + end], col["x_dot"][i:i + end],
                        col["applied_v"][i:i + end], np.full(end, TARGET), target=TARGET, start=float(col["x"][i]))
    for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
        assert PAPER[f"step.{name}"].agrees(getattr(m, name)), (name, m)
    assert abs(m.final_error) < 0.02 * TARGET, m
