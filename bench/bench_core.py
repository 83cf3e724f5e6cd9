"""Core speed: the controller step as the node calls it, a NaN flood, and a 10 s closed loop at 1 ms,
each against today's pure-Python implementation (bench/baseline_simulator.py) measured in this run.

Not a test: prints figures measured now on this machine, with the load average beside them.
Goals (issue 10): simulate >= 1000x real time and >= 20x the baseline; controller step <= 5 us.
Issue 13: a NaN flood costs the loop no more than normal states.
"""

from __future__ import annotations

import math
import os
import sys
import timeit
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import baseline_simulator as baseline  # noqa: E402

from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController  # noqa: E402
from ftsm_crane_control.core.loop import ControlLoop, LoopConfig  # noqa: E402
from ftsm_crane_control.core.reference import ReferenceKind  # noqa: E402
from ftsm_crane_sim.core.kernel import warm_up  # noqa: E402
from ftsm_crane_sim.core.simulator import Scenario, simulate  # noqa: E402

DURATION = 10.0
DT = 1e-3
STEPS = 20000


def best_of(fn: Callable[[], object], repeats: int = 5) -> float:
    """Shortest of `repeats` timed calls [s] (the least disturbed by the rest of the machine)."""
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def loop_step_time(x: float, theta: float) -> float:
    """ControlLoop.step per call [s], with fresh stamps, as the controller node calls it."""
    loop = ControlLoop(ControllerConfig(), LoopConfig(), move=(ReferenceKind.STEP, 1.5))
    t0 = [0.0]

    def run() -> None:
        step = loop.step
        t = t0[0]
        for k in range(STEPS):
            step(t + k * DT, x, theta, 0.2, 0.1)
        t0[0] = t + STEPS * DT

    return best_of(run) / STEPS


def law_time(ctrl: object) -> float:
    compute = ctrl.compute  # type: ignore[attr-defined]

    def run() -> None:
        for k in range(STEPS):
            compute(0.1 + 1e-6 * k, 0.05, 0.2, 0.1, 1.5)

    return best_of(run) / STEPS


def main() -> None:
    warm_up()
    sc = Scenario(duration=DURATION, dt=DT)
    simulate(sc)
    load = os.getloadavg()
    sim = best_of(lambda: simulate(sc))
    base_sim = best_of(lambda: baseline.simulate(sc), repeats=3)
    step = loop_step_time(0.1, 0.05)
    nan_step = loop_step_time(math.nan, math.nan)
    bad_swing = loop_step_time(0.1, 2.357)
    law = law_time(SlidingModeController(ControllerConfig()))
    base_law = law_time(baseline.SlidingModeController(ControllerConfig()))
    load_end = os.getloadavg()
    rows = [
        ("controller step (ControlLoop.step)", f"{step * 1e6:.2f} us", f"goal <= 5 us; {DT / step:.0f} per 1 ms"),
        ("  same, NaN flood", f"{nan_step * 1e6:.2f} us", f"{nan_step / step:.2f}x a normal state (goal <= 1x-ish)"),
        ("  same, swing beyond range", f"{bad_swing * 1e6:.2f} us", f"{bad_swing / step:.2f}x a normal state"),
        ("law alone (SlidingModeController)", f"{law * 1e6:.2f} us", f"baseline {base_law * 1e6:.2f} us"),
        ("simulate 10 s at 1 ms (RK4, ZOH)", f"{sim * 1e3:.2f} ms",
         f"{DURATION / sim:.0f}x real time (goal >= 1000x)"),
        ("baseline: today's simulate", f"{base_sim * 1e3:.1f} ms", f"{DURATION / base_sim:.0f}x real time"),
        ("simulate vs baseline", "", f"{base_sim / sim:.0f}x faster (goal >= 20x)"),
    ]
    print(f"load average {load[0]:.2f} at start, {load_end[0]:.2f} at end (2 cores)")
    print(f"{'what':38s} {'time':>12s}  ratio")
    for what, t, ratio in rows:
        print(f"{what:38s} {t:>12s}  {ratio}")


if __name__ == "__main__":
    main()
