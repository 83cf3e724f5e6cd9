"""Gain tuning as in the paper (GA on ITSE, eq. 35), on the batch simulator, with robustness options.

Problem: minimise ITSE = 0.5 int t e_x^2 dt + 0.5 int t theta^2 dt of a tuning run over the gains
the law uses (FTSM: k1, k2, alpha1, alpha2, beta1, beta2; TSM: k1, k2, beta1, beta2; SMC: k1, k2,
alpha1, alpha2). Everything else (q, p, eta, K, switching, limits, the controller's model) comes
from the run's controller configuration, whose gains are also the starting point.

Search: differential evolution (scipy.optimize.differential_evolution) over log10 of each gain
within its bounds: every candidate is positive, and a range such as 0.001..10 is searched evenly
per decade. The optimiser hands over a whole generation at once; it becomes one batch of
population x plant variants.

The goal (`ftsm-crane tune`'s default, `goal_problem`): least ITSE (weight 1, nothing else in J)
subject to R <= the start gains' R and TV(u) <= the start gains' TV(u), both taken on the worst case
over the plant set (nominal tuning: the one run), as feasibility-first penalties (below): every
candidate that meets both beats every one that does not, the start meets them by construction (and
the voltage limit, if it meets that), so the result is never worse than the start on any of the
three (R and TV(u) as defined below). Its initial population lies within
GOAL_SPREAD decades of the start, where candidates that meet limits that tight are.

The weighted crane objective (`Objective`, weights there) trades the terms instead:
    J = itse * ITSE + residual_swing * R [rad] + swing_settling * T_theta [s] + chattering * TV(u) [V]
  R        residual swing: max |theta| once the cart has settled in the 2 % band (metrics.py); a run
           that never settles counts the max |theta| over its last UNSETTLED_TAIL of the time;
  T_theta  swing settling: the last time |theta| exceeds SWING_BAND (0 if never);
  TV(u)    total variation of u, sum |u_k+1 - u_k|: chattering.
On ITSE alone, with sgn(S) at 1 ms, the search finds gains whose switching term is large (small
k1 b1 + k2 b2): they track fast, leave swing and chatter hard. `Objective.paper()` is ITSE only.

Constraints, as penalties on the fitness (lower is better):
  - gains that the law's own validation rejects (k1 = k2, condition (14) over the working swing
    range), and runs where a guard other than saturation fired: INVALID_FITNESS;
  - a commanded |u| above the voltage limit: VOLTAGE_OFFSET + VOLTAGE_WEIGHT * excess [V] on top
    of J, so that any feasible candidate beats any infeasible one, and less excess is better;
  - a residual swing above its limit, a TV(u) above its limit: VOLTAGE_OFFSET + LIMIT_WEIGHT *
    relative excess, likewise.
Robustness: the fitness of each plant variant, combined by its worst case or its mean.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.law import ControllerConfig, Guard, Law
from ftsm_crane_control.core.metrics import SETTLING_BAND
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.batch import simulate_batch
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.simulator import Scenario
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.setup_run import CRANE_NAMES

__all__ = [
    "Robust", "TUNABLE", "DEFAULT_BOUNDS", "INVALID_FITNESS", "VOLTAGE_OFFSET", "VOLTAGE_WEIGHT", "MIN_POPULATION",
    "ROPE_SCALES", "LIGHT_PAYLOAD", "DEADBANDS", "PlantVariant", "plant_variants", "default_variants",
    "TuningProblem", "Evaluation", "evaluate", "Generation", "TuningResult", "tune", "Objective", "SWING_BAND",
    "UNSETTLED_TAIL", "LIMIT_WEIGHT", "LIMIT_TOL", "Archive", "swing_figures", "confidence_variants", "pareto_front",
    "GOAL_SPREAD", "goal_problem",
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
LIMIT_WEIGHT = 1.0e2  # per unit of relative excess over a residual-swing or TV(u) limit
LIMIT_TOL = 1e-9  # relative excess still within a limit: sums over a batch differ from one run's in the last bits
SWING_BAND = 0.01  # [rad] swing settling band (0.57 deg)
UNSETTLED_TAIL = 0.2  # share of the run at its end whose swing counts as residual if x never settles
MIN_POPULATION = 5  # differential evolution mixes each member with three others
GOAL_SPREAD = 0.5  # [decades] initial population of the goal around the start gains (x 0.32 .. x 3.2)
_FAILED = Guard.NONFINITE_INPUT | Guard.NONFINITE_OUTPUT | Guard.SINGULAR


@dataclass(frozen=True)
class Objective:
    """Weights of the fitness terms (see the module docstring); all >= 0, not all 0."""

    itse: float = 1.0  # per unit of ITSE (eq. 35) [m^2 s^2 + rad^2 s^2]
    residual_swing: float = 20.0  # per rad: 0.01 rad of residual swing costs 0.2, a third of the paper's ITSE
    swing_settling: float = 0.05  # per s: settling the swing 1 s sooner is worth 0.05 of ITSE
    chattering: float = 1.0e-4  # per V of TV(u): the paper's FTSM (1.9 kV) pays 0.19

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0.0):
                raise SimError(f"objective weight {f.name} must be a number >= 0, got {v!r}")
        if not any(getattr(self, f.name) for f in fields(self)):
            raise SimError("objective weights are all 0: give at least one term a weight")

    @classmethod
    def paper(cls) -> Objective:
        """ITSE alone (eq. 35), as the paper tunes."""
        return cls(itse=1.0, residual_swing=0.0, swing_settling=0.0, chattering=0.0)

    def describe(self) -> str:
        terms = [(self.itse, "ITSE"), (self.residual_swing, "residual swing [rad]"),
                 (self.swing_settling, "swing settling [s]"), (self.chattering, "TV(u) [V]")]
        return " + ".join(f"{w:g} x {name}" for w, name in terms if w)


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
    objective: Objective = Objective()
    residual_swing_limit: float | None = None  # [rad] on R (see the module docstring); None: no limit
    chattering_limit: float | None = None  # [V] on TV(u); None: no limit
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
        if not isinstance(self.objective, Objective):
            raise SimError(f"objective must be an Objective, got {self.objective!r}")
        for name, unit in (("residual_swing_limit", "rad"), ("chattering_limit", "V")):
            lim = getattr(self, name)
            if lim is not None and not (math.isfinite(lim) and lim > 0.0):
                raise SimError(f"{name.replace('_', ' ')} must be a positive number of {unit}, got {lim!r}")
        merged = {**DEFAULT_BOUNDS, **dict(self.bounds)}
        unknown = set(merged) - set(DEFAULT_BOUNDS)
        if unknown:
            raise SimError(f"no bounds for unknown gain(s) {sorted(unknown)}; tunable: {list(DEFAULT_BOUNDS)}")
        for name, (lo, hi) in merged.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                raise SimError(f"bounds of {name} must satisfy 0 < low < high, got {lo!r}..{hi!r}")
        object.__setattr__(self, "bounds", merged)

    @property
    def needs_signals(self) -> bool:
        """The swing terms need the trajectories, not only the batch's running sums."""
        o = self.objective
        return bool(o.residual_swing or o.swing_settling or self.residual_swing_limit is not None)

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
    residual_swing: F64  # (P, V) R [rad]; NaN where rejected or not computed (no swing term)
    swing_settling: F64  # (P, V) T_theta [s]; NaN likewise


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
    resid = np.full((P, V), math.nan)
    settle = np.full((P, V), math.nan)
    per_run = np.full((P, V), INVALID_FITNESS)
    if scenarios:
        signals = problem.needs_signals
        res = simulate_batch(scenarios, record=signals)
        failed = np.zeros(len(scenarios), dtype=bool)
        for g, c in res.guard_counts.items():
            if g & _FAILED:
                failed |= c > 0
        o = problem.objective
        sm = res.summary
        f = o.itse * sm.itse + o.chattering * sm.chattering
        r_sw = t_sw = np.full(len(scenarios), math.nan)
        if signals:
            assert res.signals is not None
            r_sw, t_sw = swing_figures(res.t, res.signals, np.array([s.target for s in scenarios]),
                                       np.array([s.x0 for s in scenarios]))
            f = f + o.residual_swing * r_sw + o.swing_settling * t_sw
        if problem.voltage_limit is not None:
            excess = sm.peak_voltage - problem.voltage_limit
            f = np.where(excess > 0.0, f + VOLTAGE_OFFSET + VOLTAGE_WEIGHT * excess, f)
        for value, limit in ((r_sw, problem.residual_swing_limit), (sm.chattering, problem.chattering_limit)):
            if limit is not None:
                rel = (value - limit) / limit
                f = np.where(rel > LIMIT_TOL, f + VOLTAGE_OFFSET + LIMIT_WEIGHT * rel, f)
        f = np.where(failed | ~np.isfinite(f), INVALID_FITNESS, np.minimum(f, INVALID_FITNESS))
        rows = np.array(owners)
        shape = (len(owners), V)
        itse[rows] = sm.itse.reshape(shape)
        peak[rows] = sm.peak_voltage.reshape(shape)
        chat[rows] = sm.chattering.reshape(shape)
        resid[rows] = r_sw.reshape(shape)
        settle[rows] = t_sw.reshape(shape)
        per_run[rows] = f.reshape(shape)
    fitness = per_run.mean(axis=1) if problem.robust is Robust.MEAN else per_run.max(axis=1)
    return Evaluation(fitness=fitness, itse=itse, peak_voltage=peak, chattering=chat, rejected=tuple(rejected),
                      residual_swing=resid, swing_settling=settle)


def goal_problem(problem: TuningProblem, *, residual_swing_limit: float | None = None,
                 chattering_limit: float | None = None) -> TuningProblem:
    """The goal: ITSE alone, residual swing and TV(u) no more than the start gains' worst case over
    the plant set (a limit given here is kept instead). The voltage limit and the plants stay."""
    names = problem.names
    start = [[getattr(problem.base.gains, n) for n in names]]
    probe = replace(problem, objective=Objective.paper(), residual_swing_limit=1.0, chattering_limit=None,
                    voltage_limit=None)  # a limit makes evaluate compute the swing figures; 1 rad never binds
    ev = evaluate(probe, start)
    if ev.rejected[0] is not None:
        raise SimError(f"the start gains are rejected by the law, so they give no limits: {ev.rejected[0]}")
    r, tv = float(np.max(ev.residual_swing[0])), float(np.max(ev.chattering[0]))
    if not (math.isfinite(r) and math.isfinite(tv)) or ev.fitness[0] >= INVALID_FITNESS:
        raise SimError("the start gains' run failed (a guard fired), so it gives no limits: give "
                       "--residual-swing-limit and --chattering-limit, or start from other gains")
    # a start that leaves no swing or no chattering at all would make a zero limit: keep it positive
    r_lim = residual_swing_limit if residual_swing_limit is not None else max(r, 1e-9)
    tv_lim = chattering_limit if chattering_limit is not None else max(tv, 1e-9)
    return replace(problem, objective=Objective.paper(), residual_swing_limit=r_lim, chattering_limit=tv_lim)


def swing_figures(t: F64, signals: Mapping[str, F64], target: F64, start: F64) -> tuple[F64, F64]:
    """Residual swing R [rad] and swing settling T_theta [s] of each batch member (columns)."""
    x = signals["x"]
    th = np.abs(signals["theta"])
    n = len(t)
    band = SETTLING_BAND * np.where(target != start, np.abs(target - start), np.maximum(np.abs(target), 1e-3))
    outside = np.abs(x - target) > band
    idx = np.arange(n)[:, None]
    last_out = np.where(outside.any(axis=0), np.max(np.where(outside, idx, -1), axis=0), -1)
    settled = last_out < n - 1
    after = idx > last_out  # samples after the last exit from the band
    tail = t[:, None] >= t[-1] - UNSETTLED_TAIL * (t[-1] - t[0])
    with np.errstate(all="ignore"):
        resid = np.where(settled, np.max(np.where(after, th, 0.0), axis=0), np.max(np.where(tail, th, 0.0), axis=0))
        last_swing = np.max(np.where(th > SWING_BAND, idx, -1), axis=0)
    t_settle = np.where(last_swing >= n - 1, t[-1] - t[0], np.where(last_swing < 0, 0.0,
                                                                      t[np.minimum(last_swing + 1, n - 1)] - t[0]))
    return resid.astype(float), t_settle.astype(float)


def confidence_variants(crane: CraneParams, options: PlantOptions, estimates: Mapping[str, tuple[float, float]],
                        *, z: float = 1.959963984540054, max_corners: int = 16) -> tuple[PlantVariant, ...]:
    """The plants at the corners of a confidence box (value +- z stderr per estimate), or, beyond
    max_corners, the box's faces (one parameter at a time), always with the centre. A lower side
    outside the parameter's valid range is replaced by the estimate."""
    names = [n for n, (v, se) in estimates.items() if math.isfinite(se) and se > 0.0]
    plant_names = {f.name for f in fields(PlantOptions)}
    unknown = [n for n in names if n not in set(CRANE_NAMES) | plant_names]
    if unknown:
        raise SimError(f"the confidence box names {unknown}, which are neither crane constants nor plant options")
    # a side below 0 of an option that may be 0 (a deadband of 0.2 +- 0.15 V) is the option off
    sides = {n: (max(estimates[n][0] - z * estimates[n][1], 0.0) if n in _MAY_BE_ZERO
                 else estimates[n][0] - z * estimates[n][1], estimates[n][0] + z * estimates[n][1]) for n in names}
    centre = {n: estimates[n][0] for n in names}
    # A side no plant can have (Coulomb friction 0.3 +- 0.35 N reaching below 0) is not a plant the
    # crane could be: that parameter's box keeps the valid half of its interval, from the estimate.
    for n in names:
        lo, hi = sides[n]
        try:
            _place(crane, options, {**centre, n: lo})
        except ValueError:
            sides[n] = (centre[n], hi)
    if 2 ** len(names) <= max_corners:
        points = [dict(zip(names, c, strict=True)) for c in itertools.product(*(sides[n] for n in names))]
    else:
        points = [{**centre, n: side} for n in names for side in sides[n]]
    out = [PlantVariant("centre", *_place(crane, options, centre))]
    for pt in points:
        label = ", ".join(f"{n}={v:.4g}" for n, v in pt.items())
        try:
            out.append(PlantVariant(label, *_place(crane, options, pt)))
        except ValueError as exc:
            raise SimError(f"confidence box corner {label}: {exc}; the interval reaches an invalid value") from None
    return tuple(out)


_MAY_BE_ZERO = frozenset({"deadband", "friction_sigma1", "friction_sigma2", "swing_damping"})


def _place(crane: CraneParams, options: PlantOptions, values: Mapping[str, float]) -> tuple[CraneParams, PlantOptions]:
    c = {n: v for n, v in values.items() if n in CRANE_NAMES}
    o = {n: v for n, v in values.items() if n not in CRANE_NAMES}
    if "friction_fc" in o and "friction_fs" not in o:  # stiction follows Coulomb, as identify fits them
        o["friction_fs"] = o["friction_fc"] * options.friction_fs / options.friction_fc
    return crane.replace(**c) if c else crane, options.replace(**o) if o else options


def pareto_front(points: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """Indices of the non-dominated rows (every column: lower is better), in row order."""
    P = np.asarray(points, dtype=float)
    keep = []
    for i in range(len(P)):
        if not np.all(np.isfinite(P[i])):
            continue
        dominated = np.all(P <= P[i], axis=1) & np.any(P < P[i], axis=1)
        if not dominated.any():
            keep.append(i)
    return np.array(keep, dtype=np.intp)


@dataclass(frozen=True)
class Generation:
    index: int  # 0 = the initial population
    evaluations: int  # candidates scored so far
    best: float  # best fitness so far
    generation_best: float
    generation_median: float


@dataclass(frozen=True)
class Archive:
    """Every candidate the search scored, with its worst case over the plant variants."""

    gains: F64  # (K, D) in problem.names order
    fitness: F64  # (K,)
    itse: F64  # (K,) worst over the variants
    chattering: F64  # (K,) [V]
    residual_swing: F64  # (K,) [rad]; NaN when the objective has no swing term
    feasible: npt.NDArray[np.bool_]  # (K,) no penalty: every limit met, gains accepted

    def front(self) -> npt.NDArray[np.intp]:
        """Feasible, non-dominated in (ITSE, TV(u), residual swing), sorted by ITSE."""
        idx = np.nonzero(self.feasible)[0]
        cols = [self.itse[idx], self.chattering[idx]]
        if np.isfinite(self.residual_swing[idx]).all():
            cols.append(self.residual_swing[idx])
        pts = np.column_stack(cols)
        # duplicates (the same gains scored twice) would be kept twice: drop exact repeats first
        _, first = np.unique(pts, axis=0, return_index=True)
        idx, pts = idx[np.sort(first)], pts[np.sort(first)]
        f = idx[pareto_front(pts)]
        return f[np.argsort(self.itse[f], kind="stable")]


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
    archive: Archive  # every candidate scored, for the Pareto front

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
    spread: float | None = None,
) -> TuningResult:
    """Differential evolution from the problem's start gains; deterministic for a given seed.

    The initial population covers the bounds, or with `spread` [decades] only start x 10^(+-spread)
    within them: near gains that already meet tight limits, where feasible candidates are."""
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
    if spread is not None and not (math.isfinite(spread) and spread > 0.0):
        raise SimError(f"spread must be a positive number of decades, got {spread!r}")
    ilo, ihi = lo, hi
    if spread is not None:
        ilo = np.maximum(lo, np.log10(start) - spread)
        ihi = np.minimum(hi, np.log10(start) + spread)
    init = qmc.scale(qmc.LatinHypercube(d=len(names), rng=init_rng).random(population), ilo, ihi)
    log_start = np.log10(start)
    init[0] = log_start

    history: list[Generation] = []
    scored: list[tuple[F64, Evaluation]] = []
    best = [math.inf]
    start_fitness = [math.nan]
    evaluations = [0]

    def fitness(x: F64) -> F64:
        values = 10.0 ** np.asarray(x, dtype=float).T  # (S, D)
        # the start, exactly: the optimiser's scaling and 10**log10(g) move g by a few ulps, and with
        # sgn(S) that changes the run, so the start could miss a limit set to its own figures
        values[_is_start(np.asarray(x, dtype=float).T, log_start)] = start
        ev = evaluate(problem, values)
        scored.append((values, ev))
        f = ev.fitness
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
    best_x = np.asarray(res.x, dtype=float)
    cfg = problem.config(start if _is_start(best_x[None, :], log_start)[0] else 10.0 ** best_x)
    best_eval = evaluate(problem, [[getattr(cfg.gains, n) for n in names]])
    return TuningResult(
        problem=problem, config=cfg, fitness=float(best_eval.fitness[0]), start_fitness=start_fitness[0],
        history=tuple(history), stopped_by=stopped, seed=seed, population=population, best=best_eval,
        archive=_archive(problem, scored),
    )


def _is_start(X: F64, log_start: F64) -> npt.NDArray[np.bool_]:
    """Rows of X (log10 gains) that are the start up to rounding (1e-12 of a decade)."""
    return np.asarray(np.all(np.abs(X - log_start) <= 1e-12 * (1.0 + np.abs(log_start)), axis=1))


def _archive(problem: TuningProblem, scored: Sequence[tuple[F64, Evaluation]]) -> Archive:
    gains = np.concatenate([g for g, _ in scored])
    ev = [e for _, e in scored]

    def worst(name: str) -> F64:
        return np.concatenate([np.max(getattr(e, name), axis=1) for e in ev])

    fitness = np.concatenate([e.fitness for e in ev])
    feasible = np.concatenate([np.array([r is None for r in e.rejected]) for e in ev]) & (fitness < VOLTAGE_OFFSET)
    return Archive(gains=gains, fitness=fitness, itse=worst("itse"), chattering=worst("chattering"),
                   residual_swing=worst("residual_swing"), feasible=feasible)
