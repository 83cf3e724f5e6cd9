"""Diagnostics shared by every node: latency statistics and `diagnostic_msgs` builders.

The statistics are plain Python (no ROS); the builders only construct messages, so the
controller, the simulator and the serial bridge report in one format:
one DiagnosticStatus per node, named by its fully qualified node name, values as strings.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ftsm_crane_control.errors import ControlError

__all__ = ["Level", "LatencyHistogram", "make_status", "make_array", "format_value"]

HARDWARE_ID = "ftsm_crane"


class Level(enum.IntEnum):
    """DiagnosticStatus levels (the message stores them as one byte)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


class LatencyHistogram:
    """Bounded-memory latency distribution: log-spaced bins from 1 us to 100 s, ~2 % wide.

    Percentiles are read at the upper edge of the bin that holds them (so they never understate);
    count, mean and max are exact.
    """

    _LO = 1e-6  # [s]
    _BINS_PER_DECADE = 120
    _DECADES = 8

    def __init__(self) -> None:
        self._bins = [0] * (self._BINS_PER_DECADE * self._DECADES + 1)
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def clear(self) -> None:
        self._bins = [0] * len(self._bins)
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        if not math.isfinite(seconds):
            return
        s = max(seconds, 0.0)
        self.count += 1
        self.total += s
        if s > self.max:
            self.max = s
        i = 0 if s <= self._LO else int(math.log10(s / self._LO) * self._BINS_PER_DECADE) + 1
        self._bins[min(i, len(self._bins) - 1)] += 1

    def percentile(self, p: float) -> float:
        """The p-th percentile [s] (0 < p <= 100); NaN when empty."""
        if not 0.0 < p <= 100.0:
            raise ControlError(f"percentile must be in (0, 100], got {p}")
        if self.count == 0:
            return math.nan
        rank = math.ceil(p / 100.0 * self.count)
        seen = 0
        for i, n in enumerate(self._bins):
            seen += n
            if seen >= rank:
                edge: float = self._LO * 10.0 ** (i / self._BINS_PER_DECADE)
                return min(edge, self.max)
        return self.max

    @property
    def mean(self) -> float:
        return self.total / self.count if self.count else math.nan


def format_value(value: object) -> str:
    """Diagnostic values are strings: floats with 4 significant digits, bools as true/false."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    if isinstance(value, enum.Enum):
        return str(value.value)
    return str(value)


def make_status(name: str, level: Level, message: str, values: Mapping[str, object]) -> DiagnosticStatus:
    status = DiagnosticStatus()
    status.level = bytes([int(level)])
    status.name = name
    status.message = message
    status.hardware_id = HARDWARE_ID
    status.values = [KeyValue(key=k, value=format_value(v)) for k, v in values.items()]
    return status


def make_array(stamp: object, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """A DiagnosticArray; `stamp` is a builtin_interfaces/Time (e.g. node.get_clock().now().to_msg())."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = list(statuses)
    return arr
