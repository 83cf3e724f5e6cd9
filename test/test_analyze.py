"""`ftsm-crane analyze` on bags the recorder wrote from real DDS traffic.

A test-side node replays an in-process run on the crane topics, message by message in the order the
nodes publish them (state k, its command and controller state, then state k+1). Two recorders, MCAP
and sqlite3, write it; the analysis of each must give the metrics of the run computed directly.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from numpy.testing import assert_allclose
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from ftsm_crane_control.interface import CONTROLLER_STATE_LABEL
from ftsm_crane_control.metrics import compute_metrics
from ftsm_crane_sim.cli import main as cli
from ftsm_crane_sim.simulator import CSV_COLUMNS, Scenario, SimResult, simulate

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def run() -> SimResult:
    return simulate(Scenario(duration=6.0))


def _replay(node: Node, res: SimResult, ns: str) -> None:
    qos = QoSProfile(depth=len(res.t))  # reliable, deep enough that nothing is overwritten unread
    js = node.create_publisher(JointState, f"{ns}/joint_states", qos)
    cmd = node.create_publisher(Float64, f"{ns}/voltage_cmd", qos)
    st = node.create_publisher(Float64MultiArray, f"{ns}/controller_state", qos)
    end = time.monotonic() + 15.0
    while min(p.get_subscription_count() for p in (js, cmd, st)) < 2:
        assert time.monotonic() < end, "the two recorders did not subscribe"
        time.sleep(0.05)
    time.sleep(0.2)
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label=CONTROLLER_STATE_LABEL, size=8, stride=8)])
    for k in range(len(res.t)):
        m = JointState(name=["cart", "swing"], position=[res.x[k], res.theta[k]],
                       velocity=[res.x_dot[k], res.theta_dot[k]])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        js.publish(m)
        cmd.publish(Float64(data=float(res.u[k])))
        st.publish(Float64MultiArray(layout=layout, data=[k * 1e-3, res.x_ref[k], 0.0, res.s1[k], res.s2[k],
                                                          res.S[k], res.u[k], 0.0]))
        time.sleep(0.0002)  # about the pace of the real loop, so the recorders keep up


def _record(tmp_path: Path, env: dict[str, str], res: SimResult, ns: str) -> dict[str, Path]:
    bags = {s: tmp_path / f"bag_{s}" for s in ("mcap", "sqlite3")}
    procs = {s: subprocess.Popen(
        [str(BIN / "crane_recorder"), "--ros-args", "-r", f"__ns:={ns}", "-p", f"bag:={bag}", "-p", f"storage:={s}"],
        env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / f"rec_{s}.log", "wb")) for s, bag in bags.items()}
    rclpy.init()
    node = Node("replay")
    try:
        _replay(node, res, ns)
        time.sleep(0.5)
        for s, p in procs.items():
            p.send_signal(signal.SIGINT)
            assert p.wait(20.0) == 0, (tmp_path / f"rec_{s}.log").read_text()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return bags


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory, run: SimResult) -> Iterator[dict[str, Path]]:
    tmp = tmp_path_factory.mktemp("analyze")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_DOMAIN_ID", str(60 + (os.getpid() + 13) % 20))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield _record(tmp, dict(os.environ), run, "/crane7")


def _metrics_of(res: SimResult) -> dict[str, Any]:
    m = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0)
    return m.as_dict()


@pytest.mark.ros
@pytest.mark.timeout(90)
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_analysis_of_a_recorded_bag_equals_the_live_metrics(
    bags: dict[str, Path], run: SimResult, storage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "m.json"
    png = tmp_path / "run.png"
    csv_path = tmp_path / "run.csv"
    assert cli(["analyze", str(bags[storage]), "--metrics-json", str(out), "--plot", str(png),
                "--csv", str(csv_path)]) == 0
    got = json.loads(out.read_text())
    want = _metrics_of(run)
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert_allclose(got[key], value, rtol=1e-12, atol=1e-12, err_msg=key)
    assert 3.0 < got["settling_time"] < 4.0
    printed = capsys.readouterr().out
    assert f"settling_time   {want['settling_time']:.6g}" in printed  # the simulate command's format
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert csv_path.read_text().splitlines()[0] == ",".join(CSV_COLUMNS)
    for i, name in enumerate(CSV_COLUMNS):
        assert_allclose(table[:, i], getattr(run, name), rtol=1e-8, atol=1e-9, err_msg=name)


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_namespace_option_and_errors(bags: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["analyze", str(bags["mcap"]), "--namespace", "/crane7"]) == 0
    capsys.readouterr()
    assert cli(["analyze", str(bags["mcap"]), "--namespace", "/crane8"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "ftsm-crane analyze: error: the bag has no /crane8/joint_states (namespace '/crane8')"
    assert cli(["analyze", str(bags["mcap"]), "--cart-joint", "trolley"]) == 2
    assert "not 'trolley' and 'swing'" in capsys.readouterr().err
    assert cli(["analyze", str(bags["mcap"].parent / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_whole_versus_move(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--whole keeps the lead-in before the move; the default starts at the step (no ROS needed)."""
    from ftsm_crane_sim.bag import BagWriter, typestore

    res = simulate(Scenario(duration=6.0))
    ts = typestore()
    T = ts.types
    lead = 700
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/voltage_cmd", "std_msgs/msg/Float64")
        bag.add_topic("/controller_state", "std_msgs/msg/Float64MultiArray")
        for k in range(lead + len(res.t)):
            j = k - lead
            x, th, xd, thd, u, xr = ((res.x[j], res.theta[j], res.x_dot[j], res.theta_dot[j], res.u[j], res.x_ref[j])
                                     if j >= 0 else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            sec, nsec = divmod(k * 1_000_000, 1_000_000_000)
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")
            js = T["sensor_msgs/msg/JointState"](header=hdr, name=["cart", "swing"], position=np.array([x, th]),
                                                 velocity=np.array([xd, thd]), effort=np.array([], dtype=float))
            lay = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            st = T["std_msgs/msg/Float64MultiArray"](layout=lay, data=np.array([k * 1e-3, xr, 0, 0, 0, 0, u, 0]))
            log = 10**18 + k * 1_000_000
            bag.write("/joint_states", log, ts.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            bag.write("/voltage_cmd", log + 1000, ts.serialize_cdr(T["std_msgs/msg/Float64"](data=u),
                                                                    "std_msgs/msg/Float64"))
            bag.write("/controller_state", log + 2000, ts.serialize_cdr(st, "std_msgs/msg/Float64MultiArray"))
    move, whole = tmp_path / "move.json", tmp_path / "whole.json"
    assert cli(["analyze", str(tmp_path / "bag"), "--metrics-json", str(move)]) == 0
    assert cli(["analyze", str(tmp_path / "bag"), "--whole", "--metrics-json", str(whole)]) == 0
    m, w = json.loads(move.read_text()), json.loads(whole.read_text())
    want = _metrics_of(res)
    assert_allclose(m["settling_time"], want["settling_time"], rtol=1e-12)
    assert_allclose(w["settling_time"], want["settling_time"] + lead * 1e-3, rtol=1e-9)
    assert m["peak_voltage"] == w["peak_voltage"] == want["peak_voltage"]
    assert math.isclose(m["ise"], want["ise"], rel_tol=1e-12)
    assert "analysed 6001 from t = 0.7 s" in capsys.readouterr().out
