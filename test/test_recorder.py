"""crane_recorder over real DDS: the bag holds exactly the messages published, as published."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

BIN = Path(sys.executable).parent
_ids = itertools.count()


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of one test: its own DDS domain (60-79), discovery on this machine only."""
    domain = 60 + (os.getpid() + next(_ids)) % 20
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return dict(os.environ)


@pytest.fixture
def node(ros_env: dict[str, str]) -> Iterator[Node]:
    rclpy.init()
    n = Node("recorder_test")
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def start(exe: str, *ros_args: str, env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    err = open(log, "wb")
    return subprocess.Popen([str(BIN / exe), "--ros-args", *ros_args], env=env, stdout=err, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def wait_for(cond: Any, node: Node, timeout: float = 10.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        rclpy.spin_once(node, timeout_sec=0.05)


def _joint_state(k: int) -> JointState:
    m = JointState(name=["cart", "swing"], position=[1e-3 * k, -1e-4 * k], velocity=[0.5, -0.01 * k])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    return m


def test_records_what_was_published_in_its_namespace(node: Node, ros_env: dict[str, str], tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    rec = start("crane_recorder", "-r", "__ns:=/crane1", "-p", f"bag:={bag}", "-p", "qos_reliability:=best_effort",
                env=ros_env, log=tmp_path / "rec.log")
    try:
        ns_node = rclpy.create_node("publisher", namespace="/crane1")
        pubs = {
            "joint_states": ns_node.create_publisher(JointState, "joint_states", 100),
            # best effort, as a control loop may choose: a best-effort recorder matches it too
            "voltage_cmd": ns_node.create_publisher(
                Float64, "voltage_cmd", QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)),
            "controller_state": ns_node.create_publisher(Float64MultiArray, "controller_state", 100),
            "/diagnostics": ns_node.create_publisher(DiagnosticArray, "/diagnostics", 10),
        }
        other = node.create_publisher(JointState, "/crane2/joint_states", 100)  # another crane: not recorded
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), node, what="recorder")
        raw_seen: list[bytes] = []
        node.create_subscription(JointState, "/crane1/joint_states", raw_seen.append, 1000, raw=True)
        sent: dict[str, list[Any]] = {k: [] for k in pubs}
        n = 300
        for k in range(n):
            msgs: dict[str, Any] = {
                "joint_states": _joint_state(k),
                "voltage_cmd": Float64(data=0.01 * k),
                "controller_state": Float64MultiArray(data=[1e-3 * k, 1.5, 0.0, 0.1, 0.2, 0.3, 0.01 * k, 0.0]),
            }
            if k % 100 == 0:
                msgs["/diagnostics"] = DiagnosticArray(status=[DiagnosticStatus(
                    name="test", message=f"k={k}", values=[KeyValue(key="k", value=str(k))])])
            for name, msg in msgs.items():
                pubs[name].publish(msg)
                sent[name].append(msg)
            other.publish(_joint_state(k))
            time.sleep(0.0005)
        wait_for(lambda: len(raw_seen) == n, node, what="the test's own raw subscriber")
        time.sleep(0.3)
        announced = {name: str(node.get_publishers_info_by_topic(ns_node.resolve_topic_name(name))[0].topic_type_hash)
                     for name in pubs}
        assert stop(rec, signal.SIGTERM) == 0, (tmp_path / "rec.log").read_text()
        ns_node.destroy_node()
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["storage_identifier"]) == (9, "mcap")
    topics = {e["topic_metadata"]["name"]: e["topic_metadata"] for e in meta["topics_with_message_count"]}
    assert topics["/crane1/voltage_cmd"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert topics["/crane1/joint_states"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    with AnyReader([bag]) as reader:
        assert set(reader.topics) == {"/crane1/joint_states", "/crane1/voltage_cmd", "/crane1/controller_state",
                                      "/diagnostics"}
        got: dict[str, list[bytes]] = {}
        stamps: list[int] = []
        for conn, log_ns, raw in reader.messages():
            got.setdefault(conn.topic, []).append(bytes(raw))
            stamps.append(log_ns)
        types = {c.topic: (c.msgtype, c.digest) for c in reader.connections}
        last = reader.deserialize(got["/crane1/joint_states"][-1], "sensor_msgs/msg/JointState")
    for name, data in sent.items():
        topic = name if name.startswith("/") else f"/crane1/{name}"
        assert [deserialize_message(raw, type(data[0])) for raw in got[topic]] == data, f"{topic} lost or altered"
        assert types[topic][1] == announced[name]  # the hash rclpy announces on the graph
    assert got["/crane1/joint_states"] == raw_seen  # byte for byte what a raw subscriber receives
    assert types["/crane1/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert types["/diagnostics"][0] == "diagnostic_msgs/msg/DiagnosticArray"
    assert list(last.position) == [1e-3 * (n - 1), -1e-4 * (n - 1)]  # type: ignore[attr-defined]
    # log time = receive time on this machine's clock, in order
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 60e9


def test_stops_after_duration_into_sqlite3(node: Node, ros_env: dict[str, str], tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    rec = start("crane_recorder", "-p", f"bag:={bag}", "-p", "storage:=sqlite3", "-p", "duration:=1.5",
                "-p", "topics:=[joint_states, 'extra:std_msgs/msg/Float64']", env=ros_env, log=tmp_path / "rec.log")
    try:
        js = node.create_publisher(JointState, "joint_states", 100)
        extra = node.create_publisher(Float64, "extra", 100)
        wait_for(lambda: js.get_subscription_count() > 0 and extra.get_subscription_count() > 0, node,
                 what="recorder")
        for k in range(50):
            js.publish(_joint_state(k))
            extra.publish(Float64(data=float(k)))
        assert rec.wait(10.0) == 0, (tmp_path / "rec.log").read_text()
    finally:
        stop(rec)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "sqlite3"
    counts = {e["topic_metadata"]["name"]: e["message_count"] for e in meta["topics_with_message_count"]}
    assert counts == {"/joint_states": 50, "/extra": 50}
    with AnyReader([bag]) as reader:
        values = [reader.deserialize(raw, c.msgtype).data  # type: ignore[attr-defined]
                  for c, _, raw in reader.messages() if c.topic == "/extra"]
    assert values == [float(k) for k in range(50)]


@pytest.mark.parametrize(("args", "reason"), [
    (["-p", "topics:=[camera]"], "unknown message type for topic 'camera'"),
    (["-p", "storage:=zip"], "storage must be mcap or sqlite3"),
    (["-p", "qos_reliability:=sometimes"], "qos_reliability must be reliable or best_effort"),
    (["-p", "topics:=['x:nonexistent_msgs/msg/Foo']"], "is not a ROS 2 Jazzy message type"),
])
def test_bad_parameters_exit_with_the_reason(ros_env: dict[str, str], tmp_path: Path, args: list[str],
                                             reason: str) -> None:
    proc = start("crane_recorder", "-p", f"bag:={tmp_path / 'bag'}", *args, env=ros_env, log=tmp_path / "rec.log")
    try:
        assert proc.wait(20.0) == 2
    finally:
        stop(proc)
    assert reason in (tmp_path / "rec.log").read_text()
    assert not (tmp_path / "bag").exists()


def test_existing_bag_is_not_overwritten(ros_env: dict[str, str], tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    proc = start("crane_recorder", "-p", f"bag:={tmp_path / 'bag'}", env=ros_env, log=tmp_path / "rec.log")
    try:
        assert proc.wait(20.0) == 2
    finally:
        stop(proc)
    assert "exists already" in (tmp_path / "rec.log").read_text()
