"""Gain tuning as in the paper (GA on ITSE, eq. 35), on the batch simulator, with robustness options.

Problem: minimise ITSE = 0.5 int t e_x^2 dt + 0.5 int t theta^2 dt of a tuning run over the gains
the law uses (FTSM: k1, k2, alpha1, alpha2, beta1, beta2; TSM: k1, k2, beta1, beta2; SMC: k1, k2,
alpha1, alpha2). Everything else (q, p, eta, K, switching, limits, the controller's model) comes
from the run's controller configuration, whose gains are also the starting point.

Search: differential evolution (scipy.optimize.differential_evolution) over log10 of each gain
within its bounds: every candidate is positive, and a range such as 0.001..10 is searched evenly
per decade. The optimiser hands over a whole generation at once; it becomes one batch of
population x plant variants.

Beyond the paper, an optional chattering term: chattering_weight x the total variation of u [V]
is added to the ITSE. With sgn(S) at 1 ms, ITSE alone rewards gains whose switching term is large
(small k1 b1 + k2 b2): they track fast and chatter hard; the term lets the user trade that off.

Constraints, as penalties on the fitness (lower is better):
  - gains that the law's own validation rejects (k1 = k2, condition (14) over the working swing
    range), and runs where a guard other than saturation fired: INVALID_FITNESS;
  - a commanded |u| above the voltage limit: VOLTAGE_OFFSET + VOLTAGE_WEIGHT * excess [V] on top
    of the ITSE, so that any feasible candidate beats any infeasible one, and less excess is better.
Robustness: the fitness of each plant variant, combined by its worst case or its mean.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.law import ControllerConfig, Guard, Law
from ftsm_crane_control.model import CraneParams
from ftsm_crane_sim.batch import simulate_batch
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.plant import PlantOptions
from ftsm_crane_sim.simulator import Scenario

__all__ = [
    "Robust", "TUNABLE", "DEFAULT_BOUNDS", "INVALID_FITNESS", "VOLTAGE_OFFSET", "VOLTAGE_WEIGHT", "MIN_POPULATION",
    "ROPE_SCALES", "LIGHT_PAYLOAD", "DEADBANDS", "PlantVariant", "plant_variants", "default_variants",
    "TuningProblem", "Evaluation", "evaluate", "Generation", "TuningResult", "tune",
]

F64 = npt.NDArray[np.float64]


class Robust(enum.Enum):
    NOMINAL = "nominal"  # the tuning run's own plant only (the paper)
    WORST = "worst"  # the largest fitness over the plant variants
    MEAN = "mean"  # the mean fitness over the plant variants


TUNABLE: Mapping[Law, tuple[str, ...]] = {
    Law.FTSM: ("k1", "k2", "alpha1", "alpha2", "beta1", "beta2"),
    Law.TSM: ("k1", "k2", "beta1", "beta2"),
    Law.SMC: ("k1", "k2", "alpha1", "alpha2"),
}
DEFAULT_BOUNDS: Mapping[str, tuple[float, float]] = {
    "k1": (0.1, 30.0),
    "k2": (0.1, 30.0),
    "alpha1": (0.01, 10.0),
    "alpha2": (0.001, 10.0),
    "beta1": (0.01, 10.0),
    "beta2": (0.001, 10.0),
}
INVALID_FITNESS = 1.0e6  # rejected gains or a failed run
VOLTAGE_OFFSET = 1.0e3  # above any sensible ITSE of a 1-2 m move
VOLTAGE_WEIGHT = 1.0e2  # per volt beyond the limit
MIN_POPULATION = 5  # differential evolution mixes each member with three others
_FAILED = Guard.NONFINITE_INPUT | Guard.NONFINITE_OUTPUT | Guard.SINGULAR


@dataclass(frozen=True)
class PlantVariant:
    """One plant the gains must cope with; the controller's model stays nominal."""

    label: str
    crane: CraneParams
    options: PlantOptions


ROPE_SCALES = (0.8, 1.0, 1.2)  # default rope lengths of robust tuning, times the nominal (paper: +-20 %)
LIGHT_PAYLOAD = 1.2  # [kg] default light payload of robust tuning (the paper's lightest)
DEADBANDS = (0.0, 1.0)  # [V] default deadbands of robust tuning (paper: 0.5 to 1.5 V)


def default_variants(crane: CraneParams, options: PlantOptions) -> tuple[PlantVariant, ...]:
    """Rope +-20 %, the nominal and a light payload, no deadband and 1 V: 12 plants."""
    return plant_variants(crane, options, rope_lengths=[crane.l * f for f in ROPE_SCALES],
                          payload_masses=sorted({LIGHT_PAYLOAD, crane.mp}), deadbands=DEADBANDS)


def plant_variants(
    crane: CraneParams,
    options: PlantOptions,
    *,
    rope_lengths: Sequence[float] = (),
    payload_masses: Sequence[float] = (),
    deadbands: Sequence[float] = (),
) -> tuple[PlantVariant, ...]:
    """Every combination of the given rope lengths [m], payload masses [kg] and deadbands [V];
    an empty list keeps the nominal value."""
    ls = tuple(rope_lengths) or (crane.l,)
    ms = tuple(payload_masses) or (crane.mp,)
    dbs = tuple(deadbands) or (options.deadband,)
    out = []
    for l, mp, db in itertools.product(ls, ms, dbs):  # noqa: E741
        try:
            c = crane.replace(l=l, mp=mp)
            o = options.replace(deadband=db)
        except ValueError as exc:
            raise SimError(f"plant variant l={l} m, mp={mp} kg, deadband={db} V: {exc}") from None
        out.append(PlantVariant(f"l={l:g} m, mp={mp:g} kg, deadband={db:g} V", c, o))
    return tuple(out)


@dataclass(frozen=True)
class TuningProblem:
    """What to tune and how it is scored. `scenario` is the tuning run (its controller: the start)."""

    scenario: Scenario = Scenario()
    robust: Robust = Robust.NOMINAL
    variants: tuple[PlantVariant, ...] = ()  # needed by WORST and MEAN, refused by NOMINAL
    voltage_limit: float | None = None  # [V] on the commanded voltage; None: only the controller's u_max
    chattering_weight: float = 0.0  # fitness per volt of total variation of u [1/V]; 0: ITSE only (paper)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_BOUNDS))

    def __post_init__(self) -> None:
        if not isinstance(self.robust, Robust):
            try:
                object.__setattr__(self, "robust", Robust(str(self.robust).lower()))
            except ValueError:
                raise SimError(
                    f"robust must be one of {', '.join(r.value for r in Robust)}, got {self.robust!r}"
                ) from None
        object.__setattr__(self, "variants", tuple(self.variants))
        if self.robust is Robust.NOMINAL and self.variants:
            raise SimError("plant variants are only used by robust tuning: choose robust 'worst' or 'mean'")
        if self.robust is not Robust.NOMINAL and not self.variants:
            raise SimError(f"robust tuning ({self.robust.value}) needs at least one plant variant")
        vl = self.voltage_limit
        if vl is not None and not (math.isfinite(vl) and vl > 0.0):
            raise SimError(f"voltage limit must be a positive number of volts, got {vl!r}")
        cw = self.chattering_weight
        if isinstance(cw, bool) or not isinstance(cw, (int, float)) or not (math.isfinite(cw) and cw >= 0.0):
            raise SimError(f"chattering weight must be a number >= 0 (per volt of total variation), got {cw!r}")
        merged = {**DEFAULT_BOUNDS, **dict(self.bounds)}
        unknown = set(merged) - set(DEFAULT_BOUNDS)
        if unknown:
            raise SimError(f"no bounds for unknown gain(s) {sorted(unknown)}; tunable: {list(DEFAULT_BOUNDS)}")
        for name, (lo, hi) in merged.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                raise SimError(f"bounds of {name} must satisfy 0 < low < high, got {lo!r}..{hi!r}")
        object.__setattr__(self, "bounds", merged)

    @property
    def base(self) -> ControllerConfig:
        return self.scenario.controller

    @property
    def names(self) -> tuple[str, ...]:
        """The tuned gains, in the order of a candidate vector."""
        return TUNABLE[self.base.gains.law]

    @property
    def start(self) -> F64:
        return np.array([getattr(self.base.gains, n) for n in self.names], dtype=float)

    def config(self, values: Sequence[float] | F64) -> ControllerConfig:
        """The controller configuration of a candidate; ValueError if the law rejects it."""
        gains = self.base.gains.replace(**{n: float(v) for n, v in zip(self.names, values, strict=True)})
        return replace(self.base, gains=gains)

    def members(self, cfg: ControllerConfig) -> list[Scenario]:
        """The runs one candidate is scored on: the tuning run on each plant variant."""
        if not self.variants:
            return [replace(self.scenario, controller=cfg)]
        return [replace(self.scenario, controller=cfg, plant_crane=v.crane, plant=v.options) for v in self.variants]


@dataclass(frozen=True)
class Evaluation:
    fitness: F64  # (P,) penalised and combined over the variants; lower is better
    itse: F64  # (P, V) per plant variant; NaN where the gains were rejected
    peak_voltage: F64  # (P, V) max |u| commanded [V]; NaN where rejected
    chattering: F64  # (P, V) total variation of u [V]; NaN where rejected
    rejected: tuple[str | None, ...]  # why the law refused candidate p (None: accepted)


def evaluate(problem: TuningProblem, candidates: npt.ArrayLike) -> Evaluation:
    """Score candidate gain vectors (P, D) in `problem.names` order: one batch for all of them."""
    X = np.atleast_2d(np.asarray(candidates, dtype=float))
    if X.shape[1] != len(problem.names):
        raise SimError(f"candidates need {len(problem.names)} values ({', '.join(problem.names)}), got {X.shape[1]}")
    P = X.shape[0]
    V = max(1, len(problem.variants))
    rejected: list[str | None] = []
    scenarios: list[Scenario] = []
    owners: list[int] = []
    for p in range(P):
        try:
            cfg = problem.config(X[p])
        except ValueError as exc:
            rejected.append(str(exc))
            continue
        rejected.append(None)
        scenarios += problem.members(cfg)
        owners.append(p)
    itse = np.full((P, V), math.nan)
    peak = np.full((P, V), math.nan)
    chat = np.full((P, V), math.nan)
    per_run = np.full((P, V), INVALID_FITNESS)
    if scenarios:
        res = simulate_batch(scenarios, record=False)
        failed = np.zeros(len(scenarios), dtype=bool)
        for g, c in res.guard_counts.items():
            if g & _FAILED:
                failed |= c > 0
        f = res.summary.itse + problem.chattering_weight * res.summary.chattering
        if problem.voltage_limit is not None:
            excess = res.summary.peak_voltage - problem.voltage_limit
            f = np.where(excess > 0.0, f + VOLTAGE_OFFSET + VOLTAGE_WEIGHT * excess, f)
        f = np.where(failed | ~np.isfinite(f), INVALID_FITNESS, np.minimum(f, INVALID_FITNESS))
        rows = np.array(owners)
        itse[rows] = res.summary.itse.reshape(len(owners), V)
        peak[rows] = res.summary.peak_voltage.reshape(len(owners), V)
        chat[rows] = res.summary.chattering.reshape(len(owners), V)
        per_run[rows] = f.reshape(len(owners), V)
    fitness = per_run.mean(axis=1) if problem.robust is Robust.MEAN else per_run.max(axis=1)
    return Evaluation(fitness=fitness, itse=itse, peak_voltage=peak, chattering=chat, rejected=tuple(rejected))


@dataclass(frozen=True)
class Generation:
    index: int  # 0 = the initial population
    evaluations: int  # candidates scored so far
    best: float  # best fitness so far
    generation_best: float
    generation_median: float


@dataclass(frozen=True)
class TuningResult:
    problem: TuningProblem
    config: ControllerConfig  # the best candidate's
    fitness: float
    start_fitness: float
    history: tuple[Generation, ...]
    stopped_by: str  # "generations", "threshold" or "converged"
    seed: int
    population: int
    best: Evaluation  # the best candidate's figures per plant variant

    @property
    def gains(self) -> dict[str, float]:
        return {n: float(getattr(self.config.gains, n)) for n in self.problem.names}


def tune(
    problem: TuningProblem,
    *,
    population: int = 24,
    generations: int = 30,
    seed: int = 0,
    fitness_threshold: float | None = None,
    progress: Callable[[Generation], None] | None = None,
) -> TuningResult:
    """Differential evolution from the problem's start gains; deterministic for a given seed."""
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    if isinstance(population, bool) or not isinstance(population, int) or population < MIN_POPULATION:
        raise SimError(f"population must be an integer >= {MIN_POPULATION}, got {population!r}")
    if isinstance(generations, bool) or not isinstance(generations, int) or generations < 1:
        raise SimError(f"generations must be an integer >= 1, got {generations!r}")
    if fitness_threshold is not None and not math.isfinite(fitness_threshold):
        raise SimError(f"fitness threshold must be a finite number, got {fitness_threshold!r}")
    names = problem.names
    lo = np.log10([problem.bounds[n][0] for n in names])
    hi = np.log10([problem.bounds[n][1] for n in names])
    start = problem.start
    for n, v in zip(names, start, strict=True):
        b = problem.bounds[n]
        if not b[0] <= v <= b[1]:
            raise SimError(f"start gain {n}={v:g} lies outside its bounds {b[0]:g}..{b[1]:g}; widen the bounds")
    init_rng, de_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    init = qmc.scale(qmc.LatinHypercube(d=len(names), rng=init_rng).random(population), lo, hi)
    init[0] = np.log10(start)

    history: list[Generation] = []
    best = [math.inf]
    start_fitness = [math.nan]
    evaluations = [0]

    def fitness(x: F64) -> F64:
        values = 10.0 ** np.asarray(x, dtype=float).T  # (S, D)
        f = evaluate(problem, values).fitness
        if not history and math.isnan(start_fitness[0]):
            start_fitness[0] = float(f[0])
        evaluations[0] += len(f)
        best[0] = min(best[0], float(f.min()))
        gen = Generation(len(history), evaluations[0], best[0], float(f.min()), float(np.median(f)))
        history.append(gen)
        if progress is not None:
            progress(gen)
        return f

    hit = [False]

    def callback(intermediate_result: object) -> bool:
        hit[0] = fitness_threshold is not None and best[0] <= fitness_threshold
        return hit[0]

    res = differential_evolution(
        fitness, list(zip(lo, hi, strict=True)), strategy="best1bin", maxiter=generations, init=init,
        mutation=(0.5, 1.0), recombination=0.7, rng=de_rng, callback=callback, polish=False, tol=0.0,
        atol=0.0, updating="deferred", vectorized=True,
    )
    if hit[0]:
        stopped = "threshold"
    elif int(res.nit) >= generations:
        stopped = "generations"
    else:
        stopped = "converged"
    cfg = problem.config(10.0 ** np.asarray(res.x, dtype=float))
    best_eval = evaluate(problem, [[getattr(cfg.gains, n) for n in names]])
    return TuningResult(
        problem=problem, config=cfg, fitness=float(best_eval.fitness[0]), start_fitness=start_fitness[0],
        history=tuple(history), stopped_by=stopped, seed=seed, population=population, best=best_eval,
    )
