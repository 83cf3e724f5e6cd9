"""The host end of the serial protocol without I/O: bytes and times in, bytes and samples out.

As pyserial's `serial.threaded.Protocol`, the session never touches a port or a clock: the
caller passes every time (host monotonic nanoseconds) and writes the bytes it returns.
`link.SerialLink` is the thread and port around it. Behaviour (docs/protocol.md sec. 10):

- `opened(now)`: a 0x00 and a HELLO (session id, expected period, the voltage limit the MCU
  must enforce); HELLO again every `hello_interval` until the MCU's HELLO arrives with the
  expected version and period and a limit no higher than asked; no answer within
  `handshake_timeout` asks the caller to close the port (`close_reason`), and opening again
  waits a back-off (`reconnect_min` doubling to `reconnect_max`, reset after a good session).
- connected: `command()` gives a COMMAND; `poll()` gives COMMAND(0 V, enable=0) when no
  voltage came for `command_timeout`, a HEARTBEAT when nothing was sent for
  `heartbeat_period`, and a new handshake when no SAMPLE came for `sample_timeout`.
- SAMPLEs are delivered only when newer than every one before (sequence window and MCU
  clock); duplicates, late (reordered) and replayed ones are dropped and counted apart, as
  are ADC counts the converter cannot produce. An MCU restart is recognised by a HELLO with
  a new boot id (or asked for when a SAMPLE says UNSYNCED), never by its clock going back.
- After a link loss (the port session ended, an MCU restart, no SAMPLE for `sample_timeout`)
  during a move (an enabled COMMAND went out within `sample_timeout` + `command_timeout`
  before it) the session is latched: every command goes out as 0 V with enable=0 until
  `rearm()` (or at once with `auto_rearm`). A loss while idle latches nothing: no move to
  resume. The MCU's own watchdog trip (no COMMAND for 50 ms: a stalled controller, not a lost
  link) is counted but does not latch; the next COMMAND clears it there.
- `control_on: mcu` (an `McuSupervisor` given): after each handshake the MCU takes the loop
  (disabled) and the configuration (docs/protocol.md sec. 11); `mcu_send` passes targets, enable
  and run-time configurations, ACKs go to the supervisor (which retries what is unanswered),
  every MCU_STATE is paired with the SAMPLE of its tick (`take_mcu_states`), HEARTBEATs go every
  20 ms. The latch works as above, a move being "a SAMPLE flagged ENABLED"; while latched the law
  is not enabled.
- MCU time: each SAMPLE's `t_us` is unwrapped and mapped onto the host clock by
  `ClockMapper`, so a sample's host time is when it was taken, not when its bytes were read.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Final

from ftsm_crane_bridge.core.mcu_control import MCU_HEARTBEAT_PERIOD, McuSupervisor
from ftsm_crane_bridge.core.protocol import (
    DEFAULT_BAUD,
    DEFAULT_SAMPLE_PERIOD_US,
    DELIMITER,
    MAX_VOLTAGE,
    MIN_VOLTAGE,
    PROTOCOL_VERSION,
    Ack,
    Command,
    ControlMode,
    FrameDecoder,
    Heartbeat,
    Hello,
    McuState,
    Message,
    Sample,
    SequenceWindow,
    SeqVerdict,
    SetControl,
    Status,
    StatusFlags,
    encode,
    next_seq,
)
from ftsm_crane_bridge.errors import BridgeError

__all__ = [
    "LinkConfig",
    "LinkState",
    "LinkCounters",
    "CommandResult",
    "ReceivedSample",
    "Backoff",
    "ClockMapper",
    "SerialSession",
    "sanitize_command",
]

_CLOCK_MODULUS: Final = 1 << 32  # MCU t_us is u32 microseconds
_HALF_CLOCK: Final = _CLOCK_MODULUS // 2
_NS: Final = 1_000_000_000
_TRIPPED: Final = int(StatusFlags.WATCHDOG_TRIPPED)
_LIMIT: Final = int(StatusFlags.LIMIT_SWITCH)
_FAULT: Final = int(StatusFlags.FAULT)
_RX_ERROR: Final = int(StatusFlags.RX_ERROR)
_UNSYNCED: Final = int(StatusFlags.UNSYNCED)
_CMD_REJECTED: Final = int(StatusFlags.CMD_REJECTED)


def _check_int(name: str, value: Any, lo: int, hi: int, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise BridgeError(f"{name} must be an integer in {lo}..{hi} {unit}, got {value!r}")


@dataclass(frozen=True)
class LinkConfig:
    """Serial settings and timers of the host side (field names are the bridge's parameter names)."""

    port: str = "/dev/ttyACM0"  # device path or pyserial URL (loop://, a pty, a --link symlink)
    baud: int = DEFAULT_BAUD  # [bit/s], 8N1
    sample_period_us: int = DEFAULT_SAMPLE_PERIOD_US  # [µs] expected in the MCU's HELLO
    voltage_min: float = -10.0  # [V] commands below are clamped to this
    voltage_max: float = 10.0  # [V] commands above are clamped to this
    command_timeout: float = 0.04  # [s] no voltage_cmd for this long: COMMAND(0 V, enable=0); < MCU watchdog
    late_threshold: float = 0.001  # [s] a SAMPLE received later than this after it was taken is late
    hello_interval: float = 0.1  # [s] HELLO repeat while the MCU has not answered
    handshake_timeout: float = 2.0  # [s] no MCU HELLO for this long: close the port and retry
    heartbeat_period: float = 0.1  # [s] HEARTBEAT when nothing else was sent for this long
    sample_timeout: float = 0.25  # [s] no SAMPLE for this long while connected: handshake again
    reconnect_min: float = 0.1  # [s] first retry delay after a failed open or a lost port
    reconnect_max: float = 2.0  # [s] the delay doubles up to this
    read_timeout: float = 0.005  # [s] longest blocking read: the granularity of the timers above
    write_timeout: float = 0.05  # [s] a write blocked longer than this is dropped and counted
    clock_window: float = 2.0  # [s] window of the smallest receive delay (MCU -> host clock map)
    adc_bits: int = 12  # resolution of the MCU's converter: a SAMPLE above 2**adc_bits - 1 is corrupt
    auto_rearm: bool = False  # after a link loss, resume commanding without an explicit rearm()

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port.strip():
            raise BridgeError("port must name the serial device, e.g. /dev/ttyACM0 or the virtual MCU's --link path")
        _check_int("baud", self.baud, 50, 12_000_000, "bit/s (921600 is the protocol's default)")
        _check_int("sample_period_us", self.sample_period_us, 1, _HALF_CLOCK - 1,
                   "µs (1000 for the paper's 1 kHz); it must equal the MCU's period")
        for name in ("voltage_min", "voltage_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and MIN_VOLTAGE <= v <= MAX_VOLTAGE):
                raise BridgeError(f"{name}={v!r} V must be a finite voltage within the wire range "
                                 f"[{MIN_VOLTAGE}, {MAX_VOLTAGE}] V")
        if not self.voltage_min <= 0.0 <= self.voltage_max or self.voltage_min == self.voltage_max:
            raise BridgeError(
                f"need voltage_min <= 0 <= voltage_max with voltage_min < voltage_max (0 V must be "
                f"reachable to stop the motor), got [{self.voltage_min}, {self.voltage_max}] V")
        _check_int("adc_bits", self.adc_bits, 1, 16, "bits (12 for the usual MCU converter)")
        if not isinstance(self.auto_rearm, bool):
            raise BridgeError(f"auto_rearm must be true or false, got {self.auto_rearm!r}")
        for f in fields(self):
            if f.name in ("port", "baud", "sample_period_us", "voltage_min", "voltage_max", "adc_bits", "auto_rearm"):
                continue
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0.0):
                raise BridgeError(f"{f.name} must be a positive number of seconds, got {v!r}")
        if self.reconnect_min > self.reconnect_max:
            raise BridgeError(f"reconnect_min={self.reconnect_min} s must not exceed reconnect_max="
                             f"{self.reconnect_max} s")
        if self.hello_interval >= self.handshake_timeout:
            raise BridgeError(f"hello_interval={self.hello_interval} s must be shorter than handshake_timeout="
                             f"{self.handshake_timeout} s, or the MCU gets a single chance to answer")
        period = self.sample_period_us * 1e-6
        if self.sample_timeout <= period:
            raise BridgeError(f"sample_timeout={self.sample_timeout} s must exceed the sample period {period:g} s")
        for name in ("command_timeout", "heartbeat_period", "hello_interval"):
            if getattr(self, name) <= self.read_timeout:
                raise BridgeError(f"{name}={getattr(self, name)} s must exceed read_timeout={self.read_timeout} s, "
                                 "the granularity of the link's timers")

    @property
    def period_ns(self) -> int:
        return self.sample_period_us * 1000

    @property
    def adc_max(self) -> int:
        """The largest count the converter can report."""
        return (1 << self.adc_bits) - 1

    @property
    def voltage_limit(self) -> float:
        """[V] the limit the MCU is asked to enforce on its own: the larger of |voltage_min|, |voltage_max|."""
        return max(-self.voltage_min, self.voltage_max)


class LinkState(enum.Enum):
    STOPPED = "stopped"  # not started, or stopped
    DISCONNECTED = "disconnected"  # port closed; reopening after the back-off delay
    HANDSHAKE = "handshake"  # port open, waiting for the MCU's HELLO
    CONNECTED = "connected"  # compatible MCU: samples delivered, commands forwarded
    INCOMPATIBLE = "incompatible"  # the MCU answered with another version or period: no control


class CommandResult(enum.Enum):
    SENT = "sent"
    CLAMPED = "clamped"  # sent at the nearest voltage limit
    NONFINITE = "nonfinite"  # NaN or inf: COMMAND(0 V, enable=0) sent instead
    NOT_CONNECTED = "not_connected"  # dropped: no compatible MCU on the line
    LATCHED = "latched"  # the link was lost since: 0 V (enable=0) sent until rearm()
    FAILED = "failed"  # the write timed out or the port failed


def sanitize_command(voltage: float, voltage_min: float, voltage_max: float) -> tuple[Command, CommandResult]:
    """The COMMAND to send for a requested voltage: finite and within [voltage_min, voltage_max]."""
    if not math.isfinite(voltage):
        return Command(0.0, False), CommandResult.NONFINITE
    if voltage > voltage_max:
        return Command(voltage_max, True), CommandResult.CLAMPED
    if voltage < voltage_min:
        return Command(voltage_min, True), CommandResult.CLAMPED
    return Command(float(voltage), True), CommandResult.SENT


@dataclass(frozen=True, slots=True)
class ReceivedSample:
    """One SAMPLE as the link delivers it, with its timing on the host."""

    sample: Sample
    seq: int
    rx_ns: int  # host monotonic time when its last byte was read [ns]
    mcu_ns: int  # MCU time since the session's first sample, unwrapped [ns]
    host_ns: int  # when it was taken, on the host monotonic clock [ns] (ClockMapper)
    delay_ns: int  # rx_ns - host_ns [ns], >= 0
    late: bool  # delay_ns above late_threshold
    lost_before: int  # frames lost just before it (sequence gap)
    new_session: bool  # first sample after a (re)connect or an MCU restart: MCU time restarts


@dataclass(frozen=True)
class LinkCounters:
    """Everything the session counted since it was created (a snapshot)."""

    frames_ok: int = 0  # decoder: valid frames
    crc_errors: int = 0  # decoder: bad CRC
    framing_errors: int = 0  # decoder: bad COBS, length, type or version
    version_errors: int = 0  # decoder: of framing_errors, frames of another protocol version
    unknown_types: int = 0  # decoder: of framing_errors, message types this host does not know
    oversize: int = 0  # decoder: runs too long to be a frame
    bytes_discarded: int = 0  # decoder: bytes of dropped runs
    bytes_rx: int = 0
    bytes_tx: int = 0
    samples: int = 0  # SAMPLEs delivered
    samples_ignored: int = 0  # SAMPLEs received while not connected
    samples_duplicate: int = 0  # dropped: sequence number seen already
    samples_reordered: int = 0  # dropped: older than the newest, arrived late
    samples_replayed: int = 0  # dropped: far older than the newest (a replay), or MCU clock not newer
    adc_out_of_range: int = 0  # dropped: a count above 2**adc_bits - 1
    late_samples: int = 0
    sequence_gaps: int = 0  # times one or more MCU frames were missing
    frames_lost: int = 0  # MCU frames missing in all those gaps
    unexpected_frames: int = 0  # valid frames the host does not expect (COMMAND, HEARTBEAT)
    mcu_hellos: int = 0
    mcu_hellos_stale: int = 0  # MCU HELLOs dropped as duplicates or replays
    mcu_restarts: int = 0  # MCU HELLO with a new boot id: the MCU rebooted
    mcu_status: int = 0  # STATUS frames taken
    hellos_sent: int = 0
    heartbeats_sent: int = 0
    commands_received: int = 0  # command() calls
    commands_sent: int = 0  # COMMAND frames for them
    commands_clamped: int = 0
    commands_nonfinite: int = 0
    commands_dropped: int = 0  # not connected
    commands_latched: int = 0  # sent as 0 V because the session is latched after a link loss
    commands_failed: int = 0  # write timeout or port error (counted by the shell)
    stale_zero_commands: int = 0  # COMMAND(0 V, enable=0) after command_timeout without a voltage
    write_timeouts: int = 0
    handshakes: int = 0  # times the MCU was accepted
    reconnects: int = 0  # handshakes after the first: the link recovered
    link_losses: int = 0  # connected sessions that ended (port error, handshake lost)
    trips: int = 0  # times the session latched (link loss, MCU restart, no SAMPLE for sample_timeout)
    rearms: int = 0
    open_failures: int = 0
    io_errors: int = 0
    handler_errors: int = 0  # exceptions raised by callbacks
    mcu_acks: int = 0  # control_on mcu: ACKs taken
    mcu_states: int = 0  # MCU_STATEs delivered with their SAMPLE
    mcu_states_unpaired: int = 0  # MCU_STATEs whose SAMPLE was not delivered (lost, dropped)
    mcu_frames_dropped: int = 0  # ACK / MCU_STATE not newer, or while not connected
    watchdog_trips: int = 0  # samples where WATCHDOG_TRIPPED rose
    limit_switch_events: int = 0  # samples where LIMIT_SWITCH rose
    fault_events: int = 0  # samples where FAULT rose
    mcu_rx_errors: int = 0  # samples flagged RX_ERROR: the MCU dropped host frames
    mcu_cmd_rejections: int = 0  # samples flagged CMD_REJECTED: the MCU dropped stale COMMANDs
    # From the MCU's last STATUS (its counts since boot):
    mcu_rx_crc_errors: int = 0
    mcu_rx_framing_errors: int = 0
    mcu_cmd_duplicates: int = 0
    mcu_cmd_reordered: int = 0
    mcu_cmd_replayed: int = 0
    mcu_cmd_clamped: int = 0
    mcu_watchdog_trips: int = 0


_DECODER_FIELDS: Final = ("frames_ok", "crc_errors", "framing_errors", "version_errors", "unknown_types",
                          "oversize", "bytes_discarded")
_OWN_FIELDS: Final = tuple(f.name for f in fields(LinkCounters) if f.name not in _DECODER_FIELDS)
_SAMPLE_DROPS: Final = {SeqVerdict.DUPLICATE: "samples_duplicate", SeqVerdict.REORDERED: "samples_reordered",
                        SeqVerdict.REPLAYED: "samples_replayed"}


class Backoff:
    """Retry delays: `lo`, then doubling up to `hi`; `reset()` after a success."""

    def __init__(self, lo: float, hi: float) -> None:
        if not 0.0 < lo <= hi:
            raise BridgeError(f"back-off needs 0 < lo <= hi, got {lo}, {hi}")
        self._lo, self._hi = lo, hi
        self._next = lo

    def next(self) -> float:
        delay = self._next
        self._next = min(self._next * 2.0, self._hi)
        return delay

    def reset(self) -> None:
        self._next = self._lo


class ClockMapper:
    """MCU microseconds -> host monotonic nanoseconds.

    host = mcu + offset, offset = min(rx - mcu) over the last `window_ns` (two half-window
    buckets, so the estimate follows crystal drift). The least-delayed sample bounds the
    transport delay from below; every other sample's excess is its delay.
    """

    __slots__ = ("_half", "_last_us", "_mcu_us", "_cur", "_prev", "_bucket_start")

    def __init__(self, window_ns: int) -> None:
        if window_ns < 2:
            raise BridgeError(f"clock window must be >= 2 ns, got {window_ns}")
        self._half = window_ns // 2
        self._last_us: int | None = None
        self._mcu_us = 0
        self._cur = 0
        self._prev: int | None = None
        self._bucket_start: int | None = None

    def reset(self) -> None:
        self._last_us = None
        self._mcu_us = 0
        self._prev = None
        self._bucket_start = None

    def steps_back(self, t_us: int) -> bool:
        """True if t_us is not after the previous sample's time (the MCU clock restarted)."""
        if self._last_us is None:
            return False
        step = (t_us - self._last_us) % _CLOCK_MODULUS
        return step == 0 or step >= _HALF_CLOCK

    def update(self, t_us: int, rx_ns: int) -> tuple[int, int]:
        """(MCU time unwrapped since the first sample [ns], sample time on the host clock [ns])."""
        if self._last_us is not None:
            self._mcu_us += (t_us - self._last_us) % _CLOCK_MODULUS
        self._last_us = t_us
        mcu_ns = self._mcu_us * 1000
        cand = rx_ns - mcu_ns
        start = self._bucket_start
        if start is None or rx_ns - start >= self._half:
            self._prev = None if start is None else self._cur
            self._cur = cand
            self._bucket_start = rx_ns
        elif cand < self._cur:
            self._cur = cand
        offset = self._cur if self._prev is None else min(self._cur, self._prev)
        return mcu_ns, mcu_ns + offset


def _noop_state(state: LinkState, reason: str) -> None:
    pass


class SerialSession:
    """The host end of the protocol; see the module docstring. Not thread-safe: one caller at a time."""

    def __init__(
        self,
        config: LinkConfig,
        *,
        session_ids: Callable[[], int],
        on_state: Callable[[LinkState, str], None] = _noop_state,
        mcu: McuSupervisor | None = None,
    ) -> None:
        self._cfg = config
        self._mcu = mcu  # control_on: mcu
        self._mcu_states: list[tuple[ReceivedSample, McuState]] = []
        self._last_rx: ReceivedSample | None = None
        self._session_ids = session_ids  # a fresh u32 per port open (the shell: os.urandom)
        self._on_state = on_state
        self._state = LinkState.DISCONNECTED
        self._reason = "not opened"
        self._decoder = FrameDecoder()
        self._window = SequenceWindow()
        self._mapper = ClockMapper(round(config.clock_window * _NS))
        self._backoff = Backoff(config.reconnect_min, config.reconnect_max)
        self._n = dict.fromkeys(_OWN_FIELDS, 0)
        self._open = False
        self._open_at = 0  # [ns] earliest time the caller should open the port again
        self._close_reason: str | None = None
        self._connected_once = False  # this port session reached CONNECTED
        self._tx_seq = 0
        self._session_id = 0
        self._boot_id: int | None = None
        self._t_last_tx = self._t_last_hello = self._t_handshake = self._t_last_sample = self._t_last_cmd = 0
        self._commanding = False  # a voltage with enable=1 went out and has not timed out
        self._latched = False
        self._t_last_enabled: int | None = None  # [ns] the last COMMAND with enable=1
        self._new_session = True
        self._last_t_us: int | None = None  # MCU clock of the newest delivered SAMPLE
        self._mcu_hello: Hello | None = None
        self._mcu_status: Status | None = None
        self._flags = StatusFlags.NONE
        self._last_sample: Sample | None = None

    # --- what the caller reads -----------------------------------------------------------------

    @property
    def config(self) -> LinkConfig:
        return self._cfg

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def latched(self) -> bool:
        """Commands go out as 0 V until rearm(): the link was lost since the last (re)arm."""
        return self._latched

    @property
    def commanding(self) -> bool:
        return self._commanding

    @property
    def mcu_hello(self) -> Hello | None:
        return self._mcu_hello

    @property
    def mcu_status(self) -> Status | None:
        return self._mcu_status

    @property
    def mcu(self) -> McuSupervisor | None:
        """The MCU-control bookkeeping (control_on: mcu), else None."""
        return self._mcu

    def take_mcu_states(self) -> list[tuple[ReceivedSample, McuState]]:
        """MCU_STATEs received since the last call, each with the delivered SAMPLE of its tick."""
        out, self._mcu_states = self._mcu_states, []
        return out

    def mcu_send(self, msgs: list[Message], now: int) -> tuple[str | None, bytes]:
        """Send MCU-control messages (from `mcu.target/enable/configure`); (why not, b"") unless connected.
        An enable while latched goes out as a disable: the move resumes only after rearm()."""
        if self._mcu is None:
            return "control_on is host: no MCU-control messages", b""
        if self._state is not LinkState.CONNECTED:
            return f"link {self._state.value} ({self._reason})", b""
        why = None
        if self._latched and any(isinstance(m, SetControl) and m.enable for m in msgs):
            msgs = [SetControl(ControlMode.MCU, False) if isinstance(m, SetControl) else m for m in msgs]
            why = "latched after a link loss: the law stays disabled until ~/rearm"
        return why, self._send_all(msgs, now)

    @property
    def flags(self) -> StatusFlags:
        return self._flags

    @property
    def last_sample(self) -> Sample | None:
        return self._last_sample

    @property
    def counters(self) -> LinkCounters:
        d = self._decoder.counters
        return LinkCounters(**{name: getattr(d, name) for name in _DECODER_FIELDS}, **self._n)

    @property
    def close_reason(self) -> str | None:
        """Set when the session wants the port closed (handshake timeout, new port settings)."""
        return self._close_reason

    def open_delay(self, now: int) -> int:
        """[ns] until the port should be opened again (0: now)."""
        return max(0, self._open_at - now)

    def count(self, name: str, k: int = 1) -> None:
        """Count an event the shell saw (io_errors, write_timeouts, commands_failed, handler_errors)."""
        self._n[name] += k

    # --- port life cycle -----------------------------------------------------------------------

    def opened(self, now: int) -> bytes:
        """The port is open: what to send first (a 0x00 ending any partial frame, then HELLO)."""
        self._open = True
        self._close_reason = None
        self._connected_once = False
        self._tx_seq = 0
        self._session_id = self._session_ids() & 0xFFFF_FFFF or 1
        self._decoder.feed(DELIMITER)  # a partial frame of the previous port session is not continued
        self._commanding = False
        self._t_last_tx = now
        self._start_handshake(now, f"port {self._cfg.port} open, waiting for the MCU's HELLO")
        return DELIMITER + self._hello(now)

    def open_failed(self, now: int, why: str) -> None:
        self._n["open_failures"] += 1
        delay = self._backoff.next()
        self._open_at = now + round(delay * _NS)
        self._set_state(LinkState.DISCONNECTED, f"cannot open {self._cfg.port}: {why}; retry in {delay:.3g} s")

    def closed(self, now: int, why: str, *, lost: bool = True) -> None:
        """The port is lost (or, lost=False, closed on purpose); commands stop, the next open waits a back-off."""
        was_connected = self._connected_once or self._state is LinkState.CONNECTED
        self._open = False
        self._close_reason = None
        self._commanding = False
        if was_connected and lost:
            self._n["link_losses"] += 1
            self._backoff.reset()
            self._trip(now)
        delay = self._backoff.next()
        self._open_at = now + round(delay * _NS)
        self._set_state(LinkState.DISCONNECTED, f"{why}; reopening {self._cfg.port} in {delay:.3g} s")

    def stopping(self) -> bytes:
        """Last words before the port closes for good: COMMAND(0 V, enable=0) if connected."""
        self._commanding = False
        return self._send(Command(0.0, False), 0) if self._state is LinkState.CONNECTED else b""

    def reconfigure(self, config: LinkConfig) -> None:
        """New settings; a new port or baud rate asks for the port to be reopened."""
        old, self._cfg = self._cfg, config
        if (old.port, old.baud) != (config.port, config.baud) and self._open:
            self._close_reason = f"port settings changed to {config.port} at {config.baud} baud"

    # --- commands ------------------------------------------------------------------------------

    def command(self, voltage: float, now: int) -> tuple[CommandResult, bytes]:
        """A voltage [V] to forward: NaN/inf become 0 V with enable=0, the rest is clamped."""
        cfg = self._cfg
        cmd, result = sanitize_command(voltage, cfg.voltage_min, cfg.voltage_max)
        n = self._n
        n["commands_received"] += 1
        if result is CommandResult.NONFINITE:
            n["commands_nonfinite"] += 1
        elif result is CommandResult.CLAMPED:
            n["commands_clamped"] += 1
        if self._state is not LinkState.CONNECTED:
            n["commands_dropped"] += 1
            return CommandResult.NOT_CONNECTED, b""
        if self._latched:
            n["commands_latched"] += 1
            cmd, result = Command(0.0, False), CommandResult.LATCHED
        out = self._send(cmd, now)
        self._t_last_cmd = now
        if cmd.enable:
            self._t_last_enabled = now
        self._commanding = cmd.enable
        n["commands_sent"] += 1
        return result, out

    def rearm(self) -> str | None:
        """Clear the latch; None if done, else why not (not connected)."""
        if self._state is not LinkState.CONNECTED:
            return f"cannot re-arm: link {self._state.value} ({self._reason})"
        if self._latched:
            self._latched = False
            self._n["rearms"] += 1
        return None

    # --- receiving -----------------------------------------------------------------------------

    def receive(self, data: bytes, now: int) -> tuple[list[ReceivedSample], bytes]:
        """Bytes read at host time now: the samples to deliver and the bytes to send back."""
        self._n["bytes_rx"] += len(data)
        samples: list[ReceivedSample] = []
        out = b""
        for frame in self._decoder.feed(data):
            msg = frame.msg
            if isinstance(msg, Sample):
                rx, reply = self._on_sample(msg, frame.seq, now)
                out += reply
                if rx is not None:
                    samples.append(rx)
            elif isinstance(msg, Hello):
                out += self._on_hello(msg, frame.seq, now)
            elif isinstance(msg, Status):
                if self._window.check(frame.seq)[0] is SeqVerdict.NEW:
                    self._on_status(msg)
            elif self._mcu is not None and isinstance(msg, (Ack, McuState)):
                if self._state is not LinkState.CONNECTED or self._window.check(frame.seq)[0] is not SeqVerdict.NEW:
                    self._n["mcu_frames_dropped"] += 1
                elif isinstance(msg, Ack):
                    self._n["mcu_acks"] += 1
                    out += self._send_all(self._mcu.on_ack(msg), now)
                else:
                    rx = self._last_rx
                    if rx is not None and rx.sample.t_us == msg.t_us:
                        self._mcu_states.append((rx, msg))
                        self._n["mcu_states"] += 1
                    else:
                        self._n["mcu_states_unpaired"] += 1  # its SAMPLE was lost or dropped
            else:
                self._n["unexpected_frames"] += 1
        return samples, out

    def _on_status(self, s: Status) -> None:
        n = self._n
        n["mcu_status"] += 1
        self._mcu_status = s
        n["mcu_rx_crc_errors"] = s.rx_crc_errors
        n["mcu_rx_framing_errors"] = s.rx_framing_errors
        n["mcu_cmd_duplicates"] = s.cmd_duplicates
        n["mcu_cmd_reordered"] = s.cmd_reordered
        n["mcu_cmd_replayed"] = s.cmd_replayed
        n["mcu_cmd_clamped"] = s.cmd_clamped
        n["mcu_watchdog_trips"] = s.watchdog_trips

    def _on_hello(self, hello: Hello, seq: int, now: int) -> bytes:
        n = self._n
        restarted = self._boot_id is not None and hello.session_id != self._boot_id
        if restarted or self._boot_id is None:
            self._window.reset()  # a new boot numbers its frames from 0
        verdict, _ = self._window.check(seq)
        if verdict is not SeqVerdict.NEW:
            n["mcu_hellos_stale"] += 1
            return b""
        n["mcu_hellos"] += 1
        self._mcu_hello = hello
        if restarted:
            n["mcu_restarts"] += 1
            self._mapper.reset()
            self._last_t_us = None
            self._new_session = True
            self._trip(now)
        self._boot_id = hello.session_id
        cfg = self._cfg
        problems = []
        if hello.protocol_version != PROTOCOL_VERSION:
            problems.append(f"protocol version {hello.protocol_version}, the host speaks {PROTOCOL_VERSION}")
        if hello.sample_period_us != cfg.sample_period_us:
            problems.append(f"sample period {hello.sample_period_us} µs, sample_period_us is {cfg.sample_period_us}")
        if hello.voltage_limit > cfg.voltage_limit + 5e-4:
            problems.append(f"a voltage limit of {hello.voltage_limit} V, above the {cfg.voltage_limit} V asked for")
        if problems:
            if self._state is not LinkState.INCOMPATIBLE:
                self._set_state(LinkState.INCOMPATIBLE, "MCU refused: it reports " + " and ".join(problems)
                                + "; fix the firmware or the bridge parameters")
            return b""
        if self._state is not LinkState.CONNECTED:
            n["handshakes"] += 1
            if n["handshakes"] > 1:
                n["reconnects"] += 1
            self._connected_once = True
            self._new_session = True
            self._mapper.reset()
            self._t_last_sample = now
            self._auto_rearm()
            latch = "; latched at 0 V until rearm" if self._latched else ""
            self._set_state(LinkState.CONNECTED, f"MCU protocol v{hello.protocol_version}, "
                                                 f"{hello.sample_period_us} µs period, limit {hello.voltage_limit} V"
                                                 f"{latch}")
        else:
            self._auto_rearm()  # a restart while connected latched just now
            if not restarted:
                return b""
        return self._mcu_connected(now)

    def _mcu_connected(self, now: int) -> bytes:
        """A new MCU session: hand it the loop (disabled), the configuration, and the enable unless latched."""
        if self._mcu is None:
            return b""
        self._last_rx = None
        msgs = self._mcu.connected()
        if self._mcu.enabled and not self._latched:
            msgs.append(SetControl(ControlMode.MCU, True))
        return self._send_all(msgs, now)

    def _auto_rearm(self) -> None:
        if self._cfg.auto_rearm and self._latched:
            self._latched = False
            self._n["rearms"] += 1

    def _on_sample(self, s: Sample, seq: int, now: int) -> tuple[ReceivedSample | None, bytes]:
        n = self._n
        if self._state is not LinkState.CONNECTED:
            n["samples_ignored"] += 1
            return None, b""
        flags = int(s.flags)
        reply = b""
        if flags & _UNSYNCED and now - self._t_last_hello >= self._cfg.hello_interval * _NS:
            reply = self._hello(now)  # the MCU restarted and our HELLO was lost: its answer tells
        adc_max = self._cfg.adc_max
        if s.cart_adc > adc_max or s.swing_adc > adc_max:
            n["adc_out_of_range"] += 1
            return None, reply
        verdict, lost = self._window.check(seq)
        if verdict is not SeqVerdict.NEW:
            n[_SAMPLE_DROPS[verdict]] += 1
            return None, reply
        last_t = self._last_t_us
        if last_t is not None and not 0 < (s.t_us - last_t) % _CLOCK_MODULUS < _HALF_CLOCK:
            n["samples_replayed"] += 1  # a newer number but not a newer time: not the same MCU session
            return None, reply
        self._last_t_us = s.t_us
        if lost:
            n["sequence_gaps"] += 1
            n["frames_lost"] += lost
        mcu_ns, host_ns = self._mapper.update(s.t_us, now)
        delay = now - host_ns
        late = delay > self._cfg.late_threshold * _NS
        if late:
            n["late_samples"] += 1
        rising = flags & ~int(self._flags)
        if rising:
            if rising & _TRIPPED:  # late commands, not a lost link: the next COMMAND clears it at the MCU
                n["watchdog_trips"] += 1
            if rising & _LIMIT:
                n["limit_switch_events"] += 1
            if rising & _FAULT:
                n["fault_events"] += 1
        if flags & _RX_ERROR:
            n["mcu_rx_errors"] += 1
        if flags & _CMD_REJECTED:
            n["mcu_cmd_rejections"] += 1
        self._flags = s.flags
        self._last_sample = s
        self._t_last_sample = now
        n["samples"] += 1
        rx = ReceivedSample(s, seq, now, mcu_ns, host_ns, delay, late, lost, self._new_session)
        self._new_session = False
        self._last_rx = rx
        if self._mcu is not None and flags & int(StatusFlags.ENABLED):
            self._t_last_enabled = now  # the MCU's law drives the motor: a move is under way
        return rx, reply

    # --- timers --------------------------------------------------------------------------------

    def poll(self, now: int) -> bytes:
        """Run the timers at host time now; the bytes to send. May set close_reason."""
        cfg = self._cfg
        if not self._open or self._close_reason is not None:
            return b""
        state = self._state
        if state is LinkState.HANDSHAKE:
            if now - self._t_handshake > cfg.handshake_timeout * _NS:
                other = self._decoder.counters.version_errors
                hint = (f"; {other} frames of another protocol version arrived: the MCU firmware speaks "
                        f"another version than {PROTOCOL_VERSION}") if other else ""
                self._close_reason = f"no HELLO from the MCU within handshake_timeout={cfg.handshake_timeout} s{hint}"
                return b""
            if now - self._t_last_hello >= cfg.hello_interval * _NS:
                return self._hello(now)
        elif state is LinkState.CONNECTED:
            if now - self._t_last_sample > cfg.sample_timeout * _NS:
                # Judged at the moment the timeout fell due, not when this poll ran: a bridge thread
                # stalled past it (a loaded machine) must not let a move resume unlatched.
                self._trip(self._t_last_sample + round(cfg.sample_timeout * _NS))
                self._commanding = False
                self._start_handshake(now, f"no SAMPLE for sample_timeout={cfg.sample_timeout} s; handshake again")
                return self._hello(now)
            out = b""
            if self._commanding and now - self._t_last_cmd > cfg.command_timeout * _NS:
                out += self._send(Command(0.0, False), now)
                self._n["stale_zero_commands"] += 1
                self._commanding = False
            if self._mcu is not None:
                out += self._send_all(self._mcu.poll(now), now)
            beat = cfg.heartbeat_period if self._mcu is None else min(cfg.heartbeat_period, MCU_HEARTBEAT_PERIOD)
            if now - self._t_last_tx >= beat * _NS:
                out += self._send(Heartbeat(), now)
                self._n["heartbeats_sent"] += 1
            return out
        elif state is LinkState.INCOMPATIBLE and now - self._t_last_hello >= cfg.handshake_timeout * _NS:
            return self._hello(now)  # ask again now and then: the MCU may have been reflashed
        return b""

    # --- internals -----------------------------------------------------------------------------

    def _trip(self, now: int) -> None:
        """Latch, if a move was under way: an enabled COMMAND went out within sample_timeout + command_timeout."""
        cfg = self._cfg
        recent = self._t_last_enabled is not None and \
            now - self._t_last_enabled <= (cfg.sample_timeout + cfg.command_timeout) * _NS
        if recent and not self._latched:
            self._latched = True
            self._n["trips"] += 1

    def _start_handshake(self, now: int, reason: str) -> None:
        self._t_handshake = now
        self._set_state(LinkState.HANDSHAKE, reason)

    def _hello(self, now: int) -> bytes:
        self._n["hellos_sent"] += 1
        self._t_last_hello = now
        return self._send(Hello(PROTOCOL_VERSION, self._cfg.sample_period_us, self._session_id,
                                round(self._cfg.voltage_limit, 3)), now)

    def _send_all(self, msgs: list[Message], now: int) -> bytes:
        out = b""
        for m in msgs:
            seq = self._tx_seq
            out += self._send(m, now)
            if self._mcu is not None:
                self._mcu.sent(m, seq, now)
        return out

    def _send(self, msg: Message, now: int) -> bytes:
        data = encode(msg, self._tx_seq)
        self._tx_seq = next_seq(self._tx_seq)
        self._n["bytes_tx"] += len(data)
        self._t_last_tx = now
        return data

    def _set_state(self, state: LinkState, reason: str) -> None:
        changed = state is not self._state or reason != self._reason
        self._state, self._reason = state, reason
        if changed:
            self._on_state(state, reason)
