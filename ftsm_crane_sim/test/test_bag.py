"""Bags without ROS: an in-process run serialized as the nodes publish it, written, reopened, analysed."""

from __future__ import annotations

import math
import sqlite3
import sys
from contextlib import closing
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.testing import assert_allclose, assert_array_equal
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos

from ftsm_crane_control.core.interface import CONTROLLER_STATE_LABEL, GUARD_DISABLED
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.reference import ReferenceKind, make_reference
from ftsm_crane_control.tools.bag_writer import (
    CRANE_TOPIC_TYPES,
    BagWriter,
    Storage,
    parse_topic_spec,
    qos_from_policies,
    resolve_topic,
    typestore,
)
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult, simulate
from ftsm_crane_sim.tools.bag_reader import bag_topics, read_trace

MS = 1_000_000  # ns


def assert_metrics_equal(a: Metrics, b: Metrics) -> None:
    """Equal up to the rounding of sample times to whole nanoseconds in the message stamps."""
    for name, value in asdict(a).items():
        assert_allclose(value, getattr(b, name), rtol=1e-12, atol=1e-12, err_msg=name)


def _cdr(msgtype: str, **fields: object) -> bytes:
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.types[msgtype](**fields), msgtype))


def _joint_state(t: float, x: float, th: float, xd: float, thd: float, names: tuple[str, str]) -> bytes:
    ts = typestore()
    sec = math.floor(t)
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
    header = ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id="")
    return _cdr("sensor_msgs/msg/JointState", header=header, name=list(names),
                position=np.array([x, th]), velocity=np.array([xd, thd]), effort=np.array([], dtype=float))


def _float64(v: float) -> bytes:
    return _cdr("std_msgs/msg/Float64", data=v)


def _controller_state(values: list[float]) -> bytes:
    ts = typestore()
    dims = [ts.types["std_msgs/msg/MultiArrayDimension"](label=CONTROLLER_STATE_LABEL,
                                                         size=len(values), stride=len(values))]
    layout = ts.types["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
    return _cdr("std_msgs/msg/Float64MultiArray", layout=layout, data=np.array(values))


def write_run(
    path: Path, res: SimResult, *, storage: Storage = Storage.MCAP, ns: str = "", cmd_delay_ns: int = MS // 3,
    guard: list[int] | None = None, names: tuple[str, str] = ("cart", "swing"), t_offset: float = 0.0,
    writer: BagWriter | None = None, log0: int = 1_700_000_000 * 10**9, x_ref_dot: np.ndarray | None = None,
    unanswered: frozenset[int] = frozenset(),
) -> None:
    """Publish-order of one run: state k, then its command and controller state, then state k+1."""
    topics = {k: resolve_topic(k, ns) for k in ("joint_states", "voltage_cmd", "controller_state")}
    bag = writer if writer is not None else BagWriter(path, storage=storage)
    for rel, topic in topics.items():
        bag.add_topic(topic, CRANE_TOPIC_TYPES[rel])
    for k in range(len(res.t)):
        t = float(res.t[k]) + t_offset
        log = log0 + k * MS
        bag.write(topics["joint_states"], log, _joint_state(t, res.x[k], res.theta[k], res.x_dot[k],
                                                            res.theta_dot[k], names))
        bag.write(topics["voltage_cmd"], log + cmd_delay_ns, _float64(float(res.u[k])))
        if k in unanswered:  # the controller skipped this sample (kept only the newest state)
            continue
        g = 0.0 if guard is None else float(guard[k])
        vr = 0.0 if x_ref_dot is None else float(x_ref_dot[k])
        bag.write(topics["controller_state"], log + cmd_delay_ns + 1000, _controller_state(
            [t, res.x_ref[k], vr, res.s1[k], res.s2[k], res.S[k], res.u[k], g]))
    if writer is None:
        bag.close()


@pytest.fixture(scope="module")
def step_run() -> SimResult:
    return simulate(Scenario(duration=10.0))


@pytest.mark.parametrize("storage", list(Storage))
def test_bag_reproduces_the_run_and_its_metrics(tmp_path: Path, step_run: SimResult, storage: Storage) -> None:
    res = step_run
    write_run(tmp_path / "bag", res, storage=storage)
    trace = read_trace(tmp_path / "bag")
    assert_allclose(trace.t, res.t, rtol=0, atol=1e-12)  # header stamps carry whole nanoseconds
    for name in CSV_COLUMNS[1:]:
        assert_array_equal(getattr(trace, name), getattr(res, name), err_msg=name)
    assert trace.unmatched == 0
    assert_array_equal(trace.u_cmd, res.u)  # every command arrived before the next sample
    assert trace.late_commands == 0
    live = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0)
    assert_metrics_equal(trace.metrics(), live)
    assert trace.move_start() == 0  # the step is applied at the first sample, as in the simulator
    assert 3.0 < live.settling_time < 4.0  # it is the paper's step, not an empty run


def test_metadata_is_rosbag2_version_9_with_type_hashes(tmp_path: Path, step_run: SimResult) -> None:
    write_run(tmp_path / "bag", step_run)
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"][0].endswith(".mcap")
    ts = typestore()
    n = len(step_run.t)
    seen = {}
    for entry in meta["topics_with_message_count"]:
        tm = entry["topic_metadata"]
        assert tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == ts.hash_rihs01(tm["type"])
        seen[tm["name"]] = (tm["type"], entry["message_count"])
    assert seen == {"/joint_states": ("sensor_msgs/msg/JointState", n),
                    "/voltage_cmd": ("std_msgs/msg/Float64", n),
                    "/controller_state": ("std_msgs/msg/Float64MultiArray", n)}
    # The definitions are inside the bag: a reader with no type store of its own decodes it.
    with AnyReader([tmp_path / "bag"]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/joint_states")
        raw = next(r for c, _, r in reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
    assert list(msg.name) == ["cart", "swing"]  # type: ignore[attr-defined]
    assert bag_topics(tmp_path / "bag")["/voltage_cmd"] == ("std_msgs/msg/Float64", n)


def test_late_commands_hold_the_previous_voltage(tmp_path: Path, step_run: SimResult) -> None:
    """Commands received after the next sample: `u_cmd` holds each from its arrival, `u` is unchanged."""
    res = step_run
    write_run(tmp_path / "bag", res, cmd_delay_ns=MS + MS // 2)
    trace = read_trace(tmp_path / "bag")
    assert trace.u_cmd[0] == 0.0  # nothing had arrived during the first period
    assert_array_equal(trace.u_cmd[1:-1], res.u[:-2])
    assert trace.u_cmd[-1] == res.u[-1]  # the last command holds after the last sample
    assert trace.late_commands == int(np.count_nonzero(np.diff(res.u[:-1]))) + int(res.u[0] != 0.0)
    # the answers are matched by stamp, not by arrival
    assert_array_equal(trace.u, res.u)
    assert_array_equal(trace.x_ref, res.x_ref)


def test_unanswered_samples_hold_the_previous_answer(tmp_path: Path, step_run: SimResult) -> None:
    res = step_run
    skipped = frozenset(range(1, len(res.t), 3))
    write_run(tmp_path / "bag", res, unanswered=skipped)
    trace = read_trace(tmp_path / "bag")
    assert trace.unmatched == len(skipped)
    assert trace.slice(0, 100).unmatched == len([k for k in skipped if k < 100])  # counted per sample
    k = np.array(sorted(skipped))
    assert_array_equal(trace.u[k], res.u[k - 1])
    assert_array_equal(trace.S[k], res.S[k - 1])
    keep = np.setdiff1d(np.arange(len(res.t)), k)
    assert_array_equal(trace.u[keep], res.u[keep])


def test_bag_with_two_cranes_needs_a_namespace(tmp_path: Path, step_run: SimResult) -> None:
    other = simulate(Scenario(duration=10.0, target=0.5))
    bag = BagWriter(tmp_path / "bag")
    write_run(tmp_path, step_run, ns="crane1", writer=bag)
    write_run(tmp_path, other, ns="/crane2", writer=bag, log0=1_800_000_000 * 10**9)
    bag.close()
    with pytest.raises(ValueError, match=r"several cranes \(/crane1, /crane2\).*--namespace"):
        read_trace(tmp_path / "bag")
    assert_array_equal(read_trace(tmp_path / "bag", namespace="crane1").x, step_run.x)
    assert_array_equal(read_trace(tmp_path / "bag", namespace="/crane2").x, other.x)
    with pytest.raises(ValueError, match="no /crane3/joint_states"):
        read_trace(tmp_path / "bag", namespace="crane3")


def test_move_window_skips_the_disabled_lead_in(tmp_path: Path) -> None:
    """Disabled for 1 s holding x = 0, then a trapezoid: the metrics are those of the trapezoid alone."""
    sc = Scenario(duration=9.0, reference=ReferenceKind.TRAPEZOID)
    res = simulate(sc)
    lead = 1000
    cols = {n: np.concatenate((np.zeros(lead), getattr(res, n))) for n in CSV_COLUMNS}
    cols["t"] = np.arange(len(cols["x"])) * sc.dt
    padded = SimResult(scenario=sc, **cols)
    ref = make_reference(ReferenceKind.TRAPEZOID, 0.0, 1.5)
    vr = np.concatenate((np.zeros(lead), [ref(t)[1] for t in res.t]))
    write_run(tmp_path / "bag", padded, guard=[GUARD_DISABLED] * lead + [0] * len(res.t), x_ref_dot=vr)
    trace = read_trace(tmp_path / "bag")
    assert trace.move_start() == lead
    move = trace.move()
    assert_array_equal(move.x, res.x)
    expected = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0)
    assert_metrics_equal(move.metrics(), expected)


def test_move_window_starts_where_the_controller_first_answers(tmp_path: Path, step_run: SimResult) -> None:
    """The recorder ran 0.7 s before the controller (hardware path): no answers, then the initial step."""
    res = step_run
    lead = 700
    cols = {n: np.concatenate((np.zeros(lead), getattr(res, n))) for n in CSV_COLUMNS}
    cols["t"] = np.arange(len(cols["x"])) * 1e-3
    write_run(tmp_path / "bag", SimResult(scenario=res.scenario, **cols), unanswered=frozenset(range(lead)))
    trace = read_trace(tmp_path / "bag")
    assert trace.move_start() == lead
    assert_allclose(trace.move().metrics().settling_time, compute_metrics(
        res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0).settling_time)


def test_move_window_finds_a_later_step(tmp_path: Path, step_run: SimResult) -> None:
    """Holding at 0 (enabled, x_ref = 0) for 0.5 s, then a step: the move starts at the new target."""
    res = step_run
    lead = 500
    cols = {n: np.concatenate((np.zeros(lead), getattr(res, n))) for n in CSV_COLUMNS}
    cols["t"] = np.arange(len(cols["x"])) * 1e-3
    write_run(tmp_path / "bag", SimResult(scenario=res.scenario, **cols))
    move = read_trace(tmp_path / "bag").move()
    assert move.x_ref[0] == 1.5 and len(move) == len(res.t)
    assert_allclose(move.metrics().settling_time, compute_metrics(
        res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0).settling_time)


def test_custom_joint_names(tmp_path: Path, step_run: SimResult) -> None:
    write_run(tmp_path / "bag", step_run, names=("swing_joint", "trolley"))
    with pytest.raises(ValueError, match=r"joints \['swing_joint', 'trolley'\], not 'cart' and 'swing'.*--cart-joint"):
        read_trace(tmp_path / "bag")
    # Order in the message does not matter, the names do.
    trace = read_trace(tmp_path / "bag", cart_joint="trolley", swing_joint="swing_joint")
    assert_array_equal(trace.x, step_run.theta)
    assert_array_equal(trace.theta, step_run.x)


def test_bad_bags_are_refused_with_the_reason(tmp_path: Path, step_run: SimResult) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        read_trace(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a rosbag2 bag directory"):
        read_trace(tmp_path / "empty")
    with BagWriter(tmp_path / "no_ctrl") as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.write("/joint_states", 1, _joint_state(0.0, 0.0, 0.0, 0.0, 0.0, ("cart", "swing")))
    with pytest.raises(ValueError, match="no controller_state messages"):
        read_trace(tmp_path / "no_ctrl")
    with BagWriter(tmp_path / "wrong") as bag:
        bag.add_topic("/joint_states", "std_msgs/msg/Float64")
        bag.write("/joint_states", 1, _float64(1.0))
    with pytest.raises(ValueError, match="has type std_msgs/msg/Float64, expected sensor_msgs/msg/JointState"):
        read_trace(tmp_path / "wrong")
    write_run(tmp_path / "bag", step_run)
    with pytest.raises(ValueError, match="exists already"):
        BagWriter(tmp_path / "bag")
    # The data file itself is accepted in place of its directory.
    data_file = next((tmp_path / "bag").glob("*.mcap"))
    assert len(read_trace(data_file)) == len(step_run.t)


def test_writer_refuses_unknown_types_and_topics(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(ValueError, match="not a ROS 2 Jazzy type"):
            bag.add_topic("/x", "my_msgs/msg/Nothing")
        with pytest.raises(ValueError, match="was not added"):
            bag.write("/x", 1, b"")


@pytest.mark.parametrize(("text", "name", "msgtype"), [
    ("joint_states", "joint_states", "sensor_msgs/msg/JointState"),
    ("/crane1/joint_states", "/crane1/joint_states", "sensor_msgs/msg/JointState"),
    ("/diagnostics", "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    ("crane2/target/step", "crane2/target/step", "std_msgs/msg/Float64"),
    ("/tf:tf2_msgs/msg/TFMessage", "/tf", "tf2_msgs/msg/TFMessage"),
])
def test_topic_specs(text: str, name: str, msgtype: str) -> None:
    spec = parse_topic_spec(text)
    assert (spec.name, spec.msgtype) == (name, msgtype)


@pytest.mark.parametrize(("text", "match"), [
    ("camera/image", "unknown message type for topic 'camera/image'; give it as 'camera/image:pkg/msg/Type'"),
    ("x:Float64", "must read pkg/msg/Type"),
    (":std_msgs/msg/Float64", "non-empty"),
])
def test_bad_topic_specs(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_topic_spec(text)


def test_resolve_topic() -> None:
    assert resolve_topic("joint_states") == "/joint_states"
    assert resolve_topic("joint_states", "/crane1/") == "/crane1/joint_states"
    assert resolve_topic("/diagnostics", "crane1") == "/diagnostics"


def test_qos_durations_and_policies() -> None:
    q = qos_from_policies(history=1, depth=10, reliability=2, durability=1, liveliness=1,
                          deadline_ns=2**63 - 1, lifespan_ns=1_500_000_000, lease_ns=0)
    assert (q.history.name, q.reliability.name, q.durability.name, q.liveliness.name) == (
        "KEEP_LAST", "BEST_EFFORT", "TRANSIENT_LOCAL", "AUTOMATIC")
    assert (q.deadline.sec, q.deadline.nsec) == (9223372036, 854775807)  # RMW_DURATION_INFINITE
    assert (q.lifespan.sec, q.lifespan.nsec) == (1, 500_000_000)
    assert qos_from_policies(history=99, depth=1, reliability=1, durability=2, liveliness=1,
                             deadline_ns=0, lifespan_ns=0, lease_ns=0).history.name == "UNKNOWN"


def _every_crane_topic(path: Path, storage: Storage, qos: list[Qos]) -> None:
    """One message of each crane type (diagnostics and clock too), as the recorder writes them."""
    ts = typestore()
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=3, nanosec=250)
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=1, name="crane_sim: loop", message="late", hardware_id="",
        values=[T["diagnostic_msgs/msg/KeyValue"](key="late", value="2")])
    diag = T["diagnostic_msgs/msg/DiagnosticArray"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""), status=[status])
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic("/crane1/joint_states", "sensor_msgs/msg/JointState", qos=qos)
        bag.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", qos=qos)
        bag.add_topic("/clock", "rosgraph_msgs/msg/Clock", qos=qos)
        bag.write("/crane1/joint_states", 5 * MS, _joint_state(0.001, 0.25, -0.5, 1.0, 2.0, ("cart", "swing")),
                  publish_ns=4 * MS)
        bag.write("/diagnostics", 7 * MS, bytes(ts.serialize_cdr(diag, "diagnostic_msgs/msg/DiagnosticArray")))
        bag.write("/clock", 6 * MS, _cdr("rosgraph_msgs/msg/Clock", clock=stamp))


RELIABLE_QOS = qos_from_policies(history=1, depth=1, reliability=1, durability=2, liveliness=1,
                                 deadline_ns=2**63 - 1, lifespan_ns=2**63 - 1, lease_ns=2**63 - 1)


def test_mcap_is_what_rosbag2_jazzy_writes(tmp_path: Path) -> None:
    """Read with the mcap library and its ROS 2 decoder, which know nothing of rosbags."""
    _every_crane_topic(tmp_path / "run1", Storage.MCAP, [RELIABLE_QOS])
    assert sorted(p.name for p in (tmp_path / "run1").iterdir()) == ["metadata.yaml", "run1_0.mcap"]
    ts = typestore()
    with open(tmp_path / "run1" / "run1_0.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert (channel.message_encoding, schema.encoding) == ("cdr", "ros2msg")
            assert channel.metadata["topic_type_hash"] == ts.hash_rihs01(schema.name)
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
            assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == [{
                "history": "keep_last", "depth": 1, "reliability": "reliable", "durability": "volatile",
                "deadline": {"sec": 9223372036, "nsec": 854775807},
                "lifespan": {"sec": 9223372036, "nsec": 854775807}, "liveliness": "automatic",
                "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
                "avoid_ros_namespace_conventions": False}]
        (record,) = reader.iter_metadata()  # the bag's metadata, as rosbag2 0.26 stores it in the file
        assert (record.name, list(record.metadata)) == ("rosbag2", ["serialized_metadata"])
        stored = yaml.safe_load(record.metadata["serialized_metadata"])
        on_disk = yaml.safe_load((tmp_path / "run1" / "metadata.yaml").read_text())
        assert stored == on_disk["rosbag2_bagfile_information"]
        assert (stored["ros_distro"], stored["relative_file_paths"]) == ("jazzy", ["run1_0.mcap"])
        decoded = {channel.topic: (message.log_time, message.publish_time, msg)
                   for _, channel, message, msg in reader.iter_decoded_messages()}
    js = decoded["/crane1/joint_states"]
    assert js[:2] == (5 * MS, 4 * MS)  # receive time, DDS source time
    assert decoded["/clock"][:2] == (6 * MS, 6 * MS)  # no source time given: the receive time
    assert (list(js[2].name), list(js[2].position), js[2].header.stamp.nanosec) == (
        ["cart", "swing"], [0.25, -0.5], 1_000_000)
    status = decoded["/diagnostics"][2].status[0]
    assert (status.level, status.name, status.values[0].value) == (1, "crane_sim: loop", "2")
    assert (decoded["/clock"][2].clock.sec, decoded["/clock"][2].clock.nanosec) == (3, 250)


@pytest.mark.parametrize("storage", list(Storage))
def test_metadata_yaml_is_what_rosbag2_jazzy_writes(tmp_path: Path, storage: Storage) -> None:
    _every_crane_topic(tmp_path / "run1", storage, [RELIABLE_QOS])
    text = (tmp_path / "run1" / "metadata.yaml").read_text()
    assert "&" not in text and "*" not in text  # no YAML anchors/aliases, as yaml-cpp writes it
    meta = yaml.safe_load(text)["rosbag2_bagfile_information"]
    name = f"run1_0.{'mcap' if storage is Storage.MCAP else 'db3'}"
    assert (tmp_path / "run1" / name).is_file()
    assert (meta["version"], meta["ros_distro"], meta["storage_identifier"]) == (9, "jazzy", storage.value)
    assert meta["relative_file_paths"] == [name] and meta["files"][0]["path"] == name
    assert (meta["message_count"], meta["files"][0]["message_count"]) == (3, 3)
    assert meta["starting_time"] == {"nanoseconds_since_epoch": 5 * MS}
    assert meta["duration"] == meta["files"][0]["duration"] == {"nanoseconds": 2 * MS}
    topics = {e["topic_metadata"]["name"]: e for e in meta["topics_with_message_count"]}
    qos = topics["/clock"]["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["reliability"] == "reliable"  # v9: a list with policy names
    assert topics["/clock"]["topic_metadata"]["type_description_hash"] == typestore().hash_rihs01(
        "rosgraph_msgs/msg/Clock")
    # rosbags reads it back, topics and QoS included.
    with AnyReader([tmp_path / "run1"]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/crane1/joint_states")
        assert conn.ext.offered_qos_profiles == [RELIABLE_QOS]  # type: ignore[union-attr]
        assert sum(1 for _ in reader.messages()) == 3
    if storage is Storage.SQLITE3:
        with closing(sqlite3.connect(tmp_path / "run1" / name)) as db:
            assert db.execute("SELECT ros_distro FROM schema").fetchall() == [("jazzy",)]
            stored = yaml.safe_load(db.execute("SELECT metadata FROM metadata").fetchone()[0])
            assert stored["ros_distro"] == "jazzy" and stored["relative_file_paths"] == [name]


def test_definitions_are_the_installed_msg_files_as_rosbag2_gathers_them(tmp_path: Path) -> None:
    """rosbag2 0.26 stores the .msg text verbatim, then each dependency after `MSG: <name as written>`."""
    share = Path(sys.prefix) / "share"
    if not (share / "sensor_msgs" / "msg" / "JointState.msg").is_file():
        pytest.skip(f"no .msg files under {share}: the definitions are generated from the type store")
    files = {n: (share / n.split("/")[0] / "msg" / f"{n.split('/')[1]}.msg").read_text()
             for n in ("sensor_msgs/JointState", "std_msgs/Header", "builtin_interfaces/Time")}
    rule = "=" * 80
    expected = (files["sensor_msgs/JointState"] + f"\n{rule}\nMSG: std_msgs/Header\n" + files["std_msgs/Header"]
                + f"\n{rule}\nMSG: builtin_interfaces/Time\n" + files["builtin_interfaces/Time"])
    _every_crane_topic(tmp_path / "run1", Storage.MCAP, [RELIABLE_QOS])
    with open(tmp_path / "run1" / "run1_0.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas["sensor_msgs/msg/JointState"].data.decode() == expected
    assert "# " in expected  # the comments are kept, as rosbag2 keeps them
    # A reader without a type store of its own parses them back (constants and comments included).
    with AnyReader([tmp_path / "run1"]) as reader:
        decoded = {c.topic: reader.deserialize(d, c.msgtype) for c, _, d in reader.messages()}
    assert decoded["/diagnostics"].status[0].values[0].key == "late"  # type: ignore[attr-defined]
