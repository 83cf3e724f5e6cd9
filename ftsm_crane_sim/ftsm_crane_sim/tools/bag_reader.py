"""Crane runs read back from rosbag2 bags (MCAP or sqlite3, as ftsm_crane_control.tools.bag_writer writes
them and `ros2 bag record` does) with `rosbags`: the signals of one namespace as a `Trace`. No rclpy here.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError

from ftsm_crane_control.core.interface import CART_JOINT, CONTROLLER_STATE, JOINT_STATES, SWING_JOINT, VOLTAGE_CMD
from ftsm_crane_control.tools.bag_writer import CRANE_TOPIC_TYPES, resolve_topic, typestore
from ftsm_crane_sim.core.trace import Trace, TraceBuilder, stamp_seconds
from ftsm_crane_sim.errors import SimError

__all__ = ["read_trace", "bag_topics"]


def _bag_dir(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file() and (p.parent / "metadata.yaml").exists():
        return p.parent  # the .mcap / .db3 file inside a bag directory
    if not p.exists():
        raise SimError(f"bag {p} does not exist")
    if not (p / "metadata.yaml").exists():
        raise SimError(f"{p} is not a rosbag2 bag directory (no metadata.yaml)")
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
            raise SimError(f"cannot read bag {self.path}: {exc}") from None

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
        raise SimError(f"the bag has no {JOINT_STATES} topic (topics: {', '.join(sorted(topics)) or 'none'})")
    spaces = ", ".join(c[: -len(JOINT_STATES) - 1] or "/" for c in candidates)
    raise SimError(f"the bag holds several cranes ({spaces}); choose one with --namespace")


def read_trace(
    path: str | Path, *, namespace: str | None = None, cart_joint: str = CART_JOINT, swing_joint: str = SWING_JOINT,
) -> Trace:
    """The crane signals of one namespace of a bag (MCAP or sqlite3), aligned as in `ftsm_crane_sim.core.trace`."""
    builder = TraceBuilder(cart_joint=cart_joint, swing_joint=swing_joint)
    with _open_reader(path) as reader:
        ns = _find_namespace(reader.topics, namespace)
        wanted = {resolve_topic(JOINT_STATES, ns): JOINT_STATES, resolve_topic(VOLTAGE_CMD, ns): VOLTAGE_CMD,
                  resolve_topic(CONTROLLER_STATE, ns): CONTROLLER_STATE}
        conns = [c for c in reader.connections if c.topic in wanted]
        for c in conns:
            expected = CRANE_TOPIC_TYPES[wanted[c.topic]]
            if c.msgtype != expected:
                raise SimError(f"topic {c.topic} in the bag has type {c.msgtype}, expected {expected}")
        if not any(wanted[c.topic] == JOINT_STATES for c in conns):
            raise SimError(f"the bag has no {resolve_topic(JOINT_STATES, ns)} (namespace {ns or '/'!r})")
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
