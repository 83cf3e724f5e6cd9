"""`crane_recorder`: write the crane topics to a rosbag2 bag, for machines without the `ros2` CLI.

    ros2 run ftsm_crane_sim crane_recorder --ros-args -p bag:=out/run1 [-r __ns:=/crane1]

Subscriptions are raw: each message goes into the bag as the CDR bytes that arrived, with the DDS
receive time (system clock, ns) as log time and its source time as publish time, like `ros2 bag
record`; each wake-up takes the whole backlog of a topic (ros_drain), so a lockstep run at several
kHz is recorded without loss. The main thread waits on the subscriptions alone with a reused wait
set and takes directly (ftsm_crane_control.hot_path); only the parameter services run on an
executor, in a second thread. A topic enters the bag at its first message, with the QoS its
publishers offer (so `ros2 bag play` offers the same). The bag is closed (index and metadata.yaml
written) on SIGINT, SIGTERM or after `duration`.

Parameters:
  bag       (string) bag directory to create; '' = crane_<YYYYmmdd-HHMMSS> in the working directory
  storage   (string) mcap | sqlite3
  topics    (string[]) topic names, relative to the node's namespace or absolute; crane topics by
            name, any other as 'name:pkg/msg/Type'
  duration  (double, s) stop by itself after this wall-clock time; 0 = until a signal
  qos_depth (int) history depth of each subscription: 10 s of a 1 kHz topic, so a stalled
            recorder (a loaded machine) catches up instead of losing samples
  qos_reliability (string) reliable (default, as the crane nodes publish; lost samples are resent) |
            best_effort (also matches best-effort publishers)
"""

from __future__ import annotations

import importlib
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ftsm_crane_control.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.ros_params import ignore_stop_signals
from ftsm_crane_sim.bag import (
    DEFAULT_TOPICS,
    BagWriter,
    Storage,
    TopicSpec,
    parse_topic_spec,
    qos_from_policies,
    typestore,
)
from ftsm_crane_sim.ros_drain import drain, receive_time, subscribe_draining

__all__ = ["RecorderNode", "main"]


def _message_class(msgtype: str) -> Any:
    pkg, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise ValueError(f"message type {msgtype} is not installed for Python (no module {pkg}.msg.{name})") from None


def _qos_of(profile: Any) -> Any:
    return qos_from_policies(
        history=int(profile.history), depth=profile.depth, reliability=int(profile.reliability),
        durability=int(profile.durability), liveliness=int(profile.liveliness),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        lease_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


class RecorderNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("crane_recorder", **kwargs)
        bag = self.declare_parameter("bag", "", ParameterDescriptor(
            description="bag directory to create ('' = crane_<timestamp> in the working directory)",
            read_only=True)).value
        storage = self.declare_parameter("storage", Storage.MCAP.value, ParameterDescriptor(
            description="mcap | sqlite3", read_only=True)).value
        topics = self.declare_parameter("topics", list(DEFAULT_TOPICS), ParameterDescriptor(
            description="topics to record: crane topic names, or name:pkg/msg/Type", read_only=True)).value
        self.duration = float(self.declare_parameter("duration", 0.0, ParameterDescriptor(
            description="stop after this wall-clock time [s]; 0 = until SIGINT/SIGTERM", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e9)])).value)
        depth = int(self.declare_parameter("qos_depth", 10000, ParameterDescriptor(
            description="history depth of each subscription", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=100000)])).value)
        reliability = self.declare_parameter("qos_reliability", "reliable", ParameterDescriptor(
            description="reliable (matches reliable publishers) | best_effort (matches every publisher)",
            read_only=True)).value

        try:
            kind = Storage(str(storage).lower())
        except ValueError:
            raise ValueError(f"storage must be mcap or sqlite3, got {storage!r}") from None
        if not topics:
            raise ValueError("topics is empty: name at least one topic to record")
        policies = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
        if reliability not in policies:
            raise ValueError(f"qos_reliability must be reliable or best_effort, got {reliability!r}")
        specs = [parse_topic_spec(t) for t in topics]
        for spec in specs:
            if spec.msgtype not in typestore().fielddefs:
                raise ValueError(f"{spec.name}: {spec.msgtype} is not a ROS 2 Jazzy message type known to rosbags")
        classes = {spec.msgtype: _message_class(spec.msgtype) for spec in specs}
        path = bag or time.strftime("crane_%Y%m%d-%H%M%S")
        self.writer = BagWriter(path, storage=kind)
        self.messages = 0
        self._t0 = time.monotonic()
        # Fixed, not best-available: a best-available subscription made before its publishers exist
        # turns transient-local and then refuses the crane's volatile publishers.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=policies[reliability],
                         durability=DurabilityPolicy.VOLATILE)
        self._subs = [subscribe_draining(self, classes[spec.msgtype], spec.name, self._make_writer(spec), qos, raw=True,
                                         callback_group=HOT_PATH)
                      for spec in specs]
        names = ", ".join(f"{s.topic_name} [{spec.msgtype}]" for s, spec in zip(self._subs, specs, strict=True))
        self._log = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
        self._log.info(f"recording {names} to {self.writer.path} ({kind.value})")

    def _make_writer(self, spec: TopicSpec) -> Callable[[bytes, dict[str, Any]], None]:
        topic: str | None = None

        def write(data: bytes, info: dict[str, Any]) -> None:
            nonlocal topic
            if topic is None:  # first message: the topic enters the bag with its publishers' QoS
                topic = self.resolve_topic_name(spec.name)
                offered = [_qos_of(p.qos_profile) for p in self.get_publishers_info_by_topic(topic)]
                self.writer.add_topic(topic, spec.msgtype, qos=offered)
            self.writer.write(topic, receive_time(info), data, publish_ns=info.get("source_timestamp") or None)
            self.messages += 1

        return write

    @property
    def recorded_subscriptions(self) -> list[Any]:
        return list(self._subs)

    def take_all(self) -> int:
        """Write what has arrived on every topic; the number of messages."""
        return sum(drain(sub) for sub in self._subs)

    @property
    def expired(self) -> bool:
        return self.duration > 0.0 and time.monotonic() - self._t0 >= self.duration

    def close(self) -> None:
        self.writer.close()
        counts = ", ".join(f"{t} {n}" for t, n in self.writer.counts.items()) or "no messages"
        self._log.info(f"closed {self.writer.path}: {counts}")


def main(args: list[str] | None = None) -> None:
    # Own signal handling: a signal only sets a flag, so no exception can cut a bag write in half;
    # the loop then drains what has arrived and closes the bag.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    try:
        node = RecorderNode()
    except ValueError as exc:
        print(f"crane_recorder: error: {exc}", file=sys.stderr)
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
        idle_since = time.monotonic()
        while time.monotonic() - idle_since < 0.1:  # drain the subscription queues
            waiter.wait(20_000_000)
            if node.take_all():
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
