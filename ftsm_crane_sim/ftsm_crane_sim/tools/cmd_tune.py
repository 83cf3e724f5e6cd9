"""`ftsm-crane tune`: tune the gains by differential evolution, write a parameter file.

The default objective is the goal (`ftsm_crane_sim.tools.tuning.goal_problem`): least ITSE subject
to residual swing and TV(u) no more than the start gains' (the parameter file's; the paper's for
the shipped files), on the worst case over the plant set, as feasibility-first penalties; initial
population within 0.5 decades of the start. `--objective crane` is the weighted sum ITSE + 20 x
residual swing [rad] + 0.05 x swing settling [s] + 1e-4 x TV(u) [V]; `--objective paper` is ITSE
alone (eq. 35). The tuning run is built exactly as `ftsm-crane simulate` builds its run (same
options); its controller's gains are the starting point and everything not tuned (q, p, eta, K,
limits, model) is kept. `--plant-from` takes the plant from `ftsm-crane identify` (its --out YAML,
or its --json, whose standard errors make the confidence box `--robust` covers). `--pareto` prints
and plots the front of ITSE against TV(u) against residual swing of every candidate scored. The
result loads as it is in `ftsm-crane simulate --params FILE` and in the controller node.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.reports import Progress, pareto_table, plot_convergence, plot_pareto, write_result
from ftsm_crane_sim.tools.scenario_options import add_scenario_arguments, scenario_from_args
from ftsm_crane_sim.tools.setup_run import CRANE_NAMES
from ftsm_crane_sim.tools.tuning import (
    DEFAULT_BOUNDS,
    GOAL_SPREAD,
    Objective,
    Robust,
    TuningProblem,
    confidence_variants,
    default_variants,
    evaluate,
    goal_problem,
    plant_variants,
    tune,
)

__all__ = ["register", "run", "parse_bounds", "problem_from_args", "load_identified"]


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected at least one number, got {text!r}")
    return values


def parse_bounds(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """`NAME=LOW:HIGH` items into a bounds mapping (validated by TuningProblem)."""
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            if not (sep and sep2):
                raise ValueError
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise SimError(f"--bounds takes NAME=LOW:HIGH, e.g. k1=0.5:20; got {item!r}") from None
    return out


def register(sub: Any) -> None:
    p = sub.add_parser(
        "tune", conflict_handler="resolve",
        help="tune the gains by differential evolution (batch simulator): least ITSE, no more swing or TV(u)",
        description="Tune k1, k2 and the alphas/betas the law uses so that the tuning run's ITSE (eq. 35) "
                    "is smallest while its residual swing and TV(u) stay at most the start gains' (default "
                    "objective 'goal'); q, p, eta, K and the limits stay as in the parameter file. The run is "
                    "set up with the same options as `simulate`; its gains are the starting point.",
    )
    add_scenario_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="random seed of the search (and of sensor noise); default 0")
    p.add_argument("--eta", type=float, help="switching gain eta, fixed during tuning (default: the parameter file's)")
    p.add_argument("--population", type=int, default=24, help="candidates per generation (default 24, at least 5)")
    p.add_argument("--generations", type=int, default=30, help="generations after the initial one (default 30)")
    p.add_argument("--fitness-threshold", type=float, help="stop as soon as the best fitness is at or below this")
    p.add_argument("--voltage-limit", type=float, metavar="V",
                   help="penalise candidates whose commanded |u| exceeds V volts (the controller clips at u_max)")
    d = Objective()
    p.add_argument("--objective", choices=["goal", "crane", "paper"], default="goal",
                   help="goal (default): least ITSE with residual swing and TV(u) no more than the start gains' "
                        "(worst case over the plant set; --residual-swing-limit/--chattering-limit replace "
                        f"either), initial population within {GOAL_SPREAD:g} decades of the start unless "
                        f"--spread; crane: {d.describe()}; paper: ITSE only (eq. 35). The weights below override")
    p.add_argument("--itse-weight", type=float, metavar="W", help=f"weight of ITSE (crane: {d.itse:g})")
    p.add_argument("--residual-swing-weight", type=float, metavar="W",
                   help=f"per rad of residual swing (crane: {d.residual_swing:g})")
    p.add_argument("--swing-settling-weight", type=float, metavar="W",
                   help=f"per s of swing settling, |theta| < 0.01 rad (crane: {d.swing_settling:g})")
    p.add_argument("--chattering-weight", type=float, metavar="W",
                   help=f"per V of total variation of u (crane: {d.chattering:g})")
    p.add_argument("--residual-swing-limit", type=float, metavar="RAD",
                   help="penalise candidates whose residual swing exceeds RAD radians (any plant variant)")
    p.add_argument("--chattering-limit", type=float, metavar="V",
                   help="penalise candidates whose TV(u) exceeds V volts (any plant variant)")
    p.add_argument("--plant-from", type=Path, metavar="FILE",
                   help="the plant from `ftsm-crane identify`: its --out YAML, or its --json (values and "
                        "standard errors; with --robust, the 95 %% confidence box is the plant set) on top of "
                        "--sim-params (the file identify was given; default the shipped one)")
    p.add_argument("--robust", choices=[r.value for r in Robust], default=Robust.NOMINAL.value,
                   help="nominal: the run's plant only (paper); worst/mean: worst case or mean over plant "
                        "variations (rope +-20 %%, payload, deadband, unless given below; with a --plant-from "
                        "JSON, its confidence box)")
    p.add_argument("--spread", type=float, metavar="DECADES",
                   help="initial population within start x 10^(+-DECADES) instead of the whole bounds "
                        "(for tight limits the start already meets)")
    p.add_argument("--pareto", action="store_true",
                   help="print and plot the front of ITSE vs TV(u) vs residual swing of every candidate scored")
    p.add_argument("--pick", type=int, metavar="N",
                   help="with --pareto: write front row N instead of the best objective")
    p.add_argument("--rope-lengths", type=_float_list, metavar="L,L,...", help="plant rope lengths [m] (robust)")
    p.add_argument("--payload-masses", type=_float_list, metavar="M,M,...", help="plant payload masses [kg] (robust)")
    p.add_argument("--deadbands", type=_float_list, metavar="D,D,...", help="plant deadbands [V] (robust)")
    p.add_argument("--bounds", action="append", default=[], metavar="NAME=LOW:HIGH",
                   help="search range of a gain, repeatable; defaults: "
                        + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in DEFAULT_BOUNDS.items()))
    p.add_argument("--out", type=Path, help="parameter file to write (default tuned_<law>.yaml)")
    p.add_argument("--plot", type=Path, help="convergence plot (default: next to --out, *_convergence.png)")
    p.add_argument("--node-name", default="ftsm_controller", help="node name in the parameter file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def load_identified(path: Path, base: Path | None = None) -> tuple[dict[str, Any], dict[str, tuple[float, float]]]:
    """(flat crane_sim parameters, {name: (value, stderr)}) from an identify --out YAML or --json file.

    The JSON holds only the fitted parameters: the rest of the plant comes from `base` (the file
    identify was given with --sim-params, or its --out; default: the shipped crane_sim.yaml)."""
    from ftsm_crane_control.core.resources import config_path
    from ftsm_crane_sim.core.config import SIM_SCHEMA

    if path.suffix != ".json":
        if base is not None:
            raise SimError("--plant-from FILE.yaml already gives the whole plant: drop --sim-params")
        return SIM_SCHEMA.read_file(path), {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SimError(f"cannot read identify output {path}: {exc}") from None
    sim = SIM_SCHEMA.read_file(base if base is not None else config_path("ftsm_crane_sim", "crane_sim.yaml"))
    box: dict[str, tuple[float, float]] = {}
    for name, e in doc.items():
        if name.startswith("_") or name in ("x0", "theta0", "x_offset", "theta_offset"):
            continue  # the fit's own figures; the initial state and reading offsets are not the plant
        if not isinstance(e, dict) or "value" not in e:
            raise SimError(f"{path}: entry {name!r} is not {{'value': ..., 'stderr': ...}} (identify --json)")
        key = ("crane." if name in CRANE_NAMES else "plant.") + name
        sim[key] = float(e["value"])
        if name.startswith("friction_"):
            sim["plant.friction"] = True
        se = e.get("stderr")
        if e.get("identifiable", True) and se is not None and math.isfinite(float(se)):
            box[name] = (float(e["value"]), float(se))
    return sim, box


def _objective(args: argparse.Namespace) -> Objective:
    base = Objective() if args.objective == "crane" else Objective.paper()
    over = {"itse": args.itse_weight, "residual_swing": args.residual_swing_weight,
            "swing_settling": args.swing_settling_weight, "chattering": args.chattering_weight}
    return replace(base, **{k: v for k, v in over.items() if v is not None})


def problem_from_args(args: argparse.Namespace) -> TuningProblem:
    box: dict[str, tuple[float, float]] = {}
    if getattr(args, "plant_from", None) is not None:
        sim, box = load_identified(args.plant_from, args.sim_params)
        sc = scenario_from_args(args, sim_params=sim)
    else:
        sc = scenario_from_args(args)
    if args.eta is not None:
        sc = replace(sc, controller=replace(sc.controller, gains=sc.controller.gains.replace(eta=args.eta)))
    robust = Robust(args.robust)
    lists = (args.rope_lengths, args.payload_masses, args.deadbands)
    variants: tuple[Any, ...] = ()
    if robust is Robust.NOMINAL:
        if any(v is not None for v in lists):
            raise SimError("--rope-lengths, --payload-masses and --deadbands need --robust worst or mean")
    elif box and all(v is None for v in lists):
        variants = confidence_variants(sc.plant_crane, sc.plant, box)
    elif all(v is None for v in lists):
        variants = default_variants(sc.plant_crane, sc.plant)
    else:
        variants = plant_variants(sc.plant_crane, sc.plant, rope_lengths=args.rope_lengths or (),
                                  payload_masses=args.payload_masses or (), deadbands=args.deadbands or ())
    problem = TuningProblem(scenario=sc, robust=robust, variants=variants, voltage_limit=args.voltage_limit,
                            objective=_objective(args), residual_swing_limit=args.residual_swing_limit,
                            chattering_limit=args.chattering_limit, bounds=parse_bounds(args.bounds))
    if getattr(args, "objective", "goal") == "goal":
        weights = problem.objective
        problem = goal_problem(problem, residual_swing_limit=args.residual_swing_limit,
                               chattering_limit=args.chattering_limit)
        if weights != Objective.paper():  # --*-weight given: the goal's limits with those weights
            problem = replace(problem, objective=weights)
    return problem


def run(args: argparse.Namespace) -> int:
    problem = problem_from_args(args)
    if args.pick is not None and not args.pareto:
        raise SimError("--pick chooses a row of the Pareto front: add --pareto")
    if args.pareto and not problem.needs_signals:  # before the search, not after it
        raise SimError("--pareto needs the residual swing: give it a weight or a limit (the paper "
                         "objective has neither)")
    law = problem.base.gains.law.value
    progress = Progress(f"tune {law}", args.generations, enabled=not args.quiet)
    spread = args.spread
    if spread is None and args.objective == "goal":
        spread = GOAL_SPREAD
    if args.objective == "goal":
        print(f"goal: least ITSE with residual swing <= {problem.residual_swing_limit:.5g} rad and TV(u) <= "
              f"{problem.chattering_limit:.5g} V (worst case over {max(1, len(problem.variants))} plant(s); "
              "the start gains' unless given)")
    t0 = time.perf_counter()
    try:
        result = tune(problem, population=args.population, generations=args.generations, seed=args.seed,
                      fitness_threshold=args.fitness_threshold, progress=progress, spread=spread)
    finally:
        progress.close()
    elapsed = time.perf_counter() - t0
    out = args.out if args.out is not None else Path(f"tuned_{law}.yaml")
    plot = args.plot if args.plot is not None else out.with_name(out.stem + "_convergence.png")
    if args.pareto:
        table, front = pareto_table(result)
        if not front:
            raise SimError("no candidate met every limit: no Pareto front; loosen the limits")
        pick = (args.pick if args.pick is not None
                else min(range(len(front)), key=lambda k: result.archive.fitness[front[k]]))
        if not 0 <= pick < len(front):
            raise SimError(f"--pick {pick}: the front has rows 0..{len(front) - 1}")
        print("Pareto front (worst case over the plant set):")
        print(table)
        print(f"chosen: row {pick}" + (" (least objective)" if args.pick is None else ""))
        chosen = result.archive.gains[front[pick]]
        best = evaluate(problem, [chosen])
        result = replace(result, config=problem.config(chosen), fitness=float(best.fitness[0]), best=best)
        pareto_png = out.with_name(out.stem + "_pareto.png")
        plot_pareto(result, pareto_png, title=f"tune {law}: Pareto front")
        (out.with_name(out.stem + "_pareto.md")).write_text(table)
        print(f"wrote {pareto_png} and {out.with_name(out.stem + '_pareto.md')}")
    write_result(result, out, node_name=args.node_name)
    plot_convergence([(law, result.history)], plot, title=f"tune {law} ({problem.robust.value})")
    sc = problem.scenario
    runs = result.history[-1].evaluations * max(1, len(problem.variants))
    print(f"tuned {law} on {sc.reference.value} {sc.x0:g} -> {sc.target:g} m, {sc.duration:g} s at {sc.dt:g} s, "
          f"robust {problem.robust.value}: {len(result.history) - 1} generations of {args.population} "
          f"({runs} runs) in {elapsed:.1f} s, stopped by {result.stopped_by}")
    print(f"fitness: start {result.start_fitness:.6g} -> tuned {result.fitness:.6g}")
    print(f"  {'gain':8s} {'start':>10s} {'tuned':>10s}")
    for name, start in zip(problem.names, problem.start, strict=True):
        print(f"  {name:8s} {start:10.5g} {result.gains[name]:10.5g}")
    labels = [v.label for v in problem.variants] or ["nominal plant"]
    for i, label in enumerate(labels):
        b = result.best
        print(f"  {label:40s} ITSE {b.itse[0, i]:.5g}  peak |u| {b.peak_voltage[0, i]:.3g} V  "
              f"TV(u) {b.chattering[0, i]:.4g} V  residual swing {b.residual_swing[0, i]:.4f} rad")
    print(f"wrote {out} and {plot}")
    return 0
