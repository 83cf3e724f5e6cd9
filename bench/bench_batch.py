"""Batch simulator speed: member-steps per second for 100 members over 10 s at 1 ms, against the
scalar simulator in a loop (a few members timed, extrapolated per member-step), in this run.

Not a test: prints figures measured now on this machine. Goals (issue 5): >= 1e6 member-steps/s
and >= 20x the scalar loop. Members differ in gains and in the plant (rope, payload, deadband),
as in a robust tuning generation.
"""

from __future__ import annotations

import timeit
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ftsm_crane_control.law import ControllerConfig
from ftsm_crane_control.model import CraneParams
from ftsm_crane_sim.batch import simulate_batch
from ftsm_crane_sim.plant import PlantOptions
from ftsm_crane_sim.simulator import Scenario, simulate

MEMBERS = 100
DURATION = 10.0
DT = 1e-3
SCALAR_MEMBERS = 3  # timed one by one, then extrapolated
SCALING = (300, 1000)  # further population sizes, for context


def best_of(fn: Callable[[], object], repeats: int = 5) -> float:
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
    scs = population(MEMBERS)
    steps = scs[0].steps
    member_steps = MEMBERS * steps
    simulate_batch(scs[:2], record=False)  # warm-up: imports, allocator
    # Interleaved, best of each: on a shared machine the load drifts; both sides see the same drift.
    rec_off = rec_on = scalar = float("inf")
    for _ in range(3):
        scalar = min(scalar, best_of(lambda: [simulate(sc) for sc in scs[:SCALAR_MEMBERS]], 1)
                     / (SCALAR_MEMBERS * steps))
        rec_off = min(rec_off, best_of(lambda: simulate_batch(scs, record=False), 1))
        rec_on = min(rec_on, best_of(lambda: simulate_batch(scs, record=True), 1))
    base_rate = 1.0 / scalar
    rows = [
        ("scalar simulate in a loop (baseline)", f"{scalar * 1e6:.2f} us", f"{base_rate / 1e6:.3f} M", "1x"),
        ("batch, summary only (tuning)", f"{rec_off:.3f} s", f"{member_steps / rec_off / 1e6:.3f} M",
         f"{member_steps / rec_off / base_rate:.1f}x"),
        ("batch, trajectories recorded", f"{rec_on:.3f} s", f"{member_steps / rec_on / 1e6:.3f} M",
         f"{member_steps / rec_on / base_rate:.1f}x"),
    ]
    print(f"{MEMBERS} members x {steps} steps ({DURATION:g} s at {DT * 1e3:g} ms); best of repeated runs")
    print(f"{'what':38s} {'time':>10s} {'member-steps/s':>15s}  vs baseline")
    for what, t, rate, ratio in rows:
        print(f"{what:38s} {t:>10s} {rate:>15s}  {ratio}")
    print("goals: >= 1 M member-steps/s and >= 20x the scalar loop")
    # Context: a step costs a fixed ~200 numpy calls plus a share per member, so the rate grows with N.
    print(f"{'population size':38s} {'time/step':>10s} {'member-steps/s':>15s}  vs baseline")
    for size in SCALING:
        big = population(size)
        t = best_of(lambda big=big: simulate_batch(big, record=False), repeats=2)
        rate = size * steps / t
        label = f"N = {size}, summary only"
        print(f"{label:38s} {t / steps * 1e6:>7.1f} us {rate / 1e6:>13.3f} M  {rate / base_rate:.1f}x")


if __name__ == "__main__":
    main()
