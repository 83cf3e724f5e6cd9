"""The ROS side of the parameter schemas (ftsm_crane_control.core.schema), with public rclpy API only.

Every spec of a node's schema becomes one declared parameter with a description and a range
(ParameterDescriptor with FloatingPointRange or IntegerRange), shown by `ros2 param describe`.
What the node was given is read from its own `--ros-args` with the project's parser and checked
against the schema before anything is declared, so the node and the command-line tool refuse the
same names, types and ranges in the same words; the dataclasses stay the one place that checks
relations (odd q/p, k1 != k2, condition 14, ...). `LiveParameters` validates each run-time change
by rebuilding the configuration and refuses it with the ControlError text, keeping the old value.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Generic, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.context import Context
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import get_default_context

from ftsm_crane_control.core.config import (
    CONTROLLER_SCHEMA,
    CONTROLLER_SPECS,
    CRANE_TABLE,
    ControllerNodeSettings,
    build_controller,
)
from ftsm_crane_control.core.schema import (
    NODE_COMMON_TABLE,
    ParamSpec,
    Range,
    Reliability,
    Schema,
    check_node_common,
    labelled,
    parse_ros_args,
    specs_from_dataclass,
)
from ftsm_crane_control.errors import ControlError

__all__ = [
    "ParamSpec",
    "Range",
    "specs_from_dataclass",
    "CRANE_TABLE",
    "NODE_COMMON_TABLE",
    "check_node_common",
    "labelled",
    "descriptor",
    "given_parameters",
    "declare_parameters",
    "LiveParameters",
    "Reliability",
    "control_qos",
    "side_pub_events",
    "side_sub_events",
    "ControllerNodeSettings",
    "CONTROLLER_SPECS",
    "CONTROLLER_SCHEMA",
    "build_controller",
    "init_rclpy",
    "install_stop_handlers",
    "ignore_stop_signals",
    "stop_requested",
    "spin_until_stopped",
    "run_node",
]

# The command line each context was started with (init_rclpy), for declare_parameters.
_ARGS: weakref.WeakKeyDictionary[Context, list[str]] = weakref.WeakKeyDictionary()


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS descriptor of a spec: description, read-only flag, range or choices."""
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.lo is not None and spec.hi is not None and not isinstance(spec.default, bool):
        if isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
        elif isinstance(spec.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi))]
    return d


def given_parameters(node: Node, args: Sequence[str] | None = None) -> dict[str, Any]:
    """The parameter values the node's command line gives it (`--params-file` sections matching
    its fully qualified name, then `-p`), read with the project's parser, not rclpy internals.
    `args` defaults to the command line init_rclpy saw (sys.argv when rclpy was started otherwise)."""
    ros_args = parse_ros_args(_ARGS.get(node.context, sys.argv) if args is None else args)
    ns = node.get_namespace()
    fqn = (ns.rstrip("/") + "/" + node.get_name()) if ns else "/" + node.get_name()
    return ros_args.parameters(node.get_name(), fqn)


def declare_parameters(node: Node, schema: Schema[Any], given: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Check what the node was given against its schema (unknown names with the nearest valid one,
    types, ranges: one ControlError listing every problem), then declare every parameter."""
    if given is None:
        given = given_parameters(node)
    schema.check(given)
    values: dict[str, Any] = {}
    problems: list[str] = []
    for spec in schema.specs:
        try:
            values[spec.name] = node.declare_parameter(spec.name, spec.ros_default, descriptor(spec)).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            problems.append(f"parameter {spec.name} must be {spec.kind} ({spec.description}): {exc}")
        if isinstance(values.get(spec.name), list):
            values[spec.name] = tuple(values[spec.name])
    if problems:
        raise ControlError("; ".join(problems))
    return values


T = TypeVar("T")


class LiveParameters(Generic[T]):
    """Run-time parameter changes: rebuild the configuration, refuse with its ValueError, else apply.

    `build` turns the full value mapping into the configuration (raising ValueError when it is
    not valid); `apply` receives the new configuration after rclpy has stored the change.
    """

    def __init__(
        self,
        node: Node,
        values: Mapping[str, Any],
        build: Callable[[Mapping[str, Any]], T],
        apply: Callable[[T], None],
    ) -> None:
        self._values = dict(values)
        self._build = build
        self._apply = apply
        self._pending: tuple[dict[str, Any], T] | None = None
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._commit)

    @property
    def values(self) -> dict[str, Any]:
        return dict(self._values)

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        ours = {p.name: p.value for p in params if p.name in self._values}
        if not ours:
            return SetParametersResult(successful=True)
        proposed = {**self._values, **ours}
        try:
            built = self._build(proposed)
        except ControlError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (proposed, built)
        return SetParametersResult(successful=True)

    def _commit(self, params: list[Parameter]) -> None:
        if self._pending is None:
            return
        self._values, built = self._pending
        self._pending = None
        self._apply(built)


PUBLISHER_HISTORY = 100  # samples a control-topic writer keeps for resends (100 ms at 1 kHz)


def control_qos(reliability: Reliability, depth: int, *, publisher: bool = False) -> QoSProfile:
    """QoS of the control topics: keep-last `depth` (1 = only the newest sample matters), volatile.

    A reliable writer can only resend what it still holds, so publishers keep at least
    PUBLISHER_HISTORY samples: a reader that was descheduled, or matched a moment after the
    writer saw it, still gets every sample. Readers keep `depth`, so a late reader takes the
    newest sample and adds no latency.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, PUBLISHER_HISTORY) if publisher else depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability is Reliability.RELIABLE
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=DurabilityPolicy.VOLATILE,
    )


def side_pub_events() -> PublisherEventCallbacks:
    """Event callbacks for a side publisher (diagnostics, controller_state, /clock): none.

    rclpy's default QoS-event handlers are waitables the executor re-adds on every wake; on the
    low-rate topics they cost ~15 % of a lockstep step's CPU for nothing. The control topics
    (joint_states, voltage_cmd) keep them, so an incompatible QoS there is still reported.
    """
    return PublisherEventCallbacks(use_default_callbacks=False)


def side_sub_events() -> SubscriptionEventCallbacks:
    """Event callbacks for a side subscription (targets): none, see side_pub_events."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def init_rclpy(args: list[str] | None, program: str, **init_options: Any) -> bool:
    """rclpy.init after checking the command line's --ros-args with the project's parser, so a bad
    one (unknown option, missing or invalid --params-file) is one line on stderr, not a traceback.
    Without rclpy's signal handlers unless asked for (see install_stop_handlers)."""
    argv = list(sys.argv if args is None else args)
    try:
        parse_ros_args(argv)  # what rcl would refuse with a traceback, refused here in one line
    except ControlError as exc:
        print(f"{program}: error: {exc}", file=sys.stderr)
        return False
    init_options.setdefault("signal_handler_options", SignalHandlerOptions.NO)
    rclpy.init(args=args, **init_options)
    _ARGS[init_options.get("context") or get_default_context()] = argv
    return True


# Why not rclpy's own handlers: they shut the context down from the signal, so a thread still
# publishing (the simulator's real-time loop, the bridge's serial reader) or a final diagnostic
# fails with RCLError, and a second SIGINT (a terminal signals the whole process group of
# `ros2 launch`, and launch signals its children again) raises KeyboardInterrupt inside
# destroy_node. Here a signal only sets a flag; the spin loop sees it within STOP_POLL, and the
# node is cleaned up with a valid context, whatever further signals arrive meanwhile.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
STOP_POLL = 0.1  # [s] longest an idle node waits before it looks at the flag
# [s] from the end of the spin to the end of the process: a cleanup that hangs is ended with the
# Python stacks on stderr and exit code 1, before ros2 launch's SIGKILL (15 s after its SIGINT).
STOP_DEADLINE = 12.0
_stop_signals: list[int] = []


def _note_signal(signum: int, frame: object) -> None:
    _stop_signals.append(signum)


def install_stop_handlers() -> None:
    """SIGINT and SIGTERM only ask the node to stop (see stop_requested)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _note_signal)


def ignore_stop_signals() -> None:
    """After the cleanup: SIGINT and SIGTERM ignored until the process has exited.

    Python's finalisation puts every signal it handles back to SIG_DFL (but leaves SIG_IGN), so
    launch's second SIGINT arriving while DDS tears down would end the process with -2.
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def stop_requested() -> bool:
    """True once SIGINT or SIGTERM arrived; a custom spin loop must end soon after."""
    return bool(_stop_signals)


def spin_until_stopped(node: Node, until: Future | None = None) -> None:
    """Spin the node until a stop signal, `until` completes, or its context is shut down."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not _stop_signals and rclpy.ok(context=node.context) and (until is None or not until.done()):
            executor.spin_once(timeout_sec=STOP_POLL)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)


NodeT = TypeVar("NodeT", bound=Node)


def run_node(
    name: str,
    make: Callable[[], NodeT],
    args: list[str] | None,
    *,
    spin: Callable[[NodeT], None] = spin_until_stopped,
    cleanup: Callable[[NodeT], None] | None = None,
) -> int:
    """The main() of every node: init, build (ValueError = refused parameters: exit 2 with the
    reason), spin until SIGINT/SIGTERM or the node is done, then `cleanup` (the context still
    valid), destroy and shut down. Exit 0 after a signal: a requested stop is a clean end.

    After a stop signal the process ends here, without Python's finalisation: everything is closed
    by then, and what is left, the middleware's participant teardown in C++ destructors, took over
    4 s under load while launch escalates to SIGTERM at 5 s. A node that ended by itself (the
    simulator's `duration`) returns and finalises normally, which gives its last reliable samples
    time to reach slow readers.
    """
    install_stop_handlers()
    rc = _run_node(name, make, args, spin, cleanup)
    ignore_stop_signals()
    if stop_requested():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def _run_node(
    name: str,
    make: Callable[[], NodeT],
    args: list[str] | None,
    spin: Callable[[NodeT], None],
    cleanup: Callable[[NodeT], None] | None,
) -> int:
    if not init_rclpy(args, name):
        return 2
    try:
        node = make()
    except ControlError as exc:
        rclpy.logging.get_logger(name).fatal(f"invalid parameters, not starting: {exc}")
        rclpy.try_shutdown()
        return 2
    try:
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # faulthandler's watchdog is a C thread: it fires even if the main thread is stuck holding the GIL.
        faulthandler.dump_traceback_later(STOP_DEADLINE, exit=True)
        if cleanup is not None:
            cleanup(node)
        node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy.try_shutdown()
    return 0
