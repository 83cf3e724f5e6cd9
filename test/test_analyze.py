"""`ftsm-crane analyze` on bags the recorder wrote from real DDS traffic.

A test-side node replays an in-process run on the crane topics, message by message in the order the
nodes publish them (state k, its command and controller state, then state k+1). Two recorders, MCAP
and sqlite3, write it; the analysis of each must give the metrics of the run computed directly.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from ftsm_crane_control.core.interface import CONTROLLER_STATE_LABEL
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult, simulate
from ftsm_crane_sim.tools.cli import main as cli


def _replay(probe: Any, res: SimResult, ns: str) -> None:
    """Publish the run as the nodes do: state k, its command and its controller state, then state k+1."""
    node = probe.node
    qos = QoSProfile(depth=len(res.t))  # reliable, deep enough that nothing is overwritten unread
    js = node.create_publisher(JointState, f"{ns}/joint_states", qos)
    cmd = node.create_publisher(Float64, f"{ns}/voltage_cmd", qos)
    st = node.create_publisher(Float64MultiArray, f"{ns}/controller_state", qos)
    probe.spin_until(lambda: min(p.get_subscription_count() for p in (js, cmd, st)) >= 2, 15.0, "the two recorders")
    probe.spin_for(0.2)
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label=CONTROLLER_STATE_LABEL, size=8, stride=8)])
    for k in range(len(res.t)):
        m = JointState(name=["cart", "swing"], position=[res.x[k], res.theta[k]],
                       velocity=[res.x_dot[k], res.theta_dot[k]])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        js.publish(m)
        cmd.publish(Float64(data=float(res.u[k])))
        st.publish(Float64MultiArray(layout=layout, data=[k * 1e-3, res.x_ref[k], 0.0, res.s1[k], res.s2[k],
                                                          res.S[k], res.u[k], 0.0]))
        time.sleep(0.0002)  # about the pace of the real loop
    for p in (js, cmd, st):  # every reliable reader (both recorders) holds every message before they stop
        assert p.wait_for_all_acked(Duration(seconds=30)), p.topic_name


def _metrics_of(res: SimResult) -> dict[str, Any]:
    m = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0)
    return m.as_dict()


@pytest.mark.ros
@pytest.mark.timeout(90)
def test_analysis_of_recorded_bags_equals_the_live_metrics(
    start_node: Any, probe: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    """MCAP and sqlite3 bags of the same traffic give the metrics of the run, computed directly."""
    res = simulate(Scenario(duration=6.0))
    bags = {s: tmp_path / f"bag_{s}" for s in ("mcap", "sqlite3")}
    recs = [start_node("crane_recorder", namespace="/crane7", params={"bag": str(b), "storage": s},
                       ros_args=["-r", f"__node:=rec_{s}"]) for s, b in bags.items()]
    _replay(probe, res, "/crane7")
    for rec in recs:
        assert rec.stop(15.0) == 0, rec.describe()
    want = _metrics_of(res)
    assert 3.0 < want["settling_time"] < 4.0  # the paper's step, not an empty run
    for storage, bag in bags.items():
        out, png, csv_path = tmp_path / f"{storage}.json", tmp_path / f"{storage}.png", tmp_path / f"{storage}.csv"
        assert cli(["analyze", str(bag), "--metrics-json", str(out), "--plot", str(png), "--csv", str(csv_path)]) == 0
        got = json.loads(out.read_text())
        assert got.keys() == want.keys()
        for key, value in want.items():
            assert_allclose(got[key], value, rtol=1e-12, atol=1e-12, err_msg=f"{storage}: {key}")
        printed = capsys.readouterr().out
        assert f"settling_time   {want['settling_time']:.6g}" in printed  # the simulate command's format
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
        assert csv_path.read_text().splitlines()[0] == ",".join(CSV_COLUMNS)
        table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
        for i, name in enumerate(CSV_COLUMNS):
            assert_allclose(table[:, i], getattr(res, name), rtol=1e-8, atol=1e-9, err_msg=f"{storage}: {name}")

    mcap = str(bags["mcap"])
    assert cli(["analyze", mcap, "--namespace", "/crane7"]) == 0
    capsys.readouterr()
    assert cli(["analyze", mcap, "--namespace", "/crane8"]) == 2
    assert capsys.readouterr().err.strip() == (
        "ftsm-crane analyze: error: the bag has no /crane8/joint_states (namespace '/crane8')")
    assert cli(["analyze", mcap, "--cart-joint", "trolley"]) == 2
    assert "not 'trolley' and 'swing'" in capsys.readouterr().err
    assert cli(["analyze", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_whole_versus_move(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--whole keeps the lead-in before the move; the default starts at the step (no ROS needed)."""
    from ftsm_crane_control.tools.bag_writer import BagWriter, typestore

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
