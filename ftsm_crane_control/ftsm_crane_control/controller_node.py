"""`ftsm_controller`: the sliding-mode law as an event-driven ROS 2 node.

One `SlidingModeController.compute` per received JointState; the voltage is published inside that
callback. Time for the reference is the JointState stamp (sample time), so the node runs the same
in real time and in lockstep with the simulator. Safety guards (each gives 0 V and a diagnostic):
no state for `state_timeout` of wall-clock time, a stamp that is not newer than the previous one,
missing joints, NaN/inf, the cart outside the soft track limits. Parameters: ros_params.py.

Topics (relative): sub joint_states, target/step, target/trapezoid; pub voltage_cmd,
controller_state; pub /diagnostics. Services: ~/enable (SetBool), ~/reset (Trigger).

The loop thread waits on joint_states alone with a reused wait set (ftsm_crane_control.hot_path)
and answers each state at once; the wait's timeout is the stale-state watchdog. Targets,
services, parameters and diagnostics run on a second thread, holding the lock the loop holds
while it answers, so a callback never sees half a control step.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_control import interface as itf
from ftsm_crane_control.diagnostics import LatencyHistogram, Level, make_array, make_status
from ftsm_crane_control.errors import ControlError
from ftsm_crane_control.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.law import ControllerConfig, Guard, Law, SlidingModeController
from ftsm_crane_control.reference import Reference, ReferenceKind, StepReference, make_reference
from ftsm_crane_control.ros_params import (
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
_HOLD = "hold"  # pending move: hold the position of the next state
_LOG_THROTTLE = 1.0  # [s] between repeated warnings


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
        self._ctrl = SlidingModeController(config)
        self._enabled = settings.enabled
        self._est_x, self._est_th = self._make_estimators(settings)
        self._ref: Reference | None = None
        self._pending: tuple[ReferenceKind, float] | str | None = (
            (settings.reference, settings.initial_target) if math.isfinite(settings.initial_target) else _HOLD
        )
        self._joint_names: tuple[str, ...] = ()
        self._joint_idx: tuple[int, int] | None = None
        self._last_stamp: float | None = None
        self._last_receipt: int | None = None  # time.monotonic_ns() of the last state
        self._stale = False
        self._counts = dict.fromkeys(
            ("samples", "late", "missed", "saturated", "singular", "nonfinite", "stale", "track_limit",
             "bad_state", "stamp_backwards", "moves"), 0)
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
            f"{'enabled' if self._enabled else 'disabled (0 V until ~/enable)'}, "
            f"initial move: {self._describe_pending()}"
        )

    # --- configuration -------------------------------------------------------------------------

    @staticmethod
    def _make_estimators(s: ControllerNodeSettings) -> tuple[VelocityEstimator, VelocityEstimator]:
        return VelocityEstimator(s.dt, s.velocity_cutoff_hz), VelocityEstimator(s.dt, s.velocity_cutoff_hz)

    def _apply(self, built: tuple[ControllerConfig, ControllerNodeSettings]) -> None:
        config, settings = built
        old = self._set
        self._cfg, self._set = config, settings
        self._ctrl = SlidingModeController(config)
        if (old.dt, old.velocity_cutoff_hz, old.velocity_source) != (
                settings.dt, settings.velocity_cutoff_hz, settings.velocity_source):
            self._est_x, self._est_th = self._make_estimators(settings)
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
        p = self._pending
        if p == _HOLD or p is None:
            return "hold the first position"
        assert isinstance(p, tuple)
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
        s = self._set
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        idx = self._indices(msg.name)
        if idx is None or len(msg.position) <= max(idx) or (
                s.velocity_source is VelocitySource.MEASURED and len(msg.velocity) <= max(idx)):
            self._counts["bad_state"] += 1
            self._warn(f"JointState lacks joints {s.cart_joint!r}/{s.swing_joint!r} with positions"
                       f"{' and velocities' if s.velocity_source is VelocitySource.MEASURED else ''} "
                       f"(got names {list(msg.name)}); set cart_joint/swing_joint or velocity_source: estimated")
            self._output(stamp, math.nan, 0.0, 0.0, 0.0, 0.0, itf.GUARD_BAD_STATE, t_in)
            return
        last = self._last_stamp
        if last is not None and not stamp > last:
            self._counts["stamp_backwards"] += 1
            self._warn(f"state stamped {stamp:.6f} s is not newer than the previous {last:.6f} s: 0 V; "
                       f"after resetting the simulator, call ~/reset on the controller")
            self._output(stamp, math.nan, 0.0, 0.0, 0.0, 0.0, itf.GUARD_BAD_STATE, t_in)
            return
        ic, it = idx
        x = msg.position[ic]
        theta = msg.position[it]
        h: float | None = None
        if last is not None:
            h = stamp - last
            if h > 1.5 * s.dt:
                self._counts["late"] += 1
                self._counts["missed"] += max(int(round(h / s.dt)) - 1, 0)
        self._last_stamp = stamp
        self._counts["samples"] += 1
        self._window_samples += 1
        if s.velocity_source is VelocitySource.ESTIMATED:
            x_dot = self._est_x.update(x, h)
            theta_dot = self._est_th.update(theta, h)
        else:
            x_dot = msg.velocity[ic]
            theta_dot = msg.velocity[it]
        if self._pending is not None and math.isfinite(x):
            self._start_move(x, stamp)
        ref = self._ref
        xr, vr, ar = ref(stamp) if ref is not None else (math.nan, 0.0, 0.0)
        out = self._ctrl.compute(x, theta, x_dot, theta_dot, xr, vr, ar)
        guard = int(out.guard)
        u = out.u
        if out.guard & Guard.SATURATED:
            self._counts["saturated"] += 1
        if out.guard & Guard.SINGULAR:
            self._counts["singular"] += 1
            self._warn("k1 b1 + k2 b2 near zero (condition 14): 0 V")
        if out.guard & (Guard.NONFINITE_INPUT | Guard.NONFINITE_OUTPUT):
            self._counts["nonfinite"] += 1
            self._warn(f"non-finite state or result (x={x}, theta={theta}, x_dot={x_dot}, "
                       f"theta_dot={theta_dot}): 0 V")
        if math.isfinite(x) and not s.track_min <= x <= s.track_max:
            self._counts["track_limit"] += 1
            self._warn(f"cart at {x:.4f} m is outside the soft track limits [{s.track_min}, {s.track_max}] m: 0 V")
            u = 0.0
            guard |= itf.GUARD_TRACK_LIMIT
        if not self._enabled:
            u = 0.0
            guard |= itf.GUARD_DISABLED
        self._output(stamp, xr, vr, out.s1, out.s2, out.S, guard, t_in, u)

    def _output(self, stamp: float, xr: float, vr: float, s1: float, s2: float, S: float, guard: int,
                t_in: int | None, u: float = 0.0) -> None:
        """Publish the voltage first (latency matters), then the controller state."""
        self._pub_u.publish(Float64(data=u))
        if t_in is not None:
            self._latency.add((time.monotonic_ns() - t_in) * 1e-9)
        self._window_guards |= guard
        self._last_out = (xr, u, stamp)
        st = Float64MultiArray(data=[stamp, xr, vr, s1, s2, S, u, float(guard)])
        st.layout.dim = self._layout_dim
        self._pub_state.publish(st)

    def _indices(self, names: Sequence[str]) -> tuple[int, int] | None:
        key = tuple(names)
        if key != self._joint_names:
            self._joint_names = key
            try:
                self._joint_idx = (key.index(self._set.cart_joint), key.index(self._set.swing_joint))
            except ValueError:
                self._joint_idx = None
        return self._joint_idx

    def _start_move(self, x: float, stamp: float) -> None:
        p = self._pending
        self._pending = None
        if p == _HOLD or p is None:
            self._ref = StepReference(x, x, stamp)
            return
        assert isinstance(p, tuple)
        kind, target = p
        s = self._set
        self._ref = make_reference(kind, x, target, stamp, t1=s.trapezoid_t1, t2=s.trapezoid_t2)
        self._counts["moves"] += 1
        self._log.info(f"move ({kind.value}) from {x:.4f} m to {target} m at t = {stamp:.3f} s")

    # --- commands ------------------------------------------------------------------------------

    def _on_target(self, kind: ReferenceKind, msg: Float64) -> None:
        target = msg.data
        s = self._set
        if not math.isfinite(target) or not s.track_min <= target <= s.track_max:
            self._log.warning(
                f"target {target} m refused: it must be finite and within the soft track limits "
                f"[{s.track_min}, {s.track_max}] m")
            return
        self._pending = (kind, target)
        self._log.info(f"target {target} m ({kind.value}) accepted: the move starts at the next state")

    def _on_enable(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        self._enabled = bool(req.data)
        resp.success = True
        resp.message = "enabled" if self._enabled else "disabled: 0 V"
        self._log.info(f"controller {resp.message}")
        return resp

    def _on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        self._est_x.reset()
        self._est_th.reset()
        self._pending = _HOLD
        self._last_stamp = None  # accept a restarted clock (simulator reset)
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
            self._counts["stale"] += 1
            self._log.warning(
                f"no joint_states for {age * 1e3:.0f} ms (state_timeout {self._set.state_timeout * 1e3:.0f} ms): 0 V")
            stamp = self._last_stamp if self._last_stamp is not None else math.nan
            self._output(stamp, math.nan, 0.0, 0.0, 0.0, 0.0, itf.GUARD_STALE, None)

    def _warn(self, text: str) -> None:
        self._log.warning(text, throttle_duration_sec=_LOG_THROTTLE)

    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        elapsed = max((now - self._window_start) * 1e-9, 1e-9)
        rate = self._window_samples / elapsed
        c = self._counts
        wg = self._window_guards
        lat = self._latency
        if self._last_receipt is None:
            level, message = Level.WARN, "waiting for joint_states"
        elif self._stale:
            level, message = Level.ERROR, "stale state: 0 V"
        elif wg & (itf.GUARD_TRACK_LIMIT | itf.GUARD_BAD_STATE | int(Guard.NONFINITE_INPUT)
                   | int(Guard.NONFINITE_OUTPUT) | int(Guard.SINGULAR)):
            level, message = Level.ERROR, f"guards fired: {self._describe_guards(wg)}"
        elif wg & int(Guard.SATURATED):
            level, message = Level.WARN, "output saturated"
        else:
            level, message = Level.OK, "running" if self._enabled else "disabled: 0 V"
        xr, u, stamp = self._last_out
        values: dict[str, object] = {
            "enabled": self._enabled,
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
        names = Guard(bits).names()  # the law's own bits; the node's extra bits follow
        extra = {itf.GUARD_DISABLED: "disabled", itf.GUARD_STALE: "stale", itf.GUARD_TRACK_LIMIT: "track_limit",
                 itf.GUARD_BAD_STATE: "bad_state"}
        names += [n for bit, n in extra.items() if bits & bit]
        return "|".join(names) or "none"


def main(args: list[str] | None = None) -> int:
    # The loop thread must get the GIL back from the side thread soon after a state arrives (default 5 ms).
    sys.setswitchinterval(0.0002)
    return run_node(NODE_NAME, ControllerNode, args, spin=ControllerNode.spin_loop)


if __name__ == "__main__":
    sys.exit(main())
