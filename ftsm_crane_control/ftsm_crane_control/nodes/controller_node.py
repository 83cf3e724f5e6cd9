"""`ftsm_controller`: the sliding-mode law as an event-driven ROS 2 node.

One `ControlLoop.step` (loop.py: estimator, move start, reference, law, guards, counters) per
received JointState; the voltage is published inside that callback. Time for the reference is the
JointState stamp (sample time), so the node runs the same in real time and in lockstep with the
simulator, and as `ftsm_crane_sim.simulate`, which runs the same compiled step. Safety guards (each
gives 0 V and a diagnostic): no state for `state_timeout` of wall-clock time, missing joints, and
the loop's own (stamp order and jumps, implausible swing or velocities, NaN/inf, condition (14),
track limits, disabled). The compiled kernel is loaded before the first sample (no compile inside
a control period). Parameters: ros_params.py.

Topics (relative): sub joint_states, target/step, target/trapezoid; pub voltage_cmd,
controller_state; pub /diagnostics. Services: ~/enable (SetBool), ~/reset (Trigger).

The loop thread waits on joint_states alone with a reused wait set (ftsm_crane_control.nodes.hot_path)
and answers each state at once; the wait's timeout is the stale-state watchdog. Targets,
services, parameters and diagnostics run on a second thread, holding the lock the loop holds
while it answers, so a callback never sees half a control step.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Guard, Law
from ftsm_crane_control.core.loop import ControlLoop, LoopConfig, LoopOutput, warm_up
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.errors import ControlError
from ftsm_crane_control.nodes.diagnostics import LatencyHistogram, Level, make_array, make_status
from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.nodes.ros_params import (
    CONTROLLER_SCHEMA,
    ControllerNodeSettings,
    LiveParameters,
    build_controller,
    control_qos,
    declare_parameters,
    run_node,
    side_pub_events,
    side_sub_events,
)

__all__ = ["ControllerNode", "main"]

NODE_NAME = "ftsm_controller"
# The gains each law reads besides the reaching law all three share (eta, K, switching, phi). A
# run-time change of `law` must set them in the same atomic request: each law's gains are tuned
# for it (Tables 1 and 2), so the new law must never run on the old law's values.
LAW_GAINS: Mapping[Law, tuple[str, ...]] = {
    Law.FTSM: ("alpha1", "alpha2", "beta1", "beta2", "q1", "p1", "q2", "p2", "k1", "k2"),
    Law.TSM: ("beta1", "beta2", "q1", "p1", "q2", "p2", "k1", "k2"),
    Law.SMC: ("alpha1", "alpha2", "k1", "k2"),
}
_LOG_THROTTLE = 1.0  # [s] between repeated warnings of one kind
# Guards that make the diagnostics an ERROR (SATURATED is a WARN, DISABLED is OK).
_ERROR_GUARDS = (Guard.TRACK_LIMIT | Guard.BAD_STATE | Guard.NONFINITE_INPUT | Guard.NONFINITE_OUTPUT | Guard.SINGULAR
                 | Guard.STAMP_JUMP | Guard.SWING_LIMIT | Guard.VELOCITY_LIMIT)

_REFUSED = Guard.BAD_STATE | Guard.STAMP_JUMP  # samples the loop did not take
_WARNED = _ERROR_GUARDS  # guards worth a (throttled) warning


def loop_config(s: ControllerNodeSettings) -> LoopConfig:
    """The control loop's settings from the node's."""
    return LoopConfig(dt=s.dt, velocity=s.velocity_source, velocity_cutoff_hz=s.velocity_cutoff_hz,
                      track_min=s.track_min, track_max=s.track_max, trapezoid_t1=s.trapezoid_t1,
                      trapezoid_t2=s.trapezoid_t2)


class ControllerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._log = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
        try:
            values = declare_parameters(self, CONTROLLER_SCHEMA)
            config, settings = build_controller(values)
        except ControlError:
            self.destroy_node()  # type: ignore[no-untyped-call]
            raise
        self._cfg = config
        self._set = settings
        t_warm = time.monotonic()
        warm_up()  # load the compiled kernel now, not inside the first control period
        self.warm_up_s = time.monotonic() - t_warm
        move = (settings.reference, settings.initial_target) if math.isfinite(settings.initial_target) else None
        self._loop = ControlLoop(config, loop_config(settings), enabled=settings.enabled, move=move)
        self._moves_seen = 0
        self._measured = settings.velocity_source is VelocitySource.MEASURED
        self._joint_names: tuple[str, ...] = ()
        self._joint_idx: tuple[int, int] | None = None
        self._last_receipt: int | None = None  # time.monotonic_ns() of the last state
        self._stale = False
        self._warned: dict[object, float] = {}  # time.monotonic() of the last warning of each kind
        self._latency = LatencyHistogram()  # state receipt -> voltage published, this period
        self._window_samples = 0
        self._window_start = time.monotonic_ns()
        self._window_guards = 0  # guard bits seen this period
        self._last_out: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # x_ref, u, stamp

        qos = control_qos(settings.qos_reliability, settings.qos_depth)
        pub_qos = control_qos(settings.qos_reliability, settings.qos_depth, publisher=True)
        self._pub_u = self.create_publisher(Float64, itf.VOLTAGE_CMD, pub_qos)
        self._pub_state = self.create_publisher(Float64MultiArray, itf.CONTROLLER_STATE, pub_qos,
                                                event_callbacks=side_pub_events())
        self._pub_diag = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS, 10, event_callbacks=side_pub_events())
        self._lock = threading.RLock()  # held by the loop thread per state, and by every side callback
        self._sub_state = self.create_subscription(JointState, itf.JOINT_STATES, self._on_state, qos,
                                                   callback_group=HOT_PATH)
        self._waiter = Waiter(self.context, [self._sub_state])
        self.create_subscription(Float64, itf.TARGET_STEP, lambda m: self._on_target(ReferenceKind.STEP, m), 10,
                                 event_callbacks=side_sub_events())
        self.create_subscription(Float64, itf.TARGET_TRAPEZOID, lambda m: self._on_target(ReferenceKind.TRAPEZOID, m),
                                 10, event_callbacks=side_sub_events())
        self.create_service(SetBool, "~/enable", self._on_enable)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(settings.diagnostics_period, self._publish_diagnostics, clock=self._steady)
        self._layout_dim = [MultiArrayDimension(label=itf.CONTROLLER_STATE_LABEL,
                                                size=len(itf.CONTROLLER_STATE_LAYOUT),
                                                stride=len(itf.CONTROLLER_STATE_LAYOUT))]
        self._live = LiveParameters(self, values, build_controller, self._apply)
        self.add_on_set_parameters_callback(self._check_law_change)  # runs before LiveParameters' check
        g = config.gains
        self._log.info(
            f"{g.law.value} law, {g.switching.value} switching, u_max {config.u_max} V, "
            f"{'enabled' if self._loop.enabled else 'disabled (0 V until ~/enable)'}, "
            f"initial move: {self._describe_pending()}, kernel loaded in {self.warm_up_s * 1e3:.0f} ms"
        )

    # --- configuration -------------------------------------------------------------------------


    def _apply(self, built: tuple[ControllerConfig, ControllerNodeSettings]) -> None:
        config, settings = built
        self._cfg, self._set = config, settings
        self._loop.reconfigure(config, loop_config(settings))
        self._measured = settings.velocity_source is VelocitySource.MEASURED
        self._log.info("parameters changed; controller rebuilt")

    def _check_law_change(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse a new `law` unless the same request sets every gain it reads (LAW_GAINS)."""
        given = {p.name: p.value for p in params}
        current = self._cfg.gains.law
        if "law" not in given or given["law"] == current.value:
            return SetParametersResult(successful=True)
        try:
            new = Law(given["law"])
        except ValueError:
            return SetParametersResult(successful=True)  # LiveParameters refuses it with the valid names
        missing = [g for g in LAW_GAINS[new] if g not in given]
        if not missing:
            return SetParametersResult(successful=True)
        return SetParametersResult(successful=False, reason=(
            f"law {current.value} -> {new.value} refused: the gains in effect are tuned for {current.value}; "
            f"set law together with {', '.join(missing)} in one atomic request "
            f"(service ~/set_parameters_atomically), or restart with the {new.value} parameter file"))

    def _describe_pending(self) -> str:
        p = self._loop.pending
        if p is None or not math.isfinite(p[1]):
            return "hold the first position"
        return f"{p[0].value} to {p[1]} m"

    # --- the loop ----------------------------------------------------------------------------------

    def spin_loop(self) -> None:
        """Answer every joint state until shutdown or Ctrl-C; everything else runs on a side thread."""
        side = SideExecutor(self, lock=self._lock, waiter=self._waiter)
        side.start()
        try:
            while True:
                last = self._last_receipt
                if last is None or self._stale:
                    timeout_ns = -1  # nothing to watch: wait for the first (or next) state
                else:
                    timeout_ns = max(last + int(self._set.state_timeout * 1e9) - time.monotonic_ns(), 0)
                self._waiter.wait(timeout_ns)
                side.check()
                taken = self._waiter.take(self._sub_state)
                if taken is None:
                    with self._lock:
                        self._check_stale()
                    continue
                while taken is not None:  # every queued state gets its answer, oldest first
                    with self._lock:
                        self._on_state(taken[0])
                    taken = self._waiter.take(self._sub_state)
        except LoopStopped:
            pass
        finally:
            side.stop()
            self._waiter.close()

    # --- the control step ----------------------------------------------------------------------

    def _on_state(self, msg: JointState) -> None:
        t_in = time.monotonic_ns()
        self._last_receipt = t_in
        if self._stale:
            self._stale = False
            self._log.info("states resumed")
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        idx = self._indices(msg.name)
        if idx is None or len(msg.position) <= max(idx) or (self._measured and len(msg.velocity) <= max(idx)):
            self._output(stamp, self._loop.bad_state(), t_in)
            self._warn("joints", self._joints_missing, msg)
            return
        ic, it = idx
        if self._measured:
            out = self._loop.step(stamp, msg.position[ic], msg.position[it], msg.velocity[ic], msg.velocity[it])
        else:
            out = self._loop.step(stamp, msg.position[ic], msg.position[it])
        self._output(stamp, out, t_in)
        if not out.guard & _REFUSED:
            self._window_samples += 1
        if out.guard & _WARNED:
            self._warn_guard(out.guard, stamp, msg, ic, it)
        if self._loop.moves != self._moves_seen:
            self._moves_seen = self._loop.moves
            start, target = self._loop.reference
            kind = self._loop.reference_kind.value
            self._log.info(f"move ({kind}) from {start:.4f} m to {target} m at t = {stamp:.3f} s")

    def _output(self, stamp: float, out: LoopOutput, t_in: int | None) -> None:
        """Publish the voltage first (latency matters), then the controller state."""
        u = out.u
        self._pub_u.publish(Float64(data=u))
        if t_in is not None:
            self._latency.add((time.monotonic_ns() - t_in) * 1e-9)
        guard = int(out.guard)
        self._window_guards |= guard
        self._last_out = (out.x_ref, u, stamp)
        st = Float64MultiArray(data=[stamp, out.x_ref, out.x_ref_dot, out.s1, out.s2, out.S, u, float(guard)])
        st.layout.dim = self._layout_dim
        self._pub_state.publish(st)

    def _warn(self, kind: object, text: Callable[..., str], *args: Any) -> None:
        """A warning at most once per _LOG_THROTTLE per kind; the text is only built when it is logged,
        so a flood of bad states costs no more than good ones (rclpy's own throttle inspects frames)."""
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) >= _LOG_THROTTLE:
            self._warned[kind] = now
            self._log.warning(text(*args))

    def _joints_missing(self, msg: JointState) -> str:
        s = self._set
        return (f"JointState lacks joints {s.cart_joint!r}/{s.swing_joint!r} with positions"
                f"{' and velocities' if self._measured else ''} (got names {list(msg.name)}); "
                f"set cart_joint/swing_joint or velocity_source: estimated")

    def _warn_guard(self, guard: Guard, stamp: float, msg: JointState, ic: int, it: int) -> None:
        self._warn(int(guard), self._guard_text, guard, stamp, msg.position[ic], msg.position[it])

    def _guard_text(self, guard: Guard, stamp: float, x: float, theta: float) -> str:
        s = self._set
        ls = self._loop.settings
        last = self._loop.last_stamp
        texts = {
            Guard.BAD_STATE: (f"state stamped {stamp:.6f} s is not newer than the previous {last:.6f} s; "
                              "after resetting the simulator, call ~/reset on the controller"),
            Guard.STAMP_JUMP: (f"state stamped {stamp:.6f} s is more than {ls.stamp_jump_limit} s ahead of the "
                               f"previous {last:.6f} s: refused"),
            Guard.SWING_LIMIT: f"swing {theta:.4f} rad is beyond the working range +-{ls.swing_limit} rad (sensor?)",
            Guard.VELOCITY_LIMIT: (f"velocities beyond what the crane can do (|x_dot| > {ls.x_dot_limit} m/s or "
                                   f"|theta_dot| > {ls.theta_dot_limit} rad/s; sensor?)"),
            Guard.SINGULAR: "k1 b1 + k2 b2 near zero (condition 14)",
            Guard.NONFINITE_INPUT: f"non-finite state (x={x}, theta={theta})",
            Guard.NONFINITE_OUTPUT: f"non-finite result (x={x}, theta={theta})",
            Guard.TRACK_LIMIT: f"cart at {x:.4f} m is outside the soft track limits [{s.track_min}, {s.track_max}] m",
            Guard.DISABLED: "disabled",
        }
        return "; ".join(t for bit, t in texts.items() if guard & bit) + ": 0 V"

    def _indices(self, names: Sequence[str]) -> tuple[int, int] | None:
        key = tuple(names)
        if key != self._joint_names:
            self._joint_names = key
            try:
                self._joint_idx = (key.index(self._set.cart_joint), key.index(self._set.swing_joint))
            except ValueError:
                self._joint_idx = None
        return self._joint_idx

    # --- commands ------------------------------------------------------------------------------

    def _on_target(self, kind: ReferenceKind, msg: Float64) -> None:
        target = msg.data
        s = self._set
        if not math.isfinite(target) or not s.track_min <= target <= s.track_max:
            self._log.warning(
                f"target {target} m refused: it must be finite and within the soft track limits "
                f"[{s.track_min}, {s.track_max}] m")
            return
        self._loop.move(kind, target)
        self._log.info(f"target {target} m ({kind.value}) accepted: the move starts at the next state")

    def _on_enable(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        self._loop.enabled = bool(req.data)
        resp.success = True
        resp.message = "enabled" if self._loop.enabled else "disabled: 0 V"
        self._log.info(f"controller {resp.message}")
        return resp

    def _on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        self._loop.reset()  # estimator cleared, a restarted clock accepted (simulator reset), hold
        resp.success = True
        resp.message = "estimator cleared; the reference holds the position of the next state"
        self._log.info(f"reset: {resp.message}")
        return resp

    # --- supervision ---------------------------------------------------------------------------

    def _check_stale(self) -> None:
        last = self._last_receipt
        if last is None or self._stale:
            return
        age = (time.monotonic_ns() - last) * 1e-9
        if age > self._set.state_timeout:
            self._stale = True
            self._log.warning(
                f"no joint_states for {age * 1e3:.0f} ms (state_timeout {self._set.state_timeout * 1e3:.0f} ms): 0 V")
            self._output(self._loop.last_stamp, self._loop.stale(), None)

    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        elapsed = max((now - self._window_start) * 1e-9, 1e-9)
        rate = self._window_samples / elapsed
        c = self._loop.counters
        wg = self._window_guards
        lat = self._latency
        if self._last_receipt is None:
            level, message = Level.WARN, "waiting for joint_states"
        elif self._stale:
            level, message = Level.ERROR, "stale state: 0 V"
        elif wg & _ERROR_GUARDS:
            level, message = Level.ERROR, f"guards fired: {self._describe_guards(wg)}"
        elif wg & int(Guard.SATURATED):
            level, message = Level.WARN, "output saturated"
        else:
            level, message = Level.OK, "running" if self._loop.enabled else "disabled: 0 V"
        xr, u, stamp = self._last_out
        values: dict[str, object] = {
            "enabled": self._loop.enabled,
            "law": self._cfg.gains.law,
            "state_rate_hz": rate,
            "compute_latency_p50_us": lat.percentile(50) * 1e6 if lat.count else math.nan,
            "compute_latency_p99_us": lat.percentile(99) * 1e6 if lat.count else math.nan,
            "compute_latency_max_us": lat.max * 1e6 if lat.count else math.nan,
            "last_stamp_s": stamp,
            "x_ref_m": xr,
            "u_v": u,
        }
        values.update({f"{k}_total": v for k, v in c.items()})
        self._pub_diag.publish(make_array(self.get_clock().now().to_msg(),
                                          [make_status(self.get_fully_qualified_name(), level, message, values)]))
        lat.clear()
        self._window_samples = 0
        self._window_guards = 0
        self._window_start = now

    @staticmethod
    def _describe_guards(bits: int) -> str:
        return "|".join(Guard(bits).names()) or "none"


def main(args: list[str] | None = None) -> int:
    # The loop thread must get the GIL back from the side thread soon after a state arrives (default 5 ms).
    sys.setswitchinterval(0.0002)
    return run_node(NODE_NAME, ControllerNode, args, spin=ControllerNode.spin_loop)


if __name__ == "__main__":
    sys.exit(main())
