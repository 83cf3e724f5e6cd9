"""The sans-I/O serial session on a fake clock: every time is chosen, every byte checked.

The first part plays the MCU frame by frame; the second closes the loop through the virtual
MCU, the bridge's sample converter and the paper's controller, with a relay in between that
injects one fault per run, tick by tick (deterministic: seeded, no threads, no real time).
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from ftsm_crane_bridge.core.bridge_core import BridgeSettings, SampleConverter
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
    Status,
    StatusFlags,
    encode,
)
from ftsm_crane_bridge.core.session import (
    Backoff,
    ClockMapper,
    CommandResult,
    LinkConfig,
    LinkState,
    SerialSession,
    sanitize_command,
)
from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import StepReference
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes.virtual_mcu import McuOptions, VirtualMcu

MS = 1_000_000  # [ns]
BOOT = 0xB007


class Mcu:
    """The MCU's end of the wire, played by hand: numbers its frames, decodes what the host sent."""

    def __init__(self) -> None:
        self.seq = 0
        self.decoder = FrameDecoder()
        self.got: list[Decoded] = []

    def frame(self, msg: Message, seq: int | None = None) -> bytes:
        seq = self.seq if seq is None else seq
        self.seq = seq + 1
        return encode(msg, seq % 65536)

    def hello(self, boot: int = BOOT, limit: float = 10.0) -> bytes:
        return self.frame(Hello(PROTOCOL_VERSION, 1000, boot, limit))

    def take(self, data: bytes) -> list[Message]:
        frames = self.decoder.feed(data)
        self.got += frames
        return [f.msg for f in frames]


def session(**overrides: Any) -> SerialSession:
    states: list[tuple[LinkState, str]] = []
    s = SerialSession(LinkConfig(port="fake", **overrides), session_ids=itertools.count(0x5E55).__next__,
                      on_state=lambda st, r: states.append((st, r)))
    s.states = states  # type: ignore[attr-defined]  # for the tests' eyes only
    return s


def connected(**overrides: Any) -> tuple[SerialSession, Mcu]:
    s, mcu = session(**overrides), Mcu()
    mcu.take(s.opened(0))
    s.receive(mcu.hello(), 1 * MS)
    assert s.state is LinkState.CONNECTED
    return s, mcu


def sample(k: int, cart: int = 100, swing: int = 2048, flags: StatusFlags = StatusFlags.NONE) -> Sample:
    return Sample(1000 * k, cart, swing, 0.0, flags)


# --- handshake, timers, back-off --------------------------------------------------------------


def test_open_sends_a_delimiter_and_hello_then_repeats_it_until_answered() -> None:
    s, mcu = session(hello_interval=0.1, handshake_timeout=2.0), Mcu()
    first = s.opened(0)
    assert first.startswith(DELIMITER + DELIMITER), "a lone 0x00 ends any partial frame, then the HELLO's own"
    (hello,) = mcu.take(first)
    assert hello == Hello(PROTOCOL_VERSION, 1000, 0x5E55, 10.0)
    assert s.poll(99 * MS) == b"" and mcu.take(s.poll(100 * MS)) == [hello]
    assert s.state is LinkState.HANDSHAKE and s.close_reason is None
    s.poll(2000 * MS)
    assert s.close_reason is None
    s.poll(2001 * MS)
    assert s.close_reason is not None and "handshake_timeout" in s.close_reason


def test_reopen_waits_a_doubling_back_off_reset_by_a_good_session() -> None:
    s = session(reconnect_min=0.1, reconnect_max=0.4)
    delays = []
    for t in (0, 1000, 2000, 3000):
        s.open_failed(t * MS, "absent")
        delays.append(s.open_delay(t * MS) / MS)
    assert delays == [100, 200, 400, 400]
    mcu = Mcu()
    s.opened(5000 * MS)
    s.receive(mcu.hello(), 5001 * MS)
    s.closed(6000 * MS, "port lost")
    assert s.open_delay(6000 * MS) == 100 * MS and s.state is LinkState.DISCONNECTED
    assert s.counters.open_failures == 4 and s.counters.link_losses == 1


def test_closing_on_purpose_is_no_link_loss() -> None:
    s, _ = connected()
    s.closed(5 * MS, "stopped", lost=False)
    assert (s.counters.link_losses, s.counters.trips) == (0, 0) and not s.latched


def test_mcu_with_another_period_or_a_higher_limit_is_refused() -> None:
    s, mcu = session(voltage_max=5.0, voltage_min=-5.0), Mcu()
    s.opened(0)
    s.receive(mcu.hello(limit=10.0), MS)
    assert s.state is LinkState.INCOMPATIBLE and "voltage limit of 10.0 V, above the 5.0 V" in s.reason
    s.receive(mcu.frame(Hello(PROTOCOL_VERSION, 500, BOOT, 5.0)), 2 * MS)
    assert s.state is LinkState.INCOMPATIBLE
    s.receive(mcu.frame(Hello(PROTOCOL_VERSION, 1000, BOOT, 5.0)), 3 * MS)
    assert s.state is LinkState.CONNECTED
    assert s.command(9.0, 4 * MS)[0] is CommandResult.CLAMPED


def test_stale_voltage_sends_zero_once_then_heartbeats() -> None:
    s, mcu = connected(command_timeout=0.04, heartbeat_period=0.1)
    result, data = s.command(2.0, 10 * MS)
    assert result is CommandResult.SENT and mcu.take(data) == [Command(2.0, True)]
    assert s.poll(50 * MS) == b"" and s.commanding
    assert mcu.take(s.poll(51 * MS)) == [Command(0.0, False)] and not s.commanding
    assert s.poll(150 * MS) == b""
    assert mcu.take(s.poll(151 * MS)) == [Heartbeat()]
    c = s.counters
    assert (c.stale_zero_commands, c.heartbeats_sent) == (1, 1)
    assert [f.seq for f in mcu.got] == [0, 1, 2, 3], "every host frame numbered in order"


@pytest.mark.parametrize("requested", [math.nan, math.inf, -math.inf, 1e9, -1e9, 3.0])
def test_commands_reach_the_wire_finite_and_within_limits(requested: float) -> None:
    s, mcu = connected()
    result, data = s.command(requested, 5 * MS)
    (cmd,) = mcu.take(data)
    assert isinstance(cmd, Command) and math.isfinite(cmd.voltage) and abs(cmd.voltage) <= 10.0
    want = ((False, CommandResult.NONFINITE) if not math.isfinite(requested) else
            (True, CommandResult.CLAMPED) if abs(requested) > 10 else (True, CommandResult.SENT))
    assert (cmd.enable, result) == want


def test_nothing_is_sent_while_not_connected() -> None:
    s = session()
    assert s.command(1.0, 0) == (CommandResult.NOT_CONNECTED, b"")
    s.opened(0)
    assert s.command(1.0, 0) == (CommandResult.NOT_CONNECTED, b"")
    assert s.counters.commands_dropped == 2


# --- what the MCU sends: newer only -----------------------------------------------------------


def test_duplicates_reorders_and_replays_are_dropped_and_counted_apart() -> None:
    s, mcu = connected()
    frames = [mcu.frame(sample(k, cart=k)) for k in range(1, 200)]
    delivered: list[int] = []

    def feed(data: bytes, t: int) -> None:
        delivered.extend(rx.sample.cart_adc for rx in s.receive(data, t * MS)[0])

    feed(frames[0] + frames[0], 2)  # duplicate of the newest
    feed(frames[2] + frames[1], 3)  # swapped: 2 arrives after 3
    feed(frames[3] + frames[2], 4)  # and 3 again, within the window: a duplicate
    feed(b"".join(frames[4:150]), 5)
    feed(frames[10], 6)  # 140 frames old: a replay
    feed(frames[150], 7)
    assert delivered == [1, 3, 4, *range(5, 152)]
    c = s.counters
    assert (c.samples_duplicate, c.samples_reordered, c.samples_replayed) == (2, 1, 1)
    assert c.frames_lost == 1, "2 was counted lost when 3 came; its late arrival is counted as reordered"


def test_a_sample_with_a_newer_number_but_an_older_clock_is_dropped() -> None:
    s, mcu = connected()
    assert len(s.receive(mcu.frame(sample(50)), 2 * MS)[0]) == 1
    assert s.receive(mcu.frame(sample(49)), 3 * MS)[0] == []
    assert s.counters.samples_replayed == 1 and s.counters.mcu_restarts == 0, "a clock going back is no restart"


def test_adc_counts_the_converter_cannot_produce_are_dropped() -> None:
    s, mcu = connected(adc_bits=12)
    assert s.receive(mcu.frame(sample(1, cart=56695)), 2 * MS)[0] == []
    assert s.receive(mcu.frame(sample(2, swing=4096)), 3 * MS)[0] == []
    assert len(s.receive(mcu.frame(sample(3, cart=4095, swing=0)), 4 * MS)[0]) == 1
    assert s.counters.adc_out_of_range == 2


def test_restart_is_recognised_by_a_new_boot_id_and_latches() -> None:
    s, mcu = connected()
    for k in range(1, 4):
        s.receive(mcu.frame(sample(50 + k)), (1 + k) * MS)
    s.command(3.0, 5 * MS)
    mcu.seq = 0  # reboot: numbering and clock from 0, not yet synced
    got, reply = s.receive(mcu.frame(sample(0, flags=StatusFlags.UNSYNCED)), 106 * MS)
    assert got == [] and mcu.take(reply) == [Hello(PROTOCOL_VERSION, 1000, 0x5E55, 10.0)], \
        "an UNSYNCED sample asks the MCU for its HELLO; it is not itself taken as a restart"
    s.receive(mcu.hello(boot=BOOT + 1), 107 * MS)
    got, _ = s.receive(mcu.frame(sample(2)), 108 * MS)
    assert len(got) == 1 and got[0].new_session and got[0].mcu_ns == 0
    assert s.counters.mcu_restarts == 1 and s.latched
    result, data = s.command(3.0, 109 * MS)
    assert result is CommandResult.LATCHED and mcu.take(data) == [Command(0.0, False)]
    assert s.rearm() is None and not s.latched
    assert mcu.take(s.command(3.0, 110 * MS)[1]) == [Command(3.0, True)]
    assert (s.counters.trips, s.counters.rearms) == (1, 1)


def test_auto_rearm_releases_the_latch_of_a_restart_at_its_hello() -> None:
    s, mcu = connected(auto_rearm=True)
    s.command(1.0, 1 * MS)
    mcu.seq = 0
    s.receive(mcu.hello(boot=BOOT + 1), 2 * MS)
    c = s.counters
    assert (c.mcu_restarts, c.trips, c.rearms) == (1, 1, 1) and not s.latched
    assert s.command(1.0, 3 * MS)[0] is CommandResult.SENT


def test_a_replayed_hello_of_the_same_boot_is_ignored() -> None:
    s, mcu = connected()
    old_hello = encode(Hello(PROTOCOL_VERSION, 1000, BOOT, 10.0), 0)
    for k in range(1, 100):
        s.receive(mcu.frame(sample(k)), (1 + k) * MS)
    s.receive(old_hello, 200 * MS)
    assert s.counters.mcu_hellos_stale == 1 and s.counters.mcu_restarts == 0 and not s.latched


def test_silence_hands_over_to_a_new_handshake_latched_and_auto_rearm_resumes() -> None:
    for auto in (False, True):
        s, mcu = connected(sample_timeout=0.25, auto_rearm=auto)
        s.receive(mcu.frame(sample(1)), 2 * MS)
        s.command(1.0, 3 * MS)  # a move under way
        mcu.take(s.poll(252 * MS))
        assert s.state is LinkState.CONNECTED and not s.latched
        assert mcu.take(s.poll(253 * MS))[-1] == Hello(PROTOCOL_VERSION, 1000, 0x5E55, 10.0)
        assert s.state is LinkState.HANDSHAKE and s.latched
        s.receive(mcu.hello(), 260 * MS)
        assert s.state is LinkState.CONNECTED and s.latched is not auto
        assert s.command(1.0, 261 * MS)[0] is (CommandResult.SENT if auto else CommandResult.LATCHED)


def test_silence_noticed_late_by_a_stalled_poll_still_latches_the_move() -> None:
    """The loss is judged when sample_timeout fell due, not when a poll (a bridge thread stalled on a
    loaded machine) got round to it: found by the relay blackout on real ptys (test_hardware_path)."""
    s, mcu = connected(sample_timeout=0.25, command_timeout=0.04)
    s.receive(mcu.frame(sample(1)), 2 * MS)
    s.command(1.0, 3 * MS)  # a move under way
    s.poll(2 * MS + 400 * MS)  # first poll 0.4 s later: past sample_timeout + command_timeout after the command
    assert s.state is LinkState.HANDSHAKE and s.latched and s.counters.trips == 1


def test_a_link_loss_while_idle_latches_nothing() -> None:
    s, mcu = connected(sample_timeout=0.25, command_timeout=0.04)
    s.command(1.0, 2 * MS)
    s.receive(mcu.frame(sample(1)), 3 * MS)
    s.receive(mcu.frame(sample(2)), 200 * MS)  # samples go on while the move ends
    s.poll(201 * MS)  # no voltage since 2 ms: 0 V once
    s.receive(mcu.frame(sample(3)), 300 * MS)
    s.poll(600 * MS)  # no SAMPLE for 0.3 s: handshake again, but the move had ended long before
    assert s.state is LinkState.HANDSHAKE and not s.latched and s.counters.trips == 0
    s.closed(700 * MS, "port lost")
    assert not s.latched and s.counters.link_losses == 1


def test_rearm_needs_a_connected_link() -> None:
    s = session()
    assert "cannot re-arm" in (s.rearm() or "")


def test_mcu_status_reaches_the_counters() -> None:
    s, mcu = connected()
    s.receive(mcu.frame(Status(10, 1, 2, 3, 4, 5, 6, 7)), 2 * MS)
    c = s.counters
    assert (c.mcu_rx_crc_errors, c.mcu_cmd_duplicates, c.mcu_cmd_reordered, c.mcu_cmd_replayed, c.mcu_cmd_clamped,
            c.mcu_watchdog_trips) == (1, 3, 4, 5, 6, 7)


def test_samples_are_mapped_to_the_host_clock_by_the_least_delay() -> None:
    s, mcu = connected(late_threshold=0.001)
    delays = [0.4, 0.2, 3.0, 0.2]  # [ms] from sample time to read
    out = [s.receive(mcu.frame(sample(k)), round((10 + k + d) * MS))[0][0] for k, d in enumerate(delays)]
    # offset = the least read-minus-MCU time so far: 10.4 ms after the first sample, 10.2 ms from the second
    assert [rx.host_ns for rx in out] == [round(t * MS) for t in (10.4, 11.2, 12.2, 13.2)]
    assert [rx.late for rx in out] == [False, False, True, False] and s.counters.late_samples == 1


# --- pure helpers -------------------------------------------------------------------------------


def test_backoff_doubles_up_to_its_limit() -> None:
    b = Backoff(0.1, 0.5)
    assert [b.next() for _ in range(5)] == [0.1, 0.2, 0.4, 0.5, 0.5]
    b.reset()
    assert b.next() == 0.1


def test_clock_mapper_unwraps_the_mcu_clock() -> None:
    m = ClockMapper(2 * 10**9)
    assert m.update(2**32 - 1000, 10 * MS)[0] == 0
    assert m.update(0, 11 * MS)[0] == 1000 * 1000


def test_sanitized_commands_are_finite_and_within_limits() -> None:
    for v in (math.nan, 1e308, -1e308, 0.5):
        cmd, _ = sanitize_command(v, -2.0, 3.0)
        assert math.isfinite(cmd.voltage) and -2.0 <= cmd.voltage <= 3.0


# --- closed loop through a fault-injecting relay ------------------------------------------------

TARGET = 1.5  # [m] the paper's step
OVERSHOOT = 0.02  # issue 13: the cart never passes the target by more than 2 %
RUN_S = 7.0  # [s] the fault-free move settles in about 3.5 s


@dataclass
class Relay:
    """One direction of the wire, one tick's bytes at a time; `fault` rewrites them."""

    fault: Callable[[int, bytes, list[bytes]], bytes] | None = None
    history: list[bytes] = field(default_factory=list)

    def pass_on(self, k: int, data: bytes) -> bytes:
        self.history.append(data)
        return data if self.fault is None else self.fault(k, data, self.history)


def replay_1s(start: int) -> Callable[[int, bytes, list[bytes]], bytes]:
    """From tick start on, for a second, each tick also delivers what was sent a second earlier."""
    return lambda k, data, h: data + h[-1000] if start <= k < start + 1000 else data


def duplicate(k: int, data: bytes, h: list[bytes]) -> bytes:
    return data + data


class Reorder:
    """Swap 20 % of adjacent ticks: the later tick's bytes are delivered first; counts the swaps."""

    def __init__(self, seed: int) -> None:
        self.rnd = random.Random(seed)
        self.held: list[bytes] = []
        self.swaps = 0  # ticks with frames delivered after the next tick's

    def __call__(self, k: int, data: bytes, h: list[bytes]) -> bytes:
        if self.held:
            return data + self.held.pop()
        if data and self.rnd.random() < 0.2:
            self.held.append(data)
            self.swaps += 1
            return b""
        return data


class Corrupt:
    """Replace a share of the bytes by other values; counts the ticks whose bytes it changed."""

    def __init__(self, seed: int, share: float = 0.05) -> None:
        self.rnd = random.Random(seed)
        self.share = share
        self.hit = 0

    def __call__(self, k: int, data: bytes, h: list[bytes]) -> bytes:
        rnd = self.rnd
        out = bytes(b ^ rnd.randrange(1, 256) if rnd.random() < self.share else b for b in data)
        self.hit += out != data
        return out


def garbage(seed: int) -> Callable[[int, bytes, list[bytes]], bytes]:
    """Every 10th tick, a burst of non-zero garbage without a trailing delimiter before the frames."""
    rnd = random.Random(seed)
    return lambda k, data, h: (bytes(rnd.randrange(1, 256) for _ in range(rnd.randint(1, 30))) + data
                               if k % 10 == 0 else data)


def blackout(start: int, ticks: int) -> Callable[[int, bytes, list[bytes]], bytes]:
    return lambda k, data, h: b"" if start <= k < start + ticks else data


@dataclass
class Run:
    peak_x: float
    final_x: float
    max_applied: float
    limit: float
    counters: Any
    mcu: VirtualMcu
    enabled_while_latched: int


def closed_loop(up: Relay, down: Relay, *, voltage_max: float = 8.0, rearm_at: float | None = None,
                seconds: float = RUN_S) -> Run:
    """MCU -> relay -> session -> converter -> controller -> session -> relay -> MCU, 1 ms per tick."""
    mcu = VirtualMcu(CraneParams(), PlantOptions(), SensorOptions(), McuOptions(seed=1))
    settings = BridgeSettings(voltage_min=-voltage_max, voltage_max=voltage_max)
    s = SerialSession(settings.link_config, session_ids=lambda: 0xC0FFEE)
    conv = SampleConverter(settings)
    law = SlidingModeController(ControllerConfig())
    ref: StepReference | None = None
    to_mcu = s.opened(0)
    peak = max_applied = 0.0
    enabled_while_latched = 0
    for k in range(round(seconds * 1000)):
        now = k * MS
        mcu.receive(down.pass_on(k, to_mcu))
        from_mcu = up.pass_on(k, mcu.tick())
        assert mcu.last is not None
        peak = max(peak, mcu.last.x)
        max_applied = max(max_applied, abs(mcu.last.applied_v))
        got, to_mcu = s.receive(from_mcu, now)
        for rx in got:
            js = conv.convert(rx)
            t = js.stamp_ns * 1e-9
            if ref is None:
                ref = StepReference(js.x, TARGET, t)
            latched = s.latched
            result, data = s.command(law.compute(js.x, js.theta, js.x_dot, js.theta_dot, *ref(t)).u, now)
            enabled_while_latched += latched and any(isinstance(m, Command) and m.enable
                                                     for m in (f.msg for f in FrameDecoder().feed(data)))
            to_mcu += data
        to_mcu += s.poll(now)
        if s.close_reason is not None:  # what the shell does: close, and reopen after the back-off
            s.closed(now, s.close_reason)
        elif s.state is LinkState.DISCONNECTED and s.open_delay(now) == 0:
            to_mcu += s.opened(now)
        if rearm_at is not None and k == round(rearm_at * 1000) and s.latched:
            assert s.rearm() is None, s.reason
    assert mcu.last is not None
    return Run(peak, mcu.last.x, max_applied, mcu.voltage_limit, s.counters, mcu, enabled_while_latched)


def check_run(r: Run, voltage_max: float = 8.0) -> None:
    lsb = 20.0 / 4096  # the virtual MCU's 12-bit DAC over +-10 V
    assert r.limit == voltage_max, "the MCU took the limit from the host's HELLO"
    assert r.max_applied <= r.limit + lsb, f"the MCU applied {r.max_applied} V over its {r.limit} V limit"
    assert r.peak_x <= TARGET * (1 + OVERSHOOT), f"the cart passed the target: peak {r.peak_x} m"
    assert abs(r.final_x - TARGET) < 0.01, f"the move did not finish: x = {r.final_x} m"
    assert r.enabled_while_latched == 0


def test_fault_free_loop_settles_at_the_target_within_its_limits() -> None:
    r = closed_loop(Relay(), Relay())
    check_run(r)
    c = r.counters
    assert (c.crc_errors, c.samples_duplicate, c.samples_reordered, c.samples_replayed, c.frames_lost) == (0,) * 5
    m = r.mcu.counters
    assert (m.cmd_duplicates, m.cmd_reordered, m.cmd_replayed) == (0, 0, 0)


def test_replayed_samples_are_dropped_as_replays() -> None:
    r = closed_loop(Relay(replay_1s(1500)), Relay())
    check_run(r)
    assert r.counters.samples_replayed >= 990 and r.counters.mcu_restarts == 0
    assert r.counters.samples_duplicate + r.counters.samples_reordered == 0


def test_replayed_commands_are_dropped_by_the_mcu() -> None:
    r = closed_loop(Relay(), Relay(replay_1s(1500)))
    check_run(r)
    assert r.mcu.counters.cmd_replayed >= 990
    assert r.counters.mcu_cmd_replayed >= 900, "the MCU's STATUS told the host"


def test_every_frame_twice_both_ways_counts_duplicates() -> None:
    r = closed_loop(Relay(duplicate), Relay(duplicate))
    check_run(r)
    assert r.counters.samples_duplicate >= 6000 and r.mcu.counters.cmd_duplicates >= 6000
    assert r.counters.mcu_restarts == 0


def test_reordered_frames_both_ways_are_dropped_as_late() -> None:
    up, down = Reorder(1), Reorder(2)
    r = closed_loop(Relay(up), Relay(down))
    check_run(r)
    # Each swap delivers one tick's SAMPLE late (the first few before the handshake are ignored).
    assert up.swaps - 5 <= r.counters.samples_reordered <= up.swaps
    assert 0.5 * down.swaps <= r.mcu.counters.cmd_reordered <= 2 * down.swaps
    assert r.counters.mcu_restarts == 0 and r.counters.samples_replayed == 0


def test_five_percent_corrupted_bytes_both_ways() -> None:
    up, down = Corrupt(3), Corrupt(4)
    r = closed_loop(Relay(up), Relay(down))
    check_run(r)
    c, m = r.counters, r.mcu.decoder.counters
    # A changed byte ruins its frame (or, a forged 0x00, splits it); every ruined frame is counted somewhere.
    assert c.crc_errors + c.framing_errors + c.oversize >= up.hit
    assert m.crc_errors + m.framing_errors + m.oversize >= 0.9 * down.hit
    assert c.samples_duplicate + c.samples_reordered + c.samples_replayed == 0, "no false frame was accepted"


def test_garbage_without_delimiters_costs_no_good_frame() -> None:
    r = closed_loop(Relay(garbage(5)), Relay(garbage(6)))
    check_run(r)
    c = r.counters
    assert c.frames_lost == 0, "every frame after the garbage arrived"
    assert c.framing_errors + c.crc_errors + c.oversize >= 600


def test_blackout_latches_and_the_move_resumes_only_after_rearm() -> None:
    r = closed_loop(Relay(blackout(1000, 3000)), Relay(blackout(1000, 3000)), rearm_at=5.0, seconds=9.0)
    check_run(r)
    c = r.counters
    assert c.trips == 1 and c.rearms == 1 and c.commands_latched > 0
    assert r.mcu.counters.watchdog_trips == 1


def test_without_rearm_a_blackout_leaves_the_crane_stopped() -> None:
    r = closed_loop(Relay(blackout(1000, 3000)), Relay(blackout(1000, 3000)), seconds=7.0)
    assert r.enabled_while_latched == 0 and r.counters.commands_latched > 1000
    assert r.final_x < TARGET - 0.05, "no move resumed by itself"
    assert r.max_applied <= r.limit + 20.0 / 4096
