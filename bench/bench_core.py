"""Core speed: controller step, 10 s closed loop at 1 ms, against scipy's solve_ivp driven step by step.

Not a test: prints figures measured in this run on this machine. Goals (issue 2): simulator
>= 100x faster than real time, >= 20x faster than the solve_ivp baseline.
"""

from __future__ import annotations

import timeit
from collections.abc import Callable

from scipy.integrate import solve_ivp

from ftsm_crane_control.law import ControllerConfig, SlidingModeController
from ftsm_crane_control.model import CraneParams, accelerations
from ftsm_crane_control.reference import StepReference
from ftsm_crane_sim.simulator import Scenario, simulate

DURATION = 10.0
DT = 1e-3


def best_of(fn: Callable[[], object], repeats: int = 5) -> float:
    """Shortest of `repeats` timed calls [s] (the least disturbed by the rest of the machine)."""
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def controller_step_time(n: int = 20000) -> float:
    ctrl = SlidingModeController(ControllerConfig())

    def run() -> None:
        for k in range(n):
            ctrl.compute(0.1 + 1e-6 * k, 0.05, 0.2, 0.1, 1.5)

    return best_of(run) / n


def scipy_baseline() -> float:
    """The same closed loop, the plant integrated by solve_ivp (RK45) over each held sample."""
    p = CraneParams()
    ctrl = SlidingModeController(ControllerConfig())
    ref = StepReference(0.0, 1.5)

    def rhs(_t: float, y: list[float], u: float) -> list[float]:
        xdd, thdd = accelerations(p, y[1], y[2], y[3], p.a * u - p.c * y[2])
        return [y[2], y[3], xdd, thdd]

    def run() -> None:
        y = [0.0, 0.0, 0.0, 0.0]
        for k in range(int(DURATION / DT)):
            xr, vr, ar = ref(k * DT)
            u = ctrl.compute(y[0], y[1], y[2], y[3], xr, vr, ar).u
            sol = solve_ivp(rhs, (0.0, DT), y, args=(u,), rtol=1e-8, atol=1e-10)
            y = list(sol.y[:, -1])

    return best_of(run, repeats=1)


def main() -> None:
    sc = Scenario(duration=DURATION, dt=DT)
    sim = best_of(lambda: simulate(sc))
    ctrl = controller_step_time()
    base = scipy_baseline()
    rows = [
        ("controller step", f"{ctrl * 1e6:.2f} us", f"{DT / ctrl:.0f} steps per 1 ms period"),
        ("simulate 10 s at 1 ms (RK4, ZOH)", f"{sim:.3f} s", f"{DURATION / sim:.0f}x real time (goal >= 100x)"),
        ("baseline: solve_ivp per sample", f"{base:.3f} s", f"{DURATION / base:.1f}x real time"),
        ("simulator vs baseline", "", f"{base / sim:.0f}x faster (goal >= 20x)"),
    ]
    print(f"{'what':38s} {'time':>12s}  ratio")
    for what, t, ratio in rows:
        print(f"{what:38s} {t:>12s}  {ratio}")


if __name__ == "__main__":
    main()
