"""The nodes as a ROS user starts them by hand: in namespaces, with the shipped files, stopped by signals.

Non-default values throughout (SMC gains, initial.x = 0.3 m), so code defaults equal to Table 1
cannot make a dropped parameter file look right.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from ftsm_crane_control.core.resources import config_path

pytestmark = [pytest.mark.ros]

SMC_YAML = config_path("ftsm_crane_control", "smc.yaml")
SIM_YAML = config_path("ftsm_crane_sim", "crane_sim.yaml")


def _get(probe: Any, node: str, name: str) -> Any:
    req = GetParameters.Request()
    req.names = [name]
    value = probe.call(GetParameters, f"{node}/get_parameters", req).values[0]
    return Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value


def _wait_log(probe: Any, proc: Any, text: str, timeout: float) -> None:
    probe.spin_until(lambda: text in proc.output, timeout, repr(text), proc.describe)


def _sim_file(tmp_path: Path, **node: object) -> Path:
    doc = yaml.safe_load(SIM_YAML.read_text())
    next(iter(doc.values()))["ros__parameters"].update(node)
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.timeout(90)
def test_shipped_files_follow_namespaced_nodes(start_node: Any, probe: Any, tmp_path: Path) -> None:
    ctrl = start_node("ftsm_controller", params_file=SMC_YAML, namespace="/crane2")
    sim = start_node("crane_sim", params_file=_sim_file(tmp_path, initial={"x": 0.3, "theta": 0.0}),
                     params={"mode": "lockstep", "duration": 0.01}, namespace="/crane3")
    _wait_log(probe, ctrl, "smc law", 20.0)
    assert _get(probe, "/crane2/ftsm_controller", "law") == "smc"
    assert _get(probe, "/crane2/ftsm_controller", "alpha1") == 1.45  # Table 2, not Table 1's 1.75
    _wait_log(probe, sim, "from x = 0.3 m", 20.0)
    assert _get(probe, "/crane3/crane_sim", "initial.x") == 0.3


@pytest.mark.timeout(90)
def test_two_namespaced_simulators_keep_their_clocks_apart(start_node: Any, probe: Any) -> None:
    for ns in ("/crane1", "/crane2"):
        start_node("crane_sim", params_file=SIM_YAML, params={"wait_for_subscribers": 0}, namespace=ns)
    g = probe.node
    probe.spin_until(lambda: g.count_publishers("/crane1/clock") == 1 and g.count_publishers("/crane2/clock") == 1,
                     20.0, "a clock publisher in each namespace")
    probe.spin_for(0.5)
    assert g.count_publishers("/clock") == 0


@pytest.mark.timeout(90)
def test_a_simulator_without_controller_says_what_it_waits_for(start_node: Any, probe: Any) -> None:
    sim = start_node("crane_sim", params_file=SIM_YAML, namespace="/crane4")
    probe.collect(JointState, "/crane4/joint_states")  # a recorder-like reader, no voltage_cmd publisher
    _wait_log(probe, sim, "starts when 1 joint_states subscriber(s) and a voltage_cmd publisher (the controller)",
              20.0)
    _wait_log(probe, sim, "still waiting to start: voltage_cmd publishers 0 of 1 (no controller); start "
                          "ftsm_controller in namespace /crane4", 30.0)
    assert "sim clock starts" not in sim.output


def _signal_twice(proc: Any, first: signal.Signals, second: signal.Signals, gap: float) -> int:
    proc.proc.send_signal(first)
    time.sleep(gap)
    if proc.running():
        proc.proc.send_signal(second)
    return proc.wait(15.0)


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("second", "gap"), [(signal.SIGINT, 0.02), (signal.SIGINT, 0.3), (signal.SIGTERM, 0.1)])
def test_signalled_twice_the_nodes_stop_cleanly(start_node: Any, probe: Any, second: signal.Signals,
                                                gap: float) -> None:
    """As with Ctrl-C on `ros2 launch`: the terminal's SIGINT, then launch's own signal during the cleanup."""
    ctrl = start_node("ftsm_controller", params_file=SMC_YAML, params={"enabled": True})
    sim = start_node("crane_sim", params_file=SIM_YAML)  # realtime: its thread publishes at 1 kHz
    _wait_log(probe, sim, "sim clock starts", 30.0)
    probe.spin_for(0.3)
    for proc in (sim, ctrl):
        rc = _signal_twice(proc, signal.SIGINT, second, gap)
        out = proc.output
        assert rc == 0, proc.describe()
        assert "Traceback" not in out and "RCLError" not in out and "KeyboardInterrupt" not in out, out
