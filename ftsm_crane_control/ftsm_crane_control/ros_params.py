"""ROS 2 parameters built from the frozen configuration dataclasses.

Every field of a configuration dataclass becomes one declared parameter whose type comes from the
field's default, with a description and a range (ParameterDescriptor with FloatingPointRange or
IntegerRange) from the tables below. The ranges are a broad envelope shown by
`ros2 param describe`; the dataclasses stay the one place that validates (odd q/p, k1 != k2,
condition 14, ...). `declare_parameters` turns the parameter file into values or one ValueError
listing what was wrong; `LiveParameters` validates each run-time change by rebuilding the
configuration and refuses it with the ValueError text, keeping the old value.
"""

from __future__ import annotations

import enum
import faulthandler
import math
import os
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import MISSING, dataclass, fields
from typing import Any, Generic, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ftsm_crane_control.choices import as_enum
from ftsm_crane_control.config import LIMIT_NAMES, MODEL_PREFIX, controller_config_from_params
from ftsm_crane_control.estimation import VelocitySource
from ftsm_crane_control.interface import CART_JOINT, CONTROL_PERIOD, SWING_JOINT
from ftsm_crane_control.law import ControllerConfig, Gains
from ftsm_crane_control.model import CraneParams
from ftsm_crane_control.reference import ReferenceKind

__all__ = [
    "ParamSpec",
    "Range",
    "specs_from_dataclass",
    "CRANE_TABLE",
    "NODE_COMMON_TABLE",
    "check_node_common",
    "labelled",
    "declare_parameters",
    "LiveParameters",
    "Reliability",
    "control_qos",
    "side_pub_events",
    "side_sub_events",
    "ControllerNodeSettings",
    "CONTROLLER_SPECS",
    "build_controller",
    "init_rclpy",
    "install_stop_handlers",
    "ignore_stop_signals",
    "stop_requested",
    "spin_until_stopped",
    "run_node",
]

Scalar = bool | int | float | str
Range = tuple[float, float, str]  # (lowest, highest, description with units)

# Parameters every rclpy node may carry besides ours (never reported as unknown).
_FOREIGN = ("use_sim_time", "start_type_description_service", "qos_overrides.")


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: name, typed default, description, optional range or choices."""

    name: str
    default: Scalar
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False  # fixed after start-up (topics, QoS, joint names)

    @property
    def kind(self) -> str:
        if isinstance(self.default, bool):
            return "a boolean (true or false)"
        if isinstance(self.default, int):
            return "an integer"
        if isinstance(self.default, float):
            return "a floating-point number"
        return f"a string, one of: {', '.join(self.choices)}" if self.choices else "a string"

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.lo is not None and self.hi is not None and not isinstance(self.default, bool):
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi))]
        return d


def specs_from_dataclass(
    cls: type,
    table: Mapping[str, Range | str],
    *,
    prefix: str = "",
    only: Sequence[str] | None = None,
    read_only: Sequence[str] = (),
) -> tuple[ParamSpec, ...]:
    """One spec per field of `cls` (or the fields in `only`), defaults from the dataclass.

    `table` maps each field to (lo, hi, description) or, for booleans, strings and enums, to its
    description; a field missing from the table is a programming error, reported at import.
    """
    out: list[ParamSpec] = []
    for f in fields(cls):
        if only is not None and f.name not in only:
            continue
        if f.name not in table:
            raise KeyError(f"{cls.__name__}.{f.name} has no entry in the parameter table; add its range")
        default: Any = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[operator]
        entry = table[f.name]
        choices: tuple[str, ...] = ()
        if isinstance(default, enum.Enum):
            choices = tuple(str(m.value) for m in type(default))
            default = default.value
        if isinstance(entry, str):
            out.append(ParamSpec(prefix + f.name, default, entry, choices=choices,
                                 read_only=f.name in read_only))
        else:
            lo, hi, desc = entry
            out.append(ParamSpec(prefix + f.name, default, desc, lo, hi, choices, f.name in read_only))
    return tuple(out)


def _override(node: Node, name: str) -> Any:
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps no public accessor
    p = overrides.get(name)
    return None if p is None else p.value


def declare_parameters(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare all specs on the node; returns their values or raises one ValueError listing every problem."""
    values: dict[str, Any] = {}
    problems: list[str] = []
    for spec in specs:
        try:
            values[spec.name] = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
        except InvalidParameterTypeException:
            given = _override(node, spec.name)
            hint = f": write {float(given)!r}, not {given!r}" if isinstance(given, int) and isinstance(
                spec.default, float) and not isinstance(given, bool) else f", got {given!r}"
            problems.append(f"parameter {spec.name} must be {spec.kind}{hint} ({spec.description})")
        except InvalidParameterValueException:
            problems.append(
                f"parameter {spec.name} = {_override(node, spec.name)!r} is outside its range "
                f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})"
            )
    declared = {s.name for s in specs}
    overrides = getattr(node, "_parameter_overrides", {})
    unknown = sorted(n for n in overrides if n not in declared and not n.startswith(_FOREIGN))
    if unknown:
        problems.append(
            f"unknown parameter(s) {unknown} for node {node.get_name()}: check the spelling in the "
            f"parameter file or -p options (`ros2 param list` shows the known names)"
        )
    if problems:
        raise ValueError("; ".join(problems))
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
        except ValueError as exc:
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


class Reliability(enum.Enum):
    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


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


@dataclass(frozen=True)
class ControllerNodeSettings:
    """What the controller node needs besides the control law (units in the comments)."""

    enabled: bool = False  # start enabled; at run time use the ~/enable service
    cart_joint: str = CART_JOINT
    swing_joint: str = SWING_JOINT
    velocity_source: VelocitySource = VelocitySource.MEASURED
    velocity_cutoff_hz: float = 50.0  # low-pass of the estimated velocities [Hz]
    dt: float = CONTROL_PERIOD  # nominal sample period [s]: gaps above 1.5 dt count as late samples
    state_timeout: float = 0.05  # wall-clock time without a state before 0 V [s]
    track_min: float = -0.1  # soft track limits: outside them the output is 0 V [m]
    track_max: float = 2.1
    initial_target: float = math.nan  # move started at the first state [m]; NaN = hold position
    reference: ReferenceKind = ReferenceKind.STEP  # profile of the initial move
    trapezoid_t1: float = 1.5  # trapezoid ramp time [s] (Table 3), also for target/trapezoid
    trapezoid_t2: float = 3.5  # trapezoid deceleration start [s] (Table 3)
    qos_reliability: Reliability = Reliability.RELIABLE
    qos_depth: int = 1
    diagnostics_period: float = 1.0  # [s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_source", as_enum(VelocitySource, self.velocity_source, "velocity_source"))
        object.__setattr__(self, "reference", as_enum(ReferenceKind, self.reference, "reference"))
        check_node_common(self)
        for name in ("cart_joint", "swing_joint"):
            if not str(getattr(self, name)).strip():
                raise ValueError(f"{name} must be a non-empty joint name")
        if self.cart_joint == self.swing_joint:
            raise ValueError(f"cart_joint and swing_joint must differ, both are {self.cart_joint!r}")
        for name in ("velocity_cutoff_hz", "dt", "state_timeout", "trapezoid_t1", "trapezoid_t2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if self.velocity_cutoff_hz >= 0.5 / self.dt:
            raise ValueError(
                f"velocity_cutoff_hz={self.velocity_cutoff_hz} must be below the Nyquist frequency "
                f"1/(2 dt) = {0.5 / self.dt:g} Hz"
            )
        if self.state_timeout < self.dt:
            raise ValueError(f"state_timeout={self.state_timeout} s must be at least one sample period dt={self.dt} s")
        if not (math.isfinite(self.track_min) and math.isfinite(self.track_max) and self.track_min < self.track_max):
            raise ValueError(f"need finite track_min < track_max, got {self.track_min} and {self.track_max} m")
        if math.isinf(self.initial_target):
            raise ValueError("initial_target must be a position in m, or .nan to hold the first position")
        if math.isfinite(self.initial_target) and not self.track_min <= self.initial_target <= self.track_max:
            raise ValueError(
                f"initial_target={self.initial_target} m is outside the soft track limits "
                f"[{self.track_min}, {self.track_max}] m"
            )
        if self.trapezoid_t1 > self.trapezoid_t2:
            raise ValueError(f"trapezoid needs t1 <= t2, got t1={self.trapezoid_t1}, t2={self.trapezoid_t2}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> ControllerNodeSettings:
        return cls(**{f.name: values[f.name] for f in fields(cls) if f.name in values})


_GAINS_TABLE: dict[str, Range | str] = {
    "law": "control law: ftsm (eq. 13), tsm (eq. 37) or smc (eq. 38)",
    "alpha1": (0.0, 100.0, "linear term of s1 [1/s] (ftsm, smc)"),
    "alpha2": (0.0, 100.0, "linear term of s2 [1/s] (ftsm, smc)"),
    "beta1": (0.0, 100.0, "terminal term of s1 (ftsm, tsm)"),
    "beta2": (0.0, 100.0, "terminal term of s2 (ftsm, tsm)"),
    "q1": (1, 99, "numerator of the s1 exponent q1/p1, odd, q1 < p1 (ftsm, tsm)"),
    "p1": (1, 99, "denominator of the s1 exponent, odd"),
    "q2": (1, 99, "numerator of the s2 exponent q2/p2, odd, q2 < p2 (ftsm, tsm)"),
    "p2": (1, 99, "denominator of the s2 exponent, odd"),
    "k1": (0.0, 1000.0, "weight of s1 in S = k1 s1 + k2 s2; k1 != k2"),
    "k2": (0.0, 1000.0, "weight of s2 in S"),
    "eta": (0.0, 1000.0, "switching gain of eta sw(S)"),
    "K": (0.0, 1000.0, "proportional reaching gain of K S [1/s]"),
    "switching": "sw(S): sgn (the paper) or sat (S/phi, against chattering)",
    "phi": (0.0, 100.0, "boundary-layer width of sat(S/phi)"),
}
CRANE_TABLE: dict[str, Range | str] = {  # ranges and units of CraneParams, for every node that has one
    "mp": (0.0, 1000.0, "payload mass [kg]"),
    "mc": (0.0, 1000.0, "cart mass [kg]"),
    "l": (0.0, 100.0, "rope length [m]"),
    "g": (0.0, 100.0, "gravity [m/s^2]"),
    "kT": (0.0, 100.0, "motor torque constant [N m/A]"),
    "kb": (0.0, 100.0, "back-EMF constant [V s/rad]"),
    "Ra": (0.0, 10000.0, "armature resistance [ohm]"),
    "r": (0.0, 10.0, "pinion radius [m]"),
}


def labelled(table: Mapping[str, Range | str], label: str) -> dict[str, Range | str]:
    """The same table with `label` in front of every description."""
    return {k: (label + v if isinstance(v, str) else (v[0], v[1], label + v[2])) for k, v in table.items()}


_MODEL_TABLE = labelled(CRANE_TABLE, "controller model: ")

def check_node_common(settings: Any) -> None:
    """Normalise and check the NODE_COMMON_TABLE fields of a node's settings dataclass (frozen)."""
    object.__setattr__(settings, "qos_reliability",
                       as_enum(Reliability, settings.qos_reliability, "qos_reliability"))
    if not 1 <= settings.qos_depth <= 10000:
        raise ValueError(f"qos_depth must be in 1..10000, got {settings.qos_depth}")
    if not (math.isfinite(settings.diagnostics_period) and settings.diagnostics_period > 0.0):
        raise ValueError(f"diagnostics_period must be > 0 s, got {settings.diagnostics_period!r}")


NODE_COMMON_TABLE: dict[str, Range | str] = {  # the same three settings on every crane node
    "qos_reliability": "QoS of the control topics (joint_states, voltage_cmd, ...): reliable or best_effort",
    "qos_depth": (1, 10000, "QoS keep-last depth of the control topics' readers (writers keep at least 100)"),
    "diagnostics_period": (0.0, 3600.0, "period of /diagnostics [s]"),
}
_LIMITS_TABLE: dict[str, Range | str] = {
    "u_max": (0.0, 100.0, "output voltage limit |u| <= u_max [V]"),
    "theta_max": (0.0, 1.5707963, "swing range over which condition (14) must hold [rad]"),
    "singularity_margin": (0.0, 0.999, "min |k1 l - k2 cos(theta)| / (k1 l) accepted"),
    "e_floor": (0.0, 1.0, "floor of |e| inside |e|^(q/p-1) [m or rad]"),
}
_NODE_TABLE: dict[str, Range | str] = {
    "enabled": "start enabled (otherwise 0 V until ~/enable true)",
    "cart_joint": "JointState name of the cart [m, m/s]",
    "swing_joint": "JointState name of the swing [rad, rad/s]",
    "velocity_source": "measured (JointState velocities) or estimated (difference + low-pass of positions)",
    "velocity_cutoff_hz": (0.0, 100000.0, "low-pass cutoff of the estimated velocities [Hz]"),
    "dt": (0.0, 1.0, "nominal sample period [s]; stamp gaps above 1.5 dt count as late"),
    "state_timeout": (0.0, 10.0, "wall-clock time without a new state before 0 V is commanded [s]"),
    "track_min": (-1000.0, 1000.0, "soft track limit, lower end [m]; beyond it 0 V"),
    "track_max": (-1000.0, 1000.0, "soft track limit, upper end [m]; beyond it 0 V"),
    "initial_target": "cart target of a move started at the first state [m]; .nan = hold position",
    "reference": "profile of the initial move: step or trapezoid",
    "trapezoid_t1": (0.0, 1000.0, "trapezoid: end of acceleration after the move starts [s]"),
    "trapezoid_t2": (0.0, 1000.0, "trapezoid: start of deceleration after the move starts [s]"),
    **NODE_COMMON_TABLE,
}
_NODE_READ_ONLY = ("enabled", "cart_joint", "swing_joint", "initial_target", "reference", "qos_reliability",
                   "qos_depth", "diagnostics_period")

CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    specs_from_dataclass(Gains, _GAINS_TABLE)
    + specs_from_dataclass(CraneParams, _MODEL_TABLE, prefix=MODEL_PREFIX)
    + specs_from_dataclass(ControllerConfig, _LIMITS_TABLE, only=LIMIT_NAMES)
    + specs_from_dataclass(ControllerNodeSettings, _NODE_TABLE, read_only=_NODE_READ_ONLY)
)


def build_controller(values: Mapping[str, Any]) -> tuple[ControllerConfig, ControllerNodeSettings]:
    """The validated control-law configuration and node settings; ValueError names what is wrong."""
    return controller_config_from_params(values), ControllerNodeSettings.from_mapping(values)


def init_rclpy(args: list[str] | None, program: str) -> bool:
    """rclpy.init without rclpy's signal handlers, turning a bad command line (e.g. a missing
    --params-file) into one line on stderr."""
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        print(f"{program}: cannot start: {exc}".split(", at /")[0], file=sys.stderr)
        return False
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
    except ValueError as exc:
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
