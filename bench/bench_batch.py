"""Batch simulator speed: member-steps per second over 10 s at 1 ms, against today's numpy batch
(bench/baseline_batch.py) and the single-run simulator in a loop, all measured in this run.

Not a test: prints figures measured now on this machine, with the load average beside them.
Goals (issue 10): >= 5 M member-steps/s at 300 members and >= 10x today's batch. Members differ
in gains and in the plant (rope, payload, deadband), as in a robust tuning generation.
"""

from __future__ import annotations

import os
import sys
import timeit
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import baseline_batch  # noqa: E402

from ftsm_crane_control.core.law import ControllerConfig  # noqa: E402
from ftsm_crane_control.core.model import CraneParams  # noqa: E402
from ftsm_crane_sim.core.batch import simulate_batch  # noqa: E402
from ftsm_crane_sim.core.kernel import warm_up  # noqa: E402
from ftsm_crane_sim.core.plant import PlantOptions  # noqa: E402
from ftsm_crane_sim.core.simulator import Scenario, simulate  # noqa: E402

MEMBERS = 300
DURATION = 10.0
DT = 1e-3
SCALING = (100, 1000)  # further population sizes, for context


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    """Shortest of `repeats` timed calls [s] (the least disturbed by the rest of the machine)."""
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def population(n: int) -> list[Scenario]:
    rng = np.random.default_rng(5)
    base = Scenario(duration=DURATION, dt=DT)
    g0 = base.controller.gains
    out = []
    for _ in range(n):
        scale = rng.uniform(0.85, 1.15, size=6)
        scale[1] = min(scale[1], scale[0])  # keep condition (14): k1 l clearly above k2
        gains = g0.replace(k1=g0.k1 * scale[0], k2=g0.k2 * scale[1], alpha1=g0.alpha1 * scale[2],
                           alpha2=g0.alpha2 * scale[3], beta1=g0.beta1 * scale[4], beta2=g0.beta2 * scale[5])
        crane = CraneParams(l=float(rng.choice([0.8, 1.0, 1.2])), mp=float(rng.choice([1.2, 2.24])))
        out.append(replace(base, controller=ControllerConfig(gains=gains), plant_crane=crane,
                           plant=PlantOptions(deadband=float(rng.choice([0.0, 0.5, 1.0])))))
    return out


def main() -> None:
    warm_up(batch=True)
    scs = population(MEMBERS)
    steps = scs[0].steps
    member_steps = MEMBERS * (steps + 1)
    simulate_batch(scs[:2], record=False)
    load = os.getloadavg()
    # Interleaved, best of each: on a shared machine the load drifts; both sides see the same drift.
    rec_off = rec_on = base = single = float("inf")
    for _ in range(2):
        rec_off = min(rec_off, best_of(lambda: simulate_batch(scs, record=False)))
        rec_on = min(rec_on, best_of(lambda: simulate_batch(scs, record=True), 1))
        single = min(single, best_of(lambda: [simulate(sc) for sc in scs[:30]], 1) / 30 * MEMBERS)
        base = min(base, best_of(lambda: baseline_batch.simulate_batch(scs, record=False), 1))
    load_end = os.getloadavg()
    rows = [
        ("baseline: today's numpy batch", base, "1x"),
        ("simulate in a loop (one core)", single, f"{base / single:.1f}x"),
        ("batch, summary only (tuning)", rec_off, f"{base / rec_off:.1f}x (goal >= 10x)"),
        ("batch, trajectories recorded", rec_on, f"{base / rec_on:.1f}x"),
    ]
    print(f"load average {load[0]:.2f} at start, {load_end[0]:.2f} at end ({os.cpu_count()} cores)")
    print(f"{MEMBERS} members x {steps} steps ({DURATION:g} s at {DT * 1e3:g} ms); best of repeated runs")
    print(f"{'what':38s} {'time':>10s} {'member-steps/s':>15s}  vs baseline")
    for what, t, ratio in rows:
        print(f"{what:38s} {t:>8.3f} s {member_steps / t / 1e6:>13.2f} M  {ratio}")
    print("goals: >= 5 M member-steps/s at 300 members and >= 10x today's batch")
    print(f"{'population size':38s} {'time/step':>10s} {'member-steps/s':>15s}")
    for size in SCALING:
        big = population(size)
        t = best_of(lambda big=big: simulate_batch(big, record=False), repeats=2)
        rate = size * (steps + 1) / t
        label = f"N = {size}, summary only"
        print(f"{label:38s} {t / steps * 1e6:>7.1f} us {rate / 1e6:>13.2f} M")


if __name__ == "__main__":
    main()
