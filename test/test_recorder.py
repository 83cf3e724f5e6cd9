"""crane_recorder over real DDS: the bag holds exactly the messages published, as published."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def _joint_state(k: int) -> JointState:
    m = JointState(name=["cart", "swing"], position=[1e-3 * k, -1e-4 * k], velocity=[0.5, -0.01 * k])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    return m


def _stop(rec: Any, sig: int) -> int:
    rec.proc.send_signal(sig)
    return int(rec.wait(15.0))


def test_records_what_was_published_in_its_namespace(start_node: Any, probe: Any, tmp_path: Path) -> None:
    bag, bag_be = tmp_path / "bag", tmp_path / "bag_best_effort"
    recorded = "topics:=[joint_states, voltage_cmd, controller_state, /diagnostics, target/step]"
    rec = start_node("crane_recorder", namespace="/crane1", params={"bag": str(bag)}, ros_args=["-p", recorded])
    # A best-effort recorder matches best-effort publishers, which a reliable one cannot.
    rec_be = start_node("crane_recorder", namespace="/crane1", params={"bag": str(bag_be),
                                                                        "qos_reliability": "best_effort"},
                        ros_args=["-p", "topics:=[target/step]", "-r", "__node:=recorder_best_effort"])
    node = probe.node
    n = 300
    qos = QoSProfile(depth=n)  # reliable, nothing overwritten before it is acknowledged
    pubs = {
        "joint_states": node.create_publisher(JointState, "/crane1/joint_states", qos),
        "voltage_cmd": node.create_publisher(Float64, "/crane1/voltage_cmd", qos),
        "controller_state": node.create_publisher(Float64MultiArray, "/crane1/controller_state", qos),
        "/diagnostics": node.create_publisher(DiagnosticArray, "/diagnostics", qos),
    }
    step = node.create_publisher(Float64, "/crane1/target/step",
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    other = node.create_publisher(JointState, "/crane2/joint_states", qos)  # another crane: not recorded
    reports = probe.collect(DiagnosticArray, "/diagnostics")
    raw: list[bytes] = []
    node.create_subscription(JointState, "/crane1/joint_states", raw.append, 1000, raw=True)
    readers = {name: 2 if name in ("joint_states", "/diagnostics") else 1 for name in pubs}  # + the probe's own
    probe.spin_until(lambda: all(p.get_subscription_count() >= readers[k] for k, p in pubs.items())
                     and step.get_subscription_count() == 1, 15.0, "the recorders",
                     lambda: rec.describe() + rec_be.describe())
    # ... and the recorders' own subscriptions have matched the publishers (best effort drops what comes first)
    matched = {"/crane1/crane_recorder": [f"/crane1/{k}" if not k.startswith("/") else k for k in pubs],
               "/crane1/recorder_best_effort": ["/crane1/target/step"]}
    probe.spin_until(lambda: all(any(st.name == name and all(
        int({kv.key: kv.value for kv in st.values}.get(f"publishers {t}", "0")) >= 1 for t in topics)
        for m in reports for st in m.status) for name, topics in matched.items()), 15.0,
        "the recorders' reports of their matched publishers", lambda: rec.describe() + rec_be.describe())
    probe.spin_for(0.3)
    sent: dict[str, list[Any]] = {k: [] for k in pubs}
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
        if k % 15 == 0:
            step.publish(Float64(data=float(k)))
        time.sleep(0.0005)
    probe.spin_until(lambda: len(raw) == n, 10.0, "the test's own raw subscriber")
    for p in pubs.values():  # the recorder's reliable readers hold every message before it stops
        assert p.wait_for_all_acked(Duration(seconds=30)), p.topic_name
    probe.spin_for(0.3)  # best effort has no acknowledgements: the target/step samples in flight
    # the recorder says on /diagnostics what it has written
    probe.spin_until(lambda: any(kv.key == "recorded /crane1/voltage_cmd" and kv.value == str(n)
                                 for m in reports for st in m.status if st.name == "/crane1/crane_recorder"
                                 for kv in st.values), 10.0, "the recorder's report of every voltage_cmd",
                     lambda: rec.describe())
    announced = {name: str(node.get_publishers_info_by_topic(
        name if name.startswith("/") else f"/crane1/{name}")[0].topic_type_hash) for name in pubs}
    assert _stop(rec, signal.SIGTERM) == 0, rec.describe()
    assert _stop(rec_be, signal.SIGINT) == 0, rec_be.describe()

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["storage_identifier"]) == (9, "mcap")
    topics = {e["topic_metadata"]["name"]: e["topic_metadata"] for e in meta["topics_with_message_count"]}
    assert topics["/crane1/joint_states"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    with AnyReader([bag]) as reader:
        # no /crane2, and no best-effort target/step
        assert set(reader.topics) == {"/crane1/joint_states", "/crane1/voltage_cmd", "/crane1/controller_state",
                                      "/diagnostics"}
        got: dict[str, list[bytes]] = {}
        stamps: list[int] = []
        for conn, log_ns, data in reader.messages():
            got.setdefault(conn.topic, []).append(bytes(data))
            stamps.append(log_ns)
        types = {c.topic: (c.msgtype, c.digest) for c in reader.connections}
        last = reader.deserialize(got["/crane1/joint_states"][-1], "sensor_msgs/msg/JointState")
    for name, data in sent.items():
        topic = name if name.startswith("/") else f"/crane1/{name}"
        rows = [deserialize_message(r, type(data[0])) for r in got[topic]]
        if name == "/diagnostics":  # the recorders' own once-a-second reports are recorded too, as ros2 bag would
            own = [m for m in rows if m.status[0].name != "test"]
            rows = [m for m in rows if m.status[0].name == "test"]
            assert own and {m.status[0].name for m in own} <= {"/crane1/crane_recorder", "/crane1/recorder_best_effort"}
            counts = [int(kv.value) for m in own for kv in m.status[0].values
                      if kv.key == "recorded /crane1/voltage_cmd"]
            assert counts == sorted(counts) and 0 < counts[-1] <= n, counts  # what it had written, growing
        assert rows == data, f"{topic}: {len(rows)}"
        assert types[topic][1] == announced[name]  # the hash rclpy announces on the graph
    assert got["/crane1/joint_states"] == raw  # byte for byte what a raw subscriber receives
    assert types["/crane1/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert types["/diagnostics"][0] == "diagnostic_msgs/msg/DiagnosticArray"
    assert list(last.position) == [1e-3 * (n - 1), -1e-4 * (n - 1)]  # type: ignore[attr-defined]
    # log time = receive time on this machine's clock, in order
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 60e9
    # publish time = the DDS source time, before the receive time (rosbag2 Jazzy's MCAP)
    with open(bag / f"{bag.name}_0.mcap", "rb") as fh:
        times = [(m.publish_time, m.log_time) for _, _, m in make_reader(fh).iter_messages()]
    assert len(times) == len(stamps) and all(0 < pub <= log < pub + 10**9 for pub, log in times)
    assert any(pub < log for pub, log in times)

    meta = yaml.safe_load((bag_be / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (entry,) = meta["topics_with_message_count"]
    assert entry["topic_metadata"]["name"] == "/crane1/target/step"
    assert entry["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    with AnyReader([bag_be]) as reader:
        steps = [reader.deserialize(d, c.msgtype).data for c, _, d in reader.messages()]  # type: ignore[attr-defined]
    assert steps == [float(k) for k in range(0, n, 15)]


def test_stops_after_duration_into_sqlite3(start_node: Any, probe: Any, tmp_path: Path) -> None:
    """`duration` runs from the first recorded message: however long discovery takes, nothing is lost."""
    bag = tmp_path / "bag"
    rec = start_node("crane_recorder", params={"bag": str(bag), "storage": "sqlite3", "duration": 1.5},
                     ros_args=["-p", "topics:=[joint_states, 'extra:std_msgs/msg/Float64']"])
    js = probe.node.create_publisher(JointState, "/joint_states", 100)
    extra = probe.node.create_publisher(Float64, "/extra", 100)
    probe.spin_until(lambda: js.get_subscription_count() > 0 and extra.get_subscription_count() > 0, 15.0,
                     "the recorder", rec.describe)
    # Longer than `duration` before the first message: a clock started at the recorder's own start
    # would have closed the bag already.
    probe.spin_for(2.0)
    assert rec.running(), rec.describe()
    for k in range(50):
        js.publish(_joint_state(k))
        extra.publish(Float64(data=float(k)))
    assert rec.wait(10.0) == 0, rec.describe()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "sqlite3"
    counts = {e["topic_metadata"]["name"]: e["message_count"] for e in meta["topics_with_message_count"]}
    assert counts == {"/joint_states": 50, "/extra": 50}
    with AnyReader([bag]) as reader:
        values = [reader.deserialize(data, c.msgtype).data  # type: ignore[attr-defined]
                  for c, _, data in reader.messages() if c.topic == "/extra"]
    assert values == [float(k) for k in range(50)]


def test_duration_ends_the_bag_while_publishers_keep_publishing(start_node: Any, probe: Any,
                                                                 tmp_path: Path) -> None:
    """A recorder behind its publishers (a loaded machine) once wrote on for as long as they sent:
    now nothing received after first message + duration enters the bag, and it closes."""
    bag = tmp_path / "bag"
    rec = start_node("crane_recorder", params={"bag": str(bag), "duration": 1.0},
                     ros_args=["-p", "topics:=[joint_states]"])
    js = probe.node.create_publisher(JointState, "/joint_states", QoSProfile(depth=1000))
    probe.spin_until(lambda: js.get_subscription_count() > 0, 15.0, "the recorder", rec.describe)
    k = 0
    end = time.monotonic() + 60.0
    while rec.running() and time.monotonic() < end:  # publish until it stops by itself
        for _ in range(20):
            js.publish(_joint_state(k))
            k += 1
        time.sleep(0.002)
    assert rec.wait(5.0) == 0, rec.describe()
    with AnyReader([bag]) as reader:
        log_ns = [t for _, t, _ in reader.messages()]
    assert len(log_ns) > 10 and k > len(log_ns), (k, len(log_ns))  # the publisher outlived the bag
    assert log_ns[-1] - log_ns[0] <= 1_000_000_000, (log_ns[-1] - log_ns[0]) * 1e-9


@pytest.mark.parametrize(("params", "reason"), [
    ({"storage": "zip"}, "parameter storage must be one of mcap, sqlite3, got 'zip'"),
    ({"qos_reliability": "sometimes"}, "parameter qos_reliability must be one of reliable, best_effort"),
    ({"durration": "1.0"}, "'durration' (did you mean 'duration'?)"),
    ({"duration": "-1.0"}, "parameter duration = -1.0 is outside its range"),
    ({"topics": "[camera]"}, "unknown message type for topic 'camera'"),
    ({"topics": "['x:nonexistent_msgs/msg/Foo']"}, "is not a ROS 2 Jazzy message type"),
])
def test_bad_parameters_exit_with_the_reason(start_node: Any, tmp_path: Path, params: dict[str, str],
                                             reason: str) -> None:
    rec = start_node("crane_recorder", params={"bag": str(tmp_path / "bag"), **params})
    assert rec.wait(20.0) == 2
    assert reason in rec.output
    assert not (tmp_path / "bag").exists()


def test_existing_bag_is_not_overwritten(start_node: Any, tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    rec = start_node("crane_recorder", params={"bag": str(tmp_path / "bag")})
    assert rec.wait(20.0) == 2
    assert "exists already" in rec.output
