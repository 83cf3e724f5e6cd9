"""The real-time pacing on a fake clock: absolute deadlines, zero-order hold, overruns, pauses."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from ftsm_crane_sim.core.realtime import DeadlineSchedule, RealtimeStats, run_realtime

T = 1_000_000  # control period [ns]


@dataclass
class FakeCrane:
    """A fake clock, commands arriving at given times, and a step that records the command it held."""

    arrivals: list[tuple[int, float]]  # (arrival time [ns], command [V]), in time order
    steps: int  # run this many deadlines
    cost: dict[int, int] = field(default_factory=dict)  # step index -> wall time it takes [ns]
    pause: tuple[int, int] | None = None  # paused over [start, end) [ns]
    now: int = 0
    u: float = 0.0  # held command
    queued: list[float] = field(default_factory=list)
    held: list[tuple[int, float]] = field(default_factory=list)  # (time the step started, command held)

    def wait(self, timeout: int) -> None:
        until = self.now + timeout
        if self.arrivals and self.arrivals[0][0] <= until:
            at, u = self.arrivals.pop(0)
            self.now = max(self.now, at)
            self.queued.append(u)
        else:
            self.now = until

    def wake(self) -> None:
        if self.queued:
            self.u = self.queued[-1]  # the latest command wins
            self.queued.clear()

    def deadline(self) -> None:
        self.held.append((self.now, self.u))
        self.now += self.cost.get(len(self.held) - 1, 0)

    def paused(self) -> bool:
        return self.pause is not None and self.pause[0] <= self.now < self.pause[1]

    def run(self, stats: RealtimeStats | None = None) -> tuple[DeadlineSchedule, RealtimeStats]:
        schedule = DeadlineSchedule(T, 0)
        stats = stats or RealtimeStats(T)
        run_realtime(schedule, stats, now_ns=lambda: self.now, wait_ns=self.wait, on_wake=self.wake,
                     on_deadline=self.deadline, running=lambda: len(self.held) < self.steps, paused=self.paused)
        return schedule, stats


def test_steps_at_absolute_deadlines_holding_the_latest_command() -> None:
    # Answers to samples 0..3 at 0.3 T, 1.2 T (two: the later one wins), nothing for sample 2, 3.9 T.
    crane = FakeCrane([(300_000, 1.0), (1_200_000, 2.0), (1_500_000, 2.5), (3_900_000, 4.0)], steps=5)
    _, stats = crane.run()
    assert [t for t, _ in crane.held] == [T, 2 * T, 3 * T, 4 * T, 5 * T]  # never waits for the controller
    assert [u for _, u in crane.held] == [1.0, 2.5, 2.5, 4.0, 4.0]  # zero-order hold of the latest
    assert (stats.steps, stats.late, stats.overruns, stats.held) == (5, 0, 0, True)


def test_a_command_after_the_deadline_is_held_from_the_next_period_on() -> None:
    crane = FakeCrane([(1_000_001, 7.0)], steps=3)  # 1 ns after sample 1 was due
    crane.run()
    assert [u for _, u in crane.held] == [0.0, 7.0, 7.0]


def test_an_overrun_is_counted_and_the_deadlines_are_not_moved() -> None:
    # Step 1 takes 2.5 periods: samples 2 and 3 are overdue and go out at once, then the grid resumes.
    crane = FakeCrane([], steps=8, cost={1: 2_500_000})
    schedule, stats = crane.run()
    starts = [t for t, _ in crane.held]
    assert starts[:2] == [T, 2 * T]
    assert starts[2:4] == [4_500_000, 4_500_000]  # 1.5 T and 0.5 T late: the burst catches up
    assert starts[4:] == [5 * T, 6 * T, 7 * T, 8 * T]  # back on t_k = k T: sim time stays with the wall
    assert stats.overruns == 1 and stats.late == 0 and not stats.held
    assert stats.max_late_ns == 1_500_000
    assert schedule.next_ns == 9 * T
    assert crane.now // T == len(crane.held)  # one sample per period of wall time


def test_a_late_step_is_counted_as_late_but_not_as_an_overrun() -> None:
    crane = FakeCrane([], steps=3, cost={0: 1_600_000})  # the next deadline is started 0.6 T late
    _, stats = crane.run()
    assert (stats.late, stats.overruns, stats.held) == (1, 0, True)


def test_a_pause_moves_the_deadlines_and_is_not_running_time() -> None:
    crane = FakeCrane([], steps=4, pause=(2_500_000, 10_250_000))
    schedule, stats = crane.run()
    starts = [t for t, _ in crane.held]
    assert starts[:2] == [T, 2 * T]
    # The paused loop looks again every period: it sees the resume at 11 T, the next deadline is T later.
    assert starts[2:] == [12 * T, 13 * T]
    assert stats.running_ns == pytest.approx(4 * T, abs=T)  # the paused 7.75 T are not counted
    assert stats.held


def test_schedule_rejects_a_non_positive_period() -> None:
    with pytest.raises(ValueError, match="period must be > 0"):
        DeadlineSchedule(0, 0)
