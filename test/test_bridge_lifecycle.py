"""serial_bridge as a managed node, driven by the upstream `ros2 lifecycle` command line over a real pty.

configure opens the port and handshakes, activate streams joint_states and forwards voltage_cmd,
deactivate drives 0 V and stops forwarding, cleanup closes the port, shutdown finalizes. Needs the
upstream CLI in the venv (`bash ../shared/ros2-cli/install.sh .venv`) or a `ros2` on PATH.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from ftsm_crane_control.core.resources import config_path

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

BIN = Path(sys.executable).parent
BRIDGE_YAML = config_path("ftsm_crane_bridge", "serial_bridge.yaml")
NODE = "/serial_bridge"
LSB = 20.0 / 4096  # the virtual MCU's 12-bit DAC over +-10 V [V]


def ros2() -> str:
    exe = BIN / "ros2"
    if exe.exists():
        return str(exe)
    found = shutil.which("ros2")
    if found is None:
        pytest.skip("no upstream ros2 CLI: run `bash ../shared/ros2-cli/install.sh .venv` or install ROS 2")
    return found


@pytest.fixture
def mcu(tmp_path: Path, ros_env: dict[str, str]) -> Iterator[Path]:
    """virtual_mcu on a pty; yields the symlink the bridge opens."""
    link = tmp_path / "mcu"
    proc = subprocess.Popen([str(BIN / "virtual_mcu"), "--link", str(link), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env=ros_env)
    assert proc.stdout is not None and proc.stdout.readline().startswith("/dev/pts/")
    yield link
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def lifecycle(env: dict[str, str], *args: str, want: str, timeout: float = 40.0) -> str:
    """`ros2 lifecycle ARGS` until its output contains want (discovery of a fresh node may take a while)."""
    cli_env = {**env, "AMENT_PREFIX_PATH": str(BIN.parent)}
    end = time.monotonic() + timeout
    out = ""
    while time.monotonic() < end:
        r = subprocess.run([ros2(), "lifecycle", *args[:1], "--no-daemon", "--spin-time", "2", *args[1:]],
                           env=cli_env, capture_output=True, text=True, timeout=60)
        out = r.stdout + r.stderr
        if want in out:
            return out
        if "Node not found" not in out:
            break
    raise AssertionError(f"ros2 lifecycle {' '.join(args)}: wanted {want!r}, got {out!r}")


class Diag:
    def __init__(self, probe: Any) -> None:
        self.box: list[DiagnosticArray] = probe.collect(DiagnosticArray, "/diagnostics")

    def latest(self) -> dict[str, str]:
        for arr in reversed(self.box):
            for st in arr.status:
                if st.name == NODE:
                    return {**{kv.key: kv.value for kv in st.values}, "_message": st.message}
        return {}


def test_lifecycle_set_from_the_upstream_cli_drives_the_bridge(start_node: Any, probe: Any, ros_env: dict[str, str],
                                                              mcu: Path) -> None:
    ros2()
    bridge = start_node("serial_bridge", params_file=BRIDGE_YAML, params={"port": str(mcu),
                                                                          "diagnostics_period": 0.2})
    diag = Diag(probe)
    states: list[JointState] = []
    probe.node.create_subscription(JointState, "joint_states", states.append, 100)
    pub = probe.node.create_publisher(Float64, "voltage_cmd",
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))

    def until(cond: Any, what: str) -> None:
        probe.spin_until(cond, 40.0, what, lambda: bridge.output[-2000:] + f"\nlast diagnostics: {diag.latest()}")

    assert "unconfigured" in lifecycle(ros_env, "get", NODE, want="unconfigured")
    until(lambda: diag.latest().get("lifecycle") == "unconfigured", "diagnostics of the unconfigured bridge")
    assert diag.latest()["state"] == "stopped", "the port stays closed until configure"

    lifecycle(ros_env, "set", NODE, "configure", want="Transitioning successful")
    until(lambda: diag.latest().get("lifecycle") == "inactive" and int(diag.latest()["samples_total"]) > 200,
          "samples read while inactive")
    d = diag.latest()
    assert d["state"] == "connected" and d["states_published_total"] == "0" and not states, \
        "inactive: the port is open and the MCU answers, but no joint_states"

    lifecycle(ros_env, "set", NODE, "activate", want="Transitioning successful")
    until(lambda: len(states) > 50, "joint_states while active")

    def applied() -> float:
        pub.publish(Float64(data=2.0))
        return float(diag.latest().get("applied_voltage_v", "nan"))

    until(lambda: abs(applied() - 410 * LSB) < 1e-3, "2 V applied by the MCU")

    lifecycle(ros_env, "set", NODE, "deactivate", want="Transitioning successful")
    until(lambda: applied() == 0.0 and int(diag.latest()["commands_inactive_total"]) > 0,
          "0 V at the MCU while voltage_cmd still asks for 2 V")
    n = len(states)
    until(lambda: int(diag.latest()["samples_total"]) > int(diag.latest()["states_published_total"]) + 200,
          "samples read, not published")
    assert len(states) <= n + 5, "inactive again: joint_states stopped (a few may have been in flight)"

    lifecycle(ros_env, "set", NODE, "cleanup", want="Transitioning successful")
    until(lambda: diag.latest().get("lifecycle") == "unconfigured", "the port closed")
    assert "unconfigured" in lifecycle(ros_env, "get", NODE, want="unconfigured")
    lifecycle(ros_env, "set", NODE, "shutdown", want="Transitioning successful")
    assert "finalized" in lifecycle(ros_env, "get", NODE, want="finalized")
