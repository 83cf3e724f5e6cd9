"""The serial port and reader thread around `session.SerialSession` (pyserial `serial.threaded` style).

Everything the link decides (handshake, heartbeat, stale 0 V, sequence and restart checks,
the latch after a link loss, back-off, clock mapping) is in the sans-I/O session and tested
on a fake clock. This module only owns the port (`port_factory`, default pyserial's
`serial_for_url`, so a device path, a pty or `loop://` all work), the monotonic clock and
one reader thread, and separates I/O errors (end the port session) from callback errors
(counted, reported through `on_error`; the link keeps running).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import serial

from ftsm_crane_bridge.core.mcu_control import McuSupervisor
from ftsm_crane_bridge.core.protocol import Hello, McuState, Message, Sample, Status, StatusFlags
from ftsm_crane_bridge.core.session import (
    Backoff,
    ClockMapper,
    CommandResult,
    LinkConfig,
    LinkCounters,
    LinkState,
    ReceivedSample,
    SerialSession,
    sanitize_command,
)

__all__ = ["LinkConfig", "LinkState", "LinkCounters", "CommandResult", "ReceivedSample", "SerialPort",
           "PortFactory", "Backoff", "ClockMapper", "SerialLink", "open_serial", "sanitize_command"]


class SerialPort(Protocol):
    """What the link needs of a port: the subset of pyserial's `Serial` it calls."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


PortFactory = Callable[[LinkConfig], SerialPort]


def open_serial(config: LinkConfig) -> SerialPort:
    """The default port: pyserial, exclusive, with the link's read and write timeouts."""
    port: SerialPort = serial.serial_for_url(
        config.port, baudrate=config.baud, timeout=config.read_timeout,
        write_timeout=config.write_timeout, exclusive=True)
    return port


def _noop(*_: Any) -> None:
    pass


def _session_id() -> int:
    return int.from_bytes(os.urandom(4), "little")


class SerialLink:
    """A SerialSession on a real port, driven by one reader thread; commands from any thread."""

    def __init__(self, config: LinkConfig, *, port_factory: PortFactory = open_serial,
                 on_sample: Callable[[ReceivedSample], None] = _noop,
                 on_state: Callable[[LinkState, str], None] = _noop,
                 on_error: Callable[[str], None] = _noop, mcu: McuSupervisor | None = None,
                 on_mcu_state: Callable[[ReceivedSample, McuState], None] = _noop) -> None:
        self._factory = port_factory
        self._on_mcu_state = on_mcu_state
        self._on_sample = on_sample
        self._on_state = on_state
        self._on_error = on_error
        self._lock = threading.Lock()  # the session and the port
        self._events: list[tuple[LinkState, str]] = []  # state changes, reported outside the lock
        # Reader and command threads both report; one at a time, so on_state sees the changes in order.
        self._report_lock = threading.RLock()
        self._session = SerialSession(config, session_ids=_session_id,
                                      on_state=lambda s, r: self._events.append((s, r)), mcu=mcu)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: SerialPort | None = None
        self._stopped = True
        self._port_error: str | None = None  # a failed write, ends the port session in the reader

    # --- what the node reads ------------------------------------------------------------------

    config = property(lambda self: self._session.config)
    reason = property(lambda self: self._session.reason if not self._stopped else "stopped")
    commanding = property(lambda self: self._session.commanding)
    latched = property(lambda self: self._session.latched)

    @property
    def state(self) -> LinkState:
        return LinkState.STOPPED if self._stopped else self._session.state

    @property
    def mcu_supervisor(self) -> McuSupervisor | None:
        return self._session.mcu

    @property
    def mcu_hello(self) -> Hello | None:
        return self._session.mcu_hello

    @property
    def mcu_status(self) -> Status | None:
        return self._session.mcu_status

    @property
    def flags(self) -> StatusFlags:
        return self._session.flags

    @property
    def last_sample(self) -> Sample | None:
        return self._session.last_sample

    @property
    def counters(self) -> LinkCounters:
        with self._lock:
            return self._session.counters

    # --- control --------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("the link is already started")
        self._stop.clear()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="serial_link", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Send 0 V (enable=0) if connected, end the reader thread and close the port."""
        with self._lock:
            self._write(self._session.stopping())
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close("stopped", lost=False)
        self._stopped = True
        self._report()
        self._call(self._on_state, LinkState.STOPPED, "stopped")

    def reconfigure(self, config: LinkConfig) -> None:
        with self._lock:
            self._session.reconfigure(config)

    def send_command(self, voltage: float) -> CommandResult:
        """Forward a voltage [V] (see SerialSession.command)."""
        with self._lock:
            result, data = self._session.command(voltage, time.monotonic_ns())
            if data and not self._write(data):
                self._session.count("commands_failed")
                result = CommandResult.FAILED
        self._report()
        return result

    def zero(self) -> None:
        """COMMAND(0 V, enable=0) now, if connected (the bridge deactivates)."""
        with self._lock:
            self._write(self._session.stopping())

    def send_mcu(self, make: Callable[[McuSupervisor], list[Message]]) -> str | None:
        """control_on mcu: send what make(supervisor) returns (under the lock); None if sent, else why not."""
        with self._lock:
            sup = self._session.mcu
            if sup is None:
                return "control_on is host"
            why, data = self._session.mcu_send(make(sup), time.monotonic_ns())
            if data and not self._write(data):
                why = why or "write failed"
        return why

    def rearm(self) -> str | None:
        """Clear the latch after a link loss; None if done, else why not."""
        with self._lock:
            why = self._session.rearm()
        return why

    # --- the reader thread ------------------------------------------------------------------------

    def _run(self) -> None:
        s = self._session
        while not self._stop.is_set():
            if self._port is None:
                delay = s.open_delay(time.monotonic_ns())
                if delay:
                    self._stop.wait(delay * 1e-9)
                    continue
                try:
                    port = self._factory(s.config)
                    port.reset_input_buffer()  # bytes queued while nobody listened are stale
                except (serial.SerialException, OSError, ValueError) as exc:
                    with self._lock:
                        s.open_failed(time.monotonic_ns(), str(exc))
                    self._report()
                    continue
                with self._lock:
                    self._port = port
                    self._port_error = None
                    self._write(s.opened(time.monotonic_ns()))
                self._report()
                continue
            port = self._port
            try:
                data = port.read(port.in_waiting or 1)
                if data and port.in_waiting:
                    data += port.read(port.in_waiting)
            except (serial.SerialException, OSError) as exc:
                self._lost(f"port lost: {exc}")
                continue
            if self._port_error is not None:
                lost, self._port_error = self._port_error, None
                self._close(lost)
                continue
            with self._lock:
                now = time.monotonic_ns()
                samples, reply = s.receive(data, now) if data else ([], b"")
                self._write(reply + s.poll(now))
                why = s.close_reason
                states = s.take_mcu_states()
            self._report()
            for rx in samples:
                self._call(self._on_sample, rx)
            for rx, st in states:
                self._call(self._on_mcu_state, rx, st)
            if why is not None:
                self._close(why)

    def _lost(self, why: str) -> None:
        with self._lock:
            self._session.count("io_errors")
        self._close(why)

    def _close(self, why: str, *, lost: bool = True) -> None:
        with self._lock:
            port, self._port = self._port, None
            if port is not None:
                self._session.closed(time.monotonic_ns(), why, lost=lost)
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
        self._report()

    def _write(self, data: bytes) -> bool:
        """Write under the lock; a timeout drops the bytes, another error ends the port session."""
        port = self._port
        if not data or port is None:
            return bool(data) and port is not None
        try:
            port.write(data)
        except serial.SerialTimeoutException:
            self._session.count("write_timeouts")
            return False
        except (serial.SerialException, OSError) as exc:
            self._session.count("io_errors")
            self._port_error = f"port lost: {exc}"
            return False
        return True

    def _report(self) -> None:
        if not self._events:
            return  # the common case, no lock taken
        with self._report_lock:
            while self._events:
                state, reason = self._events.pop(0)
                self._call(self._on_state, state, reason)

    def _call(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # the listener's bug must not take the link down
            with self._lock:
                self._session.count("handler_errors")
            try:
                self._on_error(f"{getattr(fn, '__name__', 'callback')} raised {type(exc).__name__}: {exc}")
            except Exception:  # nowhere left to report; the counter has it
                pass
