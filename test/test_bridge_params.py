"""serial_bridge parameters with real rclpy: the shipped file, refusals at start-up and at run time,
and the file `ftsm-crane calibrate` writes."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from ftsm_crane_bridge.core.bridge_core import CALIBRATION_KEYS, BridgeSettings
from ftsm_crane_bridge.nodes.bridge_node import BRIDGE_SPECS, BridgeNode
from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.nodes.ros_params import init_rclpy
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.tools import cmd_calibrate
from ftsm_crane_sim.tools.cli import main as cli_main

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

BRIDGE_YAML = config_path("ftsm_crane_bridge", "serial_bridge.yaml")
BIN = Path(sys.executable).parent
_ids = itertools.count()


@pytest.fixture(autouse=True)
def domain(monkeypatch: pytest.MonkeyPatch) -> None:
    """This file's DDS traffic stays on this machine, in the domains FTSM_TEST_DOMAINS allows (test/conftest.py)."""
    lo, hi = (int(v) for v in os.environ.get("FTSM_TEST_DOMAINS", "80-99").split("-"))
    monkeypatch.setenv("ROS_DOMAIN_ID", str(lo + (os.getpid() + next(_ids)) % (hi - lo + 1)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


MakeNode = Callable[..., tuple[BridgeNode, Context]]


@pytest.fixture
def make_node(tmp_path: Path) -> Iterator[MakeNode]:
    """BridgeNode in this process, in its own context, from command-line style ROS arguments."""
    made: list[tuple[BridgeNode | None, Context]] = []

    def make(*ros_args: str, port: str | None = str(tmp_path / "no_mcu")) -> tuple[BridgeNode, Context]:
        ctx = Context()
        args = ["serial_bridge", "--ros-args", *ros_args] + (["-p", f"port:={port}"] if port else [])
        assert init_rclpy(args, "serial_bridge", context=ctx)
        made.append((None, ctx))
        node = BridgeNode(context=ctx)
        made[-1] = (node, ctx)
        return node, ctx

    yield make
    for node, ctx in made:
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_shipped_file_declares_exactly_the_parameters_with_the_code_defaults() -> None:
    values = load_ros_params(BRIDGE_YAML, "serial_bridge")
    assert set(values) == {s.name for s in BRIDGE_SPECS}
    defaults = {s.name: s.default for s in BRIDGE_SPECS}
    assert values == defaults, "serial_bridge.yaml and BridgeSettings must agree"


def test_default_calibration_matches_the_virtual_mcu_potentiometers() -> None:
    sim = load_ros_params(config_path("ftsm_crane_sim", "crane_sim.yaml"), "crane_sim")
    bridge = load_ros_params(BRIDGE_YAML, "serial_bridge")
    for key in CALIBRATION_KEYS:
        assert bridge[key] == sim[f"sensors.{key}"]
    s = SensorOptions()
    assert (BridgeSettings().cart, BridgeSettings().swing) == (s.cart, s.swing)


def test_calibrate_writes_exactly_the_bridge_calibration_keys() -> None:
    written = {f"{joint}_{what}" for joint in cmd_calibrate.JOINTS for what in ("gain", "offset")}
    assert written == set(CALIBRATION_KEYS)
    assert cmd_calibrate.BRIDGE_NODE == "serial_bridge"


def test_node_starts_unconfigured_and_a_configure_without_mcu_fails_with_the_reason(make_node: MakeNode) -> None:
    node, ctx = make_node("--params-file", str(BRIDGE_YAML), "-p", "handshake_timeout:=0.3")
    assert node.get_parameter("cart_gain").value == 1800.0
    assert node.get_parameter("baud").value == 921600
    seen: list[DiagnosticArray] = []
    listener = rclpy.create_node("listener", context=ctx)
    listener.create_subscription(DiagnosticArray, "/diagnostics", seen.append, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(listener)

    def next_status(lifecycle: str) -> tuple[Any, dict[str, str]]:
        """The first /diagnostics status from now on that reports this lifecycle state."""
        seen.clear()
        end = time.monotonic() + 15
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
            for array in seen:
                status = array.status[0]
                values = {kv.key: kv.value for kv in status.values}
                if values.get("lifecycle") == lifecycle:
                    return status, values
        raise AssertionError(f"no /diagnostics from the bridge saying {lifecycle}")

    status, values = next_status("unconfigured")
    assert status.level == bytes([1]) and values["lifecycle"] == "unconfigured" and "configure" in status.message
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    status, values = next_status("unconfigured")
    ex.shutdown()
    listener.destroy_node()
    # the reason: the port that could not be opened, as an ERROR until the next configure
    assert status.level == bytes([2]) and "cannot open" in status.message and "no MCU handshake" in status.message
    assert int(values["open_failures_total"]) >= 1, "the failed attempt's counters are kept"
    with pytest.raises(RuntimeError, match="unconfigured"):
        node.link  # noqa: B018  # the property raises: no link while unconfigured


@pytest.mark.parametrize(("args", "words"), [
    (["-p", "voltage_min:=5.0", "-p", "voltage_max:=6.0"], "0 V must be reachable"),
    (["-p", "cart_gain:=0.0"], "cart_gain must be a finite, non-zero"),
    (["-p", "velocity_cutoff_hz:=600.0"], "Nyquist"),
    (["-p", "baud:=fast"], "baud must be an integer"),
    (["-p", "command_timeout:=1"], "write 1.0"),
    (["-p", "cart_gian:=1800.0"],
     r"unknown parameter\(s\) for serial_bridge: 'cart_gian' \(did you mean 'cart_gain'\?\)"),
    (["-p", "command_timeout:=0.05"], r"command_timeout=0.05 s must be below the MCU.s command watchdog \(50 ms"),
    (["-p", "qos_reliability:=sometimes"], "qos_reliability must be one of"),
])
def test_bad_parameters_are_refused_at_start_up(make_node: MakeNode, args: list[str], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        make_node(*args)


def test_bad_parameters_stop_the_program_with_the_reason(tmp_path: Path) -> None:
    env = dict(os.environ)
    r = subprocess.run([str(BIN / "serial_bridge"), "--ros-args", "-p", f"port:={tmp_path / 'x'}",
                        "-p", "voltage_max:=-2.0"], env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "invalid parameters, not starting" in r.stderr and "voltage" in r.stderr


def test_run_time_changes_are_validated_and_applied(make_node: MakeNode) -> None:
    node, _ = make_node()
    ok = node.set_parameters([Parameter("voltage_max", value=5.0), Parameter("cart_gain", value=1700.0)])
    assert all(r.successful for r in ok)
    assert node.settings.voltage_max == 5.0
    bad = node.set_parameters([Parameter("voltage_max", value=-3.0)])[0]
    assert not bad.successful and "0 V must be reachable" in bad.reason
    assert node.get_parameter("voltage_max").value == 5.0 and node.settings.voltage_max == 5.0
    nyq = node.set_parameters([Parameter("velocity_cutoff_hz", value=900.0)])[0]
    assert not nyq.successful and "Nyquist" in nyq.reason
    port = node.set_parameters([Parameter("port", value="/dev/other")])[0]
    assert not port.successful, "the port is fixed at start-up"


@pytest.mark.parametrize("with_base", [True, False])
def test_the_file_calibrate_writes_is_what_the_bridge_loads(make_node: MakeNode, tmp_path: Path,
                                                            with_base: bool) -> None:
    readings = tmp_path / "readings.csv"
    rows = ["joint,position,raw"]
    rows += [f"cart,{x / 10:g},{round(150 + 1750 * x / 10 + (-1) ** x)}" for x in range(0, 21)]
    rows += [f"swing,{a / 10:g},{round(2000 - 850 * a / 10 + (-1) ** a)}" for a in range(-5, 6)]
    readings.write_text("\n".join(rows) + "\n")
    out = tmp_path / "calibrated.yaml"
    argv = ["calibrate", str(readings), "--out", str(out)] + (["--base", str(BRIDGE_YAML)] if with_base else [])
    assert cli_main(argv) == 0
    fits = {f.joint: f.fit for f in cmd_calibrate.calibrate(cmd_calibrate.read_readings(readings, adc_bits=12))}
    node, _ = make_node("--params-file", str(out))
    got = {k: node.get_parameter(k).value for k in CALIBRATION_KEYS}
    assert got["cart_gain"] == pytest.approx(fits["cart"].gain, rel=1e-9)
    assert got["cart_offset"] == pytest.approx(fits["cart"].offset, abs=1e-3)
    assert got["swing_gain"] == pytest.approx(fits["swing"].gain, rel=1e-9)
    assert got["swing_offset"] == pytest.approx(fits["swing"].offset, abs=1e-3)
    assert got["cart_gain"] == pytest.approx(1750.0, rel=1e-3) and got["swing_gain"] == pytest.approx(-850.0, rel=1e-3)
    assert node.get_parameter("baud").value == 921600, "the rest keeps its default (from --base or the code)"
