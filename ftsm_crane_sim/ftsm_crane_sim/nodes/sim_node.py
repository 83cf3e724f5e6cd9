"""`crane_sim`: the simulated crane as a ROS 2 node, in real time or in lockstep with the controller.

The plant integrates at `dt` (RK4, `substeps` per dt) and is sampled every `control_period` T
(0 = dt), a whole number of steps. Each step publishes sample k on joint_states (stamped
t_k = k T) and clock, then holds the command that answers it over [t_k, t_k + T) (zero-order
hold, the order of `simulate`):
- realtime: the loop keeps wall-clock time (ftsm_crane_sim.core.realtime): sample k goes out at the
  absolute deadline t_start + k T with the latest voltage_cmd held, whether the controller has
  answered or not (a real crane does not wait). Counted: late steps (started more than T/2 after
  the deadline), overruns (a whole period late: the simulator itself could not keep up; reported
  as a diagnostics ERROR and `real_time_held: false`), and missed commands (none new since the
  previous sample). The deadlines are never re-anchored, so sim time stays with the wall clock.
- lockstep: the next step is taken when the command answering sample k arrives, or after
  `lockstep_timeout` with the last command (counted). Sim time advances only per step: the run
  is deterministic and as fast as the loop allows.
The loop thread waits on voltage_cmd alone with a reused wait set (ftsm_crane_control.nodes.hot_path);
services, parameters, diagnostics and the start-up check run on a second thread.
The clock starts once both hold: `wait_for_subscribers` joint_states subscribers are matched
(the controller, and a recorder if one should see sample 0) and a voltage_cmd publisher (a
controller: without one a lockstep run cannot step and a real-time one would play an unpowered
crane), then `start_delay` later, so no sample is lost to discovery. wait_for_subscribers = 0
starts at once. While it waits, the log says every START_WAIT_REPORT s which condition is missing.

Services: ~/reset (Trigger) puts the crane back to its initial state and restarts sim time at 0:
the clock and the stamps jump back, as after a Gazebo world reset; call the controller's ~/reset
too so it accepts the restarted stamps. ~/pause (SetBool) freezes the sim and its clock.
"""

from __future__ import annotations

import csv
import math
import sys
import threading
import time
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.nodes.diagnostics import LatencyHistogram, Level, make_array, make_status
from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.nodes.ros_params import (
    LiveParameters,
    control_qos,
    declare_parameters,
    run_node,
    side_pub_events,
)
from ftsm_crane_sim.core.config import SIM_SCHEMA, SIM_SPECS, SimConfig, SimMode, SimNodeSettings, build_sim
from ftsm_crane_sim.core.realtime import DeadlineSchedule, RealtimeStats, run_realtime
from ftsm_crane_sim.core.sampled_plant import Sample, SampledPlant

__all__ = ["SimMode", "SimNodeSettings", "SimConfig", "SIM_SPECS", "TRACE_COLUMNS", "build_sim", "SimNode", "main"]

NODE_NAME = "crane_sim"
# trace_file columns: sample time, true state at it, the command held over [t, t + dt), what was
# published as measured positions, and 1 if that command arrived after this sample went out.
TRACE_COLUMNS = ("t", "x", "theta", "x_dot", "theta_dot", "u", "x_measured", "theta_measured", "fresh")
_TRACE_LIMIT = 3_600_000  # rows kept (an hour at 1 kHz); later steps are not traced
START_WAIT_REPORT = 5.0  # [s] between "still waiting" log lines before the clock starts


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._log = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
        try:
            values = declare_parameters(self, SIM_SCHEMA)
            cfg = build_sim(values)
        except ValueError:
            self.destroy_node()  # type: ignore[no-untyped-call]
            raise
        s = cfg.settings
        self._cfg = cfg
        # Guards the plant and the command between the loop thread and the side executor's callbacks.
        self._lock = threading.RLock()
        self._run = SampledPlant(cfg.crane, cfg.plant, cfg.sensors, dt=s.period,
                                 substeps=s.substeps * s.steps_per_sample,
                                 x0=s.initial_x, theta0=s.initial_theta, seed=s.seed)
        self._rt = RealtimeStats(self._run.dt_ns)
        self.done: Future = Future()
        self._started = threading.Event()
        self._paused = s.start_paused
        self._reset_requested = False
        self._finished = False
        self._trace: list[tuple[float, ...]] | None = [] if s.trace_file else None
        self._last_sample: Sample | None = None

        self._u = 0.0  # latest command [V]
        self._cmd_seq = 0  # commands received
        self._answered_seq = 0  # _cmd_seq when the last sample went out
        self._sent_ns = 0  # time.monotonic_ns() when the last sample went out
        self._awaiting = False  # lockstep: the last sample's command has not been used yet
        self._counts = dict.fromkeys(("steps", "commands", "late", "overruns", "missed", "timeouts", "resets",
                                      "commands_nonfinite", "commands_beyond_u_sat"), 0)
        self._lat_total = LatencyHistogram()  # sample sent -> first command after it, whole run
        self._lat_window = LatencyHistogram()
        self._first_cmd_pending = False
        self._win_start = time.monotonic_ns()
        self._win_sim_start = 0.0
        self._win_steps = 0
        self._run_start_ns: int | None = None
        self._overrun_logged = False

        qos = control_qos(s.qos_reliability, s.qos_depth)
        self._names = [s.cart_joint, s.swing_joint]
        self._pub_js = self.create_publisher(
            JointState, itf.JOINT_STATES, control_qos(s.qos_reliability, s.qos_depth, publisher=True))
        self._pub_clock = (self.create_publisher(ClockMsg, itf.CLOCK, 10, event_callbacks=side_pub_events())
                           if s.publish_clock else None)
        self._pub_diag = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS, 10, event_callbacks=side_pub_events())
        self._sub_u = self.create_subscription(Float64, itf.VOLTAGE_CMD, self._on_command, qos,
                                               callback_group=HOT_PATH)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(SetBool, "~/pause", self._on_pause)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._matched_ns: int | None = None
        self._start_timer = self.create_timer(0.01, self._try_start, clock=self._steady)
        self._waiter = Waiter(self.context, [self._sub_u])
        self.create_timer(s.diagnostics_period, self._publish_diagnostics, clock=self._steady)
        self._live = LiveParameters(self, values, build_sim, self._apply)
        self._wait_reported_ns = time.monotonic_ns()
        self._log.info(
            f"{s.mode.value}, sampled every {s.period * 1e3:g} ms, integrated at dt = {s.dt * 1e3:g} ms, "
            f"from x = {s.initial_x} m, theta = {s.initial_theta} rad"
            f"{f', for {s.duration} s' if s.duration else ''}; {self._start_condition()}")

    # --- configuration -------------------------------------------------------------------------

    def _apply(self, cfg: SimConfig) -> None:
        with self._lock:
            self._cfg = cfg
            self._run.reconfigure(cfg.crane, cfg.plant, cfg.sensors)
        self._log.info("parameters changed; plant rebuilt at the current state")

    # --- sample out, command in ----------------------------------------------------------------

    def _publish_sample(self, smp: Sample) -> None:
        """Publish sample k; caller holds the lock."""
        self._last_sample = smp
        msg = JointState()
        msg.header.stamp = _stamp(smp.stamp_ns)
        msg.name = self._names
        msg.position = [smp.x, smp.theta]
        msg.velocity = [smp.x_dot, smp.theta_dot]
        self._answered_seq = self._cmd_seq
        self._first_cmd_pending = True
        self._sent_ns = time.monotonic_ns()
        self._pub_js.publish(msg)
        if self._pub_clock is not None:
            self._pub_clock.publish(ClockMsg(clock=msg.header.stamp))

    def _on_command(self, msg: Float64) -> None:
        now = time.monotonic_ns()
        with self._lock:
            self._u = msg.data
            self._cmd_seq += 1
            self._counts["commands"] += 1
            # The plant applies 0 V for NaN/inf and saturates the rest; bad commands are still news.
            if not math.isfinite(msg.data):
                self._counts["commands_nonfinite"] += 1
            elif abs(msg.data) > self._cfg.plant.u_sat:
                self._counts["commands_beyond_u_sat"] += 1
            if self._first_cmd_pending:
                self._first_cmd_pending = False
                lat = (now - self._sent_ns) * 1e-9
                self._lat_total.add(lat)
                self._lat_window.add(lat)
            if self._cfg.settings.mode is SimMode.LOCKSTEP:
                self._advance_lockstep(timed_out=False)

    def _step_and_publish(self) -> None:
        """Hold the latest command over one period, then publish the next sample; caller holds the lock."""
        run = self._run
        fresh = self._cmd_seq != self._answered_seq
        if not fresh:
            self._counts["missed"] += 1
        self._trace_row(fresh)
        run.step(self._u)
        self._counts["steps"] += 1
        self._win_steps += 1
        self._publish_sample(run.sample())
        n = self._cfg.settings.steps
        if n and run.k >= n:
            self._finish()

    def _trace_row(self, fresh: bool) -> None:
        smp = self._last_sample
        if self._trace is None or smp is None or len(self._trace) >= _TRACE_LIMIT:
            return
        st = self._run.state
        self._trace.append((smp.stamp_ns * 1e-9, st.x, st.theta, st.x_dot, st.theta_dot, self._u, smp.x, smp.theta,
                            float(fresh)))

    def write_trace(self) -> None:
        """Write trace_file (the last sample with the last command received)."""
        path = self._cfg.settings.trace_file
        if self._trace is None or not path:
            return
        with self._lock:
            self._trace_row(self._cmd_seq != self._answered_seq)
            rows = list(self._trace)
        try:
            with open(path, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(TRACE_COLUMNS)
                w.writerows([f"{v:.17g}" for v in row] for row in rows)
        except OSError as exc:
            self._log.error(f"cannot write trace_file {path}: {exc.strerror}")
            return
        self._log.info(f"trace of {len(rows)} samples written to {path}")

    def _finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        self._awaiting = False
        self._log.info(f"duration {self._cfg.settings.duration} s reached after {self._counts['steps']} steps")
        self.done.set_result(True)

    # --- starting, lockstep, real time ---------------------------------------------------------

    def _start_condition(self) -> str:
        n = self._cfg.settings.wait_for_subscribers
        if not n:
            return "starts at once (wait_for_subscribers 0)"
        return (f"starts when {n} joint_states subscriber(s) and a voltage_cmd publisher (the controller) "
                f"are matched")

    def _waiting_for(self) -> str:
        """What the start still waits for, '' when nothing."""
        n = self._cfg.settings.wait_for_subscribers
        if not n:
            return ""
        readers, writers = self._pub_js.get_subscription_count(), self._sub_u.get_publisher_count()
        missing = []
        if readers < n:
            missing.append(f"joint_states subscribers {readers} of {n}")
        if writers < 1:
            missing.append("voltage_cmd publishers 0 of 1 (no controller)")
        return ", ".join(missing)

    def _try_start(self) -> None:
        s = self._cfg.settings
        missing = self._waiting_for()
        if missing:
            self._matched_ns = None
            now = time.monotonic_ns()
            if now - self._wait_reported_ns >= START_WAIT_REPORT * 1e9:
                self._wait_reported_ns = now
                ns = self.get_namespace()
                self._log.info(
                    f"still waiting to start: {missing}; start ftsm_controller"
                    f"{f' in namespace {ns}' if ns != '/' else ''}, or set wait_for_subscribers:=0 to start now")
            return
        # The writer has matched its readers; a reader may match the writer a moment later, and a
        # volatile reader drops what was written before that. Give discovery start_delay to finish.
        now = time.monotonic_ns()
        if self._matched_ns is None:
            self._matched_ns = now
        if now - self._matched_ns < s.start_delay * 1e9:
            return
        self.destroy_timer(self._start_timer)
        self._log.info("subscribers matched: sim clock starts")
        self._run_start_ns = time.monotonic_ns()
        if s.mode is SimMode.LOCKSTEP:
            with self._lock:
                self._publish_sample(self._run.sample())
                self._awaiting = True
        self._started.set()

    def _advance_lockstep(self, *, timed_out: bool) -> None:
        """Step once the command answering the last sample is in (or on timeout); caller holds the lock."""
        if not self._awaiting or self._paused or self._finished:
            return
        if self._reset_requested:
            self._do_reset()
            return
        if not timed_out and self._cmd_seq == self._answered_seq:
            return
        self._step_and_publish()

    def _check_lockstep(self) -> None:
        with self._lock:
            if self._awaiting and not self._paused and not self._finished:
                waited = (time.monotonic_ns() - self._sent_ns) * 1e-9
                if self._cmd_seq == self._answered_seq and waited > self._cfg.settings.lockstep_timeout:
                    self._counts["timeouts"] += 1
                    self._log.warning(
                        f"no voltage_cmd within lockstep_timeout {self._cfg.settings.lockstep_timeout} s of "
                        f"sample {self._run.k}: holding the last command {self._u} V",
                        throttle_duration_sec=1.0)
                    self._advance_lockstep(timed_out=True)

    def spin_loop(self) -> None:
        """Run the crane until `duration`, a shutdown or Ctrl-C: the loop here, everything else on a side thread."""
        side = SideExecutor(self, waiter=self._waiter)
        side.start()
        try:
            while not self._started.wait(0.05):
                side.check()
                if self._waiter.stopped or not self.context.ok():
                    return
            if self._finished:
                return
            if self._cfg.settings.mode is SimMode.LOCKSTEP:
                self._lockstep_loop(side)
            else:
                self._realtime_loop(side)
        except LoopStopped:
            pass
        finally:
            side.stop()

    def _take_commands(self) -> None:
        while (taken := self._waiter.take(self._sub_u)) is not None:
            self._on_command(taken[0])

    def _lockstep_loop(self, side: SideExecutor) -> None:
        timeout_ns = int(self._cfg.settings.lockstep_timeout * 1e9)
        while not self._finished:
            waited = time.monotonic_ns() - self._sent_ns
            self._waiter.wait(max(timeout_ns - waited, 0) if self._awaiting and not self._paused else 100_000_000)
            side.check()
            self._take_commands()
            self._check_lockstep()

    def _realtime_loop(self, side: SideExecutor) -> None:
        def wake() -> None:
            side.check()
            self._take_commands()

        with self._lock:
            self._publish_sample(self._run.sample())
        schedule = DeadlineSchedule(self._run.dt_ns, self._sent_ns)
        run_realtime(schedule, self._rt, now_ns=time.monotonic_ns, wait_ns=self._waiter.wait, on_wake=wake,
                     on_deadline=self._on_deadline, running=lambda: not self._finished,
                     paused=lambda: self._paused)

    def _on_deadline(self) -> None:
        with self._lock:
            rt = self._rt
            self._counts["late"], self._counts["overruns"] = rt.late, rt.overruns
            if rt.overruns == 1 and not self._overrun_logged:
                self._overrun_logged = True
                self._log.error(
                    f"overrun: a sample went out {rt.max_late_ns * 1e-6:.1f} ms after its deadline, more than "
                    f"the control period {self._run.dt * 1e3:g} ms: this run is NOT real time (the machine is "
                    f"too busy for this rate; try real-time scheduling, e.g. chrt -f, or a longer control_period)")
            if self._reset_requested:
                self._do_reset()
            else:
                self._step_and_publish()

    # --- services ------------------------------------------------------------------------------

    def _do_reset(self) -> None:
        """Initial state, k = 0, publish sample 0; caller holds the lock."""
        self._reset_requested = False
        self._run.reset()
        self._counts["resets"] += 1
        self._finished = False
        self._publish_sample(self._run.sample())
        self._awaiting = self._cfg.settings.mode is SimMode.LOCKSTEP

    def _on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if not self._started.is_set():
                self._run.reset()
            elif self._cfg.settings.mode is SimMode.LOCKSTEP or self._paused:
                self._do_reset()  # lockstep, or paused realtime: sample 0 goes out now
            else:
                self._reset_requested = True  # the realtime thread publishes sample 0 at its next deadline
        resp.success = True
        resp.message = ("initial state restored, sim time restarts at 0 (clock jumps back); "
                        "reset the controller too (its ~/reset) so it accepts the new stamps")
        self._log.info(f"reset: {resp.message}")
        return resp

    def _on_pause(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        with self._lock:
            self._paused = bool(req.data)
            if not self._paused:
                self._sent_ns = time.monotonic_ns()  # the lockstep timeout restarts
                if self._cfg.settings.mode is SimMode.LOCKSTEP:
                    self._advance_lockstep(timed_out=False)
            t = self._run.t  # the stamp of the last sample published
        resp.success = True
        resp.message = f"{'paused' if self._paused else 'running'} at t = {t:.9f} s"
        self._log.info(f"simulation {resp.message}")
        return resp

    # --- diagnostics ---------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        with self._lock:
            c = dict(self._counts)
            t_sim = self._run.t
            st = self._run.state
            u_applied = self._run.plant.applied_voltage
            lat_w, lat_t = self._lat_window, self._lat_total
            wall = max((now - self._win_start) * 1e-9, 1e-9)
            rtf = (t_sim - self._win_sim_start) / wall
            step_rate = self._win_steps / wall
            values: dict[str, object] = {
                "mode": self._cfg.settings.mode,
                "state": ("finished" if self._finished else "paused" if self._paused
                          else "running" if self._started.is_set() else "waiting to start"),
                "sim_time_s": t_sim,
                "x_m": st.x,
                "theta_rad": st.theta,
                "applied_voltage_v": u_applied,
                "step_rate_hz": step_rate,
                "real_time_factor": rtf,
                "command_latency_p50_us": lat_w.percentile(50) * 1e6 if lat_w.count else math.nan,
                "command_latency_p99_us": lat_w.percentile(99) * 1e6 if lat_w.count else math.nan,
                "command_latency_max_us": lat_w.max * 1e6 if lat_w.count else math.nan,
                "total_command_latency_p50_us": lat_t.percentile(50) * 1e6 if lat_t.count else math.nan,
                "total_command_latency_p99_us": lat_t.percentile(99) * 1e6 if lat_t.count else math.nan,
                "total_command_latency_max_us": lat_t.max * 1e6 if lat_t.count else math.nan,
                "total_commands_on_time_pct": (100.0 * (1.0 - c["missed"] / c["steps"]) if c["steps"] else math.nan),
                "total_wall_time_s": ((now - self._run_start_ns) * 1e-9 if self._run_start_ns is not None
                                      else 0.0),
                "control_period_s": self._run.dt,
            }
            if self._cfg.settings.mode is SimMode.REALTIME:
                rt = self._rt
                values["real_time_held"] = rt.held
                values["total_real_time_factor"] = (rt.steps * self._run.dt / (rt.running_ns * 1e-9)
                                                    if rt.running_ns else math.nan)
                values["total_max_late_us"] = rt.max_late_ns * 1e-3
            values.update({f"{k}_total": v for k, v in c.items()})
            self._lat_window = LatencyHistogram()
            self._win_start = now
            self._win_sim_start = t_sim
            self._win_steps = 0
            state = values["state"]
        if state == "waiting to start":
            level, message = Level.WARN, f"waiting to start: {self._waiting_for() or 'start_delay'}"
        elif c["overruns"]:
            level, message = Level.ERROR, (f"NOT REAL TIME: {c['overruns']} samples went out a whole period or "
                                           f"more after their deadline; {state}, missed {c['missed']}")
        elif c["commands_nonfinite"] or c["commands_beyond_u_sat"]:
            level, message = Level.WARN, (f"{state}; bad voltage_cmd: {c['commands_nonfinite']} not finite (0 V "
                                          f"applied), {c['commands_beyond_u_sat']} beyond u_sat (saturated)")
        elif c["late"] or c["missed"] or c["timeouts"]:
            level, message = Level.WARN, f"{state}; late {c['late']}, missed {c['missed']}, timeouts {c['timeouts']}"
        else:
            level, message = Level.OK, str(state)
        self._pub_diag.publish(make_array(self.get_clock().now().to_msg(),
                                          [make_status(self.get_fully_qualified_name(), level, message, values)]))

    def stop(self) -> None:
        """End the loop (before the node is destroyed)."""
        self._finished = True
        self._started.set()
        self._waiter.close()

    def flush(self, timeout: float = 1.0) -> None:
        """Final diagnostics, and give subscribers a moment to take the last samples."""
        self._publish_diagnostics()
        self._pub_js.wait_for_all_acked(Duration(seconds=timeout))
        self._pub_diag.wait_for_all_acked(Duration(seconds=timeout))


def main(args: list[str] | None = None) -> int:
    # The loop thread must get the GIL back from the side thread soon after its deadline (the default is 5 ms).
    sys.setswitchinterval(0.0002)

    def spin(node: SimNode) -> None:
        node.spin_loop()
        node.flush()

    def cleanup(node: SimNode) -> None:
        node.stop()
        node.write_trace()

    return run_node(NODE_NAME, SimNode, args, spin=spin, cleanup=cleanup)


if __name__ == "__main__":
    sys.exit(main())
