"""MCU-side command watchdog: decides the voltage to apply from the COMMAND stream.

Pure and clocked by the caller, with times in MCU microseconds (u32, wrapping), so it
matches ftsm_wd_* in firmware/ftsm_proto.c step for step. Rules (docs/protocol.md):

- IDLE at boot: 0 V, no flag, no timeout until the first COMMAND arrives.
- A COMMAND with enable=1 applies its voltage (ENABLED), and is the only thing that clears
  a trip. A COMMAND with enable=0 applies 0 V (DISABLED, or stays TRIPPED).
- Once a COMMAND has arrived, update() trips at the first call where no COMMAND came for
  timeout_us or longer: 0 V and WATCHDOG_TRIPPED, latched.
- HEARTBEAT and HELLO do not feed the watchdog: a live link with a dead controller must
  still stop the motor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Final

from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_bridge.protocol import Command, StatusFlags

__all__ = [
    "DEFAULT_TIMEOUT_US",
    "WatchdogMode",
    "WatchdogConfig",
    "WatchdogOutput",
    "Watchdog",
]

DEFAULT_TIMEOUT_US: Final = 50_000  # [µs] 50 missed COMMANDs at 1 kHz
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

    def __post_init__(self) -> None:
        if not 0 < self.timeout_us < _CLOCK_MODULUS // 2:
            raise BridgeError(
                f"watchdog timeout_us={self.timeout_us!r} must be in 1..2147483647 µs "
                f"(default {DEFAULT_TIMEOUT_US} µs = 50 ms)"
            )


@dataclass(frozen=True, slots=True)
class WatchdogOutput:
    voltage: float  # [V] to apply now
    flags: StatusFlags  # ENABLED and/or WATCHDOG_TRIPPED, for the SAMPLE
    mode: WatchdogMode


class Watchdog:
    """Call command() for every valid COMMAND and update() every control period."""

    __slots__ = ("_config", "_mode", "_voltage", "_last_us")

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self._config = config if config is not None else WatchdogConfig()
        self._mode = WatchdogMode.IDLE
        self._voltage = 0.0  # [V] last enabled set point
        self._last_us = 0  # [µs] MCU time of the last COMMAND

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
            self._mode = WatchdogMode.ENABLED
            self._voltage = command.voltage
        else:
            self._voltage = 0.0
            if self._mode is not WatchdogMode.TRIPPED:
                self._mode = WatchdogMode.DISABLED

    def update(self, now_us: int) -> WatchdogOutput:
        """Apply the timeout at MCU time now_us and say what to drive."""
        if self._mode in (WatchdogMode.ENABLED, WatchdogMode.DISABLED):
            elapsed = (now_us - self._last_us) % _CLOCK_MODULUS
            if elapsed >= self._config.timeout_us:
                self._mode = WatchdogMode.TRIPPED
                self._voltage = 0.0
        if self._mode is WatchdogMode.ENABLED:
            return WatchdogOutput(self._voltage, StatusFlags.ENABLED, self._mode)
        if self._mode is WatchdogMode.TRIPPED:
            return WatchdogOutput(0.0, StatusFlags.WATCHDOG_TRIPPED, self._mode)
        return WatchdogOutput(0.0, StatusFlags.NONE, self._mode)
