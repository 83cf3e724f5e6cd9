"""rosbag2 bags of a crane run written with `mcap` and `rosbags`: raw CDR in, for the recorder. No rclpy here.

Bags are written as `ros2 bag record` writes them on Jazzy: `NAME/NAME_0.mcap` (or `.db3`) and
`NAME/metadata.yaml` (version 9, `ros_distro: jazzy`), CDR messages exactly as received, the receive
time as log time, and per topic the type name (`sensor_msgs/msg/JointState`), its `ros2msg`
definition (the installed .msg files as rosbag2 gathers them, else generated from the Jazzy types),
its RIHS01 type hash and the offered QoS, so `ros2 bag info/play`, PlotJuggler and
Foxglove open them. MCAP goes through the `mcap` library (the channel metadata rosbag2 writes),
sqlite3 through rosbags; ftsm_crane_sim.tools.bag_reader reads both back with rosbags.
"""

from __future__ import annotations

import enum
import os
import re
import sqlite3
import sys
from collections.abc import Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ftsm_crane_control.core.interface import (
    CLOCK,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    TARGET_STEP,
    TARGET_TRAPEZOID,
    VOLTAGE_CMD,
)
from ftsm_crane_control.errors import ControlError

__all__ = [
    "BAG_VERSION",
    "ROS_DISTRO",
    "CRANE_TOPIC_TYPES",
    "DEFAULT_TOPICS",
    "Storage",
    "TopicSpec",
    "BagWriter",
    "parse_topic_spec",
    "qos_from_policies",
    "qos_yaml",
    "resolve_topic",
    "typestore",
]

BAG_VERSION: Literal[9] = 9  # rosbag2 metadata version written by Jazzy
ROS_DISTRO = "jazzy"  # the distro of the type store, hence of every type hash in the bag

# Message type of each crane topic (relative names as in ftsm_crane_control.core.interface).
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
            raise ControlError(f"topic name must be non-empty without spaces, got {self.name!r}")
        parts = self.msgtype.split("/")
        if len(parts) != 3 or parts[1] != "msg" or not all(parts):
            raise ControlError(f"message type of {self.name} must read pkg/msg/Type, got {self.msgtype!r}")


def parse_topic_spec(text: str) -> TopicSpec:
    """`name` for a crane topic (type known), or `name:pkg/msg/Type` for any other topic."""
    name, sep, msgtype = text.strip().partition(":")
    if not sep:
        # A crane topic, possibly with a namespace in front: /crane1/joint_states, crane1/target/step.
        known = next((v for k, v in CRANE_TOPIC_TYPES.items() if name == k or name.endswith("/" + k.lstrip("/"))),
                     None)
        if known is None:
            raise ControlError(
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


# rosbag2_cpp's LocalMessageDefinitionSource (0.26): a .msg file's dependencies are the non-primitive
# field types at line starts, qualified by the file's package where they are bare.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(("bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
                         "uint32", "int64", "uint64", "string"))
_DELIMITER = "=" * 80 + "\n"


def _msg_file(name: str) -> Path | None:
    """share/<pkg>/msg/<Type>.msg of `pkg/Type` or `pkg/msg/Type` in the ament prefixes (or this venv)."""
    pkg, *_, leaf = name.split("/")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    for prefix in prefixes:
        path = Path(prefix) / "share" / pkg / "msg" / f"{leaf}.msg"
        if path.is_file():
            return path
    return None


def _installed_msgdef(msgtype: str) -> str | None:
    """The definition `ros2 bag record` stores: the installed .msg texts, dependencies depth-first in
    name order, each after a `MSG: name` delimiter; None where a .msg file is not installed."""
    seen: set[str] = set()

    def text(name: str) -> str:
        path = _msg_file(name)
        if path is None:
            raise FileNotFoundError(name)
        body = path.read_text()
        pkg = name.split("/")[0]
        deps = {t if "/" in t else f"{pkg}/{t}" for t in _MSG_FIELD_TYPE.findall(body) if t not in _PRIMITIVES}
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                body += f"\n{_DELIMITER}MSG: {dep}\n" + text(dep)
        return body

    try:
        return text(msgtype)
    except (FileNotFoundError, OSError, UnicodeDecodeError):
        return None


_TYPESTORE: Typestore | None = None


def typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions (hashes equal to what rclpy announces on the graph)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


@dataclass
class _Topic:
    name: str  # absolute
    msgtype: str
    msgdef: str  # ros2msg text with its dependencies, as rosbag2 stores it
    rihs01: str  # RIHS01_<sha256>: the type hash rclpy announces on the graph
    qos: list[Qos]
    count: int = 0
    channel: Any = None  # the storage's handle of this topic


def qos_yaml(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """Offered QoS profiles as rosbag2 Jazzy (metadata version 9) serializes them: policy names, {sec, nsec}."""

    def time(t: QosTime) -> dict[str, int]:
        return {"sec": t.sec, "nsec": t.nsec}

    return [{
        "history": q.history.name.lower(), "depth": q.depth, "reliability": q.reliability.name.lower(),
        "durability": q.durability.name.lower(), "deadline": time(q.deadline), "lifespan": time(q.lifespan),
        "liveliness": q.liveliness.name.lower(), "liveliness_lease_duration": time(q.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": q.avoid_ros_namespace_conventions,
    } for q in profiles]


class _NoAliasDumper(yaml.SafeDumper):
    """Repeated values written out again: rosbag2 writes no YAML anchors or aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _dump(value: Any) -> str:
    return yaml.dump(value, Dumper=_NoAliasDumper, default_flow_style=False, sort_keys=False)


class _McapStorage:
    """One MCAP file laid out as rosbag2_storage_mcap writes it (Jazzy, 0.26): profile `ros2`, a
    `ros2msg` schema per type, per channel the `offered_qos_profiles` and `topic_type_hash`
    metadata, and a `rosbag2` metadata record whose `serialized_metadata` is the bag's metadata
    (what `ros2 bag info` of the file alone reads, the distro included)."""

    def __init__(self, file: Path) -> None:
        self._fh = file.open("xb")
        # rosbag2's defaults: chunked, uncompressed.
        self._mcap = McapWriter(self._fh, compression=CompressionType.NONE)
        self._mcap.start(profile="ros2", library=f"ftsm_crane_control (mcap {version('mcap')})")
        self._schemas: dict[str, int] = {}

    def add_topic(self, topic: _Topic) -> Any:
        if topic.msgtype not in self._schemas:
            self._schemas[topic.msgtype] = self._mcap.register_schema(
                name=topic.msgtype, encoding="ros2msg", data=topic.msgdef.encode())
        # The QoS as YAML::Dump gives it: no final newline.
        return self._mcap.register_channel(topic=topic.name, message_encoding="cdr",
                                           schema_id=self._schemas[topic.msgtype], metadata={
                                               "offered_qos_profiles": _dump(qos_yaml(topic.qos)).rstrip("\n"),
                                               "topic_type_hash": topic.rihs01})

    def write(self, channel: Any, log_ns: int, publish_ns: int, data: bytes | memoryview) -> None:
        # As rosbag2: log time = receive time, publish time = the DDS source time, sequence 0.
        self._mcap.add_message(channel_id=channel, log_time=log_ns, data=bytes(data), publish_time=publish_ns)

    def close(self, metadata: str) -> None:
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": metadata.rstrip("\n")})  # as YAML::Dump
        self._mcap.finish()  # type: ignore[no-untyped-call]  # mcap leaves finish() unannotated
        self._fh.close()


class _Sqlite3Storage:
    """rosbags' sqlite3 writer (the rosbag2 schema 4 tables), then the distro and the file name of rosbag2."""

    def __init__(self, file: Path) -> None:
        self._file = file
        self._writer = Writer(file.parent, version=BAG_VERSION, storage_plugin=StoragePlugin.SQLITE3)
        self._writer.open()

    def add_topic(self, topic: _Topic) -> Any:
        return self._writer.add_connection(topic.name, topic.msgtype, msgdef=topic.msgdef, rihs01=topic.rihs01,
                                           offered_qos_profiles=topic.qos)

    def write(self, channel: Any, log_ns: int, publish_ns: int, data: bytes | memoryview) -> None:
        self._writer.write(channel, log_ns, data)  # rosbag2's sqlite3 storage keeps no publish time

    def close(self, metadata: str) -> None:
        assert self._writer.storage is not None
        written = self._writer.storage.path  # NAME.db3
        self._writer.close()
        written.replace(self._file)
        with closing(sqlite3.connect(self._file)) as db, db:
            db.execute("UPDATE schema SET ros_distro = ?", (ROS_DISTRO,))
            db.execute("UPDATE metadata SET metadata = ?", (metadata,))


class BagWriter:
    """A new rosbag2 bag taking serialized (CDR) messages; topics are added when first seen.

    The bag is what `ros2 bag record` on Jazzy writes: `NAME/NAME_0.mcap` (or `.db3`) and
    `NAME/metadata.yaml` (version 9, `ros_distro: jazzy`).
    """

    def __init__(self, path: str | Path, *, storage: Storage = Storage.MCAP) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ControlError(f"bag {self.path} exists already; choose a new path or remove it")
        self.storage = storage
        self.file = self.path / f"{self.path.name}_0.{'mcap' if storage is Storage.MCAP else 'db3'}"
        self._store = typestore()
        self._topics: dict[str, _Topic] = {}
        self._start = 2**63 - 1
        self._end = 0
        try:
            if storage is Storage.MCAP:
                self.path.mkdir(parents=True)
            self._storage: _McapStorage | _Sqlite3Storage = (
                _McapStorage(self.file) if storage is Storage.MCAP else _Sqlite3Storage(self.file))
        except (WriterError, OSError) as exc:
            raise ControlError(f"cannot create bag {self.path}: {exc}") from None
        self._open = True

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Qos] = ()) -> None:
        """Declare a topic (absolute name); `qos` are the publishers' offered profiles, for replay."""
        if topic in self._topics:
            return
        if msgtype not in self._store.fielddefs:
            raise ControlError(f"message type {msgtype} of {topic} is not a ROS 2 Jazzy type known to rosbags")
        msgdef = _installed_msgdef(msgtype) or self._store.generate_msgdef(msgtype, ros_version=2)[0]
        entry = _Topic(topic, msgtype, msgdef, self._store.hash_rihs01(msgtype), list(qos))
        entry.channel = self._storage.add_topic(entry)
        self._topics[topic] = entry

    def has_topic(self, topic: str) -> bool:
        return topic in self._topics

    def write(self, topic: str, log_ns: int, data: bytes | memoryview, *, publish_ns: int | None = None) -> None:
        """One CDR message: `log_ns` its receive time, `publish_ns` its DDS source time (default: log_ns)."""
        try:
            entry = self._topics[topic]
        except KeyError:
            raise ControlError(f"topic {topic} was not added to bag {self.path}") from None
        log_ns = int(log_ns)
        self._storage.write(entry.channel, log_ns, log_ns if publish_ns is None else int(publish_ns), data)
        entry.count += 1
        self._start = min(self._start, log_ns)
        self._end = max(self._end, log_ns)

    def close(self) -> None:
        """Write the index and metadata.yaml; idempotent."""
        if not self._open:
            return
        self._open = False
        info = self.metadata()
        self._storage.close(_dump(info))
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_dump({"rosbag2_bagfile_information": info}))
        tmp.replace(self.path / "metadata.yaml")

    def metadata(self) -> dict[str, Any]:
        """The rosbag2_bagfile_information of metadata.yaml, fields in rosbag2's order."""
        count = sum(t.count for t in self._topics.values())
        start = self._start if count else 0
        duration = {"nanoseconds": self._end - start if count else 0}
        return {
            "version": BAG_VERSION,
            "storage_identifier": self.storage.value,
            "duration": duration,
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [{
                "topic_metadata": {
                    "name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                    "offered_qos_profiles": qos_yaml(t.qos), "type_description_hash": t.rihs01,
                },
                "message_count": t.count,
            } for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file.name],
            "files": [{"path": self.file.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": duration, "message_count": count}],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
