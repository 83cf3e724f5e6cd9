"""Wall-clock pacing of crane_sim and the virtual MCU: absolute deadlines, never re-anchored. No ROS here.

Sample k is due at start + k T on the monotonic clock. The loop waits for the next deadline (taking
commands as they arrive: the latest one is held, zero-order hold, as a real crane holds its
amplifier's input), then steps the plant over one period and publishes. It never waits for the
controller and never slows its clock: a step that starts late is counted; one that starts a whole
period or more late is an overrun, the remaining due samples follow at once, and the run is marked
as not real time. Only a pause moves the deadlines (`restart`), because sim time stops with it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ftsm_crane_sim.errors import SimError

__all__ = ["DeadlineSchedule", "RealtimeStats", "run_realtime"]


class DeadlineSchedule:
    """Deadlines start_ns + k period_ns [ns, monotonic clock]."""

    def __init__(self, period_ns: int, start_ns: int) -> None:
        if period_ns <= 0:
            raise SimError(f"period must be > 0 ns, got {period_ns}")
        self.period_ns = period_ns
        self.start_ns = start_ns
        self.k = 0  # deadlines consumed since the start

    @property
    def next_ns(self) -> int:
        return self.start_ns + (self.k + 1) * self.period_ns

    def due(self, now_ns: int) -> bool:
        return now_ns >= self.next_ns

    def tick(self, now_ns: int) -> int:
        """Consume the next deadline; returns how late `now_ns` is for it [ns] (>= 0 when due)."""
        late = now_ns - self.next_ns
        self.k += 1
        return late

    def restart(self, now_ns: int) -> None:
        """Deadlines from now on (after a pause): the next one is one period away."""
        self.start_ns = now_ns
        self.k = 0


@dataclass
class RealtimeStats:
    """Counts of one real-time run (units in the comments)."""

    period_ns: int
    steps: int = 0
    late: int = 0  # steps that started more than half a period after their deadline
    overruns: int = 0  # steps that started a whole period or more late: the sample went out late
    max_late_ns: int = 0
    running_ns: int = 0  # wall time spent running (pauses excluded) [ns]

    def record(self, late_ns: int) -> None:
        self.steps += 1
        if late_ns > self.max_late_ns:
            self.max_late_ns = late_ns
        if late_ns >= self.period_ns:
            self.overruns += 1
        elif late_ns > self.period_ns // 2:
            self.late += 1

    @property
    def held(self) -> bool:
        """Real time held: no sample was a whole period late."""
        return self.overruns == 0


def run_realtime(
    schedule: DeadlineSchedule,
    stats: RealtimeStats,
    *,
    now_ns: Callable[[], int],
    wait_ns: Callable[[int], None],
    on_wake: Callable[[], None],
    on_deadline: Callable[[], None],
    running: Callable[[], bool],
    paused: Callable[[], bool] = lambda: False,
) -> None:
    """Pace `on_deadline` (step + publish) by `schedule` until `running()` is false.

    `wait_ns(timeout)` blocks at most `timeout` ns and may return early (a command arrived);
    `on_wake` then takes what arrived. While `paused()`, deadlines are not consumed; on resume they
    restart one period from then.
    """
    last = now_ns()
    was_paused = False
    while running():
        now = now_ns()
        if paused():
            was_paused = True
            last = now
            wait_ns(schedule.period_ns)
            on_wake()
            continue
        if was_paused:
            was_paused = False
            schedule.restart(now)
            last = now
        stats.running_ns += now - last
        last = now
        if not schedule.due(now):
            wait_ns(schedule.next_ns - now)
            on_wake()
            continue
        stats.record(schedule.tick(now))
        on_deadline()
