"""`ftsm-crane tune`: tune the gains by differential evolution on ITSE (eq. 35), write a parameter file.

The tuning run is built exactly as `ftsm-crane simulate` builds its run (same options); its
controller's gains are the starting point and everything not tuned (q, p, eta, K, limits, model)
is kept. The result loads as it is in `ftsm-crane simulate --params FILE` and in the controller
node (`--ros-args --params-file FILE`).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from ftsm_crane_control.config import controller_params_to_yaml
from ftsm_crane_sim.cmd_simulate import add_scenario_arguments, scenario_from_args
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.plotting import pyplot, save_figure
from ftsm_crane_sim.tuning import (
    DEFAULT_BOUNDS,
    Generation,
    Robust,
    TuningProblem,
    TuningResult,
    default_variants,
    plant_variants,
    tune,
)

__all__ = ["register", "run", "plot_convergence", "parse_bounds", "write_result", "problem_from_args"]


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
        help="tune the gains by differential evolution on ITSE (batch simulator)",
        description="Tune k1, k2 and the alphas/betas the law uses so that the tuning run's ITSE (eq. 35) "
                    "is smallest; q, p, eta, K and the limits stay as in the parameter file. The run is set "
                    "up with the same options as `simulate`; its gains are the starting point.",
    )
    add_scenario_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="random seed of the search (and of sensor noise); default 0")
    p.add_argument("--eta", type=float, help="switching gain eta, fixed during tuning (default: the parameter file's)")
    p.add_argument("--population", type=int, default=24, help="candidates per generation (default 24, at least 5)")
    p.add_argument("--generations", type=int, default=30, help="generations after the initial one (default 30)")
    p.add_argument("--fitness-threshold", type=float, help="stop as soon as the best fitness is at or below this")
    p.add_argument("--voltage-limit", type=float, metavar="V",
                   help="penalise candidates whose commanded |u| exceeds V volts (the controller clips at u_max)")
    p.add_argument("--chattering-weight", type=float, default=0.0, metavar="W",
                   help="add W x the total variation of u [V] to the ITSE (default 0: ITSE only, as the paper)")
    p.add_argument("--robust", choices=[r.value for r in Robust], default=Robust.NOMINAL.value,
                   help="nominal: the run's plant only (paper); worst/mean: worst case or mean over plant "
                        "variations (rope +-20 %%, payload, deadband, unless given below)")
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


def problem_from_args(args: argparse.Namespace) -> TuningProblem:
    sc = scenario_from_args(args)
    if args.eta is not None:
        sc = replace(sc, controller=replace(sc.controller, gains=sc.controller.gains.replace(eta=args.eta)))
    robust = Robust(args.robust)
    lists = (args.rope_lengths, args.payload_masses, args.deadbands)
    variants: tuple[Any, ...] = ()
    if robust is Robust.NOMINAL:
        if any(v is not None for v in lists):
            raise SimError("--rope-lengths, --payload-masses and --deadbands need --robust worst or mean")
    elif all(v is None for v in lists):
        variants = default_variants(sc.plant_crane, sc.plant)
    else:
        variants = plant_variants(sc.plant_crane, sc.plant, rope_lengths=args.rope_lengths or (),
                                  payload_masses=args.payload_masses or (), deadbands=args.deadbands or ())
    bounds = {**DEFAULT_BOUNDS, **parse_bounds(args.bounds)}
    return TuningProblem(scenario=sc, robust=robust, variants=variants, voltage_limit=args.voltage_limit,
                         chattering_weight=args.chattering_weight, bounds=bounds)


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
    ax.set_ylabel("fitness = ITSE (+ penalties)")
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
        f" Fitness (ITSE + penalties): start {result.start_fitness:.6g}, tuned {result.fitness:.6g}.",
    ]
    if pb.voltage_limit is not None:
        head.append(f"# Voltage limit {pb.voltage_limit:g} V.")
    if pb.chattering_weight:
        head.append(f"# Chattering weight {pb.chattering_weight:g} per volt of total variation of u.")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(head) + "\n" + controller_params_to_yaml(result.config, node_name))
    return out


def run(args: argparse.Namespace) -> int:
    problem = problem_from_args(args)
    law = problem.base.gains.law.value
    progress = Progress(f"tune {law}", args.generations, enabled=not args.quiet)
    t0 = time.perf_counter()
    try:
        result = tune(problem, population=args.population, generations=args.generations, seed=args.seed,
                      fitness_threshold=args.fitness_threshold, progress=progress)
    finally:
        progress.close()
    elapsed = time.perf_counter() - t0
    out = args.out if args.out is not None else Path(f"tuned_{law}.yaml")
    plot = args.plot if args.plot is not None else out.with_name(out.stem + "_convergence.png")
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
              f"TV(u) {b.chattering[0, i]:.4g} V")
    print(f"wrote {out} and {plot}")
    return 0
