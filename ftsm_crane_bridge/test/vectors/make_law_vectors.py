"""Vectors for the C control law (firmware/ftsm_law.c), every expectation computed by the Python core.

Records (format at the top of firmware/test/test_ftsm_law.c) for random gains, crane models and
limits of all three laws and both switchings, random states and references, and every guard:
non-finite inputs (each input, and sums that overflow), the singular band of condition (14),
overflow inside the law, saturation, |e| below e_floor and at zero, the loop's track and swing
limits, disabled, unconfigured, refused configurations and refused targets; the MCU's entry from
raw ADC counts (eq. 41 calibration) and the protocol's millivolt rounding.

    python make_law_vectors.py [OUT]   # writes law_vectors.txt beside this file by default
"""

from __future__ import annotations

import math
import random
import sys
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, ControlOutput, Gains, Law, SlidingModeController, Switching
from ftsm_crane_control.core.model import CraneParams, crane_terms
from ftsm_crane_control.core.reference import ReferenceKind, make_reference

# Relative tolerance of every real number: |c - py| <= TOL * max(1, |py|). Why this size: the C
# keeps the Python's operand order and no FMA contraction, so the only differences left are those
# of libm (pow, sin, cos), each within about 1 ulp (2.2e-16 relative) in glibc and newlib; the law
# amplifies them at most by the singular margin's 1/0.05 and the terminal factor |e|^(q/p-1) near
# e_floor, a few hundred ulp. 1e-12 (4500 ulp) leaves room for that and for a numba kernel that
# reassociates, and is still 1e6 times finer than the smallest effect of a wrong term.
TOL = 1e-12

CONFIG_FIELDS = (
    "law", "switching", "alpha1", "alpha2", "beta1", "beta2", "q1", "p1", "q2", "p2", "k1", "k2", "eta", "K",
    "phi", "mp", "mc", "l", "g", "kT", "kb", "Ra", "r", "u_max", "theta_max", "singularity_margin", "e_floor",
    "track_min", "track_max", "swing_limit", "estimate_velocity", "ts", "cutoff_hz", "trapezoid_t1", "trapezoid_t2",
)
LAW_CODES = {Law.FTSM: 0, Law.TSM: 1, Law.SMC: 2}
SWITCH_CODES = {Switching.SGN: 0, Switching.SAT: 1}
REF_CODES = {ReferenceKind.STEP: 0, ReferenceKind.TRAPEZOID: 1}
GUARD_DISABLED, GUARD_TRACK_LIMIT, GUARD_SWING_LIMIT = 16, 64, 256
CONSTANTS = {
    "ABI_VERSION": 2, "GUARD_SATURATED": 1, "GUARD_NONFINITE_INPUT": 2, "GUARD_SINGULAR": 4,
    "GUARD_NONFINITE_OUTPUT": 8, "GUARD_DISABLED": GUARD_DISABLED, "GUARD_TRACK_LIMIT": GUARD_TRACK_LIMIT,
    "GUARD_SWING_LIMIT": GUARD_SWING_LIMIT, "GUARD_UNCONFIGURED": 512,
    "LAW_FTSM": 0, "LAW_TSM": 1, "LAW_SMC": 2, "SWITCH_SGN": 0, "SWITCH_SAT": 1, "REF_STEP": 0, "REF_TRAPEZOID": 1,
}


@dataclass(frozen=True)
class LoopConfig:
    """The MCU law's configuration (ftsm_law_config_t) in Python terms."""

    controller: ControllerConfig
    track_min: float = -0.1
    track_max: float = 2.1
    swing_limit: float = 1.0
    velocity: VelocitySource = VelocitySource.MEASURED
    ts: float = 1e-3
    cutoff_hz: float = 50.0
    trapezoid_t1: float = 1.5
    trapezoid_t2: float = 3.5

    def values(self) -> dict[str, float | int]:
        g, m, c = self.controller.gains, self.controller.model, self.controller
        skip = ("law", "switching")
        out: dict[str, float | int] = {f.name: getattr(g, f.name) for f in fields(g) if f.name not in skip}
        out.update({f.name: getattr(m, f.name) for f in fields(m)})
        out.update(law=LAW_CODES[g.law], switching=SWITCH_CODES[g.switching], u_max=c.u_max, theta_max=c.theta_max,
                   singularity_margin=c.singularity_margin, e_floor=c.e_floor, track_min=self.track_min,
                   track_max=self.track_max, swing_limit=self.swing_limit,
                   estimate_velocity=int(self.velocity is VelocitySource.ESTIMATED), ts=self.ts,
                   cutoff_hz=self.cutoff_hz, trapezoid_t1=self.trapezoid_t1, trapezoid_t2=self.trapezoid_t2)
        return out


class PyLoop:
    """The controller node's per-sample order (controller_node._on_state) on the public Python API,
    plus the MCU's swing limit: what ftsm_law_step must equal."""

    def __init__(self, cfg: LoopConfig) -> None:
        self.cfg = cfg
        self.law = SlidingModeController(cfg.controller)
        self.est_x = VelocityEstimator(cfg.ts, cfg.cutoff_hz)
        self.est_th = VelocityEstimator(cfg.ts, cfg.cutoff_hz)
        self.enabled = False
        self.pending: tuple[ReferenceKind, float] | None = None
        self.hold = True
        self.ref = None

    def apply(self, cfg: LoopConfig) -> None:
        """A parameter change at run time (controller_node._apply): the move and the enable state stay."""
        old = self.cfg
        self.cfg = cfg
        self.law = SlidingModeController(cfg.controller)
        if (old.ts, old.cutoff_hz, old.velocity) != (cfg.ts, cfg.cutoff_hz, cfg.velocity):
            self.est_x = VelocityEstimator(cfg.ts, cfg.cutoff_hz)
            self.est_th = VelocityEstimator(cfg.ts, cfg.cutoff_hz)

    def reset(self) -> None:
        self.est_x.reset()
        self.est_th.reset()
        self.ref = None
        self.pending, self.hold = None, True

    def set_target(self, kind: ReferenceKind, target: float) -> bool:
        if not (math.isfinite(target) and self.cfg.track_min <= target <= self.cfg.track_max):
            return False
        self.pending, self.hold = (kind, target), False
        return True

    def step(self, t: float, x: float, th: float, xd: float, thd: float) -> tuple[ControlOutput, tuple[float, ...]]:
        c = self.cfg
        if c.velocity is VelocitySource.ESTIMATED:
            xd, thd = self.est_x.update(x), self.est_th.update(th)
        if (self.pending is not None or self.hold) and math.isfinite(x):
            kind, target = self.pending if self.pending is not None else (ReferenceKind.STEP, x)
            self.ref = make_reference(kind, x, target, t, t1=c.trapezoid_t1, t2=c.trapezoid_t2)
            self.pending, self.hold = None, False
        xr, vr, ar = self.ref(t) if self.ref is not None else (math.nan, 0.0, 0.0)
        out = self.law.compute(x, th, xd, thd, xr, vr, ar)
        u, guard = out.u, int(out.guard)
        if math.isfinite(x) and not c.track_min <= x <= c.track_max:
            u, guard = 0.0, guard | GUARD_TRACK_LIMIT
        if math.isfinite(th) and abs(th) > c.swing_limit:
            u, guard = 0.0, guard | GUARD_SWING_LIMIT
        if not self.enabled:
            u, guard = 0.0, guard | GUARD_DISABLED
        return ControlOutput(u, out.s1, out.s2, out.S, guard), (xr, vr, xd, thd)  # type: ignore[arg-type]


def millivolts(volts: float) -> int:
    """protocol.py's wire unit (nearest mV, ties to even), clamped as the MCU clamps; NaN: 0."""
    if math.isnan(volts):
        return 0
    mv = volts * 1000.0
    return -0x8000 if mv < -0x8000 else (0x7FFF if mv > 0x7FFF else round(mv))


def fmt(v: float | int) -> str:
    return repr(float(v)) if isinstance(v, float) else str(int(v))


def cfg_record(cfg: LoopConfig, status: int = 0, override: dict[str, float | int] | None = None) -> str:
    values = {**cfg.values(), **(override or {})}
    return "CFG " + " ".join([str(status), *(fmt(values[n]) for n in CONFIG_FIELDS)])


def odd_pair(rng: random.Random) -> tuple[int, int]:
    p = rng.choice([3, 5, 7, 9, 11, 13, 15, 17, 19, 21])
    return rng.choice(range(1, p, 2)), p


def random_config(rng: random.Random) -> LoopConfig:
    """Random gains, crane and limits that the Python accepts (condition 14 on either side of k1 l = k2)."""
    while True:
        q1, p1 = odd_pair(rng)
        q2, p2 = odd_pair(rng)
        try:
            gains = Gains(
                law=rng.choice(list(Law)), switching=rng.choice(list(Switching)),
                alpha1=rng.uniform(0.1, 5), alpha2=rng.uniform(0.005, 2), beta1=rng.uniform(0.05, 3),
                beta2=rng.uniform(0.05, 2), q1=q1, p1=p1, q2=q2, p2=p2, k1=rng.uniform(0.5, 12),
                k2=rng.uniform(0.5, 12), eta=rng.uniform(0.01, 3), K=rng.uniform(0.1, 5), phi=rng.uniform(0.005, 0.5),
            )
            model = CraneParams(mp=rng.uniform(0.2, 5), mc=rng.uniform(0.5, 8), l=rng.uniform(0.2, 2),
                                g=rng.choice([9.8065, 9.81, rng.uniform(1, 20)]), kT=rng.uniform(0.01, 0.2),
                                kb=rng.uniform(0.01, 0.2), Ra=rng.uniform(0.2, 5), r=rng.uniform(0.005, 0.05))
            ctrl = ControllerConfig(gains=gains, model=model, u_max=rng.uniform(1, 24),
                                    theta_max=rng.uniform(0.1, 1.4), singularity_margin=rng.uniform(0, 0.3),
                                    e_floor=10 ** rng.uniform(-8, -3))
        except ValueError:
            continue
        t1 = rng.uniform(0.2, 3)
        lo = rng.uniform(-1, 0.5)
        return LoopConfig(ctrl, track_min=lo, track_max=lo + rng.uniform(0.5, 4), swing_limit=rng.uniform(0.05, 1.5),
                          velocity=rng.choice(list(VelocitySource)),
                          ts=rng.choice([1e-3, 5e-4, rng.uniform(1e-4, 1e-2)]),
                          cutoff_hz=rng.uniform(1, 200), trapezoid_t1=t1, trapezoid_t2=t1 + rng.uniform(0, 4))


def law_record(law: SlidingModeController, args: tuple[float, ...]) -> str:
    o = law.compute(*args)
    return "LAW " + " ".join(fmt(v) for v in (*args, o.u, o.s1, o.s2, o.S, int(o.guard)))


def guard_states(rng: random.Random, cfg: LoopConfig) -> Iterator[tuple[float, ...]]:
    """States and references aimed at each of the law's guards and corner cases."""
    c = cfg.controller
    base = [rng.uniform(0, 2), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 2),
            rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)]
    for i in range(7):  # each input non-finite
        for bad in (math.nan, math.inf, -math.inf):
            yield tuple(bad if j == i else v for j, v in enumerate(base))
    yield (1e308, 0.0, 0.0, 0.0, -1e308, 1e308, 0.0)  # finite inputs whose sum overflows
    yield (0.5, 0.1, 1e200, 0.0, 0.0, 0.0, 0.0)  # back-EMF term overflows inside the law
    yield (0.5, 0.1, 0.0, 1e160, 0.0, 0.0, 0.0)  # theta_dot^2 overflows
    yield (50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # far from the target: saturates
    yield (-50.0, 0.0, -30.0, 0.0, 0.0, 0.0, 0.0)
    yield (base[4], 0.0, base[5], 0.0, base[4], base[5], base[6])  # e1 = e2 = 0
    yield (base[4] + 1e-9, -0.0, 0.0, 0.0, base[4], 0.0, 0.0)  # |e| below e_floor
    yield (base[4] - c.e_floor, c.e_floor, 0.1, -0.1, base[4], 0.0, 0.0)  # exactly at the floor
    k1l, k2 = c.gains.k1 * c.model.l, c.gains.k2
    if k2 > k1l:  # the singular angle acos(k1 l / k2) exists beyond theta_max
        th = math.acos(k1l / k2)
        for d in (0.0, 1e-6, -1e-6, 1e-3, -1e-3, 0.2, -0.2):
            yield (base[0], th + d, base[2], base[3], base[4], base[5], base[6])
            yield (base[0], -(th + d), base[2], base[3], base[4], base[5], base[6])


def random_state(rng: random.Random) -> tuple[float, ...]:
    return (rng.uniform(-1, 3), rng.uniform(-1.2, 1.2), rng.uniform(-2, 2), rng.uniform(-3, 3), rng.uniform(-1, 3),
            rng.uniform(-1.5, 1.5), rng.uniform(-2, 2))


def law_records(rng: random.Random, cfg: LoopConfig, n: int) -> Iterator[str]:
    law = SlidingModeController(cfg.controller)
    yield cfg_record(cfg)
    for args in guard_states(rng, cfg):
        yield law_record(law, args)
    for _ in range(n):
        yield law_record(law, random_state(rng))
    for _ in range(10):
        th, xd, thd = rng.uniform(-1.5, 1.5), rng.uniform(-2, 2), rng.uniform(-3, 3)
        yield "TERMS " + " ".join(fmt(v) for v in (th, xd, thd, *crane_terms(cfg.controller.model, th, xd, thd)))


def step_records(rng: random.Random, cfg: LoopConfig, n: int) -> Iterator[str]:
    """A session of ftsm_law_step with enables, targets, resets and out-of-range samples."""
    loop = PyLoop(cfg)
    yield cfg_record(cfg)
    yield "RESET"  # a configure keeps the enable state of the previous law: start from a known one
    yield "ENABLE 0"
    t = rng.uniform(0, 100)
    x, th, xd, thd = rng.uniform(cfg.track_min, cfg.track_max), rng.uniform(-0.2, 0.2), 0.0, 0.0
    for _ in range(n):
        r = rng.random()
        if r < 0.03:
            loop.enabled = rng.random() < 0.8
            yield f"ENABLE {int(loop.enabled)}"
        elif r < 0.06:
            kind = rng.choice(list(ReferenceKind))
            target = rng.choice([rng.uniform(cfg.track_min, cfg.track_max), cfg.track_max + 0.1, math.nan,
                                 cfg.track_min, cfg.track_max])
            ok = loop.set_target(kind, target)
            yield f"TARGET {REF_CODES[kind]} {fmt(target)} {int(ok)}"
        elif r < 0.07:
            loop.reset()
            yield "RESET"
        elif r < 0.08:  # new gains mid-move; sometimes the same estimator settings, so they are kept
            new = random_config(rng)
            if rng.random() < 0.5:
                new = replace(new, ts=loop.cfg.ts, cutoff_hz=loop.cfg.cutoff_hz, velocity=loop.cfg.velocity)
            loop.apply(new)
            yield "UPD " + cfg_record(new)[4:]
            if rng.random() < 0.3:
                yield "UPD " + cfg_record(new, -1, {"k1": 0.0})[4:]  # refused: the new one stays
        cfg = loop.cfg  # may have changed by an UPD
        t += cfg.ts
        x += rng.gauss(0, 0.01)
        th += rng.gauss(0, 0.01)
        xd, thd = rng.gauss(0, 0.5), rng.gauss(0, 0.5)
        xs, ths = x, th
        r = rng.random()
        if r < 0.03:
            xs = rng.choice([math.nan, math.inf])
        elif r < 0.06:
            ths = math.nan
        elif r < 0.09:
            xs = rng.choice([cfg.track_min - 0.05, cfg.track_max + 0.05])
        elif r < 0.12:
            ths = rng.choice([-1, 1]) * (cfg.swing_limit + 0.01)
        out, (xr, vr, xdu, thdu) = loop.step(t, xs, ths, xd, thd)
        yield "STEP " + " ".join(fmt(v) for v in (t, xs, ths, xd, thd, out.u, out.s1, out.s2, out.S, int(out.guard),
                                                  xr, vr, xdu, thdu, millivolts(out.u)))


def adc_records(rng: random.Random, cfg: LoopConfig, n: int) -> Iterator[str]:
    """The MCU's own entry: raw counts through the calibration (Potentiometer.from_raw), estimated rates."""
    cfg = replace(cfg, velocity=VelocitySource.ESTIMATED)
    cart = Potentiometer(rng.uniform(500, 3000) * rng.choice([1, -1]), rng.uniform(0, 2000))
    swing = Potentiometer(rng.uniform(300, 1500) * rng.choice([1, -1]), rng.uniform(1000, 3000))
    loop = PyLoop(cfg)
    loop.enabled = True
    yield cfg_record(cfg)
    yield "ENABLE 1"
    yield f"CAL {cart.gain!r} {cart.offset!r} {swing.gain!r} {swing.offset!r}"
    target = rng.uniform(cfg.track_min, cfg.track_max)
    assert loop.set_target(ReferenceKind.TRAPEZOID, target)
    yield f"TARGET {REF_CODES[ReferenceKind.TRAPEZOID]} {fmt(target)} 1"
    x, th = rng.uniform(cfg.track_min, cfg.track_max), rng.uniform(-0.1, 0.1)
    for k in range(n):
        t = k * cfg.ts
        x += rng.gauss(0, 0.002)
        th += rng.gauss(0, 0.002)
        ca, sa = cart.to_raw(x), swing.to_raw(th)
        if rng.random() < 0.02:
            ca = rng.choice([0, cart.full_scale])  # a pot at its end stop
        out, (xr, vr, xdu, thdu) = loop.step(t, cart.from_raw(ca), swing.from_raw(sa), 0.0, 0.0)
        yield "ADC " + " ".join(fmt(v) for v in (t, ca, sa, out.u, out.s1, out.s2, out.S, int(out.guard), xr, vr,
                                                 xdu, thdu, millivolts(out.u)))


def millivolt_records(rng: random.Random) -> Iterator[str]:
    volts = [0.0, -0.0, 0.0005, -0.0005, 0.0015, -0.0015, 0.0025, 1.2345, -1.2355, 32.767, 32.7674, 32.7675,
             32.768, 40.0, -32.768, -32.7685, -32.769, -40.0, math.inf, -math.inf, math.nan, 1e300]
    volts += [k / 2000 for k in range(-41, 42)]  # every half-millivolt tie around zero
    volts += [rng.uniform(-35, 35) for _ in range(200)]
    for v in volts:
        yield f"MV {fmt(v)} {millivolts(v)}"


def estimator_records(rng: random.Random) -> Iterator[str]:
    ts, fc = rng.choice([1e-3, rng.uniform(1e-4, 1e-2)]), rng.uniform(0.5, 300)
    est = VelocityEstimator(ts, fc)
    yield f"ESTI {fmt(ts)} {fmt(fc)}"
    q = rng.uniform(-1, 1)
    for _ in range(60):
        q += rng.gauss(0, 0.01)
        qs = rng.choice([q] * 8 + [math.nan, math.inf])
        dt = rng.choice([None, None, None, 0.0, -ts, math.nan, rng.uniform(0.1, 3) * ts])
        rate = est.update(qs, dt)
        yield f"EST {fmt(qs)} {fmt(0.0 if dt is None else dt)} {fmt(rate)}"


def reference_records(rng: random.Random) -> Iterator[str]:
    kind = rng.choice(list(ReferenceKind))
    start, target, t0 = rng.uniform(-1, 2), rng.uniform(-1, 2), rng.uniform(-5, 50)
    t1 = rng.uniform(0.1, 3)
    t2 = t1 + rng.choice([0.0, rng.uniform(0, 4)])
    ref = make_reference(kind, start, target, t0, t1=t1, t2=t2)
    marks = [t0, t0 + t1, t0 + t2, t0 + t1 + t2]
    times = [m + d for m in marks for d in (-1e-9, 0.0, 1e-9)]
    times += [rng.uniform(t0 - 1, t0 + t1 + t2 + 1) for _ in range(20)]
    for t in times:
        yield "REF " + " ".join(fmt(v) for v in (REF_CODES[kind], start, target, t0, t1, t2, t, *ref(t)))


REFUSED = [  # (field, value): each makes the Python refuse a valid configuration
    ("k1", 0.0), ("k2", -1.0), ("eta", math.nan), ("K", math.inf), ("phi", 0.0), ("alpha1", 0.0), ("beta2", -0.1),
    ("q1", 4), ("p1", 8), ("q2", 9), ("mp", 0.0), ("l", -1.0), ("Ra", math.nan), ("u_max", 0.0), ("e_floor", 0.0),
    ("theta_max", 1.6), ("theta_max", 0.0), ("singularity_margin", 1.0), ("singularity_margin", -0.1),
    ("track_min", 5.0), ("swing_limit", 0.0), ("ts", 0.0), ("cutoff_hz", -1.0), ("trapezoid_t1", 0.0),
    ("trapezoid_t2", 0.1), ("law", 3), ("switching", 2), ("estimate_velocity", 2), ("alpha2", math.nan),
]


def python_refuses(cfg: LoopConfig, name: str, value: float) -> bool:
    """Whether the Python core refuses cfg with one field changed (the same checks the C must make)."""
    c = cfg.controller
    try:
        if name in ("law", "switching", "estimate_velocity"):
            return True  # not an enum member
        if name in {f.name for f in fields(Gains)}:
            c = replace(c, gains=c.gains.replace(**{name: value}))
        elif name in {f.name for f in fields(CraneParams)}:
            c = replace(c, model=c.model.replace(**{name: value}))
        elif name in ("u_max", "theta_max", "singularity_margin", "e_floor"):
            c = replace(c, **{name: value})
        else:
            lc = replace(cfg, **{name: value})
            VelocityEstimator(lc.ts, lc.cutoff_hz)
            make_reference(ReferenceKind.TRAPEZOID, 0.0, 1.0, t1=lc.trapezoid_t1, t2=lc.trapezoid_t2)
            return not (lc.track_min < lc.track_max and lc.swing_limit > 0.0)
        ControllerConfig(gains=c.gains, model=c.model, u_max=c.u_max, theta_max=c.theta_max,
                         singularity_margin=c.singularity_margin, e_floor=c.e_floor)
    except ValueError:
        return True
    return False


def refused_records(rng: random.Random) -> Iterator[str]:
    cfg = LoopConfig(ControllerConfig())
    for name, value in REFUSED:
        assert python_refuses(cfg, name, value), f"{name}={value} is accepted by the Python; fix REFUSED"
        yield f"# refused: {name} = {value}"
        yield cfg_record(cfg, -1, {name: value})  # -1: any nonzero status (see all_records)
    # condition (14): k1 l barely above k2
    yield cfg_record(cfg, -1, {"k1": 5.5, "k2": 5.4})


def all_records(seed: int = 20261216, *, configs: int = 40, states: int = 60, steps: int = 300) -> list[str]:
    rng = random.Random(seed)
    lines = ["# ftsm_law vectors, written by make_law_vectors.py from the Python control core",
             f"TOL {TOL!r}", *(f"CONST {k} {v}" for k, v in CONSTANTS.items())]
    lines.append("STEP 0.0 0.5 0.0 0.0 0.0 0.0 0.0 0.0 0.0 528 nan 0.0 0.0 0.0 0")  # unconfigured and disabled
    lines += refused_records(rng)
    default = LoopConfig(ControllerConfig())
    lines += law_records(rng, default, states)
    for _ in range(configs):
        cfg = random_config(rng)
        lines += law_records(rng, cfg, states)
        lines += step_records(rng, cfg, steps)
        lines += adc_records(rng, cfg, steps)
    lines += millivolt_records(rng)
    for _ in range(20):
        lines += estimator_records(rng)
        lines += reference_records(rng)
    return lines


# The committed file: small enough to review and to run by hand on a firmware machine. The test
# also generates the full set (all_records() defaults) afresh on every run.
COMMITTED = {"seed": 14, "configs": 6, "states": 30, "steps": 120}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path(__file__).with_name("law_vectors.txt")
    out.write_text("\n".join(all_records(**COMMITTED)) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
