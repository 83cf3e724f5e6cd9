"""MCU-side command watchdog of ftsm_crane_bridge.core.watchdog."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ftsm_crane_bridge.core.protocol import Command, StatusFlags
from ftsm_crane_bridge.core.watchdog import (
    DEFAULT_TIMEOUT_US,
    Watchdog,
    WatchdogConfig,
    WatchdogMode,
    WatchdogOutput,
)

PROPERTY = settings(max_examples=200, deadline=None)
TIMEOUT = DEFAULT_TIMEOUT_US


def test_defaults() -> None:
    assert WatchdogConfig().timeout_us == 50_000
    assert Watchdog().config == WatchdogConfig()


def test_idle_at_boot_never_times_out() -> None:
    wd = Watchdog()
    for now in (0, 10 * TIMEOUT, 0xFFFF_FFFF):
        assert wd.update(now) == WatchdogOutput(0.0, StatusFlags.NONE, WatchdogMode.IDLE)


def test_enabled_command_is_applied_until_the_timeout() -> None:
    wd = Watchdog()
    wd.command(1_000, Command(2.5, True))
    enabled = WatchdogOutput(2.5, StatusFlags.ENABLED, WatchdogMode.ENABLED)
    assert wd.update(1_000) == enabled
    assert wd.update(1_000 + TIMEOUT - 1) == enabled
    tripped = WatchdogOutput(0.0, StatusFlags.WATCHDOG_TRIPPED, WatchdogMode.TRIPPED)
    assert wd.update(1_000 + TIMEOUT) == tripped


@pytest.mark.parametrize("timeout_us", [1, 1_000, 50_000, 2**31 - 1])
def test_trips_exactly_at_the_timeout(timeout_us: int) -> None:
    wd = Watchdog(WatchdogConfig(timeout_us))
    wd.command(0, Command(1.0, True))
    assert wd.update(timeout_us - 1).mode is WatchdogMode.ENABLED
    assert wd.update(timeout_us).mode is WatchdogMode.TRIPPED


def test_trip_is_latched_until_an_enabled_command() -> None:
    wd = Watchdog()
    wd.command(0, Command(3.0, True))
    wd.update(TIMEOUT)
    for k in range(1, 5):  # a live host sending enable=0 keeps the latch
        wd.command(TIMEOUT + k, Command(3.0, False))
        out = wd.update(TIMEOUT + k)
        assert (out.voltage, out.mode) == (0.0, WatchdogMode.TRIPPED)
        assert out.flags == StatusFlags.WATCHDOG_TRIPPED
    wd.command(TIMEOUT + 10, Command(-1.5, True))
    assert wd.update(TIMEOUT + 10) == WatchdogOutput(
        -1.5, StatusFlags.ENABLED, WatchdogMode.ENABLED
    )


def test_disable_means_zero_volts_and_still_times_out() -> None:
    wd = Watchdog()
    wd.command(0, Command(3.0, True))
    wd.command(10, Command(3.0, False))
    assert wd.update(10) == WatchdogOutput(0.0, StatusFlags.NONE, WatchdogMode.DISABLED)
    assert wd.update(10 + TIMEOUT).mode is WatchdogMode.TRIPPED


def test_clock_wrap() -> None:
    wd = Watchdog()
    wd.command(2**32 - 100, Command(1.0, True))
    assert wd.update(TIMEOUT - 101).mode is WatchdogMode.ENABLED
    assert wd.update(TIMEOUT - 100).mode is WatchdogMode.TRIPPED


@pytest.mark.parametrize("timeout_us", [0, -1, 2**31, 2**40])
def test_bad_timeout_is_refused(timeout_us: int) -> None:
    with pytest.raises(ValueError, match=r"timeout_us=.* must be in 1\.\.2147483647"):
        WatchdogConfig(timeout_us)


@pytest.mark.parametrize("volts", [math.nan, math.inf])
def test_non_finite_command_is_refused(volts: float) -> None:
    with pytest.raises(ValueError, match="non-finite voltage"):
        Watchdog().command(0, Command(volts, True))


# --- against a declarative oracle -----------------------------------------------------


@dataclass(frozen=True)
class Event:
    now_us: int
    command: Command | None  # None: an update()


def oracle(history: list[Event], timeout_us: int) -> WatchdogOutput:
    """The output of the last update in history, from the rules as written in the spec.

    Tripped iff some update after the last enable=1 command found the latest command at
    least timeout_us old; otherwise the latest command decides.
    """
    commands = [(i, e) for i, e in enumerate(history) if e.command is not None]
    last_enable = max((i for i, e in commands if e.command and e.command.enable), default=-1)
    for i, e in enumerate(history):
        if e.command is not None or i <= last_enable:
            continue
        before = [c for j, c in commands if j < i]
        if before and e.now_us - before[-1].now_us >= timeout_us:
            return WatchdogOutput(0.0, StatusFlags.WATCHDOG_TRIPPED, WatchdogMode.TRIPPED)
    if not commands:
        return WatchdogOutput(0.0, StatusFlags.NONE, WatchdogMode.IDLE)
    latest = commands[-1][1].command
    assert latest is not None
    if latest.enable:
        return WatchdogOutput(latest.voltage, StatusFlags.ENABLED, WatchdogMode.ENABLED)
    return WatchdogOutput(0.0, StatusFlags.NONE, WatchdogMode.DISABLED)


@st.composite
def histories(draw: st.DrawFn) -> list[Event]:
    """Events at non-decreasing times, gaps around the timeout, ending with an update."""
    steps = draw(
        st.lists(
            st.tuples(
                st.one_of(st.integers(0, 2_000), st.integers(TIMEOUT - 2, TIMEOUT + 2)),
                st.none() | st.builds(Command, st.integers(-5000, 5000).map(lambda v: v / 1000),
                                      st.booleans()),
            ),
            max_size=40,
        )
    )
    now, events = 0, []
    for gap, cmd in steps:
        now += gap
        events.append(Event(now, cmd))
    events.append(Event(now + draw(st.integers(0, 2 * TIMEOUT)), None))
    return events


@given(histories(), st.integers(0, 2**32 - 1))
@PROPERTY
def test_matches_the_oracle_at_every_update(history: list[Event], offset: int) -> None:
    # offset shifts the whole history on the u32 clock, wrapping somewhere in it
    wd = Watchdog()
    for i, e in enumerate(history):
        now = (e.now_us + offset) % 2**32
        if e.command is not None:
            wd.command(now, e.command)
        else:
            assert wd.update(now) == oracle(history[: i + 1], TIMEOUT)


@given(histories())
@PROPERTY
def test_voltage_only_when_enabled(history: list[Event]) -> None:
    wd = Watchdog()
    for e in history:
        if e.command is not None:
            wd.command(e.now_us, e.command)
            continue
        out = wd.update(e.now_us)
        assert out.mode is wd.mode
        if out.mode is not WatchdogMode.ENABLED:
            assert out.voltage == 0.0
        assert (StatusFlags.ENABLED in out.flags) == (out.mode is WatchdogMode.ENABLED)
        assert (StatusFlags.WATCHDOG_TRIPPED in out.flags) == (
            out.mode is WatchdogMode.TRIPPED
        )
