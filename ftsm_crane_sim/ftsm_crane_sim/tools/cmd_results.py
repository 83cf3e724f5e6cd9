"""`ftsm-crane results --out docs/results`: regenerate the results report (PNGs and README.md).

One command, seeded, writes every figure and table of the report:
  1. the three controllers at the paper's gains (Tables 1 and 2), step and trapezoid;
  2. gains tuned for the goal (`ftsm-crane tune`'s default: least ITSE with residual swing and
     TV(u) no more than the paper's) against the paper's, for each law; FTSM on the weighted crane
     objective and on ITSE alone for contrast; the Pareto front of the FTSM tuning;
  3. robust tuning (the goal on the worst case over 12 plants) against nominal tuning, on the
     robust set and on 60 plants the tuning did not all see, with the paper's gains.
The plant is the shipped simulator parameter file, as `ftsm-crane simulate` uses it.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.law import ControllerConfig, Law
from ftsm_crane_control.core.metrics import Metrics
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.batch import simulate_batch
from ftsm_crane_sim.core.config import plant_from_params
from ftsm_crane_sim.core.simulator import Scenario, simulate
from ftsm_crane_sim.tools.plotting import pyplot, save_figure
from ftsm_crane_sim.tools.reports import (
    Progress,
    metrics_table,
    pareto_table,
    plot_compare,
    plot_convergence,
    plot_pareto,
    write_result,
)
from ftsm_crane_sim.tools.runs import Run, run_from_columns
from ftsm_crane_sim.tools.setup_run import controller_file, default_sim_params
from ftsm_crane_sim.tools.tuning import (
    DEADBANDS,
    GOAL_SPREAD,
    LIGHT_PAYLOAD,
    LIMIT_WEIGHT,
    ROPE_SCALES,
    TUNABLE,
    UNSETTLED_TAIL,
    VOLTAGE_OFFSET,
    Evaluation,
    Objective,
    PlantVariant,
    Robust,
    TuningProblem,
    TuningResult,
    default_variants,
    evaluate,
    goal_problem,
    plant_variants,
    tune,
)

__all__ = ["register", "run", "ReportSettings", "FULL", "QUICK", "write_report"]

LAWS = ("ftsm", "tsm", "smc")
GAIN_ORDER = ("k1", "k2", "alpha1", "alpha2", "beta1", "beta2")


@dataclass(frozen=True)
class ReportSettings:
    duration: float = 10.0  # [s] every run
    dt: float = 1e-3  # [s]
    population: int = 20
    generations: int = 30
    robust_population: int = 20  # the robust tuning scores each candidate on 12 plants
    robust_generations: int = 30
    seed: int = 1
    voltage_limit: float = 9.0  # [V] tuning penalty (the paper's step peaks near 8 V)
    eval_ropes: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.2)  # [m] robustness evaluation grid
    eval_masses: tuple[float, ...] = (1.2, 1.7, 2.24)  # [kg]
    eval_deadbands: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5)  # [V]


FULL = ReportSettings()
QUICK = ReportSettings(duration=3.0, dt=5e-3, population=6, generations=1, robust_population=5,
                       robust_generations=1, eval_ropes=(0.8, 1.2),
                       eval_masses=(2.24,), eval_deadbands=(0.0, 1.0))  # a smoke run, not results


def register(sub: Any) -> None:
    p = sub.add_parser("results", help="regenerate the results report (docs/results)",
                       description="Simulate, tune and compare; write PNGs and README.md into --out.")
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="output directory (default docs/results)")
    p.add_argument("--quick", action="store_true", help="tiny settings for a smoke run (not for the docs)")
    p.add_argument("--seed", type=int, help=f"search seed (default {FULL.seed})")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    st = QUICK if args.quick else FULL
    if args.seed is not None:
        st = replace(st, seed=args.seed)
    path = write_report(args.out, st, quiet=args.quiet, command=_command(args))
    print(f"wrote {path}")
    return 0


def _command(args: argparse.Namespace) -> str:
    parts = ["ftsm-crane results", f"--out {args.out}"]
    if args.quick:
        parts.append("--quick")
    if args.seed is not None:
        parts.append(f"--seed {args.seed}")
    return " ".join(parts)


class _Report:
    """Markdown pieces, in order."""

    def __init__(self) -> None:
        self.parts: list[str] = []

    def add(self, *lines: str) -> None:
        self.parts.append("\n".join(lines) + "\n")

    def text(self) -> str:
        return "\n".join(self.parts)


def _paper_configs() -> dict[str, ControllerConfig]:
    return {law: controller_config_from_params(load_ros_params(controller_file(law))) for law in LAWS}


def _fmt(v: float, spec: str = ".3g") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _seconds(v: float) -> str:
    return "not settled" if math.isnan(v) else f"{v:.2f} s"


def _pct(new: float, old: float) -> str:
    return _fmt(100.0 * (new - old) / old, "+.0f") + " %"


def _simulate(label: str, sc: Scenario) -> Run:
    return run_from_columns(label, simulate(sc).columns(), source="simulated")


def _tune(problem: TuningProblem, st: ReportSettings, label: str, quiet: bool,
          spread: float | None = None) -> TuningResult:
    robust = problem.robust is not Robust.NOMINAL
    pop = st.robust_population if robust else st.population
    gens = st.robust_generations if robust else st.generations
    progress = Progress(f"results: tune {label}", gens, enabled=not quiet)
    try:
        return tune(problem, population=pop, generations=gens, seed=st.seed, progress=progress, spread=spread)
    finally:
        progress.close()


def _gains_table(columns: Sequence[tuple[str, ControllerConfig]]) -> str:
    head = "| gain | " + " | ".join(c[0] for c in columns) + " |"
    lines = [head, "|---|" + "---:|" * len(columns)]
    for name in GAIN_ORDER:
        cells = []
        for _, cfg in columns:
            used = name in TUNABLE[cfg.gains.law]
            cells.append(format(getattr(cfg.gains, name), ".4g") if used else "—")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    fixed = columns[0][1].gains
    lines.append(f"\nFixed during tuning: q1/p1 = {fixed.q1}/{fixed.p1}, q2/p2 = {fixed.q2}/{fixed.p2}, "
                 f"eta = {fixed.eta:g}, K = {fixed.K:g}, switching {fixed.switching.value}.")
    return "\n".join(lines) + "\n"


def _head_rows(table: str, n: int) -> str:
    """The header and the first n rows of a markdown table, with a count of the rest."""
    lines = table.rstrip("\n").split("\n")
    rest = len(lines) - 2 - n
    return "\n".join(lines[: n + 2]) + (f"\n\n({rest} more rows: `ftsm-crane tune --pareto` prints all.)"
                                         if rest > 0 else "")


def _worst(ev: Evaluation) -> tuple[float, float, float]:
    """(ITSE, TV(u), residual swing) of candidate 0, worst over the plant variants."""
    return float(np.max(ev.itse[0])), float(np.max(ev.chattering[0])), float(np.max(ev.residual_swing[0]))


def _goal_line(where: str, paper: Evaluation, tuned: Evaluation, *, law: str = "FTSM") -> str:
    """Do the tuned gains beat the paper's on ITSE with no more residual swing and no more TV(u)?
    Each figure is the worst over the evaluation's plants (one plant: that run)."""
    (pi, pt, pr), (ti, tt, tr) = _worst(paper), _worst(tuned)
    met = ti < pi and tr <= pr and tt <= pt
    return (f"**Goal ({where}): {'met' if met else 'NOT met'}.** Tuned {law} against the paper's gains: "
            f"ITSE {ti:.4g} vs {pi:.4g} ({'lower' if ti < pi else 'not lower'}), residual swing {tr:.4f} vs "
            f"{pr:.4f} rad ({'no more' if tr <= pr else 'more'}), TV(u) {tt:.4g} vs {pt:.4g} V "
            f"({'no more' if tt <= pt else 'more'}).")


def _set_table(rows: Sequence[tuple[str, Evaluation]]) -> str:
    lines = ["| gains (robust set) | worst ITSE | worst TV(u) [V] | worst residual swing [rad] | "
             "worst swing settling [s] | worst peak \\|u\\| [V] |", "|---|---:|---:|---:|---:|---:|"]
    for label, ev in rows:
        i, t, r = _worst(ev)
        lines.append(f"| {label} | {i:.4g} | {t:.4g} | {r:.4f} | {np.max(ev.swing_settling[0]):.3g} | "
                     f"{np.max(ev.peak_voltage[0]):.2f} |")
    return "\n".join(lines) + "\n"


LATE = 2.0  # [s] "late swing": max |theta| over the last LATE seconds of a run (defined, settled or not)


@dataclass(frozen=True)
class _Robustness:
    label: str
    metrics: list[Metrics]  # per evaluation plant
    late_swing: list[float]  # [rad] per evaluation plant


def _evaluate_on_plants(label: str, cfg: ControllerConfig, base: Scenario,
                        plants: Sequence[PlantVariant]) -> _Robustness:
    scs = [replace(base, controller=cfg, plant_crane=v.crane, plant=v.options) for v in plants]
    batch = simulate_batch(scs)
    assert batch.signals is not None
    late = batch.t >= batch.t[-1] - LATE
    swing = np.abs(batch.signals["theta"][late]).max(axis=0)
    return _Robustness(label, [batch.metrics(i) for i in range(len(scs))], [float(v) for v in swing])


def _robust_table(rows: Sequence[_Robustness]) -> str:
    lines = [r"| gains | mean ITSE | worst ITSE | settled (2 % band) | worst settling [s] | worst \|final error\| [mm] "
             rf"| worst peak swing [rad] | worst late swing [rad] (last {LATE:g} s) | worst peak \|u\| [V] "
             "| mean TV(u) [V] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        m = r.metrics
        settled = [x.settling_time for x in m if not math.isnan(x.settling_time)]
        lines.append(
            f"| {r.label} | {np.mean([x.itse for x in m]):.4g} | {max(x.itse for x in m):.4g} | "
            f"{len(settled)} of {len(m)} | {_fmt(max(settled) if settled else math.nan, '.3f')} | "
            f"{1e3 * max(abs(x.final_error) for x in m):.1f} | {max(x.peak_swing for x in m):.4f} | "
            f"{max(r.late_swing):.4f} | {max(x.peak_voltage for x in m):.2f} | "
            f"{np.mean([x.chattering for x in m]):.4g} |")
    return "\n".join(lines) + "\n"


def _robust_notes(rows: Sequence[_Robustness], plants: Sequence[PlantVariant]) -> list[str]:
    paper, nominal, robust = rows
    worst = {r.label: max(m.itse for m in r.metrics) for r in rows}
    settled = {r.label: sum(not math.isnan(m.settling_time) for m in r.metrics) for r in rows}
    db_max = max(v.options.deadband for v in plants)
    err = 1e3 * max(abs(m.final_error) for m, v in zip(paper.metrics, plants, strict=True)
                    if v.options.deadband == db_max)
    return [
        f"- Worst-case ITSE: robust {worst[robust.label]:.3g}, nominal {worst[nominal.label]:.3g} "
        f"({_pct(worst[robust.label], worst[nominal.label])}), paper {worst[paper.label]:.3g}; "
        f"mean ITSE {np.mean([m.itse for m in robust.metrics]):.3g} against "
        f"{np.mean([m.itse for m in nominal.metrics]):.3g}.",
        f"- Runs that end inside the 2 % band: robust {settled[robust.label]}, nominal {settled[nominal.label]}, "
        f"paper {settled[paper.label]} of {len(plants)}. A deadband swallows the small voltages of the last "
        f"centimetres, so the cart stops short: with the paper's gains by up to {err:.0f} mm at "
        f"Δ = {db_max:g} V.",
    ]


def _plot_robustness(rows: Sequence[_Robustness], plants: Sequence[PlantVariant], path: Path) -> None:
    ropes = sorted({v.crane.l for v in plants})
    dbs = sorted({v.options.deadband for v in plants})
    fig, (a1, a2, a3) = pyplot().subplots(1, 3, figsize=(13, 4))
    for r in rows:
        by = list(zip(r.metrics, r.late_swing, plants, strict=True))
        a1.plot(ropes, [max(m.itse for m, _, v in by if v.crane.l == lv) for lv in ropes], "o-", label=r.label)
        a2.plot(dbs, [1e3 * max(abs(m.final_error) for m, _, v in by if v.options.deadband == d) for d in dbs],
                "o-", label=r.label)
        a3.plot(dbs, [max(w for _, w, v in by if v.options.deadband == d) for d in dbs], "o-", label=r.label)
    a1.set_xlabel("plant rope length l [m] (controller model: 1 m)")
    a1.set_ylabel("worst ITSE over payload and deadband")
    a2.set_xlabel("plant deadband Δ [V]")
    a2.set_ylabel("worst |final cart error| [mm]")
    a3.set_xlabel("plant deadband Δ [V]")
    a3.set_ylabel(f"worst swing in the last {LATE:g} s [rad]")
    for a in (a1, a2, a3):
        a.grid(True, alpha=0.3)
        a.legend(fontsize="small")
    save_figure(fig, path)


def write_report(out: Path, st: ReportSettings, *, quiet: bool = False, command: str = "") -> Path:
    """Run everything and write `out/README.md` with its figures; returns the README path."""
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    crane, options = plant_from_params(default_sim_params())
    paper = _paper_configs()
    base = Scenario(plant_crane=crane, plant=options, duration=st.duration, dt=st.dt)
    doc = _Report()
    doc.add(
        "# Results: FTSM, TSM and SMC on the simulated gantry crane",
        "",
        f"Generated by `{command or 'ftsm-crane results --out docs/results'}`; every figure and table below comes "
        "from that one command (seeded, deterministic). Runtime and settings are at the end.",
        "",
        f"Every run: the shipped plant (`ftsm_crane_sim/config/crane_sim.yaml`: Table 1 crane, the motor "
        f"constants of the paper notes, ideal sensors, no friction), a {1.5:g} m move from rest, "
        f"{st.duration:g} s at {st.dt * 1e3:g} ms, RK4 with the voltage held over each period. Metric definitions: "
        "`ftsm_crane_control/core/metrics.py` (settling: last exit from the 2 % band; TV(u): total variation of u, "
        "a measure of chattering).",
    )

    # 1. paper gains
    doc.add("## 1. The three controllers at the paper's gains (Tables 1 and 2)")
    settle: dict[str, float] = {}
    for kind in (ReferenceKind.STEP, ReferenceKind.TRAPEZOID):
        runs = [_simulate(law.upper(), replace(base, controller=paper[law], reference=kind)) for law in LAWS]
        png = f"paper_{kind.value}.png"
        plot_compare(runs, out / png, title=f"paper gains, {kind.value} to 1.5 m")
        ms = [(r.label, r.metrics()) for r in runs]
        if kind is ReferenceKind.STEP:
            settle = {label: m.settling_time for label, m in ms}
        doc.add(f"### {kind.value.capitalize()}", "", f"![{kind.value}]({png})", "", metrics_table(ms, first="law"))
    order = sorted(settle, key=lambda k: (math.isnan(settle[k]), settle[k]))
    doc.add(
        "Step settling order here: " + ", ".join(f"{k} {_seconds(settle[k])}" for k in order)
        + " (paper, simulation: FTSM 3.5 s, TSM 4.5 s, SMC 5 s)."
    )

    # 2. tuned (the goal, tune's default objective) against the paper
    doc.add(
        "## 2. Tuned against the paper's gains",
        "",
        "Objective: `ftsm-crane tune`'s default, the goal (`ftsm_crane_sim.tools.tuning.goal_problem`): least ITSE "
        "(weight 1, no other term) subject to residual swing ≤ the paper gains' and TV(u) ≤ the paper gains' on "
        f"the same run, and commanded |u| ≤ {st.voltage_limit:g} V. The residual swing is max |θ| once the cart "
        f"has settled in the 2 % band (its last {UNSETTLED_TAIL:.0%} if it never does). Constraints are "
        f"feasibility-first penalties: a candidate beyond a limit scores {VOLTAGE_OFFSET:g} + {LIMIT_WEIGHT:g} × "
        "its relative excess (voltage: + 100 per V), above any feasible ITSE, so every feasible candidate beats "
        "every infeasible one and the paper's gains (feasible by construction) are the floor. Each law tuned by "
        f"differential evolution from its paper gains (population {st.population}, {st.generations} "
        f"generations, seed {st.seed}, initial population within ±{GOAL_SPREAD:g} decades of the start); q, p, "
        f"eta, K fixed. For contrast: \"FTSM crane-weighted\" (`--objective crane`: {Objective().describe()}, "
        "no limits) and \"FTSM ITSE only\" (`--objective paper`, the paper's eq. 35), both under the same "
        "voltage limit.",
    )
    paper_eval = {law: evaluate(TuningProblem(scenario=replace(base, controller=paper[law]), residual_swing_limit=1.0),
                                [[getattr(paper[law].gains, n) for n in TUNABLE[paper[law].gains.law]]])
                  for law in LAWS}
    tuned: dict[str, TuningResult] = {}
    for law in LAWS:
        pb = goal_problem(TuningProblem(scenario=replace(base, controller=paper[law]), voltage_limit=st.voltage_limit))
        tuned[law] = _tune(pb, st, law, quiet, spread=GOAL_SPREAD)
        write_result(tuned[law], out / f"tuned_{law}.yaml")
    weighted = _tune(TuningProblem(scenario=replace(base, controller=paper["ftsm"]), voltage_limit=st.voltage_limit),
                     st, "ftsm crane-weighted", quiet)
    write_result(weighted, out / "tuned_ftsm_weighted.yaml")
    itse_pb = TuningProblem(scenario=replace(base, controller=paper["ftsm"]), voltage_limit=st.voltage_limit,
                            objective=Objective.paper())
    itse_only = _tune(itse_pb, st, "ftsm ITSE only", quiet)
    write_result(itse_only, out / "tuned_ftsm_itse.yaml")
    doc.add(_gains_table([("FTSM paper", paper["ftsm"]), ("FTSM tuned", tuned["ftsm"].config),
                          ("FTSM crane-weighted", weighted.config), ("FTSM ITSE only", itse_only.config),
                          ("TSM paper", paper["tsm"]), ("TSM tuned", tuned["tsm"].config),
                          ("SMC paper", paper["smc"]), ("SMC tuned", tuned["smc"].config)]))
    rows: list[tuple[str, Metrics]] = []
    for law in LAWS:
        runs = [_simulate(f"{law.upper()} paper", replace(base, controller=paper[law])),
                _simulate(f"{law.upper()} tuned", replace(base, controller=tuned[law].config))]
        if law == "ftsm":
            runs.append(_simulate("FTSM crane-weighted", replace(base, controller=weighted.config)))
            runs.append(_simulate("FTSM ITSE only", replace(base, controller=itse_only.config)))
        plot_compare(runs, out / f"tuned_{law}.png", title=f"{law.upper()}: paper vs tuned gains, step to 1.5 m")
        rows += [(r.label, r.metrics()) for r in runs]
    doc.add(metrics_table(rows, first="gains"),
            "The residual swing in this table is `metrics.py`'s (max |θ| after the cart settles, or NaN); the "
            "goal's constraint uses the tuning's definition above, which also covers a run that never settles.")
    m = dict(rows)
    lines = []
    for law in LAWS:
        p_, t_ = m[f"{law.upper()} paper"], m[f"{law.upper()} tuned"]
        lines.append(f"- {law.upper()}: ITSE {p_.itse:.3g} → {t_.itse:.3g} ({_pct(t_.itse, p_.itse)}), "
                     f"settling {_seconds(p_.settling_time)} → {_seconds(t_.settling_time)}, "
                     f"TV(u) {p_.chattering:.3g} → {t_.chattering:.3g} V, "
                     f"residual swing {_fmt(p_.residual_swing, '.4f')} → {_fmt(t_.residual_swing, '.4f')} rad.")
    p_ = m["FTSM paper"]
    for label in ("FTSM crane-weighted", "FTSM ITSE only"):
        s_ = m[label]
        lines.append(f"- {label}: ITSE {s_.itse:.3g} ({_pct(s_.itse, p_.itse)}), TV(u) {s_.chattering:.3g} V, "
                     f"residual swing {_fmt(s_.residual_swing, '.4f')} rad.")
    doc.add("What changed, step to 1.5 m (paper → tuned):", "", *lines, "",
            *[_goal_line(f"nominal plant, {law.upper()} tuned against {law.upper()} paper", paper_eval[law],
                         tuned[law].best, law=law.upper()) + "\n" for law in LAWS],
            _goal_line("nominal plant, FTSM crane-weighted", paper_eval["ftsm"],
                       evaluate(TuningProblem(scenario=replace(base, controller=paper["ftsm"]),
                                              residual_swing_limit=1.0),
                                [[weighted.gains[n] for n in TUNABLE[Law.FTSM]]])))
    for law in LAWS:
        doc.add(f"![{law} tuned](tuned_{law}.png)")
    table, front = pareto_table(tuned["ftsm"])
    pe = paper_eval["ftsm"]
    plot_pareto(tuned["ftsm"], out / "pareto_ftsm.png", title="FTSM: every feasible candidate of the tuning",
                marks=[("paper", float(pe.itse[0, 0]), float(pe.chattering[0, 0]), float(pe.residual_swing[0, 0]))])
    doc.add("### Pareto front of the FTSM tuning", "",
            f"The non-dominated candidates (ITSE, TV(u), residual swing; all lower is better) among the "
            f"{int(tuned['ftsm'].archive.feasible.sum())} feasible ones the search scored (feasible: within the "
            "goal's limits), as `ftsm-crane tune --pareto` prints them; the tuned gains are the row of least "
            f"objective (ITSE). The paper's gains: ITSE {pe.itse[0, 0]:.4g}, TV(u) {pe.chattering[0, 0]:.4g} V, "
            f"residual swing {pe.residual_swing[0, 0]:.4f} rad.", "", _head_rows(table, 15), "",
            "![pareto](pareto_ftsm.png)")
    plot_convergence([(f"{law.upper()}", tuned[law].history) for law in LAWS]
                     + [("FTSM crane-weighted", weighted.history), ("FTSM ITSE only", itse_only.history)],
                     out / "convergence.png", title="tuning: best fitness so far per generation")
    doc.add("Convergence (fitness = objective + penalties):", "", "![convergence](convergence.png)")

    # 3. robust against nominal
    tuning_plants = default_variants(crane, options)
    robust_pb = goal_problem(TuningProblem(scenario=replace(base, controller=paper["ftsm"]), robust=Robust.WORST,
                                           variants=tuning_plants, voltage_limit=st.voltage_limit))
    paper_worst = evaluate(robust_pb, [[getattr(paper["ftsm"].gains, n) for n in TUNABLE[Law.FTSM]]])
    robust = _tune(robust_pb, st, "ftsm robust", quiet, spread=GOAL_SPREAD)
    write_result(robust, out / "tuned_ftsm_robust.yaml")
    goal = tuned["ftsm"]
    nominal_on_set = evaluate(robust_pb, [[goal.gains[n] for n in TUNABLE[Law.FTSM]]])
    eval_plants = plant_variants(crane, options, rope_lengths=st.eval_ropes, payload_masses=st.eval_masses,
                                 deadbands=st.eval_deadbands)
    sets = [("FTSM paper", paper["ftsm"]), ("FTSM nominal tuning", goal.config),
            ("FTSM robust tuning", robust.config)]
    evals = [_evaluate_on_plants(label, cfg, base, eval_plants) for label, cfg in sets]
    _plot_robustness(evals, eval_plants, out / "robust.png")
    worst_i = int(np.argmax([x.itse for x in evals[1].metrics]))
    worst = eval_plants[worst_i]
    worst_runs = [_simulate(label, replace(base, controller=cfg, plant_crane=worst.crane, plant=worst.options))
                  for label, cfg in sets]
    plot_compare(worst_runs, out / "robust_worst.png", title=f"plant {worst.label}")
    doc.add(
        "## 3. Robust tuning against nominal tuning",
        "",
        "Both FTSM, tuned for the goal of section 2. Nominal: on the nominal plant only (section 2's \"FTSM "
        f"tuned\"). Robust: `--robust worst`, the goal on the worst case over {len(tuning_plants)} plants (the "
        "robust set): least worst-case ITSE subject to worst-case residual swing and worst-case TV(u) no more "
        "than the paper's gains' worst case over the same set; rope "
        + ", ".join(f"{crane.l * f:g}" for f in ROPE_SCALES) + " m, payload "
        + ", ".join(f"{v:g}" for v in sorted({LIGHT_PAYLOAD, crane.mp})) + " kg, deadband "
        + ", ".join(f"{v:g}" for v in DEADBANDS) + f" V (population {st.robust_population}, "
        f"{st.robust_generations} generations, the same seed and spread), limits: residual swing "
        f"{robust_pb.residual_swing_limit:.4f} rad, TV(u) {robust_pb.chattering_limit:.4g} V, |u| "
        f"≤ {st.voltage_limit:g} V. The controller's model stays the nominal crane. Every figure in this table "
        "is the worst over the robust set, each member run with the same gains.",
        "",
        _set_table([("FTSM paper", paper_worst), ("FTSM nominal tuning", nominal_on_set),
                    ("FTSM robust tuning", robust.best)]),
        _goal_line("worst case of the robust set, FTSM robust tuning", paper_worst, robust.best) + "\n",
        _goal_line("worst case of the robust set, FTSM nominal tuning", paper_worst, nominal_on_set),
        "",
        f"Evaluated on {len(eval_plants)} plants (rope " + ", ".join(f"{v:g}" for v in st.eval_ropes)
        + " m × payload " + ", ".join(f"{v:g}" for v in st.eval_masses) + " kg × deadband "
        + ", ".join(f"{v:g}" for v in st.eval_deadbands) + " V), with the paper's gains for reference:",
        "",
        _robust_table(evals),
        _gains_table(sets),
        *_robust_notes(evals, eval_plants),
        "",
        "![robustness](robust.png)",
        "",
        f"The plant where nominal tuning does worst (ITSE {evals[1].metrics[worst_i].itse:.3g}): {worst.label}. "
        f"There the robust gains give ITSE {evals[2].metrics[worst_i].itse:.3g}, the paper's "
        f"{evals[0].metrics[worst_i].itse:.3g}:",
        "",
        "![worst plant](robust_worst.png)",
    )

    # settings and runtime
    elapsed = time.perf_counter() - t_start
    doc.add(
        "## Settings and runtime",
        "",
        f"- seed {st.seed}, population {st.population}, {st.generations} generations after the initial one "
        f"(robust: {st.robust_population}, {st.robust_generations}), "
        f"differential evolution (scipy, best1bin, mutation 0.5-1, recombination 0.7) in log10 of each gain "
        f"within the default bounds of `ftsm_crane_sim.tools.tuning.DEFAULT_BOUNDS`;",
        f"- voltage limit {st.voltage_limit:g} V; objective: the goal (least ITSE, residual swing and TV(u) at "
        "most the paper gains'), as `ftsm-crane tune` by default;",
        "- tuned parameter files, loadable by `ftsm-crane simulate --params FILE` and the controller node: "
        + ", ".join(f"[`tuned_{n}.yaml`](tuned_{n}.yaml)" for n in (*LAWS, "ftsm_weighted", "ftsm_itse", "ftsm_robust"))
        + ";",
        f"- generated in {elapsed:.0f} s on {os.cpu_count()} CPU(s) ({platform.machine()}, Python "
        f"{platform.python_version()}), shared with other work, so timings vary.",
    )
    readme = out / "README.md"
    readme.write_text(doc.text())
    if not quiet:
        print(f"results: {elapsed:.0f} s", file=sys.stderr)
    return readme
