"""MCU-side command watchdog and voltage limit: decides the voltage to apply from the COMMAND stream.

Pure and clocked by the caller, with times in MCU microseconds (u32, wrapping), so it
matches ftsm_wd_* in firmware/ftsm_proto.c step for step. Rules (docs/protocol.md):

- IDLE at boot: 0 V, no flag, no timeout until the first COMMAND arrives.
- A COMMAND with enable=1 applies its voltage (ENABLED), and is the only thing that clears
  a trip. A COMMAND with enable=0 applies 0 V (DISABLED, or stays TRIPPED).
- Once a COMMAND has arrived, update() trips at the first call where no COMMAND came for
  timeout_us or longer: 0 V and WATCHDOG_TRIPPED, latched.
- HEARTBEAT and HELLO do not feed the watchdog: a live link with a dead controller must
  still stop the motor.
- The MCU's own voltage limit: an enabled voltage beyond +-limit is cut to it (and counted).
  The limit starts at the hardware limit and the host's HELLO may lower it, never raise it.
  Voltages are handled in integer millivolts, as on the wire and in the firmware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Final

from ftsm_crane_bridge.core.protocol import Command, StatusFlags
from ftsm_crane_bridge.errors import BridgeError

__all__ = [
    "DEFAULT_TIMEOUT_US",
    "HW_VOLTAGE_LIMIT_MV",
    "WatchdogMode",
    "WatchdogConfig",
    "WatchdogOutput",
    "Watchdog",
]

DEFAULT_TIMEOUT_US: Final = 50_000  # [µs] 50 missed COMMANDs at 1 kHz
HW_VOLTAGE_LIMIT_MV: Final = 10_000  # [mV] FTSM_HW_VOLTAGE_LIMIT_MV: the output stage's own limit
_CLOCK_MODULUS: Final = 1 << 32  # the MCU clock is u32 microseconds


class WatchdogMode(IntEnum):
    """Watchdog state; the values match ftsm_wd_mode_t."""

    IDLE = 0  # no COMMAND since boot: 0 V
    DISABLED = 1  # last COMMAND had enable=0: 0 V
    ENABLED = 2  # applying the last COMMAND's voltage
    TRIPPED = 3  # timed out: 0 V, latched until a COMMAND with enable=1


@dataclass(frozen=True, slots=True)
class WatchdogConfig:
    timeout_us: int = DEFAULT_TIMEOUT_US  # [µs] longest gap between COMMANDs
    hw_limit_mv: int = HW_VOLTAGE_LIMIT_MV  # [mV] the output stage's limit; HELLO can only lower it

    def __post_init__(self) -> None:
        if not 0 < self.timeout_us < _CLOCK_MODULUS // 2:
            raise BridgeError(
                f"watchdog timeout_us={self.timeout_us!r} must be in 1..2147483647 µs "
                f"(default {DEFAULT_TIMEOUT_US} µs = 50 ms)"
            )
        if isinstance(self.hw_limit_mv, bool) or not isinstance(self.hw_limit_mv, int) \
                or not 0 <= self.hw_limit_mv <= 0x7FFF:
            raise BridgeError(f"hw_limit_mv={self.hw_limit_mv!r} must be an integer in 0..32767 mV "
                             f"(default {HW_VOLTAGE_LIMIT_MV} mV)")


@dataclass(frozen=True, slots=True)
class WatchdogOutput:
    voltage: float  # [V] to apply now
    flags: StatusFlags  # ENABLED and/or WATCHDOG_TRIPPED, for the SAMPLE
    mode: WatchdogMode


class Watchdog:
    """Call command() for every valid COMMAND and update() every control period."""

    __slots__ = ("_config", "_mode", "_mv", "_last_us", "_limit_mv", "clamped", "trips")

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self._config = config if config is not None else WatchdogConfig()
        self._mode = WatchdogMode.IDLE
        self._mv = 0  # [mV] last enabled set point, within the limit
        self._last_us = 0  # [µs] MCU time of the last COMMAND
        self._limit_mv = self._config.hw_limit_mv
        self.clamped = 0  # COMMANDs cut to the limit
        self.trips = 0

    @property
    def limit(self) -> float:
        """The voltage limit in force [V]."""
        return self._limit_mv / 1000.0

    def set_limit(self, volts: float) -> float:
        """The limit a host HELLO asks for [V], capped at the hardware's; returns the limit in force."""
        mv = round(volts * 1000.0)
        if not 0 <= mv <= 0x7FFF:
            raise BridgeError(f"voltage limit {volts!r} V must be in 0..32.767 V")
        self._limit_mv = min(mv, self._config.hw_limit_mv)
        self._mv = max(-self._limit_mv, min(self._limit_mv, self._mv))
        return self.limit

    @property
    def config(self) -> WatchdogConfig:
        return self._config

    @property
    def mode(self) -> WatchdogMode:
        return self._mode

    def command(self, now_us: int, command: Command) -> None:
        """Take a COMMAND received at MCU time now_us."""
        if not math.isfinite(command.voltage):
            raise BridgeError(
                f"watchdog got a non-finite voltage {command.voltage!r} V; only decoded "
                "COMMANDs (finite by construction) may be fed"
            )
        self._last_us = now_us % _CLOCK_MODULUS
        if command.enable:
            mv = round(command.voltage * 1000.0)
            if abs(mv) > self._limit_mv:
                mv = self._limit_mv if mv > 0 else -self._limit_mv
                self.clamped += 1
            self._mode = WatchdogMode.ENABLED
            self._mv = mv
        else:
            self._mv = 0
            if self._mode is not WatchdogMode.TRIPPED:
                self._mode = WatchdogMode.DISABLED

    def update(self, now_us: int) -> WatchdogOutput:
        """Apply the timeout at MCU time now_us and say what to drive."""
        if self._mode in (WatchdogMode.ENABLED, WatchdogMode.DISABLED):
            elapsed = (now_us - self._last_us) % _CLOCK_MODULUS
            if elapsed >= self._config.timeout_us:
                self._mode = WatchdogMode.TRIPPED
                self._mv = 0
                self.trips += 1
        if self._mode is WatchdogMode.ENABLED:
            return WatchdogOutput(self._mv / 1000.0, StatusFlags.ENABLED, self._mode)
        if self._mode is WatchdogMode.TRIPPED:
            return WatchdogOutput(0.0, StatusFlags.WATCHDOG_TRIPPED, self._mode)
        return WatchdogOutput(0.0, StatusFlags.NONE, self._mode)
