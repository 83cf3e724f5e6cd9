"""Plant identification from a recording: replay the recorded voltage, fit parameters to x and theta.

Model: the simulator's plant (`ftsm_crane_sim.core.plant.Plant`: crane, motor, DAC, saturation,
deadband, LuGre friction, pivot damping) run open loop on the recorded command u_k, held over
[t_k, t_k+1) as the controller held it, from the recorded first sample. Its positions, plus the
potentiometer offsets (the reading is x + x_offset [m], theta + theta_offset [rad]), are compared with
the recorded x and theta (output-error least squares, scipy.optimize.least_squares).

Weights: each channel's residual is divided by its noise level, estimated from a first fit
(floored at FLOOR_X / FLOOR_THETA, so a noise-free recording does not divide by zero); the
standard errors are then sqrt(diag(s^2 (J^T J)^-1)) with s^2 the weighted residual variance.

Identifiability, from the weighted Jacobian at the estimate with each column scaled by its parameter
(relative sensitivities): a singular value below RANK_TOL of the largest means a combination of
parameters leaves the output unchanged (e.g. kT with Ra, or mp, mc and kT together: the cart row
only sees (mc + mp)/a, mp/a and c/a); pairs with |correlation| above CORRELATION_TOL are named;
a parameter whose standard error exceeds WEAK_TOL of its value is reported not identifiable.
Friction beyond the Coulomb level needs the cart to stop (stick) or creep: a recording whose cart
never comes within STOP_SPEEDS Stribeck velocities of rest says so.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.schema import unflatten
from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState
from ftsm_crane_sim.errors import SimError

__all__ = [
    "Recording", "recording_from_columns", "load_recording", "FITTABLE", "Estimate", "Identification",
    "identify", "replay", "sim_params_tree", "Kind",
]

F64 = npt.NDArray[np.float64]

FLOOR_X = 1e-7  # [m] smallest noise level assumed for the cart channel
FLOOR_THETA = 1e-7  # [rad]
RANK_TOL = 1e-6  # relative singular value below which the fit is rank-deficient
CORRELATION_TOL = 0.99
WEAK_TOL = 0.5  # relative standard error above which a parameter is not identifiable
STOP_SPEEDS = 3.0  # Stribeck velocities: closer to rest than this counts as stopping
FIRST_HORIZON = 1.0  # [s] of the first fit; then doubled up to the whole recording
DEADBAND_LEVELS = 200  # candidate deadbands scanned at most
Z95 = 1.959963984540054  # two-sided 95 % normal quantile


class Kind(enum.Enum):
    CRANE = "crane"  # a CraneParams field
    PLANT = "plant"  # a PlantOptions field
    SENSOR = "sensor"  # a measurement offset
    INITIAL = "initial"  # the true initial position (the first reading holds noise)


@dataclass(frozen=True)
class _Spec:
    kind: Kind
    unit: str
    positive: bool  # must stay > 0 (else >= 0 or free)
    free: bool = False  # any sign (offsets)
    scale: float = 1.0  # typical size, for offsets that start at 0
    diff_step: float = 1e-6  # relative finite-difference step


_CRANE = {"l": "m", "mp": "kg", "mc": "kg", "kT": "N m/A", "kb": "V s/rad", "Ra": "ohm", "r": "m"}
FITTABLE: Mapping[str, _Spec] = {
    **{n: _Spec(Kind.CRANE, u, True) for n, u in _CRANE.items()},
    "friction_fc": _Spec(Kind.PLANT, "N", True),
    "friction_fs": _Spec(Kind.PLANT, "N", True),
    "friction_vs": _Spec(Kind.PLANT, "m/s", True),
    "friction_sigma0": _Spec(Kind.PLANT, "N/m", True),
    "friction_sigma1": _Spec(Kind.PLANT, "N s/m", False),
    "friction_sigma2": _Spec(Kind.PLANT, "N s/m", False, scale=0.1),
    # the deadband edge moves whole samples of voltage in or out: a wider step sees them
    "deadband": _Spec(Kind.PLANT, "V", False, scale=0.1, diff_step=1e-3),
    "deadband_gain_pos": _Spec(Kind.PLANT, "", True),
    "deadband_gain_neg": _Spec(Kind.PLANT, "", True),
    "swing_damping": _Spec(Kind.PLANT, "N m s/rad", False, scale=1e-3),
    "x_offset": _Spec(Kind.SENSOR, "m", False, free=True, scale=1e-2),
    "theta_offset": _Spec(Kind.SENSOR, "rad", False, free=True, scale=1e-2),
    "x0": _Spec(Kind.INITIAL, "m", False, free=True, scale=1e-3),
    "theta0": _Spec(Kind.INITIAL, "rad", False, free=True, scale=1e-3),
}
_FRICTION_DYNAMIC = ("friction_fs", "friction_vs", "friction_sigma0", "friction_sigma1")


@dataclass(frozen=True)
class Recording:
    """Uniformly sampled x, theta and the command held after each sample (SI units)."""

    t: F64  # [s]
    x: F64  # [m] as read
    theta: F64  # [rad] as read
    x_dot: F64  # [m/s] (initial state, stop detection)
    theta_dot: F64  # [rad/s]
    u: F64  # [V] command held over [t_k, t_k+1)
    source: str = ""
    observed: npt.NDArray[np.bool_] | None = None  # samples recorded (False: lost, x and theta NaN); None: all

    def __post_init__(self) -> None:
        if self.observed is None:
            object.__setattr__(self, "observed", np.ones(len(self.t), dtype=bool))

    @property
    def seen(self) -> npt.NDArray[np.bool_]:
        assert self.observed is not None
        return self.observed

    @property
    def dt(self) -> float:
        return float(np.median(np.diff(self.t)))

    def __len__(self) -> int:
        return len(self.t)

    def head(self, m: int) -> Recording:
        """The first m samples."""
        return Recording(self.t[:m], self.x[:m], self.theta[:m], self.x_dot[:m], self.theta_dot[:m], self.u[:m],
                         self.source, self.seen[:m])


def recording_from_columns(columns: Mapping[str, npt.ArrayLike], *, source: str = "") -> Recording:
    """A recording from the simulator's CSV columns (t, x, theta, x_dot, theta_dot, u at least)."""
    need = ("t", "x", "theta", "x_dot", "theta_dot", "u")
    missing = [c for c in need if c not in columns]
    if missing:
        raise SimError(f"recording {source or ''} lacks column(s) {missing}; identification needs {list(need)}")
    c = {k: np.asarray(columns[k], dtype=float) for k in need}
    n = len(c["t"])
    if n < 10:
        raise SimError(f"recording {source} has {n} samples; identification needs at least 10")
    if not all(np.all(np.isfinite(v)) for v in c.values()):
        raise SimError(f"recording {source} holds non-finite values; cut the run to its finite part")
    steps = np.diff(c["t"])
    # The period: the median step to the microsecond (stamps of epoch seconds carry 0.2 us of float
    # rounding). Each sample goes to its nearest slot of that grid, one sample a slot: a bridge maps
    # the MCU's clock onto the host's, its stamps jitter and a re-synchronisation may bunch them.
    dt = round(float(np.median(steps)) * 1e6) / 1e6
    if not dt > 0.0 or np.any(steps <= 0.0):
        raise SimError(f"recording {source}: its times must increase (median step {dt:g} s); replay needs "
                         "one sample per control period, gaps allowed")
    k = np.arange(n)
    slot = np.rint((c["t"] - c["t"][0]) / dt)
    slot = np.maximum.accumulate(slot - k) + k  # strictly increasing: a bunched sample takes the next slot
    slots = np.diff(slot)
    # Samples lost on the way (a loaded recorder, a noisy link) leave slots: the command in force is
    # held over them, as the MCU holds it, and they take no part in the fit.
    idx = np.concatenate(([0], np.cumsum(slots.astype(np.int64))))
    m = int(idx[-1]) + 1
    observed = np.zeros(m, dtype=bool)
    observed[idx] = True
    held = np.maximum.accumulate(np.where(observed, np.arange(m), 0))
    src = np.searchsorted(idx, held)
    t = c["t"][0] + dt * np.arange(m)
    full = {k: np.where(observed, c[k][src], np.nan) if k in ("x", "theta") else c[k][src]
            for k in ("x", "theta", "x_dot", "theta_dot", "u")}
    return Recording(t=t - t[0], source=source, observed=observed, **full)


def load_recording(path: str | Path, *, namespace: str | None = None) -> Recording:
    """A `crane_recorder` bag (its whole run) or a `ftsm-crane simulate --csv` file."""
    from ftsm_crane_sim.tools.runs import is_bag, read_csv

    p = Path(path)
    if is_bag(p):
        from ftsm_crane_sim.tools.bag_reader import read_trace

        return recording_from_columns(read_trace(p, namespace=namespace).columns(), source=str(p))
    if p.is_dir():
        raise SimError(f"{p} is a directory but not a rosbag2 bag (no metadata.yaml)")
    return recording_from_columns(read_csv(p), source=str(p))


def _apply(crane: CraneParams, options: PlantOptions, values: Mapping[str, float]
           ) -> tuple[CraneParams, PlantOptions, dict[str, float]]:
    cr = {n: v for n, v in values.items() if FITTABLE[n].kind is Kind.CRANE}
    op = {n: v for n, v in values.items() if FITTABLE[n].kind is Kind.PLANT}
    if any(n.startswith("friction_") for n in op):
        op["friction"] = True
    # stiction >= Coulomb: the one not fitted follows the fitted one (at the starting ratio)
    if "friction_fc" in op and "friction_fs" not in op:
        op["friction_fs"] = op["friction_fc"] * options.friction_fs / options.friction_fc
    elif "friction_fs" in op and "friction_fc" not in op:
        op["friction_fc"] = min(options.friction_fc, op["friction_fs"])
    rest = {n: float(v) for n, v in values.items() if FITTABLE[n].kind in (Kind.SENSOR, Kind.INITIAL)}
    return crane.replace(**cr) if cr else crane, options.replace(**op) if op else options, rest


def replay(rec: Recording, crane: CraneParams, options: PlantOptions, *, x_offset: float = 0.0,
           theta_offset: float = 0.0, x0: float | None = None, theta0: float | None = None,
           substeps: int = 1) -> tuple[F64, F64]:
    """(x, theta) as read, open loop under the recorded voltage from (x0, theta0) (default: the first
    reading less the offsets) and the first recorded velocities."""
    x0 = float(rec.x[0]) - x_offset if x0 is None else x0
    th0 = float(rec.theta[0]) - theta_offset if theta0 is None else theta0
    plant = Plant(crane, options, dt=rec.dt, substeps=substeps,
                  state=PlantState(x=x0, theta=th0, x_dot=float(rec.x_dot[0]), theta_dot=float(rec.theta_dot[0])))
    n = len(rec)
    out = np.empty((n, 2))
    out[0] = (x0, th0)
    step = plant.step
    for k, u in enumerate(rec.u[:-1].tolist(), start=1):
        st = step(u)
        out[k, 0] = st.x
        out[k, 1] = st.theta
    out[:, 0] += x_offset
    out[:, 1] += theta_offset
    return out[:, 0], out[:, 1]


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    stderr: float  # [same unit]; inf where not identifiable
    start: float
    unit: str
    identifiable: bool

    @property
    def interval(self) -> tuple[float, float]:
        """Approximate 95 % confidence interval."""
        return self.value - Z95 * self.stderr, self.value + Z95 * self.stderr


@dataclass(frozen=True)
class Identification:
    estimates: tuple[Estimate, ...]
    rms_x: float  # [m] residual of the fit
    rms_theta: float  # [rad]
    rms_x_start: float  # [m] before the fit
    rms_theta_start: float  # [rad]
    samples: int
    condition: float  # of the scaled, weighted Jacobian
    warnings: tuple[str, ...]
    crane: CraneParams
    options: PlantOptions
    evaluations: int

    def __getitem__(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)

    def as_dict(self) -> dict[str, Any]:
        """The `--json` layout: {name: {"value", "stderr", ...}, ..., "_fit": {...}}."""
        out: dict[str, Any] = {
            # plain Python types: numpy's bool_ and float64 from the fit are not all JSON-serialisable
            e.name: {"value": float(e.value), "stderr": float(e.stderr) if math.isfinite(e.stderr) else None,
                     "unit": e.unit, "start": float(e.start), "identifiable": bool(e.identifiable)}
            for e in self.estimates
        }
        out["_fit"] = {"rms_x": float(self.rms_x), "rms_theta": float(self.rms_theta),
                       "rms_x_start": float(self.rms_x_start), "rms_theta_start": float(self.rms_theta_start),
                       "samples": int(self.samples),
                       "condition": float(self.condition) if math.isfinite(self.condition) else None,
                       "warnings": list(self.warnings), "evaluations": int(self.evaluations)}
        return out


def _start_values(names: Sequence[str], crane: CraneParams, options: PlantOptions,
                  start: Mapping[str, float]) -> F64:
    out = []
    for n in names:
        if n in start:
            out.append(float(start[n]))
        elif FITTABLE[n].kind is Kind.CRANE:
            out.append(float(getattr(crane, n)))
        elif FITTABLE[n].kind is Kind.PLANT:
            out.append(float(getattr(options, n)))
        else:
            out.append(0.0)
    return np.array(out, dtype=float)


def identify(
    rec: Recording,
    names: Sequence[str],
    *,
    crane: CraneParams | None = None,
    options: PlantOptions | None = None,
    start: Mapping[str, float] | None = None,
    substeps: int = 1,
    max_evaluations: int = 150,
    initial: bool = True,
) -> Identification:
    """Fit `names` (keys of FITTABLE) to the recording, from `crane`/`options` (the known rest)."""
    crane = crane if crane is not None else CraneParams()
    options = options if options is not None else PlantOptions()
    start = dict(start or {})
    all_names = list(dict.fromkeys(names))
    if not all_names:
        raise SimError("nothing to fit: name parameters with --fit, e.g. --fit l --fit mp")
    unknown = [n for n in [*all_names, *start] if n not in FITTABLE]
    if unknown:
        raise SimError(f"cannot fit {unknown}; fittable: {', '.join(FITTABLE)}")
    # The first reading is noisy like any other: the true initial position is fitted too (unless a
    # cart offset is, which only the known initial position separates from the cart's position).
    for n_, k in (("x0", "x_offset"), ("theta0", None)):
        if initial and n_ not in all_names and k not in all_names:
            all_names.append(n_)
    start = {"x0": float(rec.x[0]) - start.get("x_offset", 0.0),
             "theta0": float(rec.theta[0]) - start.get("theta_offset", 0.0), **start}
    p0_all = _start_values(all_names, crane, options, start)
    try:
        _apply(crane, options, dict(zip(all_names, p0_all.tolist(), strict=True)))
    except ValueError as exc:
        raise SimError(f"the starting values are not a valid plant: {exc}; give others with --start") from None
    # The deadband only decides which recorded voltages reach the motor: the output is piecewise
    # constant in it, with no slope for least squares. It is scanned over the recorded |u| levels.
    scanned = "deadband" in all_names
    fixed: dict[str, float] = {"deadband": float(p0_all[all_names.index("deadband")])} if scanned else {}
    names = [n for n in all_names if n != "deadband"]
    p0 = np.array([p0_all[all_names.index(n)] for n in names], dtype=float)
    specs = [FITTABLE[n] for n in names]
    scale = np.array([abs(v) if v != 0.0 else s.scale for v, s in zip(p0, specs, strict=True)])
    lo = np.array([-np.inf if s.free else (1e-9 if s.positive else 0.0) for s in specs])
    v0 = p0 / scale
    n = len(rec)
    n_obs = int(rec.seen.sum())
    evaluations = [0]
    weights = np.array([1.0, 1.0])
    part = [rec]  # the horizon being fitted

    def model(v: F64) -> tuple[F64, F64] | None:
        evaluations[0] += 1
        try:
            c, o, rest = _apply(crane, options, {**dict(zip(names, (v * scale).tolist(), strict=True)), **fixed})
        except ValueError:
            return None
        r = part[0]
        with np.errstate(all="ignore"):
            xs, ths = replay(r, c, o, substeps=substeps, **rest)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ths))):
            return None
        return (xs - r.x)[r.seen], (ths - r.theta)[r.seen]

    def residuals(v: F64) -> F64:
        r = model(v)
        if r is None:  # an invalid or diverging plant: a large, flat residual keeps the solver away
            return np.full(2 * int(part[0].seen.sum()), 1e6)
        return np.concatenate([r[0] * weights[0], r[1] * weights[1]])

    def rms(r: tuple[F64, F64] | None) -> tuple[float, float]:
        if r is None:
            return math.inf, math.inf
        return float(np.sqrt(np.mean(r[0] ** 2))), float(np.sqrt(np.mean(r[1] ** 2)))

    def deadband_cost(d: float, v: F64) -> float:
        fixed["deadband"] = d
        r = residuals(v)
        return float(r @ r)

    rx0, rth0 = rms(model(v0))
    from scipy.optimize import least_squares

    diff_step = np.array([s.diff_step for s in specs])
    v = v0
    levels = _deadband_levels(rec.u, options.u_sat) if scanned else np.empty(0)
    # Open-loop errors grow with time (the cart integrates every force error; stick-slip makes the
    # cost rugged), so fit a short start first and lengthen the horizon, each from the last estimate.
    # Each horizon: once on signal scale (1 m against 1 rad would drown theta), once by noise level.
    for m in _horizons(n, rec.dt):
        part[0] = rec.head(m)
        head = part[0]
        weights = np.array([1.0 / max(float(np.ptp(head.x[head.seen])), 1e-3),
                            1.0 / max(float(np.ptp(head.theta[head.seen])), 1e-3)])
        for _ in range(2):
            if scanned:
                fixed["deadband"] = _scan(levels, partial(deadband_cost, v=v))
            if names:
                sol = least_squares(residuals, v, bounds=(lo / scale, np.full(len(names), np.inf)), x_scale=1.0,
                                    diff_step=diff_step, method="trf", max_nfev=max_evaluations, xtol=1e-12,
                                    ftol=1e-12, gtol=1e-12)
                v = sol.x
            rx, rth = rms(model(v))
            weights = np.array([1.0 / max(rx, FLOOR_X), 1.0 / max(rth, FLOOR_THETA)])
    r = residuals(v)
    dof = max(2 * n_obs - len(all_names), 1)
    # Quantisation and model error make neighbouring residuals alike: fewer independent samples
    # than rows, so the variance is scaled by the residuals' integrated autocorrelation time.
    s2 = float(r @ r) / dof * max(_correlation_time(r[:n_obs]), _correlation_time(r[n_obs:]))
    values = v * scale
    warnings: list[str] = []
    weak = np.zeros(len(names), dtype=bool)
    stderr = np.zeros(len(names))
    cond = 1.0
    if names:
        # Columns in relative units (d r / d log p; offsets per `scale`), so the singular values compare.
        D = np.array([1.0 if s.free else max(abs(x), 1e-12) for x, s in zip(v, specs, strict=True)])
        J = _jacobian(residuals, v, r, diff_step) * D
        _, sv, Vt = np.linalg.svd(J, full_matrices=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        groups: list[list[str]] = []
        null = sv < RANK_TOL * sv[0] if sv[0] > 0 else np.ones(len(sv), dtype=bool)
        for row in Vt[null]:
            involved = sorted(names[j] for j in range(len(names)) if abs(row[j]) > 0.1)
            for j, name in enumerate(names):
                if name in involved:
                    weak[j] = True
            if involved in groups:
                continue
            groups.append(involved)
            warnings.append(
                "rank-deficient fit: " + (", ".join(involved) if len(involved) > 1 else involved[0])
                + (" change the recorded x and theta only together (one combination is fixed by the data); fit "
                   "fewer of them and keep the others at known values" if len(involved) > 1 else
                   " does not change the recorded x and theta at all; it cannot be identified from this recording")
            )
        keep = sv > (RANK_TOL * sv[0] if sv[0] > 0 else 0.0)
        inv_sv2 = np.where(keep, 1.0 / np.where(keep, sv, 1.0) ** 2, 0.0)
        cov_v = s2 * (Vt.T * inv_sv2) @ Vt  # pseudo-inverse of J^T J on the identifiable subspace
        stderr = np.sqrt(np.maximum(np.diag(cov_v), 0.0)) * D * scale
        stderr[weak] = math.inf
        with np.errstate(all="ignore"):
            d = np.sqrt(np.diag(cov_v))
            corr = cov_v / np.outer(d, d)
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                if not (weak[i] or weak[j]) and abs(corr[i, j]) > CORRELATION_TOL:
                    warnings.append(f"{names[i]} and {names[j]} are correlated ({corr[i, j]:+.3f}): the recording "
                                    "tells them apart poorly; their errors are large together")
        for j, name in enumerate(names):
            if not weak[j] and math.isfinite(stderr[j]) and stderr[j] > WEAK_TOL * max(abs(values[j]), scale[j]):
                weak[j] = True
                warnings.append(f"{name} is not identifiable from this recording (standard error "
                                f"{stderr[j]:.3g} {FITTABLE[name].unit} against a value of {values[j]:.3g})")
    fitted = {**dict(zip(names, values.tolist(), strict=True)), **fixed}
    results = {n_: (fitted[n_], float(stderr[j]), not bool(weak[j])) for j, n_ in enumerate(names)}
    if scanned:
        best = fixed["deadband"]
        db_se, db_ok = _profile_stderr(levels, best, float(r @ r), dof,
                                       partial(deadband_cost, v=v))
        fixed["deadband"] = best
        results["deadband"] = (best, db_se, db_ok)
        if not db_ok:
            warnings.append("deadband is not identifiable from this recording: the fit is as good over a wide "
                            "range of it (the run seldom commands voltages near the deadband)")
    dyn = [n_ for n_ in names if n_ in _FRICTION_DYNAMIC]
    c_fit, o_fit, _ = _apply(crane, options, fitted)
    if dyn:
        moving = np.abs(rec.x_dot[1:]) > STOP_SPEEDS * o_fit.friction_vs
        first = int(np.argmax(moving)) if moving.any() else len(moving)
        if first < len(moving) and moving[first:].all():
            warnings.append(f"the cart never stops after it starts moving: {', '.join(dyn)} (stiction, Stribeck, "
                            "bristles) act only near rest and are not identifiable from this run; record one that "
                            "stops and starts, or slow creeping")
    part[0] = rec
    rx, rth = rms(model(v))
    est = tuple(Estimate(name, results[name][0], results[name][1], float(p0_all[i]), FITTABLE[name].unit,
                         results[name][2]) for i, name in enumerate(all_names))
    return Identification(estimates=est, rms_x=rx, rms_theta=rth, rms_x_start=rx0, rms_theta_start=rth0,
                          samples=n_obs, condition=cond, warnings=tuple(warnings), crane=c_fit, options=o_fit,
                          evaluations=evaluations[0])


def _deadband_levels(u: F64, u_sat: float, count: int = DEADBAND_LEVELS) -> F64:
    """Candidate deadbands: midpoints between the distinct recorded |u| below u_sat, thinned to `count`."""
    a = np.unique(np.abs(u[np.isfinite(u)]))
    a = a[a < u_sat]
    mids = np.concatenate(([0.0], 0.5 * (a[1:] + a[:-1]))) if len(a) > 1 else np.array([0.0])
    if len(mids) > count:
        mids = np.unique(np.quantile(mids, np.linspace(0.0, 1.0, count), method="nearest"))
    return mids


def _scan(levels: F64, cost: Any) -> float:
    """The level of least cost: a coarse pass, then every level between the best one's neighbours."""
    coarse = levels[:: max(1, len(levels) // 24)]
    costs = [cost(float(d)) for d in coarse]
    i = int(np.argmin(costs))
    lo = coarse[max(i - 1, 0)]
    hi = coarse[min(i + 1, len(coarse) - 1)]
    fine = levels[(levels >= lo) & (levels <= hi)]
    fcost = [cost(float(d)) for d in fine]
    return float(fine[int(np.argmin(fcost))])


def _profile_stderr(levels: F64, best: float, ssr: float, dof: int, cost: Any) -> tuple[float, bool]:
    """Standard error of a scanned parameter from its profile: the levels whose cost stays within the
    95 % bound ssr (1 + 3.84 / dof) span +-1.96 standard errors; not identifiable if that is most of them."""
    bound = ssr * (1.0 + Z95**2 / dof) if ssr > 0 else 0.0
    lo_i = hi_i = int(np.argmin(np.abs(levels - best)))
    while lo_i > 0 and cost(float(levels[lo_i - 1])) <= bound:
        lo_i -= 1
    while hi_i < len(levels) - 1 and cost(float(levels[hi_i + 1])) <= bound:
        hi_i += 1
    # the edges: halfway to the first level outside the bound (the optimum is somewhere in between)
    lo_v = 0.5 * (levels[lo_i] + levels[lo_i - 1]) if lo_i > 0 else float(levels[0])
    hi_v = 0.5 * (levels[hi_i] + levels[hi_i + 1]) if hi_i < len(levels) - 1 else float(levels[-1])
    se = max(hi_v - best, best - lo_v) / Z95
    ok = (hi_i - lo_i + 1) < 0.5 * len(levels) and se < WEAK_TOL * max(best, 1e-3)
    return (float(se) if ok else math.inf), ok


def _correlation_time(r: F64) -> float:
    """1 + 2 sum of the autocorrelations up to the first below 0.05 (at least 1 sample)."""
    r = r - r.mean()
    var = float(r @ r)
    if var <= 0.0 or len(r) < 4:
        return 1.0
    f = np.fft.rfft(r, 2 * len(r))
    acf = np.fft.irfft(f * np.conj(f))[: len(r) // 4] / var
    below = np.nonzero(acf[1:] < 0.05)[0]
    k = int(below[0]) + 1 if len(below) else len(acf)
    return max(1.0, 1.0 + 2.0 * float(acf[1:k].sum()))


def _horizons(n: int, dt: float) -> list[int]:
    """Sample counts of the fitting horizons: FIRST_HORIZON seconds, doubled up to the whole recording."""
    out = []
    m = max(int(FIRST_HORIZON / dt), 10)
    while m < n:
        out.append(m)
        m *= 2
    return [*out, n]


def _jacobian(fun: Any, v: F64, r: F64, diff_step: F64) -> F64:
    """Central differences at the solution (the solver's last Jacobian is one step behind)."""
    J = np.empty((len(r), len(v)))
    for j in range(len(v)):
        h = diff_step[j] * max(abs(v[j]), 1.0) * 10.0
        vp, vm = v.copy(), v.copy()
        vp[j] += h
        vm[j] -= h
        J[:, j] = (fun(vp) - fun(vm)) / (2.0 * h)
    return J


def sim_params_tree(base: Mapping[str, Any], ident: Identification) -> dict[str, Any]:
    """A crane_sim parameter file (nested, `crane_sim: ros__parameters:`) with the fitted values set."""
    flat = dict(base)
    for f in fields(CraneParams):
        flat[f"crane.{f.name}"] = float(getattr(ident.crane, f.name))
    for f in fields(PlantOptions):
        v = getattr(ident.options, f.name)
        flat[f"plant.{f.name}"] = v if isinstance(v, bool) else (int(v) if f.name == "dac_bits" else float(v))
    return {"crane_sim": {"ros__parameters": unflatten(flat)}}
