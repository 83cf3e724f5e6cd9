"""The host side of the serial link, without ROS: over a real pseudo-terminal and pyserial's loop://.

The test plays the MCU on the pty's master end frame by frame, so every byte the link sends
is checked and every byte it receives is chosen.
"""

from __future__ import annotations

import math
import os
import queue
import select
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from ftsm_crane_bridge.core.protocol import (
    DELIMITER,
    PROTOCOL_VERSION,
    Command,
    Decoded,
    FrameDecoder,
    Heartbeat,
    Hello,
    Message,
    Sample,
    StatusFlags,
    cobs_decode,
    cobs_encode,
    encode,
)
from ftsm_crane_bridge.nodes.link import (
    Backoff,
    ClockMapper,
    CommandResult,
    LinkConfig,
    LinkState,
    ReceivedSample,
    SerialLink,
    open_serial,
    sanitize_command,
)

pytestmark = pytest.mark.timeout(60)

# Fast timers so each test takes a fraction of a second; the ratios between them are the real ones.
FAST = dict(hello_interval=0.02, handshake_timeout=0.4, command_timeout=0.03, heartbeat_period=0.05,
            sample_timeout=0.3, reconnect_min=0.01, reconnect_max=0.04, read_timeout=0.002)
WAIT = 5.0  # [s] generous deadline for anything that should happen within milliseconds


class FakeMcu:
    """The master end of a pty, reachable by the link through a symlink that survives reopening."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.decoder = FrameDecoder()
        self.raw = bytearray()  # every byte received, for checks on the raw stream
        self.seq = 0
        self.boot_id = 0xB007  # the MCU's HELLO carries it; a new one means the MCU rebooted
        self.master = self.slave = -1
        self._backlog: list[Decoded] = []
        self.open()

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.link.with_name(self.link.name + ".tmp")
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link)

    def close(self) -> None:
        self.link.unlink(missing_ok=True)
        os.close(self.master)
        os.close(self.slave)
        self.master = self.slave = -1

    def send(self, msg: Message, seq: int | None = None) -> None:
        self.write(encode(msg, self.seq if seq is None else seq))
        self.seq = (self.seq if seq is None else seq) + 1

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def _pump(self, timeout: float) -> None:
        ready, _, _ = select.select([self.master], [], [], timeout)
        if ready:
            data = os.read(self.master, 4096)
            self.raw += data
            self._backlog += self.decoder.feed(data)

    def frames(self, timeout: float = 0.2) -> list[Decoded]:
        """Every frame not yet taken, and those that arrive within timeout."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            self._pump(left)
        out, self._backlog = self._backlog, []
        return out

    def next_frame(self, kind: type, timeout: float = WAIT) -> Decoded:
        """The next frame of that message type (others before it are skipped)."""
        end = time.monotonic() + timeout
        while True:
            while self._backlog:
                f = self._backlog.pop(0)
                if isinstance(f.msg, kind):
                    return f
            if time.monotonic() > end:
                raise AssertionError(f"no {kind.__name__} frame from the link within {timeout} s")
            self._pump(0.05)

    def handshake(self, period_us: int = 1000) -> None:
        """Answer the host's HELLO as the firmware does: its boot id, the limit asked for (at most 10 V)."""
        asked = self.next_frame(Hello).msg
        assert isinstance(asked, Hello)
        self.send(Hello(PROTOCOL_VERSION, period_us, self.boot_id, min(asked.voltage_limit, 10.0)))


class Events:
    """What the link reported through its callbacks."""

    def __init__(self) -> None:
        self.samples: queue.Queue[ReceivedSample] = queue.Queue()
        self.states: list[tuple[LinkState, str]] = []
        self.errors: list[str] = []

    def wait_state(self, link: SerialLink, state: LinkState, timeout: float = WAIT) -> None:
        end = time.monotonic() + timeout
        while link.state is not state:
            if time.monotonic() > end:
                raise AssertionError(f"link is {link.state.value} ({link.reason}), not {state.value}; "
                                     f"states seen: {self.states}")
            time.sleep(0.002)

    def sample(self, timeout: float = WAIT) -> ReceivedSample:
        return self.samples.get(timeout=timeout)


def wait_until(cond: Callable[[], bool], what: str, timeout: float = WAIT) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.002)


@pytest.fixture
def mcu(tmp_path: Path) -> Iterator[FakeMcu]:
    m = FakeMcu(tmp_path / "mcu")
    yield m
    if m.master >= 0:
        m.close()


@pytest.fixture
def make_link(mcu: FakeMcu) -> Iterator[Callable[..., tuple[SerialLink, Events]]]:
    links: list[SerialLink] = []

    def make(on_sample: Callable[[ReceivedSample], None] | None = None, **overrides: Any) -> tuple[SerialLink, Events]:
        ev = Events()
        cfg = LinkConfig(port=str(mcu.link), **{**FAST, **overrides})
        link = SerialLink(cfg, on_sample=on_sample or ev.samples.put,
                          on_state=lambda s, r: ev.states.append((s, r)), on_error=ev.errors.append)
        links.append(link)
        link.start()
        return link, ev

    yield make
    for link in links:
        link.stop()


def connected(make_link: Callable[..., tuple[SerialLink, Events]], mcu: FakeMcu,
              **overrides: Any) -> tuple[SerialLink, Events]:
    link, ev = make_link(**overrides)
    mcu.handshake()
    ev.wait_state(link, LinkState.CONNECTED)
    return link, ev


# --- handshake and samples -------------------------------------------------------------------


def test_open_sends_a_delimiter_then_repeats_hello_until_answered(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = make_link()
    first = mcu.next_frame(Hello)
    assert mcu.raw.startswith(DELIMITER), "the first byte on a fresh port ends any partial frame at the MCU"
    assert isinstance(first.msg, Hello) and first.seq == 0
    assert (first.msg.protocol_version, first.msg.sample_period_us, first.msg.voltage_limit) == (
        PROTOCOL_VERSION, 1000, 10.0)
    assert first.msg.session_id != 0, "a session id the MCU tells replayed HELLOs apart by"
    again = mcu.next_frame(Hello)  # not answered: asked again
    assert again.seq == 1
    assert link.state is LinkState.HANDSHAKE
    assert link.send_command(1.0) is CommandResult.NOT_CONNECTED, "no commands before the MCU answered"
    mcu.send(Hello(PROTOCOL_VERSION, 1000))
    ev.wait_state(link, LinkState.CONNECTED)
    assert not [f for f in mcu.frames(0.1) if isinstance(f.msg, Command)]
    c = link.counters
    assert c.handshakes == 1 and c.reconnects == 0 and c.commands_dropped == 1 and c.hellos_sent >= 2


def test_samples_arrive_with_their_fields_and_mcu_time(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = connected(make_link, mcu)
    sent = [Sample(t_us=10_000 + 1000 * k, cart_adc=200 + k, swing_adc=2048 - k, applied_voltage=0.001 * k,
                   flags=StatusFlags.ENABLED) for k in range(5)]
    for s in sent:
        mcu.send(s)
    got = [ev.sample() for _ in sent]
    assert [g.sample for g in got] == sent
    assert [g.seq for g in got] == [1, 2, 3, 4, 5]  # the HELLO was frame 0
    assert [g.mcu_ns for g in got] == [k * 1_000_000 for k in range(5)], "MCU time since the session's first sample"
    assert [g.new_session for g in got] == [True, False, False, False, False]
    assert all(g.host_ns <= g.rx_ns and g.delay_ns == g.rx_ns - g.host_ns for g in got)
    assert all(b.host_ns - a.host_ns <= 1_000_000 for a, b in zip(got, got[1:], strict=False)), \
        "mapped times never spread further apart than the MCU times"
    c = link.counters
    assert (c.samples, c.sequence_gaps, c.crc_errors, c.framing_errors) == (5, 0, 0, 0)
    assert link.flags == StatusFlags.ENABLED and link.last_sample == sent[-1]


def test_gaps_corruption_and_garbage_are_counted_and_never_delivered(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = connected(make_link, mcu)
    mcu.send(Sample(0, 1, 1, 0.0), seq=1)
    mcu.send(Sample(1000, 2, 2, 0.0), seq=2)
    mcu.send(Sample(4000, 5, 5, 0.0), seq=5)  # frames 3 and 4 lost
    raw = bytearray(cobs_decode(encode(Sample(5000, 6, 6, 0.0), 6)[1:-1]))
    raw[6] ^= 0x10  # a bit flip in the payload, framing intact: only the CRC can tell
    bad = DELIMITER + cobs_encode(bytes(raw)) + DELIMITER
    mcu.write(bad)
    mcu.write(b"\x01\x02\x03\x00")  # not COBS of a frame: framing
    mcu.send(Sample(6000, 7, 7, 0.0), seq=7)
    got = [ev.sample().sample.cart_adc for _ in range(4)]
    assert got == [1, 2, 5, 7]
    c = link.counters
    assert (c.sequence_gaps, c.frames_lost) == (2, 3), "3 and 4 were lost, then 6 (corrupted)"
    assert c.crc_errors == 1 and c.framing_errors == 1 and c.bytes_discarded == len(bad) - 2 + 3
    with pytest.raises(queue.Empty):
        ev.samples.get(timeout=0.05)


def test_a_sample_read_long_after_it_was_taken_is_late(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = connected(make_link, mcu, late_threshold=0.005)
    mcu.send(Sample(0, 1, 1, 0.0))
    assert not ev.sample().late
    time.sleep(0.05)  # the next sample is 1 ms newer but reaches the host 50 ms later
    mcu.send(Sample(1000, 2, 2, 0.0))
    s = ev.sample()
    assert s.late and s.delay_ns >= 45_000_000
    assert link.counters.late_samples == 1


def test_mcu_restart_restarts_time_and_sequence_tracking(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = connected(make_link, mcu)
    for k in range(3):
        mcu.send(Sample(50_000 + 1000 * k, k, k, 0.0))
    [ev.sample() for _ in range(3)]
    assert link.send_command(0.5) is CommandResult.SENT  # a move under way
    assert mcu.next_frame(Command).msg == Command(0.5, True)
    mcu.send(Sample(0, 9, 9, 0.0), seq=0)  # rebooted MCU: clock and numbering from 0, before its HELLO
    mcu.send(Hello(PROTOCOL_VERSION, 1000, mcu.boot_id + 1), seq=1)  # a new boot id
    mcu.send(Sample(1000, 10, 10, 0.0), seq=2)
    mcu.send(Sample(2000, 11, 11, 0.0), seq=3)
    a, b = ev.sample(), ev.sample()
    assert a.sample.cart_adc == 10, "the sample before the HELLO was not newer: dropped, not taken as a restart"
    assert a.new_session and a.mcu_ns == 0 and not b.new_session and b.mcu_ns == 1_000_000
    assert a.host_ns <= a.rx_ns and b.host_ns <= b.rx_ns, "a new time base, mapped from the new samples alone"
    c = link.counters
    dropped = c.samples_duplicate + c.samples_reordered + c.samples_replayed
    assert (c.mcu_restarts, dropped, c.sequence_gaps) == (1, 1, 0)
    assert link.state is LinkState.CONNECTED and c.handshakes == 1
    assert link.latched and link.send_command(2.0) is CommandResult.LATCHED, "a restart latches the link"
    assert mcu.next_frame(Command).msg == Command(0.0, False)
    assert link.rearm() is None and link.send_command(2.0) is CommandResult.SENT
    assert mcu.next_frame(Command).msg == Command(2.0, True)


def test_mcu_with_another_period_is_refused(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = make_link()
    mcu.handshake(period_us=500)
    ev.wait_state(link, LinkState.INCOMPATIBLE)
    assert "500" in link.reason and "sample_period_us" in link.reason
    assert link.send_command(1.0) is CommandResult.NOT_CONNECTED
    mcu.send(Sample(0, 1, 1, 0.0))
    wait_until(lambda: link.counters.samples_ignored == 1, "the sample to be ignored")
    assert ev.samples.empty()


def test_a_failing_listener_is_counted_and_the_link_keeps_running(make_link: Any, mcu: FakeMcu) -> None:
    got: list[ReceivedSample] = []

    def listener(rx: ReceivedSample) -> None:
        if not got:
            got.append(rx)
            raise ZeroDivisionError("bug in the listener")
        got.append(rx)

    link, ev = make_link(on_sample=listener)
    mcu.handshake()
    ev.wait_state(link, LinkState.CONNECTED)
    mcu.send(Sample(0, 1, 1, 0.0))
    mcu.send(Sample(1000, 2, 2, 0.0))
    wait_until(lambda: len(got) == 2, "the second sample")
    assert link.counters.handler_errors == 1 and link.counters.io_errors == 0
    assert ev.errors and "ZeroDivisionError" in ev.errors[0]
    assert link.state is LinkState.CONNECTED and link.counters.link_losses == 0


# --- commands --------------------------------------------------------------------------------


@pytest.mark.parametrize(("requested", "voltage", "enable", "result"), [
    (2.5, 2.5, True, CommandResult.SENT),
    (-7.25, -7.25, True, CommandResult.SENT),
    (math.nan, 0.0, False, CommandResult.NONFINITE),
    (math.inf, 0.0, False, CommandResult.NONFINITE),
    (-math.inf, 0.0, False, CommandResult.NONFINITE),
    (50.0, 10.0, True, CommandResult.CLAMPED),
    (-1e300, -10.0, True, CommandResult.CLAMPED),
    (1.0004, 1.0, True, CommandResult.SENT),  # int16 millivolts on the wire
])
def test_commands_reach_the_wire_finite_and_within_limits(make_link: Any, mcu: FakeMcu, requested: float,
                                                          voltage: float, enable: bool, result: CommandResult) -> None:
    link, _ = connected(make_link, mcu)
    assert link.send_command(requested) is result
    frame = mcu.next_frame(Command)
    assert frame.msg == Command(voltage, enable)
    c = link.counters
    assert (c.commands_nonfinite, c.commands_clamped) == (
        int(result is CommandResult.NONFINITE), int(result is CommandResult.CLAMPED))
    assert c.commands_sent == 1


def test_narrower_limits_clamp_to_themselves(make_link: Any, mcu: FakeMcu) -> None:
    link, _ = connected(make_link, mcu, voltage_min=-2.0, voltage_max=5.0)
    link.send_command(6.0)
    link.send_command(-3.0)
    assert [mcu.next_frame(Command).msg for _ in range(2)] == [Command(5.0, True), Command(-2.0, True)]


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(-32.768, 0.0), st.floats(0.001, 32.767))
@settings(deadline=None)  # pure arithmetic: a loaded machine must not fail it on time
def test_sanitized_commands_are_always_encodable(v: float, lo: float, hi: float) -> None:
    cmd, result = sanitize_command(v, lo, hi)
    assert math.isfinite(cmd.voltage) and lo <= cmd.voltage <= hi
    assert cmd.enable == math.isfinite(v)
    assert (result is CommandResult.NONFINITE) == (not math.isfinite(v))
    encode(cmd, 0)  # never raises


def test_stale_command_sends_zero_volts_then_heartbeats(make_link: Any, mcu: FakeMcu) -> None:
    link, _ = connected(make_link, mcu)
    link.send_command(3.0)
    assert mcu.next_frame(Command).msg == Command(3.0, True)
    assert link.commanding
    zero = mcu.next_frame(Command)  # nobody sends a voltage any more
    assert zero.msg == Command(0.0, False)
    assert not link.commanding
    hb = mcu.next_frame(Heartbeat)
    assert hb.seq > zero.seq
    assert not [f for f in mcu.frames(0.15) if isinstance(f.msg, Command)], "0 V once, then only heartbeats"
    c = link.counters
    assert c.stale_zero_commands == 1 and c.heartbeats_sent >= 1


def test_stop_sends_zero_volts(make_link: Any, mcu: FakeMcu) -> None:
    link, _ = connected(make_link, mcu)
    link.send_command(4.0)
    mcu.next_frame(Command)
    link.stop()
    assert mcu.next_frame(Command).msg == Command(0.0, False)
    assert link.state is LinkState.STOPPED


# --- losing the port -------------------------------------------------------------------------


def test_lost_port_is_reopened_at_the_same_path(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = connected(make_link, mcu)
    assert link.send_command(0.5) is CommandResult.SENT  # a move under way
    assert mcu.next_frame(Command).msg == Command(0.5, True)
    mcu.close()  # the adapter is unplugged: the path disappears too
    ev.wait_state(link, LinkState.DISCONNECTED)
    assert "port lost" in link.reason
    assert link.send_command(1.0) is CommandResult.NOT_CONNECTED
    wait_until(lambda: link.counters.open_failures >= 2, "retries while the port is absent")
    assert any("cannot open" in r for _, r in ev.states)
    mcu.decoder = FrameDecoder()
    mcu.open()
    mcu.handshake()
    ev.wait_state(link, LinkState.CONNECTED)
    mcu.send(Sample(0, 3, 3, 0.0))
    assert ev.sample().new_session
    assert link.send_command(1.5) is CommandResult.LATCHED, "after a link loss the motor waits for a re-arm"
    assert mcu.next_frame(Command).msg == Command(0.0, False)
    assert link.rearm() is None
    assert link.send_command(1.5) is CommandResult.SENT
    assert mcu.next_frame(Command).msg == Command(1.5, True)
    c = link.counters
    assert (c.handshakes, c.reconnects, c.link_losses, c.trips, c.rearms) == (2, 1, 1, 1, 1) and c.io_errors >= 1


def test_silent_mcu_makes_the_link_reopen_the_port(make_link: Any, mcu: FakeMcu) -> None:
    link, ev = make_link()
    mcu.next_frame(Hello)
    wait_until(lambda: any("no HELLO from the MCU within" in r for _, r in ev.states), "the handshake timeout")

    def openings() -> list[int]:  # session ids of the first HELLO of each port session
        frames = FrameDecoder().feed(bytes(mcu.raw))
        return [f.msg.session_id for f in frames if isinstance(f.msg, Hello) and f.seq == 0]

    wait_until(lambda: mcu.frames(0.01) is not None and len(openings()) >= 2, "the port to be reopened")
    assert len(set(openings())) == len(openings()), "a new session id at every port open"
    assert link.counters.link_losses == 0, "it was never connected"
    assert link.counters.hellos_sent > 2


def test_unopenable_port_is_retried_with_backoff(tmp_path: Path) -> None:
    states: list[str] = []
    link = SerialLink(LinkConfig(port=str(tmp_path / "absent"), **FAST), on_state=lambda s, r: states.append(r))
    link.start()
    try:
        wait_until(lambda: link.counters.open_failures >= 5, "five attempts")
    finally:
        link.stop()
    delays = [float(r.rsplit("retry in ", 1)[1].split()[0]) for r in states if "retry in" in r]
    assert delays[:3] == [0.01, 0.02, 0.04], "doubling up to reconnect_max (repeats are not re-reported)"
    assert link.state is LinkState.STOPPED


def test_loopback_url_handshakes_with_its_own_echo() -> None:
    """pyserial's loop:// through the default port factory: the link hears its own HELLO."""
    cfg = LinkConfig(port="loop://", **FAST)
    assert isinstance(open_serial(cfg), serial.SerialBase)
    link = SerialLink(cfg)
    link.start()
    try:
        wait_until(lambda: link.state is LinkState.CONNECTED, "the echoed HELLO")
        assert link.send_command(1.0) is CommandResult.SENT
        wait_until(lambda: link.counters.unexpected_frames >= 1, "the echoed COMMAND")
    finally:
        link.stop()


# --- pure parts ------------------------------------------------------------------------------


def test_backoff_doubles_up_to_its_limit() -> None:
    b = Backoff(0.1, 0.5)
    assert [b.next() for _ in range(5)] == [0.1, 0.2, 0.4, 0.5, 0.5]
    b.reset()
    assert b.next() == 0.1


def test_clock_mapper_follows_the_least_delayed_sample_and_the_wrap() -> None:
    m = ClockMapper(window_ns=1_000_000_000)
    offset = 7_000_000_000
    delays = [300_000, 120_000, 500_000, 90_000, 2_000_000, 150_000]
    t_us = (1 << 32) - 2500  # the u32 clock wraps during the run
    out = []
    for k, d in enumerate(delays):
        out.append(m.update((t_us + 1000 * k) % (1 << 32), offset + 1_000_000 * k + d))
    assert [mcu for mcu, _ in out] == [1_000_000 * k for k in range(len(delays))]
    best = [min(delays[: k + 1]) for k in range(len(delays))]
    assert [host - mcu - offset for mcu, host in out] == best
    assert not m.steps_back(t_us + 6000) and m.steps_back(t_us + 5000) and m.steps_back(t_us)


def test_clock_mapper_forgets_old_minima_so_it_tracks_drift() -> None:
    m = ClockMapper(window_ns=200_000_000)  # two 100 ms buckets
    first = m.update(0, 10_000_000)
    assert first == (0, 10_000_000)
    # The MCU clock runs 1 % slow: receive-minus-MCU grows by 10 µs per sample.
    mapped = [m.update(1000 * k, 10_000_000 + 1_010_000 * k)[1] for k in range(1, 400)]
    k = 399
    lag = (10_000_000 + 1_010_000 * k) - mapped[-1]
    assert 0 <= lag <= 2_100_000, "the offset is at most one window of drift old"


@pytest.mark.parametrize(("change", "words"), [
    ({"port": ""}, "port"),
    ({"baud": 0}, "baud"),
    ({"sample_period_us": 0}, "sample_period_us"),
    ({"voltage_min": 1.0}, "0 V must be"),
    ({"voltage_max": 40.0}, "voltage_max"),
    ({"voltage_max": math.nan}, "voltage_max"),
    ({"command_timeout": 0.0}, "command_timeout"),
    ({"reconnect_min": 3.0}, "reconnect_min"),
    ({"hello_interval": 5.0}, "hello_interval"),
    ({"sample_timeout": 0.0005}, "sample_timeout"),
    ({"heartbeat_period": 0.001}, "heartbeat_period"),
])
def test_bad_link_settings_are_refused_by_name(change: dict[str, Any], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        LinkConfig(**change)
