"""rosbag2 bags of a crane run with `rosbags`: raw CDR in (recorder), signals out (analysis). No rclpy here.

Bags are written as `ros2 bag record` writes them on Jazzy: rosbag2 metadata version 9, MCAP (or
sqlite3) storage, CDR messages exactly as received, the receive time as log time, and per topic the
type name (`sensor_msgs/msg/JointState`), its message definition and its RIHS01 type hash, so
`ros2 bag info/play`, PlotJuggler and Foxglove open them.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ftsm_crane_control.interface import (
    CART_JOINT,
    CLOCK,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    SWING_JOINT,
    TARGET_STEP,
    TARGET_TRAPEZOID,
    VOLTAGE_CMD,
)
from ftsm_crane_sim.trace import Trace, TraceBuilder, stamp_seconds

__all__ = [
    "BAG_VERSION",
    "CRANE_TOPIC_TYPES",
    "DEFAULT_TOPICS",
    "Storage",
    "TopicSpec",
    "BagWriter",
    "parse_topic_spec",
    "qos_from_policies",
    "resolve_topic",
    "read_trace",
    "bag_topics",
    "typestore",
]

BAG_VERSION: Literal[9] = 9  # rosbag2 metadata version written by Jazzy

# Message type of each crane topic (relative names as in ftsm_crane_control.interface).
CRANE_TOPIC_TYPES: Mapping[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    VOLTAGE_CMD: "std_msgs/msg/Float64",
    CONTROLLER_STATE: "std_msgs/msg/Float64MultiArray",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TARGET_STEP: "std_msgs/msg/Float64",
    TARGET_TRAPEZOID: "std_msgs/msg/Float64",
    CLOCK: "rosgraph_msgs/msg/Clock",
}
DEFAULT_TOPICS = (JOINT_STATES, VOLTAGE_CMD, CONTROLLER_STATE, DIAGNOSTICS)

_INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE


class Storage(enum.Enum):
    MCAP = "mcap"  # default of ros2 bag on Jazzy
    SQLITE3 = "sqlite3"

    @property
    def plugin(self) -> StoragePlugin:
        return StoragePlugin.MCAP if self is Storage.MCAP else StoragePlugin.SQLITE3


@dataclass(frozen=True)
class TopicSpec:
    name: str  # as given: relative (resolved in the node's namespace) or absolute
    msgtype: str  # e.g. sensor_msgs/msg/JointState

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ValueError(f"topic name must be non-empty without spaces, got {self.name!r}")
        parts = self.msgtype.split("/")
        if len(parts) != 3 or parts[1] != "msg" or not all(parts):
            raise ValueError(f"message type of {self.name} must read pkg/msg/Type, got {self.msgtype!r}")


def parse_topic_spec(text: str) -> TopicSpec:
    """`name` for a crane topic (type known), or `name:pkg/msg/Type` for any other topic."""
    name, sep, msgtype = text.strip().partition(":")
    if not sep:
        # A crane topic, possibly with a namespace in front: /crane1/joint_states, crane1/target/step.
        known = next((v for k, v in CRANE_TOPIC_TYPES.items() if name == k or name.endswith("/" + k.lstrip("/"))),
                     None)
        if known is None:
            raise ValueError(
                f"unknown message type for topic {name!r}; give it as '{name}:pkg/msg/Type' "
                f"(known crane topics: {', '.join(CRANE_TOPIC_TYPES)})"
            )
        msgtype = known
    return TopicSpec(name, msgtype)


def resolve_topic(name: str, namespace: str = "") -> str:
    """Absolute topic name of `name` in `namespace` (ROS 2 rules for plain names, no `~`)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def qos_from_policies(
    *, history: int, depth: int, reliability: int, durability: int, liveliness: int,
    deadline_ns: int, lifespan_ns: int, lease_ns: int, avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A rosbags Qos from rmw policy numbers (rclpy's enum values) and durations in ns."""

    def time(ns: int) -> QosTime:
        ns = min(int(ns), _INFINITE_NS)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(
        history=_policy(QosHistory, history), depth=int(depth),
        reliability=_policy(QosReliability, reliability), durability=_policy(QosDurability, durability),
        deadline=time(deadline_ns), lifespan=time(lifespan_ns), liveliness=_policy(QosLiveliness, liveliness),
        liveliness_lease_duration=time(lease_ns), avoid_ros_namespace_conventions=bool(avoid_ros_namespace_conventions),
    )


def _policy(kind: Any, value: int) -> Any:
    try:
        return kind(int(value))
    except ValueError:
        return kind.UNKNOWN


_TYPESTORE: Typestore | None = None


def typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions (hashes equal to what rclpy announces on the graph)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class BagWriter:
    """A new rosbag2 bag taking serialized (CDR) messages; topics are added when first seen."""

    def __init__(self, path: str | Path, *, storage: Storage = Storage.MCAP) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"bag {self.path} exists already; choose a new path or remove it")
        self._store = typestore()
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=storage.plugin)
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise ValueError(f"cannot create bag {self.path}: {exc}") from None
        self._open = True

    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Qos] = ()) -> None:
        """Declare a topic (absolute name); `qos` are the publishers' offered profiles, for replay."""
        if topic in self._connections:
            return
        if msgtype not in self._store.fielddefs:
            raise ValueError(f"message type {msgtype} of {topic} is not a ROS 2 Jazzy type known to rosbags")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._store, offered_qos_profiles=list(qos),
        )
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, log_ns: int, data: bytes | memoryview) -> None:
        try:
            connection = self._connections[topic]
        except KeyError:
            raise ValueError(f"topic {topic} was not added to bag {self.path}") from None
        self._writer.write(connection, int(log_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Write the index and metadata.yaml; idempotent."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def _bag_dir(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file() and (p.parent / "metadata.yaml").exists():
        return p.parent  # the .mcap / .db3 file inside a bag directory
    if not p.exists():
        raise ValueError(f"bag {p} does not exist")
    if not (p / "metadata.yaml").exists():
        raise ValueError(f"{p} is not a rosbag2 bag directory (no metadata.yaml)")
    return p


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """Topic -> (message type, message count) of a bag."""
    with _open_reader(path) as reader:
        return {name: (info.msgtype or "", info.msgcount) for name, info in reader.topics.items()}


class _open_reader:
    def __init__(self, path: str | Path) -> None:
        self.path = _bag_dir(path)
        try:
            self.reader = AnyReader([self.path], default_typestore=typestore())
            self.reader.open()
        except (AnyReaderError, OSError) as exc:
            raise ValueError(f"cannot read bag {self.path}: {exc}") from None

    def __enter__(self) -> AnyReader:
        return self.reader

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.reader.close()


def _find_namespace(topics: Iterable[str], namespace: str | None) -> str:
    if namespace is not None:
        return namespace
    candidates = sorted(t for t in topics if t == "/" + JOINT_STATES or t.endswith("/" + JOINT_STATES))
    if len(candidates) == 1:
        return candidates[0][: -len(JOINT_STATES) - 1]
    if not candidates:
        raise ValueError(f"the bag has no {JOINT_STATES} topic (topics: {', '.join(sorted(topics)) or 'none'})")
    spaces = ", ".join(c[: -len(JOINT_STATES) - 1] or "/" for c in candidates)
    raise ValueError(f"the bag holds several cranes ({spaces}); choose one with --namespace")


def read_trace(
    path: str | Path, *, namespace: str | None = None, cart_joint: str = CART_JOINT, swing_joint: str = SWING_JOINT,
) -> Trace:
    """The crane signals of one namespace of a bag (MCAP or sqlite3), aligned as in `ftsm_crane_sim.trace`."""
    builder = TraceBuilder(cart_joint=cart_joint, swing_joint=swing_joint)
    with _open_reader(path) as reader:
        ns = _find_namespace(reader.topics, namespace)
        wanted = {resolve_topic(JOINT_STATES, ns): JOINT_STATES, resolve_topic(VOLTAGE_CMD, ns): VOLTAGE_CMD,
                  resolve_topic(CONTROLLER_STATE, ns): CONTROLLER_STATE}
        conns = [c for c in reader.connections if c.topic in wanted]
        for c in conns:
            expected = CRANE_TOPIC_TYPES[wanted[c.topic]]
            if c.msgtype != expected:
                raise ValueError(f"topic {c.topic} in the bag has type {c.msgtype}, expected {expected}")
        if not any(wanted[c.topic] == JOINT_STATES for c in conns):
            raise ValueError(f"the bag has no {resolve_topic(JOINT_STATES, ns)} (namespace {ns or '/'!r})")
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            kind = wanted[conn.topic]
            if kind == JOINT_STATES:
                stamp = stamp_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec)
                builder.add_joint_state(log_ns, stamp, msg.name, msg.position, msg.velocity)
            elif kind == VOLTAGE_CMD:
                builder.add_command(log_ns, msg.data)
            else:
                builder.add_controller_state(msg.data)
    return builder.build()
