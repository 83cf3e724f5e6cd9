"""Many closed-loop runs at once: the scalar kernel in a parallel loop over members (numba prange).

Each member is a `Scenario`, run by `ftsm_crane_sim.core.kernel.run_member`, the very function
`simulate` calls, so member i equals `simulate(scenarios[i])` bit for bit by construction (the
tests check it with exact equality). Members may differ in everything but the time grid (dt and
the number of steps): gains, law, switching, limits, the controller's model, the plant's crane and
options, sensors, noise seed, velocity source and cutoff, initial state, target, reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.law import Guard
from ftsm_crane_control.core.loop import COUNTER_NAMES
from ftsm_crane_control.core.metrics import Metrics
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult, result_from
from ftsm_crane_sim.errors import SimError

__all__ = ["BatchSummary", "BatchResult", "simulate_batch", "SHARED_FIELDS"]

F64 = npt.NDArray[np.float64]

# Scenario fields every member of a batch must have in common.
SHARED_FIELDS = ("dt", "steps")
_GUARDS = tuple(Guard(1 << i) for i in range(12))


@dataclass(frozen=True)
class BatchSummary:
    """Figures per member (arrays of length N), with `ftsm_crane_control.core.metrics` definitions,
    accumulated while running (trapezoidal rule on the same grid, so equal up to rounding)."""

    itse: F64
    ise: F64
    iae: F64
    peak_voltage: F64  # max |u| commanded [V]
    peak_swing: F64  # max |theta| [rad]
    control_effort: F64  # int u^2 dt [V^2 s]
    chattering: F64  # total variation of u, sum |u_k+1 - u_k| [V]


@dataclass(frozen=True)
class BatchResult:
    scenarios: tuple[Scenario, ...]
    t: F64  # (n + 1,) sample times [s]
    signals: dict[str, F64] | None  # CSV_COLUMNS but t, each (n + 1, N); None when not recorded
    guard_counts: dict[Guard, npt.NDArray[np.int64]]  # samples with each single guard bit set, each (N,)
    summary: BatchSummary
    counters: npt.NDArray[np.int64]  # (N, len(COUNTER_NAMES)): the control loop's counters per member
    guard_table: npt.NDArray[np.int64]  # (N, GUARD_COMBINATIONS): samples per guard combination
    trajectories: F64 | None = None  # (N, n + 1, len(CSV_COLUMNS)) as run_member wrote them

    def __len__(self) -> int:
        return len(self.scenarios)

    def guards(self, i: int) -> dict[str, int]:
        """Member i's guard counts as `SimResult.guards` has them."""
        row = self.guard_table[i]
        return {Guard(int(g)).describe(): int(row[g]) for g in np.flatnonzero(row)}

    def member(self, i: int) -> SimResult:
        """Member i as `simulate` returns it (the same type, the same numbers)."""
        if self.trajectories is None:
            raise SimError("this batch ran with record=False: run it with record=True to get trajectories")
        return result_from(self.scenarios[i], self.trajectories[i], self.counters[i], self.guard_table[i])

    def member_counters(self, i: int) -> dict[str, int]:
        return dict(zip(COUNTER_NAMES, map(int, self.counters[i]), strict=True))

    def metrics(self, i: int) -> Metrics:
        return self.member(i).metrics


def _check_shared(scs: Sequence[Scenario]) -> None:
    if not scs:
        raise SimError("a batch needs at least one scenario")
    first = scs[0]
    for name in SHARED_FIELDS:
        v0 = getattr(first, name)
        for i, sc in enumerate(scs):
            if getattr(sc, name) != v0:
                raise SimError(
                    f"batch members must share {name}: member 0 has {v0!r}, member {i} has {getattr(sc, name)!r}; "
                    f"run them in separate batches"
                )


def simulate_batch(scenarios: Sequence[Scenario], *, record: bool = True) -> BatchResult:
    """Run every scenario; member i reproduces `simulate(scenarios[i])` exactly.

    record=False keeps no trajectories (memory stays O(N)) and accumulates the summary instead,
    which is what tuning needs.
    """
    scs = tuple(scenarios)
    _check_shared(scs)
    N = len(scs)
    n = scs[0].steps
    packs = [sc.packed() for sc in scs]
    L, C, P, Q, init = (np.ascontiguousarray(np.stack([p[j] for p in packs])) for j in range(5))
    noises = [sc.noise() for sc in scs]
    if any(len(z) for z in noises):
        noise = np.stack([z if len(z) else np.zeros((n + 1, 2)) for z in noises])
    else:
        noise = np.zeros((N, 0, 2))
    out = np.empty((N, n + 1 if record else 0, kernel.OUT_COLUMNS))
    summary = np.zeros((N, kernel.SUMMARY_SIZE))
    counts = kernel.counter_array(N)
    table = np.zeros((N, kernel.GUARD_COMBINATIONS), dtype=np.int64)
    kernel.run_batch(L, C, P, Q, init, n, scs[0].dt_ns, noise, record, out, summary, counts, table)
    bits = np.arange(kernel.GUARD_COMBINATIONS)
    guard_counts = {g: table[:, (bits & int(g)) != 0].sum(axis=1) for g in _GUARDS}
    t_grid = np.array([kernel.stamp_seconds(k * scs[0].dt_ns) for k in range(n + 1)])
    sig: dict[str, F64] | None = None
    if record:
        sig = {name: out[:, :, j].T for j, name in enumerate(CSV_COLUMNS) if name != "t"}
    result_summary = BatchSummary(itse=summary[:, 0], ise=summary[:, 1], iae=summary[:, 2],
                                  peak_voltage=summary[:, 3], peak_swing=summary[:, 4],
                                  control_effort=summary[:, 5], chattering=summary[:, 6])
    return BatchResult(scenarios=scs, t=t_grid, signals=sig, guard_counts=guard_counts, summary=result_summary,
                       counters=counts, guard_table=table, trajectories=out if record else None)
