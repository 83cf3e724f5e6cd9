"""`crane_recorder`: write the crane topics to a rosbag2 bag, for machines without the `ros2` CLI.

    ros2 run ftsm_crane_control crane_recorder --ros-args -p bag:=out/run1 [-r __ns:=/crane1]

Subscriptions are raw: each message goes into the bag as the CDR bytes that arrived, with the DDS
receive time (system clock, ns) as log time and its source time as publish time, like `ros2 bag
record`; each wake-up takes the whole backlog of a topic (ros_drain), so a lockstep run at several
kHz is recorded without loss. The main thread waits on the subscriptions alone with a reused wait
set and takes directly (ftsm_crane_control.nodes.hot_path); only the parameter services run on an
executor, in a second thread. A topic enters the bag at its first message, with the QoS its
publishers offer (so `ros2 bag play` offers the same). The bag is closed (index and metadata.yaml
written) on SIGINT, SIGTERM or `duration` after the first message. Once a second it reports on
/diagnostics how many messages of each topic it has written (`recorded <topic>`) and how many
publishers each subscription has matched (`publishers <topic>`), so a driver can
wait until the bag really holds every topic before it starts a move: a subscription other nodes
see is not yet one the publishers deliver to.

Parameters (RECORDER_SCHEMA, from RecorderSettings; unknown names are refused):
  bag       (string) bag directory to create; '' = crane_<YYYYmmdd-HHMMSS> in the working directory
  storage   (string) mcap | sqlite3
  topics    (string[]) topic names, relative to the node's namespace or absolute; crane topics by
            name, any other as 'name:pkg/msg/Type'
  duration  (double, s) stop by itself this wall-clock time after the first recorded message (so
            discovery, however slow, costs no message); 0 = until a signal
  qos_depth (int) history depth of each subscription: 10 s of a 1 kHz topic, so a stalled
            recorder (a loaded machine) catches up instead of losing samples
  qos_reliability (string) reliable (default, as the crane nodes publish; lost samples are resent) |
            best_effort (also matches best-effort publishers)
"""

from __future__ import annotations

import importlib
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.schema import Range, Reliability, Schema, specs_from_dataclass
from ftsm_crane_control.errors import ControlError
from ftsm_crane_control.nodes.diagnostics import Level, make_array, make_status
from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.nodes.ros_drain import drain, receive_time, subscribe_draining
from ftsm_crane_control.nodes.ros_params import declare_parameters, ignore_stop_signals, init_rclpy, side_pub_events
from ftsm_crane_control.tools.bag_writer import (
    DEFAULT_TOPICS,
    BagWriter,
    Storage,
    TopicSpec,
    parse_topic_spec,
    qos_from_policies,
    typestore,
)

__all__ = ["RecorderSettings", "RECORDER_SCHEMA", "RecorderNode", "main"]

NODE_NAME = "crane_recorder"


def _message_class(msgtype: str) -> Any:
    pkg, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise ControlError(f"message type {msgtype} is not installed for Python (no module {pkg}.msg.{name})") from None


def _qos_of(profile: Any) -> Any:
    return qos_from_policies(
        history=int(profile.history), depth=profile.depth, reliability=int(profile.reliability),
        durability=int(profile.durability), liveliness=int(profile.liveliness),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        lease_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


@dataclass(frozen=True)
class RecorderSettings:
    """What the recorder records, where and how (units in the comments)."""

    bag: str = ""  # bag directory to create; '' = crane_<YYYYmmdd-HHMMSS> in the working directory
    storage: Storage = Storage.MCAP
    topics: tuple[str, ...] = DEFAULT_TOPICS
    duration: float = 0.0  # [s] from the first recorded message; 0 = until SIGINT/SIGTERM
    qos_depth: int = 10000  # history depth of each subscription
    qos_reliability: Reliability = Reliability.RELIABLE

    def __post_init__(self) -> None:
        object.__setattr__(self, "storage", as_enum(Storage, self.storage, "storage"))
        object.__setattr__(self, "qos_reliability", as_enum(Reliability, self.qos_reliability, "qos_reliability"))
        object.__setattr__(self, "topics", tuple(self.topics))
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            raise ControlError(f"duration must be >= 0 s (0 = until a signal), got {self.duration!r}")
        if not 1 <= self.qos_depth <= 100000:
            raise ControlError(f"qos_depth must be in 1..100000, got {self.qos_depth}")
        if not self.topics:
            raise ControlError("topics is empty: name at least one topic to record")
        for spec in self.topic_specs:
            if spec.msgtype not in typestore().fielddefs:
                raise ControlError(f"{spec.name}: {spec.msgtype} is not a ROS 2 Jazzy message type known to rosbags")

    @property
    def topic_specs(self) -> list[TopicSpec]:
        return [parse_topic_spec(t) for t in self.topics]


_TABLE: dict[str, Range | str] = {
    "bag": "bag directory to create ('' = crane_<timestamp> in the working directory)",
    "storage": "storage plugin: mcap or sqlite3",
    "topics": "topics to record: crane topic names, or name:pkg/msg/Type",
    "duration": (0.0, 1e9, "stop this long after the first recorded message [s]; 0 = until SIGINT/SIGTERM"),
    "qos_depth": (1, 100000, "history depth of each subscription"),
    "qos_reliability": "reliable (matches reliable publishers) or best_effort (matches every publisher)",
}
RECORDER_SCHEMA: Schema[RecorderSettings] = Schema(
    NODE_NAME, specs_from_dataclass(RecorderSettings, _TABLE, read_only=tuple(_TABLE)),
    lambda values: RecorderSettings(**values))


class RecorderNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        try:
            settings = RECORDER_SCHEMA.build(declare_parameters(self, RECORDER_SCHEMA))
        except ControlError:
            self.destroy_node()  # type: ignore[no-untyped-call]
            raise
        self.settings = settings
        self.duration = settings.duration
        specs = settings.topic_specs
        policies = {Reliability.RELIABLE: ReliabilityPolicy.RELIABLE,
                    Reliability.BEST_EFFORT: ReliabilityPolicy.BEST_EFFORT}
        classes = {spec.msgtype: _message_class(spec.msgtype) for spec in specs}
        path = settings.bag or time.strftime("crane_%Y%m%d-%H%M%S")
        self.writer = BagWriter(path, storage=settings.storage)
        self.messages = 0
        self._t_first: float | None = None  # time.monotonic() of the first recorded message
        # receive time [ns, system clock] after which nothing is written: first message + duration,
        # or the stop signal's time. A loaded recorder works through a backlog after that moment;
        # without this end it would keep writing what its publishers keep sending.
        self._end_ns: int | None = None
        # Fixed, not best-available: a best-available subscription made before its publishers exist
        # turns transient-local and then refuses the crane's volatile publishers.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=settings.qos_depth,
                         reliability=policies[settings.qos_reliability],
                         durability=DurabilityPolicy.VOLATILE)
        self._subs = [subscribe_draining(self, classes[spec.msgtype], spec.name, self._make_writer(spec), qos, raw=True,
                                         callback_group=HOT_PATH)
                      for spec in specs]
        names = ", ".join(f"{s.topic_name} [{spec.msgtype}]" for s, spec in zip(self._subs, specs, strict=True))
        self._log = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
        self._log.info(f"recording {names} to {self.writer.path} ({settings.storage.value})"
                       + (f" for {self.duration:g} s from the first message" if self.duration else ""))
        self._pub_diag = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS, 10, event_callbacks=side_pub_events())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)  # on the side executor

    def _publish_diagnostics(self) -> None:
        counts = dict(self.writer.counts)  # a copy: the loop thread writes on
        values: dict[str, object] = {"bag": str(self.writer.path), "messages_total": self.messages}
        values.update({f"recorded {t}": n for t, n in counts.items()})
        # publishers each subscription has matched: what a best-effort topic needs before its first message
        values.update({f"publishers {sub.topic_name}": sub.get_publisher_count() for sub in self._subs})
        message = f"{self.messages} messages, {len(counts)} topics" if counts else "waiting for the first message"
        self._pub_diag.publish(make_array(self.get_clock().now().to_msg(),
                                          [make_status(self.get_fully_qualified_name(), Level.OK, message, values)]))

    def _make_writer(self, spec: TopicSpec) -> Callable[[bytes, dict[str, Any]], None]:
        topic: str | None = None

        def write(data: bytes, info: dict[str, Any]) -> None:
            nonlocal topic
            received = receive_time(info)
            if self._end_ns is not None and received > self._end_ns:
                return  # after the recording's end: taken from the queue, not recorded
            if topic is None:  # first message: the topic enters the bag with its publishers' QoS
                topic = self.resolve_topic_name(spec.name)
                offered = [_qos_of(p.qos_profile) for p in self.get_publishers_info_by_topic(topic)]
                self.writer.add_topic(topic, spec.msgtype, qos=offered)
            self.writer.write(topic, received, data, publish_ns=info.get("source_timestamp") or None)
            if self._t_first is None:
                self._t_first = time.monotonic()
                if self.duration > 0.0:
                    self._end_ns = received + round(self.duration * 1e9)
            self.messages += 1

        return write

    @property
    def recorded_subscriptions(self) -> list[Any]:
        return list(self._subs)

    def take_all(self) -> int:
        """Write what has arrived on every topic; the number of messages."""
        return sum(drain(sub) for sub in self._subs)

    def end_now(self) -> None:
        """Record nothing received from now on (a stop signal); an earlier end stays."""
        now = time.time_ns()
        self._end_ns = now if self._end_ns is None else min(self._end_ns, now)

    @property
    def expired(self) -> bool:
        """`duration` has passed since the first recorded message."""
        return (self.duration > 0.0 and self._t_first is not None
                and time.monotonic() - self._t_first >= self.duration)

    def close(self) -> None:
        self.writer.close()
        counts = ", ".join(f"{t} {n}" for t, n in self.writer.counts.items()) or "no messages"
        self._log.info(f"closed {self.writer.path}: {counts}")


def main(args: list[str] | None = None) -> None:
    # Own signal handling: a signal only sets a flag, so no exception can cut a bag write in half;
    # the loop then drains what has arrived and closes the bag.
    if not init_rclpy(args, NODE_NAME, signal_handler_options=SignalHandlerOptions.NO):
        sys.exit(2)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    try:
        node = RecorderNode()
    except ControlError as exc:
        print(f"{NODE_NAME}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    waiter = Waiter(node.context, node.recorded_subscriptions)
    side = SideExecutor(node, waiter=waiter)  # parameter services
    side.start()
    try:
        while not stop and not node.expired:
            waiter.wait(100_000_000)
            side.check()
            node.take_all()
        node.end_now()
        idle_since = time.monotonic()
        while time.monotonic() - idle_since < 0.1:  # drain the queues: what arrived before the end
            waiter.wait(20_000_000)
            written = node.messages
            node.take_all()
            if node.messages != written:
                idle_since = time.monotonic()
    except (KeyboardInterrupt, ExternalShutdownException, LoopStopped):
        pass
    finally:
        side.stop()
        waiter.close()
        node.close()
        node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy.try_shutdown()
        ignore_stop_signals()  # launch's second SIGINT must not end the finalisation with -2


if __name__ == "__main__":
    main()
