"""`serial_bridge`: the crane's microcontroller on the same topics as the simulator, as a managed node.

Lifecycle (rclpy.lifecycle, `ros2 lifecycle set /serial_bridge <transition>`):
configure opens the port and waits up to `handshake_timeout` for the MCU's HELLO (failure:
back to unconfigured, with the reason in the log); activate publishes `joint_states` (one per
MCU SAMPLE) and forwards `voltage_cmd`; deactivate sends COMMAND(0 V, enable=0) and stops forwarding;
cleanup and shutdown send 0 V and close the port. `autostart: true` configures and activates
at start-up (for `ros2 run` and tests); the launch file drives the transitions itself.

Active: voltages go to the MCU as COMMAND frames, never as NaN, inf or beyond [voltage_min,
voltage_max]; after `command_timeout` without a voltage 0 V is sent. A lost port is reported
on /diagnostics and reopened with back-off; after any link loss commands go out as 0 V until
`~/rearm` (std_srvs/Trigger), or by themselves with `auto_rearm: true`.

Stamps: the MCU's sample time mapped onto the host clock (the least-delayed sample of the last
two seconds fixes the offset; link.ClockMapper), so the controller's reference and its
sample-spacing checks run on the MCU's timing, not on when the bytes were read.

`control_on: mcu` (docs/protocol.md sec. 11): the MCU runs the firmware law. The bridge sends
it the law's configuration (from the controller parameter file `controller_params`, with this
bridge's calibration and period) at every handshake and at every run-time change of those
parameters (the change succeeds only when the MCU's ACK confirms it bit for bit; otherwise the
old value is kept on both sides), takes target/step and target/trapezoid as the controller node
does, and enables the law on activate (if the controller file says `enabled: true`, else through
~/enable). Every MCU_STATE becomes joint_states (the velocities the MCU used), voltage_cmd (the
voltage applied) and controller_state, as the host controller publishes them, so recorder and
analysis need no change; voltage_cmd from ROS is not forwarded. The host's timers, the latch and
~/rearm stay; the MCU keeps its voltage limit and stops by itself when the host falls silent.

Topics (relative): sub voltage_cmd (host mode), target/step and target/trapezoid (mcu mode); pub
joint_states, voltage_cmd and controller_state (mcu mode); pub /diagnostics; services ~/rearm,
~/enable (mcu mode). Parameters: config/serial_bridge.yaml.

Threads (the loop's hot path, ftsm_crane_control.nodes.hot_path): the link's reader thread decodes the
bytes and hands each SAMPLE to the loop thread (a queue and `Waiter.wake`); the loop thread waits on
one reused wait set (voltage_cmd and that wake-up), publishes the queued samples, takes voltage_cmd
straight from its subscription and writes the COMMAND, so a slow DDS write never holds up the serial
session's timers. Lifecycle transitions, services, parameters and the diagnostics timer run on a
`SideExecutor` thread: a configure waiting for the handshake or a parameter change waiting for the
MCU's ACK holds up no sample and no command.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import SetBool, Trigger

from ftsm_crane_bridge.core.bridge_core import BridgeSettings, ControlOn, SampleConverter, mcu_configuration
from ftsm_crane_bridge.core.mcu_control import ConfigState, McuSupervisor
from ftsm_crane_bridge.core.protocol import McuState, RefKind, StatusFlags
from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_bridge.nodes.link import (
    CommandResult,
    LinkCounters,
    LinkState,
    PortFactory,
    ReceivedSample,
    SerialLink,
    open_serial,
)
from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.core.config import ControllerNodeSettings
from ftsm_crane_control.core.schema import Schema
from ftsm_crane_control.nodes.diagnostics import LatencyHistogram, Level, make_array, make_status
from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, SideExecutor, Waiter
from ftsm_crane_control.nodes.ros_params import (
    NODE_COMMON_TABLE,
    LiveParameters,
    ParamSpec,
    Range,
    Reliability,
    check_node_common,
    control_qos,
    declare_parameters,
    run_node,
    side_pub_events,
    specs_from_dataclass,
)

__all__ = ["BridgeNodeSettings", "BRIDGE_SPECS", "BRIDGE_SCHEMA", "build_bridge", "BridgeNode", "main"]

NODE_NAME = "serial_bridge"
_LOG_THROTTLE = 1.0  # [s]
# Counters that move in a healthy session; every other counter that moved is named on /diagnostics.
_HEALTHY = frozenset({"frames_ok", "bytes_rx", "bytes_tx", "samples", "mcu_hellos", "mcu_status", "hellos_sent",
                      "heartbeats_sent", "commands_received", "commands_sent", "handshakes", "rearms",
                      "stale_zero_commands", "watchdog_trips", "mcu_acks", "mcu_states"})
_MOVED_FIELDS = tuple(f.name for f in fields(LinkCounters) if f.name not in _HEALTHY)


@dataclass(frozen=True)
class BridgeNodeSettings:
    """ROS side of the bridge."""

    qos_reliability: Reliability = Reliability.RELIABLE
    qos_depth: int = 1
    diagnostics_period: float = 1.0  # [s]
    autostart: bool = False  # configure and activate at start-up instead of waiting for `ros2 lifecycle set`
    control_on: ControlOn = ControlOn.HOST  # where the loop closes
    controller_params: str = ""  # mcu mode: the controller's parameter file ("" = its defaults)
    mcu_swing_limit: float = 1.0  # mcu mode: |theta| beyond which the MCU applies 0 V [rad]
    mcu_ack_timeout: float = 1.0  # mcu mode: a configuration not confirmed by then is refused [s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "control_on", as_enum(ControlOn, self.control_on, "control_on"))
        check_node_common(self)


_TABLE: dict[str, Range | str] = {
    "port": "serial device or pyserial URL, e.g. /dev/ttyACM0 or the virtual MCU's --link path",
    "baud": (50, 12_000_000, "baud rate [bit/s], 8N1 (protocol default 921600)"),
    "sample_period_us": (1, 2**31 - 1, "MCU sampling period [us]; the handshake refuses an MCU with another"),
    "cart_gain": (-1e9, 1e9, "zeta1 of the cart potentiometer, eq. 41 [counts/m]"),
    "cart_offset": (-1e9, 1e9, "zeta2 of the cart potentiometer [counts]"),
    "swing_gain": (-1e9, 1e9, "zeta1 of the swing potentiometer, eq. 41 [counts/rad]"),
    "swing_offset": (-1e9, 1e9, "zeta2 of the swing potentiometer [counts]"),
    "velocity_cutoff_hz": (0.0, 1e6, "low-pass cutoff of the differentiated positions [Hz]"),
    "cart_joint": "JointState name of the cart [m, m/s]",
    "swing_joint": "JointState name of the swing [rad, rad/s]",
    "voltage_min": (-32.768, 32.767, "lowest voltage forwarded [V]; below is clamped"),
    "voltage_max": (-32.768, 32.767, "highest voltage forwarded [V]; above is clamped"),
    "command_timeout": (0.0, 10.0, "no voltage_cmd for this long: 0 V is sent [s]; below mcu_watchdog_timeout"),
    "mcu_watchdog_timeout": (0.0, 60.0, "the MCU's command watchdog [s] (the firmware's: 0.05); only a virtual "
                                        "MCU started with another --watchdog-ms differs"),
    "late_threshold": (0.0, 10.0, "a sample received later than this after it was taken counts as late [s]"),
    "hello_interval": (0.0, 10.0, "HELLO repeat until the MCU answers [s]"),
    "handshake_timeout": (0.0, 600.0, "no MCU HELLO for this long: close and reopen the port [s]"),
    "heartbeat_period": (0.0, 10.0, "HEARTBEAT when nothing else was sent for this long [s]"),
    "sample_timeout": (0.0, 60.0, "no SAMPLE for this long: handshake again [s]"),
    "reconnect_min": (0.0, 600.0, "first retry delay after a failed open or a lost port [s]"),
    "reconnect_max": (0.0, 600.0, "retry delays double up to this [s]"),
    "adc_bits": (1, 16, "resolution of the MCU's converter [bits]; a larger count is dropped as corrupt"),
    "auto_rearm": "resume commanding after a link loss by itself (otherwise 0 V until ~/rearm)",
    "autostart": "configure and activate at start-up (otherwise wait for `ros2 lifecycle set`)",
    "control_on": "host: forward voltage_cmd as COMMANDs; mcu: the MCU runs the firmware law (protocol.md sec. 11)",
    "controller_params": "mcu mode: controller parameter file for the MCU law ('' = the controller's defaults)",
    "mcu_swing_limit": (0.0, 3.2, "mcu mode: |theta| beyond which the MCU applies 0 V [rad]"),
    "mcu_ack_timeout": (0.0, 60.0, "mcu mode: a configuration not confirmed by the MCU within this is refused [s]"),
    **NODE_COMMON_TABLE,
}
_READ_ONLY = ("port", "baud", "mcu_watchdog_timeout", "sample_period_us", "cart_joint", "swing_joint",
              "qos_reliability", "qos_depth", "diagnostics_period", "autostart", "adc_bits", "control_on")

BRIDGE_SPECS: tuple[ParamSpec, ...] = (
    specs_from_dataclass(BridgeSettings, _TABLE, read_only=_READ_ONLY)
    + specs_from_dataclass(BridgeNodeSettings, _TABLE, read_only=_READ_ONLY)
)


def build_bridge(values: Mapping[str, Any]) -> tuple[BridgeSettings, BridgeNodeSettings]:
    """Validated settings from flat parameter values; BridgeError says which value is wrong."""
    core = BridgeSettings(**{f.name: values[f.name] for f in fields(BridgeSettings) if f.name in values})
    node = BridgeNodeSettings(**{f.name: values[f.name] for f in fields(BridgeNodeSettings) if f.name in values})
    if node.control_on is ControlOn.MCU:
        mcu_configuration(core, node.controller_params, node.mcu_swing_limit)  # the file and its numbers are valid
    return core, node


BRIDGE_SCHEMA: Schema[tuple[BridgeSettings, BridgeNodeSettings]] = Schema(NODE_NAME, BRIDGE_SPECS, build_bridge)


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _pct(h: LatencyHistogram, p: float) -> float:
    return h.percentile(p) * 1e6 if h.count else math.nan


class BridgeNode(LifecycleNode):
    def __init__(self, *, port_factory: PortFactory = open_serial, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._log = self.get_logger()  # type: ignore[no-untyped-call]  # rclpy leaves it unannotated
        try:
            values = declare_parameters(self, BRIDGE_SCHEMA)
            core, node_settings = build_bridge(values)
        except ValueError:
            self.destroy_node()  # type: ignore[no-untyped-call]
            raise
        self._core = core
        self._node_settings = node_settings
        self._factory = port_factory
        self._converter = SampleConverter(core)
        # Host monotonic ns -> ROS time ns, fixed at start so stamps never jump with the wall clock.
        self._epoch_ns = self.get_clock().now().nanoseconds - time.monotonic_ns()
        self._lock = threading.Lock()  # histograms and window counters: reader thread vs executor
        self._lat_state = LatencyHistogram()  # bytes read -> joint_states published, this window
        self._lat_state_total = LatencyHistogram()
        self._lat_cmd = LatencyHistogram()  # voltage_cmd callback -> COMMAND written, this window
        self._lat_cmd_total = LatencyHistogram()
        self._rx_delay = LatencyHistogram()  # sample taken (MCU time on the host clock) -> bytes read
        self._win_start = time.monotonic_ns()
        self._win_samples = 0
        self._win_commands = 0
        self._win_base = LinkCounters()
        self._last_cmd = math.nan
        self._last_result: CommandResult | None = None
        self._last_joint: tuple[float, float, float, float, float] = (math.nan,) * 5
        self._published = 0
        self._active = False  # lifecycle state is active: publish states, forward commands
        self._lifecycle = "unconfigured"
        self._commands_inactive = 0  # voltage_cmd received while not active (dropped)
        self._link: SerialLink | None = None
        self._last_counters = LinkCounters()  # of the link, kept across cleanup
        self._configure_error = ""  # why the last configure failed ('' after a successful one)
        # Reader thread -> loop thread: decoded samples (with their MCU_STATE in mcu mode), oldest first.
        self._inbox: deque[tuple[ReceivedSample, McuState | None]] = deque()
        self._publish_errors = 0  # samples whose conversion or publishing raised (logged, the loop goes on)

        qos = control_qos(node_settings.qos_reliability, node_settings.qos_depth)
        self._msg = JointState()
        self._msg.name = [core.cart_joint, core.swing_joint]
        # As the simulator: the writer keeps history for resends, the reader only the newest sample.
        self._pub_js = self.create_lifecycle_publisher(  # type: ignore[no-untyped-call]
            JointState, itf.JOINT_STATES,
            control_qos(node_settings.qos_reliability, node_settings.qos_depth, publisher=True))
        self._pub_diag = self.create_publisher(DiagnosticArray, itf.DIAGNOSTICS, 10, event_callbacks=side_pub_events())
        self._mcu_mode = node_settings.control_on is ControlOn.MCU
        self._mcu_values: tuple[float, ...] = ()
        self._ctrl: ControllerNodeSettings | None = None  # mcu mode: the controller file's node settings
        if self._mcu_mode:
            self._mcu_values, self._ctrl = mcu_configuration(core, node_settings.controller_params,
                                                             node_settings.mcu_swing_limit)
        self._last_x_ref: tuple[int, float] | None = None  # (stamp ns, x_ref) of the previous MCU_STATE
        if self._mcu_mode:
            pub = control_qos(node_settings.qos_reliability, node_settings.qos_depth, publisher=True)
            self._pub_cmd = self.create_lifecycle_publisher(Float64, itf.VOLTAGE_CMD, pub)  # type: ignore[no-untyped-call]
            self._pub_state = self.create_lifecycle_publisher(  # type: ignore[no-untyped-call]
                Float64MultiArray, itf.CONTROLLER_STATE, pub)
            self._layout_dim = [MultiArrayDimension(label=itf.CONTROLLER_STATE_LABEL,
                                                    size=len(itf.CONTROLLER_STATE_LAYOUT),
                                                    stride=len(itf.CONTROLLER_STATE_LAYOUT))]
            self.create_subscription(Float64, itf.TARGET_STEP, lambda m: self._on_target(RefKind.STEP, m), 10)
            self.create_subscription(Float64, itf.TARGET_TRAPEZOID,
                                     lambda m: self._on_target(RefKind.TRAPEZOID, m), 10)
            self.create_service(SetBool, "~/enable", self._on_enable)
        # The loop thread takes voltage_cmd itself (HOT_PATH: no executor runs it), mcu mode has none.
        self._sub_cmd = None if self._mcu_mode else self.create_subscription(
            Float64, itf.VOLTAGE_CMD, self._on_command, qos, callback_group=HOT_PATH)
        self._waiter = Waiter(self.context, [] if self._sub_cmd is None else [self._sub_cmd])
        self.create_service(Trigger, "~/rearm", self._on_rearm)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(node_settings.diagnostics_period, self._publish_diagnostics, clock=self._steady)
        self._live = LiveParameters(self, values, self._build_confirmed, self._apply)
        self._log.info(
            f"{core.port} at {core.baud} baud, {core.sample_period_us} µs samples, voltage "
            f"[{core.voltage_min}, {core.voltage_max}] V, command_timeout {core.command_timeout * 1e3:g} ms")
        if node_settings.autostart:
            if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:  # type: ignore[no-untyped-call]
                self.trigger_activate()  # type: ignore[no-untyped-call]
        else:
            self._log.info(f"unconfigured: `ros2 lifecycle set {self.get_fully_qualified_name()} configure`, "
                           "then `activate` (or -p autostart:=true)")

    @property
    def settings(self) -> BridgeSettings:
        """The settings in effect (run-time parameter changes included)."""
        return self._core

    @property
    def link(self) -> SerialLink:
        if self._link is None:
            raise RuntimeError("serial_bridge is unconfigured: no link")
        return self._link

    # --- lifecycle ---------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the port and wait for the MCU's HELLO; failure leaves the node unconfigured."""
        sup = McuSupervisor(self._mcu_values) if self._mcu_mode else None
        link = SerialLink(self._core.link_config, port_factory=self._factory, on_sample=self._sample_in,
                          on_state=self._on_state, on_error=self._on_link_error, mcu=sup,
                          on_mcu_state=self._mcu_state_in)
        self._link = link
        self._lifecycle = "configuring"
        link.start()
        end = time.monotonic() + self._core.handshake_timeout
        while link.state is not LinkState.CONNECTED and time.monotonic() < end:
            time.sleep(0.005)
        while sup is not None and sup.state is ConfigState.PENDING and time.monotonic() < end:
            time.sleep(0.005)
        if sup is not None and link.state is LinkState.CONNECTED and sup.state is not ConfigState.CONFIRMED:
            why = "; ".join(e.text for e in sup.events if not e.ok) or f"configuration {sup.state.value}"
            return self._configure_failed(f"the MCU did not confirm the law's configuration ({why})")
        if link.state is not LinkState.CONNECTED:
            return self._configure_failed(f"no MCU handshake within handshake_timeout={self._core.handshake_timeout} s "
                                          f"({link.state.value}: {link.reason})")
        self._configure_error = ""
        self._lifecycle = "inactive"
        self._log.info("configured: MCU connected; activate to publish joint_states and forward voltage_cmd")
        return TransitionCallbackReturn.SUCCESS

    def _configure_failed(self, why: str) -> TransitionCallbackReturn:
        """Back to unconfigured; the reason is logged and stays in /diagnostics until the next configure."""
        self._close_link()
        self._lifecycle = "unconfigured"
        self._configure_error = why
        self._log.error(f"configure failed: {why}")
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        self._lifecycle = "active"
        if self._mcu_mode and self._ctrl is not None and self._link is not None:
            if self._ctrl.enabled:
                self._mcu_say("activate", self._link.send_mcu(lambda sup: sup.enable(True)))
            if math.isfinite(self._ctrl.initial_target):
                kind = RefKind.STEP if self._ctrl.reference.value == "step" else RefKind.TRAPEZOID
                target = self._ctrl.initial_target
                self._mcu_say("initial_target", self._link.send_mcu(lambda sup: sup.target(kind, target)))
        self._log.info("active: publishing joint_states, forwarding voltage_cmd")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._lifecycle = "inactive"
        if self._link is not None:
            if self._mcu_mode:
                self._link.send_mcu(lambda sup: sup.enable(False))
            self._link.zero()
        self._log.info("inactive: 0 V sent, voltage_cmd no longer forwarded")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_link()
        self._lifecycle = "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._close_link()
        self._lifecycle = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def _close_link(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            link.stop()
            self._last_counters = link.counters

    def stop(self) -> None:
        """0 V to the MCU, then close the port (before destroy_node); logs a summary of the counters."""
        self._active = False
        self._close_link()
        c = self._last_counters
        summary = (f"{c.samples} samples ({c.late_samples} late, {c.frames_lost} frames lost in {c.sequence_gaps} "
                   f"gaps, {c.samples_duplicate} duplicate, {c.samples_reordered} reordered, {c.samples_replayed} "
                   f"replayed, {c.crc_errors} bad CRC, {c.framing_errors} framing errors), {c.commands_sent} commands "
                   f"({c.commands_clamped} clamped, {c.commands_nonfinite} non-finite, {c.stale_zero_commands} "
                   f"stale -> 0 V, {c.commands_latched} latched at 0 V, {c.commands_dropped} dropped), "
                   f"{c.mcu_restarts} MCU restarts, {c.reconnects} reconnects, {c.trips} trips, {c.rearms} re-arms, "
                   f"{c.watchdog_trips} MCU watchdog trips")
        if rclpy.ok(context=self.context):
            self._log.info(summary)
        else:
            print(f"[{NODE_NAME}] {summary}", file=sys.stderr)

    def _apply(self, built: tuple[BridgeSettings, BridgeNodeSettings]) -> None:
        core, _ = built
        self._core = core
        self._converter.reconfigure(core)
        if self._link is not None:
            self._link.reconfigure(core.link_config)
        self._log.info("parameters changed: calibration, filter, limits and timers updated")

    def _build_confirmed(self, values: Mapping[str, Any]) -> tuple[BridgeSettings, BridgeNodeSettings]:
        """build_bridge, and in mcu mode: a change of the law's numbers succeeds only once the MCU confirmed it."""
        built = build_bridge(values)
        core, node = built
        if not self._mcu_mode:
            return built
        new, _ = mcu_configuration(core, node.controller_params, node.mcu_swing_limit)
        link = self._link
        if new == self._mcu_values or link is None or link.state is not LinkState.CONNECTED:
            self._mcu_values = new  # sent at the next handshake
            return built
        sup_box: list[McuSupervisor] = []

        def send(sup: McuSupervisor) -> list[Any]:
            sup_box.append(sup)
            sup.events.clear()
            return sup.configure(new)

        why = link.send_mcu(send)
        end = time.monotonic() + node.mcu_ack_timeout
        while why is None and sup_box and sup_box[0].state is ConfigState.PENDING and time.monotonic() < end:
            time.sleep(0.002)
        sup = sup_box[0] if sup_box else None
        if why is not None or sup is None or sup.state is not ConfigState.CONFIRMED:
            refusals = "; ".join(e.text for e in sup.events if not e.ok) if sup is not None else ""
            reason = why or refusals
            if sup is not None and why is None:
                link.send_mcu(lambda s: s.configure(self._mcu_values))  # the MCU kept it; the host's copy too
            raise BridgeError(f"the MCU did not confirm the new law configuration "
                              f"({reason or 'no ACK within mcu_ack_timeout'}); old values kept")
        self._mcu_values = new
        self._log.info(f"MCU confirmed configuration v{sup.confirmed_version} (CRC {sup.confirmed_crc:#010x})")
        return built

    def _mcu_say(self, what: str, why: str | None) -> None:
        if why is not None:
            self._log.warning(f"{what}: not sent to the MCU: {why}", throttle_duration_sec=_LOG_THROTTLE)

    def _on_target(self, kind: RefKind, msg: Float64) -> None:
        link = self._link
        if link is None or not self._active:
            self._log.warning(f"target {msg.data} m dropped: serial_bridge is {self._lifecycle}, not active")
            return
        if self._ctrl is not None and not (math.isfinite(msg.data) and
                                           self._ctrl.track_min <= msg.data <= self._ctrl.track_max):
            self._log.warning(f"target {msg.data} m refused: not finite or outside the track limits "
                              f"[{self._ctrl.track_min}, {self._ctrl.track_max}] m")
            return
        target = float(msg.data)
        self._mcu_say("target", link.send_mcu(lambda sup: sup.target(kind, target)))

    def _on_enable(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        link = self._link
        enable = bool(req.data)
        why = "serial_bridge is unconfigured" if link is None else link.send_mcu(lambda sup: sup.enable(enable))
        resp.success = why is None
        resp.message = why or f"MCU law {'enabled' if enable else 'disabled'}"
        return resp

    def _on_mcu_state(self, rx: ReceivedSample, st: McuState) -> None:
        """Loop thread, mcu mode: one MCU tick in, joint_states + voltage_cmd + controller_state out."""
        js = self._converter.convert(rx)  # positions from the counts, with the calibration the MCU was sent
        self._last_joint = (js.x, js.theta, st.x_dot, st.theta_dot, js.applied_voltage)
        if not self._active:
            return
        stamp_ns = js.stamp_ns + self._epoch_ns
        msg = self._msg
        msg.header.stamp = _stamp(stamp_ns)
        msg.position = [js.x, js.theta]
        msg.velocity = [st.x_dot, st.theta_dot]
        self._pub_js.publish(msg)
        self._pub_cmd.publish(Float64(data=js.applied_voltage))
        prev, self._last_x_ref = self._last_x_ref, (stamp_ns, st.x_ref)
        x_ref_dot = (st.x_ref - prev[1]) / ((stamp_ns - prev[0]) * 1e-9) if prev and stamp_ns > prev[0] else math.nan
        state = Float64MultiArray(data=[stamp_ns * 1e-9, st.x_ref, x_ref_dot, st.s1, st.s2, st.S,
                                        js.applied_voltage, float(st.guard)])
        state.layout.dim = self._layout_dim
        self._pub_state.publish(state)
        self._count_published(rx)

    def _count_published(self, rx: ReceivedSample) -> None:
        """A state went out for this SAMPLE: its latency (receipt -> published) and the counts."""
        lat = (time.monotonic_ns() - rx.rx_ns) * 1e-9
        with self._lock:
            self._lat_state.add(lat)
            self._lat_state_total.add(lat)
            self._rx_delay.add(rx.delay_ns * 1e-9)
            self._win_samples += 1
            self._published += 1

    # --- the loop ----------------------------------------------------------------------------

    def spin_loop(self) -> None:
        """Publish every sample and forward every voltage_cmd until shutdown; the rest runs on a side thread."""
        side = SideExecutor(self, waiter=self._waiter)
        side.start()
        sub = self._sub_cmd
        try:
            while True:
                self._waiter.wait(-1)
                side.check()
                self._publish_inbox()
                if sub is not None:
                    while (taken := self._waiter.take(sub)) is not None:
                        self._on_command(taken[0])
        except LoopStopped:
            pass
        finally:
            side.stop()
            self._waiter.close()

    def _sample_in(self, rx: ReceivedSample) -> None:
        """Link thread, host mode: queue the SAMPLE for the loop thread (mcu mode publishes per MCU_STATE)."""
        if not self._mcu_mode:
            self._inbox.append((rx, None))
            self._waiter.wake()

    def _mcu_state_in(self, rx: ReceivedSample, st: McuState) -> None:
        """Link thread, mcu mode: queue the MCU tick for the loop thread."""
        self._inbox.append((rx, st))
        self._waiter.wake()

    def _publish_inbox(self) -> None:
        """Loop thread: publish what the reader queued, oldest first (a handler's error is logged, the rest go out)."""
        inbox = self._inbox
        while inbox:
            rx, st = inbox.popleft()
            try:
                if st is None:
                    self._on_sample(rx)
                else:
                    self._on_mcu_state(rx, st)
            except Exception as exc:  # noqa: BLE001  # as the reader thread did: one bad sample, not the node
                self._publish_errors += 1
                self._on_link_error(f"publishing a sample raised {type(exc).__name__}: {exc}")

    # --- the two directions ------------------------------------------------------------------

    def _on_sample(self, rx: ReceivedSample) -> None:
        """Loop thread, host mode: one SAMPLE in, one JointState out."""
        js = self._converter.convert(rx)
        self._last_joint = (js.x, js.theta, js.x_dot, js.theta_dot, js.applied_voltage)
        if not self._active:
            return
        msg = self._msg
        msg.header.stamp = _stamp(js.stamp_ns + self._epoch_ns)
        msg.position = [js.x, js.theta]
        msg.velocity = [js.x_dot, js.theta_dot]
        self._pub_js.publish(msg)
        self._count_published(rx)

    def _on_command(self, msg: Float64) -> None:
        t_in = time.monotonic_ns()
        link = self._link
        if not self._active or link is None:
            self._commands_inactive += 1
            self._log.warning(f"voltage_cmd dropped: serial_bridge is {self._lifecycle}, not active",
                              throttle_duration_sec=_LOG_THROTTLE)
            return
        result = link.send_command(msg.data)
        if result in (CommandResult.SENT, CommandResult.CLAMPED, CommandResult.NONFINITE):
            lat = (time.monotonic_ns() - t_in) * 1e-9
            with self._lock:
                self._lat_cmd.add(lat)
                self._lat_cmd_total.add(lat)
        with self._lock:
            self._win_commands += 1
        self._last_cmd = msg.data
        self._last_result = result
        c = self._core
        if result is CommandResult.NONFINITE:
            self._log.warning(f"voltage_cmd {msg.data} V is not finite: 0 V sent with enable=0",
                              throttle_duration_sec=_LOG_THROTTLE)
        elif result is CommandResult.CLAMPED:
            self._log.warning(f"voltage_cmd {msg.data} V is outside [{c.voltage_min}, {c.voltage_max}] V: clamped",
                              throttle_duration_sec=_LOG_THROTTLE)
        elif result is CommandResult.NOT_CONNECTED:
            self._log.warning(f"voltage_cmd dropped: link {link.state.value} ({link.reason})",
                              throttle_duration_sec=_LOG_THROTTLE)
        elif result is CommandResult.LATCHED:
            self._log.warning("the link was lost since the last re-arm: 0 V sent; call ~/rearm to resume",
                              throttle_duration_sec=_LOG_THROTTLE)

    def _on_rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        link = self._link
        why = "serial_bridge is unconfigured" if link is None else link.rearm()
        if why is None and link is not None and self._mcu_mode and self._active and self._ctrl is not None:
            sup = link.mcu_supervisor
            if sup is not None and sup.enabled:
                why = link.send_mcu(lambda s: s.enable(True))  # the law resumes its move
        response.success = why is None
        response.message = why or "re-armed: voltage_cmd is forwarded again"
        (self._log.info if why is None else self._log.warning)(f"~/rearm: {response.message}")
        return response

    def _on_state(self, state: LinkState, reason: str) -> None:
        if state is LinkState.STOPPED or not rclpy.ok(context=self.context):
            return  # shutting down: rosout and the publishers may be gone
        if state is LinkState.CONNECTED:
            self._log.info(f"connected: {reason}")
        elif state in (LinkState.DISCONNECTED, LinkState.INCOMPATIBLE):
            self._log.error(f"{state.value}: {reason}", throttle_duration_sec=_LOG_THROTTLE)
        else:
            self._log.info(f"{state.value}: {reason}")
        # A lost or regained link is news now, not in a second; the report names this change even when the
        # reader thread has moved on (the loop thread may report it while the reader already retries the port).
        self._publish_diagnostics(window=False, event=(state, reason))

    def _on_link_error(self, text: str) -> None:
        self._log.error(text, throttle_duration_sec=_LOG_THROTTLE)

    # --- diagnostics -------------------------------------------------------------------------

    def _publish_diagnostics(self, window: bool = True, event: tuple[LinkState, str] | None = None) -> None:
        link = self._link
        if link is None:
            self._publish_unconfigured()
            return
        c = link.counters
        now = time.monotonic_ns()
        with self._lock:
            elapsed = max((now - self._win_start) * 1e-9, 1e-9)
            lat_s, lat_c, delay = self._lat_state, self._lat_cmd, self._rx_delay
            values: dict[str, object] = {
                "state": link.state if event is None else event[0],
                "reason": link.reason if event is None else event[1],
                "port": self._core.port,
                "baud": self._core.baud,
                "sample_rate_hz": self._win_samples / elapsed,
                "command_rate_hz": self._win_commands / elapsed,
                "sample_to_state_p50_us": _pct(lat_s, 50),
                "sample_to_state_p99_us": _pct(lat_s, 99),
                "sample_to_state_max_us": lat_s.max * 1e6 if lat_s.count else math.nan,
                "command_to_serial_p50_us": _pct(lat_c, 50),
                "command_to_serial_p99_us": _pct(lat_c, 99),
                "command_to_serial_max_us": lat_c.max * 1e6 if lat_c.count else math.nan,
                "rx_delay_p50_us": _pct(delay, 50),
                "rx_delay_p99_us": _pct(delay, 99),
                "total_sample_to_state_p50_us": _pct(self._lat_state_total, 50),
                "total_sample_to_state_p99_us": _pct(self._lat_state_total, 99),
                "total_command_to_serial_p50_us": _pct(self._lat_cmd_total, 50),
                "total_command_to_serial_p99_us": _pct(self._lat_cmd_total, 99),
            }
            if window:
                self._lat_state, self._lat_cmd, self._rx_delay = (LatencyHistogram(), LatencyHistogram(),
                                                                  LatencyHistogram())
                self._win_start = now
                self._win_samples = self._win_commands = 0
            published = self._published
        x, theta, x_dot, theta_dot, applied = self._last_joint
        flags = link.flags
        hello = link.mcu_hello
        values.update({
            "mcu_protocol_version": hello.protocol_version if hello else "none",
            "mcu_sample_period_us": hello.sample_period_us if hello else "none",
            "mcu_voltage_limit_v": hello.voltage_limit if hello else "none",
            "lifecycle": self._lifecycle,
            "latched": link.latched,
            "mcu_flags": flags.name.lower() if flags.name else ("none" if not flags else str(int(flags))),
            "mcu_watchdog_tripped": bool(flags & StatusFlags.WATCHDOG_TRIPPED),
            "mcu_enabled": bool(flags & StatusFlags.ENABLED),
            "commanding": link.commanding,
            "x_m": x,
            "theta_rad": theta,
            "x_dot_m_s": x_dot,
            "theta_dot_rad_s": theta_dot,
            "applied_voltage_v": applied,
            "last_command_v": self._last_cmd,
            "last_command_result": self._last_result.value if self._last_result else "none",
        })
        counts = dict(c.__dict__)
        counts["states_published"] = published
        counts["stamps_adjusted"] = self._converter.stamps_adjusted
        counts["estimator_resets"] = self._converter.estimator_resets
        counts["commands_inactive"] = self._commands_inactive
        counts["publish_errors"] = self._publish_errors
        values.update({f"{k}_total": v for k, v in counts.items()})
        level, message = self._level(link, flags, c, event)
        if window:
            self._win_base = c
        self._pub_diag.publish(make_array(self.get_clock().now().to_msg(),
                                          [make_status(self.get_fully_qualified_name(), level, message, values)]))

    def _publish_unconfigured(self) -> None:
        c = self._last_counters
        values: dict[str, object] = {"state": LinkState.STOPPED, "lifecycle": self._lifecycle, "port": self._core.port,
                                     **{f"{k}_total": v for k, v in c.__dict__.items()},
                                     "commands_inactive_total": self._commands_inactive}
        failed = f" after a failed configure ({self._configure_error})" if self._configure_error else ""
        message = (f"{self._lifecycle}: port closed{failed}; "
                   f"`ros2 lifecycle set {self.get_fully_qualified_name()} configure`")
        self._pub_diag.publish(make_array(self.get_clock().now().to_msg(), [
            make_status(self.get_fully_qualified_name(), Level.ERROR if failed else Level.WARN, message, values)]))

    def _level(self, link: SerialLink, flags: StatusFlags, c: LinkCounters,
               event: tuple[LinkState, str] | None = None) -> tuple[Level, str]:
        state, reason = (link.state, link.reason) if event is None else event
        commanding = link.commanding
        if state is not LinkState.CONNECTED:
            return Level.ERROR, f"{state.value}: {reason}"
        if flags & StatusFlags.FAULT:
            return Level.ERROR, "MCU reports a motor driver fault: 0 V"
        if flags & StatusFlags.LIMIT_SWITCH:
            return Level.WARN, "a cart limit switch is pressed: 0 V"
        if commanding and flags & StatusFlags.WATCHDOG_TRIPPED:
            return Level.WARN, "MCU watchdog tripped while commanding: commands are late or lost"
        base = self._win_base
        moved = ", ".join(f"{k} +{getattr(c, k) - getattr(base, k)}" for k in _MOVED_FIELDS
                          if getattr(c, k) > getattr(base, k))
        since = f"; since last report: {moved}" if moved else ""
        if link.latched:
            return Level.WARN, f"latched after a link loss: 0 V until ~/rearm{since}"
        if not self._active:
            return Level.WARN, f"connected, {self._lifecycle}: 0 V, joint_states not published{since}"
        if moved:
            return Level.WARN, "connected" + since
        if not commanding:
            tripped = " (MCU watchdog tripped)" if flags & StatusFlags.WATCHDOG_TRIPPED else ""
            return Level.OK, f"connected, idle: no voltage_cmd, 0 V{tripped}"
        return Level.OK, "connected, commanding"


def main(args: list[str] | None = None) -> int:
    # Three threads share the GIL (serial reader, loop, side executor); a thread that wants it otherwise
    # waits up to the 5 ms default switch interval, which would delay samples and commands by as much.
    sys.setswitchinterval(0.0002)
    return run_node(NODE_NAME, BridgeNode, args, spin=BridgeNode.spin_loop, cleanup=BridgeNode.stop)


if __name__ == "__main__":
    sys.exit(main())
