"""Tables, plots and files that several commands write: the metrics table and overlay of runs
(`compare`, `results`), and a tuning run's progress line, convergence and Pareto plots, front table
and parameter file (`tune`, `results`). The commands import these; they never import each other.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from ftsm_crane_control.core.config import controller_params_to_yaml
from ftsm_crane_control.core.metrics import Metrics
from ftsm_crane_sim.tools.plotting import plot_runs, pyplot, save_figure
from ftsm_crane_sim.tools.runs import Run
from ftsm_crane_sim.tools.tuning import Generation, TuningResult

__all__ = ["TABLE_COLUMNS", "metrics_table", "plot_compare", "Progress", "plot_convergence", "write_result",
           "pareto_table", "plot_pareto"]


# (header, Metrics field, scale, format): the table of `compare` and of the results report.
TABLE_COLUMNS: tuple[tuple[str, str, float, str], ...] = (
    ("ISE", "ise", 1.0, ".4g"),
    ("ITSE", "itse", 1.0, ".4g"),
    ("IAE", "iae", 1.0, ".4g"),
    ("settling [s]", "settling_time", 1.0, ".3f"),
    ("overshoot [mm]", "overshoot", 1e3, ".1f"),
    ("peak swing [rad]", "peak_swing", 1.0, ".4f"),
    ("residual swing [rad]", "residual_swing", 1.0, ".4f"),
    ("peak \\|u\\| [V]", "peak_voltage", 1.0, ".2f"),
    ("∫u² dt [V²s]", "control_effort", 1.0, ".4g"),
    ("TV(u) [V]", "chattering", 1.0, ".4g"),
)


def _cell(value: float, scale: float, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return format(value * scale, fmt)


def metrics_table(rows: Sequence[tuple[str, Metrics]], *, first: str = "run") -> str:
    """A markdown table, one row per labelled run ("—": not settled / not defined)."""
    head = [first] + [c[0] for c in TABLE_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * len(TABLE_COLUMNS)) + "|"]
    for label, m in rows:
        cells = [label.replace("|", "\\|")] + [_cell(getattr(m, f), s, fmt) for _, f, s, fmt in TABLE_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_compare(runs: Sequence[Run], path: str | Path, *, title: str | None = None) -> Path:
    return plot_runs([(r.label, r.columns()) for r in runs], path, signals=("x", "theta", "u", "S"), title=title)


class Progress:
    """One stderr line: a bar over the generations and the best fitness so far."""

    def __init__(self, label: str, generations: int, stream: TextIO | None = None, *, enabled: bool = True) -> None:
        self.label = label
        self.total = generations
        self.stream = stream = stream if stream is not None else sys.stderr  # the stream of now, not of import
        self.enabled = enabled
        self.tty = stream.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, g: Generation) -> None:
        if not self.enabled:
            return
        done = min(g.index, self.total)
        bar = "#" * round(20 * done / self.total) + "." * (20 - round(20 * done / self.total))
        line = (f"{self.label} [{bar}] generation {g.index}/{self.total}  best {g.best:.6g}  "
                f"({g.evaluations} candidates, {time.perf_counter() - self.t0:.0f} s)")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def plot_convergence(histories: Sequence[tuple[str, Sequence[Generation]]], path: str | Path, *,
                     title: str | None = None) -> Path:
    """Best fitness so far (solid) and each generation's best (dots) against the generation."""
    fig, ax = pyplot().subplots(figsize=(7, 4))
    for label, hist in histories:
        gens = [g.index for g in hist]
        (line,) = ax.plot(gens, [g.best for g in hist], lw=1.6, label=f"{label}: best so far")
        ax.plot(gens, [g.generation_best for g in hist], ".", ms=3, color=line.get_color(), alpha=0.6)
    ax.set_yscale("log")
    ax.set_xlabel("generation (0 = initial population)")
    ax.set_ylabel("fitness = objective (+ penalties)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def write_result(result: TuningResult, path: str | Path, *, node_name: str = "ftsm_controller") -> Path:
    """The tuned configuration as a ROS 2 parameter file, with a comment saying how it was made."""
    pb = result.problem
    sc = pb.scenario
    head = [
        f"# Tuned by `ftsm-crane tune`: law {pb.base.gains.law.value}, robust {pb.robust.value}"
        f" ({max(1, len(pb.variants))} plant(s)), seed {result.seed}, population {result.population},"
        f" {len(result.history) - 1} generations.",
        f"# Tuning run: {sc.reference.value} {sc.x0:g} -> {sc.target:g} m, {sc.duration:g} s at {sc.dt:g} s."
        f" Fitness ({pb.objective.describe()} + penalties): start {result.start_fitness:.6g},"
        f" tuned {result.fitness:.6g}.",
    ]
    limits = [f"{name} {v:g} {unit}" for name, v, unit in (
        ("voltage", pb.voltage_limit, "V"), ("residual swing", pb.residual_swing_limit, "rad"),
        ("TV(u)", pb.chattering_limit, "V")) if v is not None]
    if limits:
        head.append("# Limits: " + ", ".join(limits) + ".")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(head) + "\n" + controller_params_to_yaml(result.config, node_name))
    return out


def pareto_table(result: TuningResult) -> tuple[str, list[int]]:
    """Markdown table of the front (worst case over the plant variants) and its archive rows."""
    a = result.archive
    front = [int(i) for i in a.front()]
    names = result.problem.names
    lines = ["| # | ITSE | TV(u) [V] | residual swing [rad] | objective | " + " | ".join(names) + " |",
             "|---:|---:|---:|---:|---:|" + "---:|" * len(names)]
    for k, i in enumerate(front):
        lines.append(f"| {k} | {a.itse[i]:.4g} | {a.chattering[i]:.4g} | {a.residual_swing[i]:.4f} | "
                     f"{a.fitness[i]:.4g} | " + " | ".join(f"{g:.4g}" for g in a.gains[i]) + " |")
    return "\n".join(lines) + "\n", front


def plot_pareto(result: TuningResult, path: str | Path, *, marks: Sequence[tuple[str, float, float, float]] = (),
                title: str | None = None) -> Path:
    """ITSE against TV(u), coloured by residual swing: every feasible candidate (grey) and the front;
    `marks` are (label, ITSE, TV(u), residual swing) points such as the paper's gains."""
    a = result.archive
    front = a.front()
    fig, ax = pyplot().subplots(figsize=(7, 5))
    ok = a.feasible
    ax.scatter(a.itse[ok], a.chattering[ok], s=4, color="0.8", label="feasible candidates")
    sc = ax.scatter(a.itse[front], a.chattering[front], c=a.residual_swing[front], cmap="viridis", s=28,
                    edgecolors="k", linewidths=0.4, label="Pareto front")
    fig.colorbar(sc, ax=ax, label="residual swing [rad]")
    for label, itse, tv, rs in marks:
        ax.plot([itse], [tv], "r*", ms=12)
        ax.annotate(f"{label} ({rs:.4f} rad)", (itse, tv), textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("ITSE (worst over the plant set)")
    ax.set_ylabel("TV(u) [V] (worst over the plant set)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="upper right")
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
