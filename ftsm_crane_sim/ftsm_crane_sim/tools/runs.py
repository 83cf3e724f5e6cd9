"""Runs to compare: simulator CSVs (`ftsm-crane simulate --csv`), rosbag2 bags, or results in memory.

A run is the simulator's columns (`ftsm_crane_sim.core.simulator.CSV_COLUMNS`, SI units) with its time
counted from the start of the move, so that runs overlay on shared axes. Bags are read through
`ftsm_crane_control.tools.bag_writer` (imported only when a bag is given); by default only the bag's last move is
kept, as `ftsm-crane analyze` does.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_sim.core.simulator import CSV_COLUMNS
from ftsm_crane_sim.errors import SimError

__all__ = ["Run", "load_run", "read_csv", "run_from_columns", "is_bag"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Run:
    label: str
    source: str  # where it came from (a path, or a description)
    t: F64  # [s] from the start of the move
    x: F64
    theta: F64
    x_dot: F64
    theta_dot: F64
    u: F64
    x_ref: F64
    s1: F64
    s2: F64
    S: F64

    def columns(self) -> dict[str, F64]:
        return {name: getattr(self, name) for name in CSV_COLUMNS}

    def metrics(self) -> Metrics:
        """From where the cart starts to the final reference, as `ftsm-crane analyze` measures a bag."""
        return compute_metrics(self.t, self.x, self.theta, self.x_dot, self.u, self.x_ref,
                               target=float(self.x_ref[-1]), start=float(self.x[0]))


def run_from_columns(label: str, columns: Mapping[str, npt.ArrayLike], *, source: str = "") -> Run:
    """A run from CSV_COLUMNS arrays (e.g. `SimResult.columns()`), its time moved to start at 0."""
    missing = [c for c in CSV_COLUMNS if c not in columns]
    if missing:
        raise SimError(f"run {label!r} lacks column(s) {missing}; a run needs {', '.join(CSV_COLUMNS)}")
    cols = {c: np.array(columns[c], dtype=float) for c in CSV_COLUMNS}
    n = len(cols["t"])
    if n < 2 or any(len(v) != n for v in cols.values()):
        raise SimError(f"run {label!r} needs at least two samples and columns of equal length")
    t = cols["t"]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0.0) and t[-1] > t[0]):
        raise SimError(f"run {label!r}: the times t must be finite and increasing")
    cols["t"] = t - t[0]
    return Run(label=label, source=source, **cols)


def read_csv(path: str | Path) -> dict[str, F64]:
    """The columns of a simulator CSV: header exactly `t,x,theta,...,S`, then numbers."""
    p = Path(path)
    try:
        with open(p, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise SimError(f"cannot read {p}: {exc.strerror}") from None
    expected = ",".join(CSV_COLUMNS)
    if not rows or tuple(c.strip() for c in rows[0]) != CSV_COLUMNS:
        got = ",".join(rows[0]) if rows else "an empty file"
        raise SimError(f"{p} is not a simulator CSV: its header must be {expected} "
                         f"(as `ftsm-crane simulate --csv` writes it), got {got}")
    try:
        data = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
    except ValueError:
        raise SimError(f"{p}: every row after the header must hold {len(CSV_COLUMNS)} numbers") from None
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] != len(CSV_COLUMNS):
        raise SimError(f"{p}: every row after the header must hold {len(CSV_COLUMNS)} numbers")
    return {name: data[:, i].copy() for i, name in enumerate(CSV_COLUMNS)}


def is_bag(path: str | Path) -> bool:
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").exists()) or (
        p.is_file() and p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").exists())


def load_run(path: str | Path, *, label: str | None = None, whole: bool = False,
             namespace: str | None = None) -> Run:
    """A CSV or a bag (directory, or its .mcap/.db3 file); for bags, the last move unless `whole`."""
    p = Path(path)
    name = label if label is not None else (p.parent.name if p.is_file() and is_bag(p) else p.stem or p.name)
    if is_bag(p):
        try:
            from ftsm_crane_sim.tools.bag_reader import read_trace
        except ImportError as exc:
            raise SimError(f"reading bags needs ftsm_crane_sim.tools.bag_reader and rosbags ({exc}); "
                           "run ./dev.sh setup") from None
        trace = read_trace(p, namespace=namespace)
        if not whole:
            trace = trace.move()
        if len(trace) < 2:
            raise SimError(f"bag {p} holds fewer than two samples of its move; try --whole")
        return run_from_columns(name, trace.columns(), source=str(p))
    if p.is_dir():
        raise SimError(f"{p} is a directory but not a rosbag2 bag (no metadata.yaml)")
    if not p.exists():
        raise SimError(f"run {p} does not exist")
    return run_from_columns(name, read_csv(p), source=str(p))
