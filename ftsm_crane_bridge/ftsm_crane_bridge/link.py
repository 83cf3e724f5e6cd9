"""Host side of the serial link to the crane's MCU: handshake, commands, heartbeat, reconnect.

Pure Python, no ROS. The port is injected (`port_factory`, default pyserial's `serial_for_url`,
so a device path, a pty or `loop://` all work). One reader thread owns the port's life cycle,
as in pyserial's `serial.threaded`: it opens the port (with exponential back-off), reads,
decodes and hands SAMPLEs to `on_sample`, and runs the timers (docs/protocol.md sec. 6):

- on open: flush stale input, send one 0x00 (ends any partial frame the MCU holds), then HELLO
  every `hello_interval` until the MCU's HELLO arrives with the expected version and period;
  no answer within `handshake_timeout` closes the port and retries;
- connected: a COMMAND per `send_command` call (from any thread); when no voltage has come for
  `command_timeout`, one COMMAND(0 V, enable=0); a HEARTBEAT whenever nothing was sent for
  `heartbeat_period`; no SAMPLE for `sample_timeout` restarts the handshake.

I/O errors (unplugged adapter, pty closed) end the session and the port is reopened; errors
raised by the callbacks are counted and reported through `on_error`, and the link keeps
running. Commands never reach the wire as NaN, inf or beyond the voltage limits
(`sanitize_command`).

MCU time: each SAMPLE's `t_us` is unwrapped and mapped onto the host's monotonic clock by
`ClockMapper` (offset = the smallest receive-minus-MCU time seen in the last `clock_window`),
so a sample's host time is when it was taken, not when the bytes happened to be read. A SAMPLE
that arrives more than `late_threshold` after that is late. An MCU clock that does not move
forward means the MCU restarted: the time base and sequence tracking start again.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Final, Protocol

import serial

from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_bridge.protocol import (
    DEFAULT_BAUD,
    DEFAULT_SAMPLE_PERIOD_US,
    DELIMITER,
    MAX_VOLTAGE,
    MIN_VOLTAGE,
    PROTOCOL_VERSION,
    Command,
    FrameDecoder,
    Heartbeat,
    Hello,
    Message,
    Sample,
    SequenceTracker,
    StatusFlags,
    encode,
    next_seq,
)

__all__ = [
    "LinkConfig",
    "LinkState",
    "LinkCounters",
    "CommandResult",
    "ReceivedSample",
    "SerialPort",
    "PortFactory",
    "Backoff",
    "ClockMapper",
    "SerialLink",
    "open_serial",
    "sanitize_command",
]

_CLOCK_MODULUS: Final = 1 << 32  # MCU t_us is u32 microseconds
_HALF_CLOCK: Final = _CLOCK_MODULUS // 2
_NS: Final = 1_000_000_000
_TRIPPED: Final = int(StatusFlags.WATCHDOG_TRIPPED)
_LIMIT: Final = int(StatusFlags.LIMIT_SWITCH)
_FAULT: Final = int(StatusFlags.FAULT)
_RX_ERROR: Final = int(StatusFlags.RX_ERROR)


class SerialPort(Protocol):
    """What the link needs of a port: the subset of pyserial's `Serial` it calls."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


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
        for f in fields(self):
            if f.name in ("port", "baud", "sample_period_us", "voltage_min", "voltage_max"):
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


def _check_int(name: str, value: Any, lo: int, hi: int, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise BridgeError(f"{name} must be an integer in {lo}..{hi} {unit}, got {value!r}")


PortFactory = Callable[[LinkConfig], SerialPort]


def open_serial(config: LinkConfig) -> SerialPort:
    """The default port: pyserial, exclusive, with the link's read and write timeouts."""
    port: SerialPort = serial.serial_for_url(
        config.port, baudrate=config.baud, timeout=config.read_timeout,
        write_timeout=config.write_timeout, exclusive=True)
    return port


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
    """Everything the link counted since it was created (a snapshot)."""

    frames_ok: int = 0  # decoder: valid frames
    crc_errors: int = 0  # decoder: bad CRC
    framing_errors: int = 0  # decoder: bad COBS, length, type or version
    version_errors: int = 0  # decoder: of framing_errors, frames of another protocol version
    oversize: int = 0  # decoder: runs too long to be a frame
    bytes_discarded: int = 0  # decoder: bytes of dropped runs
    bytes_rx: int = 0
    bytes_tx: int = 0
    samples: int = 0  # SAMPLEs delivered to on_sample
    samples_ignored: int = 0  # SAMPLEs received while not connected
    late_samples: int = 0
    sequence_gaps: int = 0  # times one or more MCU frames were missing
    frames_lost: int = 0  # MCU frames missing in all those gaps
    out_of_order: int = 0  # MCU sequence number repeated or backwards without a restart
    unexpected_frames: int = 0  # valid frames the host does not expect (COMMAND, HEARTBEAT)
    mcu_hellos: int = 0
    mcu_restarts: int = 0  # MCU clock went backwards: the MCU rebooted
    hellos_sent: int = 0
    heartbeats_sent: int = 0
    commands_received: int = 0  # send_command calls
    commands_sent: int = 0  # COMMAND frames written for them
    commands_clamped: int = 0
    commands_nonfinite: int = 0
    commands_dropped: int = 0  # not connected
    commands_failed: int = 0  # write timeout or port error
    stale_zero_commands: int = 0  # COMMAND(0 V, enable=0) after command_timeout without a voltage
    write_timeouts: int = 0
    handshakes: int = 0  # times the MCU was accepted
    reconnects: int = 0  # handshakes after the first: the link recovered
    link_losses: int = 0  # connected sessions that ended (port error, handshake lost)
    open_failures: int = 0
    io_errors: int = 0
    handler_errors: int = 0  # exceptions raised by on_sample / on_state
    watchdog_trips: int = 0  # samples where WATCHDOG_TRIPPED rose
    limit_switch_events: int = 0  # samples where LIMIT_SWITCH rose
    fault_events: int = 0  # samples where FAULT rose
    mcu_rx_errors: int = 0  # samples flagged RX_ERROR: the MCU dropped host frames


_DECODER_FIELDS: Final = ("frames_ok", "crc_errors", "framing_errors", "version_errors", "oversize",
                          "bytes_discarded")
_OWN_FIELDS: Final = tuple(f.name for f in fields(LinkCounters) if f.name not in _DECODER_FIELDS)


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


class _SessionEnd(Exception):
    """Ends the current port session; the message says why."""


def _noop(*_: Any) -> None:
    pass


class SerialLink:
    """The host end of the protocol over an injected port; see the module docstring."""

    def __init__(
        self,
        config: LinkConfig,
        *,
        port_factory: PortFactory = open_serial,
        on_sample: Callable[[ReceivedSample], None] = _noop,
        on_state: Callable[[LinkState, str], None] = _noop,
        on_error: Callable[[str], None] = _noop,
    ) -> None:
        self._cfg = config
        self._factory = port_factory
        self._on_sample = on_sample
        self._on_state = on_state
        self._on_error = on_error
        self._wlock = threading.Lock()  # port, tx sequence, state, command timing
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: SerialPort | None = None
        self._state = LinkState.STOPPED
        self._reason = "not started"
        self._decoder = FrameDecoder()
        self._rx_seq = SequenceTracker()
        self._mapper = ClockMapper(round(config.clock_window * _NS))
        self._n = dict.fromkeys(_OWN_FIELDS, 0)
        self._tx_seq = 0
        self._port_error: str | None = None  # set by a failed write, ends the session
        self._reopen: str | None = None  # set by reconfigure(), ends the session
        self._t_last_tx = 0
        self._t_last_hello = 0
        self._t_handshake = 0
        self._t_last_sample = 0
        self._t_last_cmd = 0
        self._commanding = False  # a voltage with enable=1 went out and has not timed out
        self._new_session = True
        self._mcu_hello: Hello | None = None
        self._flags = StatusFlags.NONE
        self._last_sample: Sample | None = None

    # --- public API --------------------------------------------------------------------------

    @property
    def config(self) -> LinkConfig:
        return self._cfg

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def reason(self) -> str:
        """Why the link is in its state (for diagnostics)."""
        return self._reason

    @property
    def mcu_hello(self) -> Hello | None:
        """The MCU's last HELLO."""
        return self._mcu_hello

    @property
    def flags(self) -> StatusFlags:
        """Status flags of the last SAMPLE."""
        return self._flags

    @property
    def last_sample(self) -> Sample | None:
        return self._last_sample

    @property
    def commanding(self) -> bool:
        """A voltage is being forwarded (the last one is younger than command_timeout)."""
        return self._commanding

    @property
    def counters(self) -> LinkCounters:
        d = self._decoder.counters
        return LinkCounters(**{name: getattr(d, name) for name in _DECODER_FIELDS}, **self._n)

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("the link is already started")
        self._stop.clear()
        with self._wlock:  # not reported: the first open attempt follows at once
            self._state, self._reason = LinkState.DISCONNECTED, f"opening {self._cfg.port}"

        self._thread = threading.Thread(target=self._run, name="serial_link", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Send 0 V (enable=0) if connected, end the reader thread and close the port."""
        with self._wlock:
            if self._state is LinkState.CONNECTED:
                self._write(Command(0.0, False))
            self._commanding = False
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close_port()
        self._set_state(LinkState.STOPPED, "stopped")

    def reconfigure(self, config: LinkConfig) -> None:
        """New settings; a new port or baud rate reopens the port."""
        old, self._cfg = self._cfg, config
        if (old.port, old.baud) != (config.port, config.baud):
            self._reopen = f"port settings changed to {config.port} at {config.baud} baud"

    def send_command(self, voltage: float) -> CommandResult:
        """Forward a voltage [V] as a COMMAND: NaN/inf become 0 V with enable=0, the rest is clamped."""
        cfg = self._cfg
        cmd, result = sanitize_command(voltage, cfg.voltage_min, cfg.voltage_max)
        n = self._n
        n["commands_received"] += 1
        if result is CommandResult.NONFINITE:
            n["commands_nonfinite"] += 1
        elif result is CommandResult.CLAMPED:
            n["commands_clamped"] += 1
        with self._wlock:
            if self._state is not LinkState.CONNECTED:
                n["commands_dropped"] += 1
                return CommandResult.NOT_CONNECTED
            if not self._write(cmd):
                n["commands_failed"] += 1
                return CommandResult.FAILED
            self._t_last_cmd = time.monotonic_ns()
            self._commanding = cmd.enable
        n["commands_sent"] += 1
        return result

    # --- the reader thread -------------------------------------------------------------------

    def _run(self) -> None:
        backoff = Backoff(self._cfg.reconnect_min, self._cfg.reconnect_max)
        while not self._stop.is_set():
            cfg = self._cfg
            try:
                port = self._factory(cfg)
            except (serial.SerialException, OSError, ValueError) as exc:
                self._n["open_failures"] += 1
                delay = backoff.next()
                self._set_state(LinkState.DISCONNECTED, f"cannot open {cfg.port}: {exc}; retry in {delay:.3g} s")
                self._stop.wait(delay)
                continue
            connected, why = self._session(port)
            self._close_port()
            if self._stop.is_set():
                break
            if connected:
                self._n["link_losses"] += 1
                backoff.reset()
            delay = backoff.next()
            self._set_state(LinkState.DISCONNECTED, f"{why}; reopening {self._cfg.port} in {delay:.3g} s")
            self._stop.wait(delay)

    def _session(self, port: SerialPort) -> tuple[bool, str]:
        """Run one open port until it fails; returns (was connected, why it ended)."""
        now = time.monotonic_ns()
        with self._wlock:
            self._port = port
            self._port_error = None
            self._reopen = None
            self._tx_seq = 0
            self._t_last_tx = now
            self._commanding = False
        self._decoder.feed(DELIMITER)  # a partial frame of the previous session is not continued
        self._rx_seq.reset()
        connected = False
        try:
            port.reset_input_buffer()  # bytes queued while nobody listened are stale
            self._start_handshake(now, f"port {self._cfg.port} open, waiting for the MCU's HELLO")
            with self._wlock:
                self._write_raw(DELIMITER)
                self._send_hello(now)
            while not self._stop.is_set():
                try:
                    data = port.read(port.in_waiting or 1)
                    if data and port.in_waiting:
                        data += port.read(port.in_waiting)
                except (serial.SerialException, OSError) as exc:
                    raise _SessionEnd(self._io_error(exc)) from None
                if data:
                    self._n["bytes_rx"] += len(data)
                    self._handle(data, time.monotonic_ns())
                connected |= self._state is LinkState.CONNECTED
                self._housekeeping(time.monotonic_ns())
        except _SessionEnd as end:
            connected |= self._state is LinkState.CONNECTED
            return connected, str(end)
        except (serial.SerialException, OSError) as exc:  # in_waiting / reset_input_buffer
            return connected or self._state is LinkState.CONNECTED, self._io_error(exc)
        return connected, "stopped"

    def _io_error(self, exc: BaseException) -> str:
        with self._wlock:
            self._n["io_errors"] += 1
        return f"port lost: {exc}"

    def _close_port(self) -> None:
        with self._wlock:
            port, self._port = self._port, None
            self._commanding = False
            if self._state in (LinkState.HANDSHAKE, LinkState.CONNECTED, LinkState.INCOMPATIBLE):
                self._state = LinkState.DISCONNECTED  # commands stop now; _set_state reports why
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _start_handshake(self, now: int, reason: str) -> None:
        self._t_handshake = now
        self._set_state(LinkState.HANDSHAKE, reason)

    def _housekeeping(self, now: int) -> None:
        cfg = self._cfg
        if self._port_error is not None:
            raise _SessionEnd(self._port_error)
        if self._reopen is not None:
            raise _SessionEnd(self._reopen)
        state = self._state
        if state is LinkState.HANDSHAKE:
            if now - self._t_handshake > cfg.handshake_timeout * _NS:
                other = self._decoder.counters.version_errors
                hint = (f"; {other} frames of another protocol version arrived: the MCU firmware speaks "
                        f"another version than {PROTOCOL_VERSION}") if other else ""
                raise _SessionEnd(f"no HELLO from the MCU within handshake_timeout={cfg.handshake_timeout} s{hint}")
            if now - self._t_last_hello >= cfg.hello_interval * _NS:
                with self._wlock:
                    self._send_hello(now)
        elif state is LinkState.CONNECTED:
            if now - self._t_last_sample > cfg.sample_timeout * _NS:
                self._start_handshake(now, f"no SAMPLE for sample_timeout={cfg.sample_timeout} s; handshake again")
                with self._wlock:
                    self._send_hello(now)
                return
            with self._wlock:
                if self._commanding and now - self._t_last_cmd > cfg.command_timeout * _NS:
                    if self._write(Command(0.0, False)):
                        self._n["stale_zero_commands"] += 1
                    self._commanding = False
                if now - self._t_last_tx >= cfg.heartbeat_period * _NS and self._write(Heartbeat()):
                    self._n["heartbeats_sent"] += 1
        elif state is LinkState.INCOMPATIBLE and now - self._t_last_hello >= cfg.handshake_timeout * _NS:
            with self._wlock:
                self._send_hello(now)  # ask again now and then: the MCU may have been reflashed

    # --- receiving ---------------------------------------------------------------------------

    def _handle(self, data: bytes, rx_ns: int) -> None:
        for frame in self._decoder.feed(data):
            msg = frame.msg
            if isinstance(msg, Sample):
                self._handle_sample(msg, frame.seq, rx_ns)
            elif isinstance(msg, Hello):
                self._rx_seq.reset()  # a HELLO may follow an MCU restart: numbering starts again
                self._rx_seq.update(frame.seq)
                self._handle_hello(msg)
            else:
                self._track_seq(frame.seq)
                self._n["unexpected_frames"] += 1

    def _track_seq(self, seq: int) -> int:
        before = self._rx_seq.out_of_order
        lost = self._rx_seq.update(seq)
        if lost:
            self._n["sequence_gaps"] += 1
            self._n["frames_lost"] += lost
        self._n["out_of_order"] += self._rx_seq.out_of_order - before
        return lost

    def _handle_hello(self, hello: Hello) -> None:
        self._n["mcu_hellos"] += 1
        self._mcu_hello = hello
        cfg = self._cfg
        problems = []
        if hello.protocol_version != PROTOCOL_VERSION:
            problems.append(f"protocol version {hello.protocol_version}, the host speaks {PROTOCOL_VERSION}")
        if hello.sample_period_us != cfg.sample_period_us:
            problems.append(f"sample period {hello.sample_period_us} µs, sample_period_us is {cfg.sample_period_us}")
        if problems:
            if self._state is not LinkState.INCOMPATIBLE:
                self._set_state(LinkState.INCOMPATIBLE, "MCU refused: it reports " + " and ".join(problems)
                                + "; fix the firmware or the bridge parameters")
            return
        if self._state is not LinkState.CONNECTED:
            self._n["handshakes"] += 1
            if self._n["handshakes"] > 1:
                self._n["reconnects"] += 1
            self._new_session = True
            self._mapper.reset()
            self._t_last_sample = time.monotonic_ns()
            self._set_state(LinkState.CONNECTED, f"MCU protocol v{hello.protocol_version}, "
                                                 f"{hello.sample_period_us} µs period")

    def _handle_sample(self, s: Sample, seq: int, rx_ns: int) -> None:
        if self._state is not LinkState.CONNECTED:
            self._track_seq(seq)
            self._n["samples_ignored"] += 1
            return
        if self._mapper.steps_back(s.t_us):
            self._n["mcu_restarts"] += 1
            self._rx_seq.reset()
            self._mapper.reset()
            self._new_session = True
        lost = self._track_seq(seq)
        mcu_ns, host_ns = self._mapper.update(s.t_us, rx_ns)
        delay = rx_ns - host_ns
        late = delay > self._cfg.late_threshold * _NS
        n = self._n
        if late:
            n["late_samples"] += 1
        flags = int(s.flags)  # plain ints: IntFlag arithmetic is slow on this hot path
        rising = flags & ~int(self._flags)
        if rising:
            if rising & _TRIPPED:
                n["watchdog_trips"] += 1
            if rising & _LIMIT:
                n["limit_switch_events"] += 1
            if rising & _FAULT:
                n["fault_events"] += 1
        if flags & _RX_ERROR:
            n["mcu_rx_errors"] += 1
        self._flags = s.flags
        self._last_sample = s
        self._t_last_sample = time.monotonic_ns()
        n["samples"] += 1
        rx = ReceivedSample(s, seq, rx_ns, mcu_ns, host_ns, delay, late, lost, self._new_session)
        self._new_session = False
        try:
            self._on_sample(rx)
        except Exception as exc:  # the listener's bug must not take the link down
            n["handler_errors"] += 1
            self._report(f"on_sample raised {type(exc).__name__}: {exc}")

    # --- sending (caller holds _wlock) -------------------------------------------------------

    def _send_hello(self, now: int) -> None:
        if self._write(Hello(PROTOCOL_VERSION, self._cfg.sample_period_us)):
            self._n["hellos_sent"] += 1
        self._t_last_hello = now

    def _write(self, msg: Message) -> bool:
        if self._port is None:
            return False
        if self._write_raw(encode(msg, self._tx_seq)):
            self._tx_seq = next_seq(self._tx_seq)
            return True
        return False

    def _write_raw(self, data: bytes) -> bool:
        port = self._port
        if port is None:
            return False
        try:
            port.write(data)
        except serial.SerialTimeoutException:
            self._n["write_timeouts"] += 1
            return False
        except (serial.SerialException, OSError) as exc:
            self._n["io_errors"] += 1
            self._port_error = f"port lost: {exc}"
            return False
        self._n["bytes_tx"] += len(data)
        self._t_last_tx = time.monotonic_ns()
        return True

    # --- state -------------------------------------------------------------------------------

    def _set_state(self, state: LinkState, reason: str) -> None:
        with self._wlock:
            changed = state is not self._state or reason != self._reason
            self._state, self._reason = state, reason
        if changed:
            try:
                self._on_state(state, reason)
            except Exception as exc:
                self._n["handler_errors"] += 1
                self._report(f"on_state raised {type(exc).__name__}: {exc}")

    def _report(self, text: str) -> None:
        try:
            self._on_error(text)
        except Exception:  # nowhere left to report; the counter has it
            pass
