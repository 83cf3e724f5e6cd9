"""`ftsm-crane reproduce`: the paper's simulation figures (Fig. 3-7) and a table against its numbers."""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ftsm_crane_control.core.config import CONTROLLER_SCHEMA
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.paper import ABOUT, PAPER, relative, verdict
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.simulator import Scenario, SimResult, simulate
from ftsm_crane_sim.tools.plotting import plot_runs
from ftsm_crane_sim.tools.setup_run import controller_file

__all__ = ["register", "run", "reproduce", "law_order_sentence", "rope_sentence", "deadband_sentence",
           "stall_sentence", "payload_verdict"]


def _metrics(r: SimResult) -> Metrics:
    sc = r.scenario
    return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=sc.target, start=sc.x0)


LAWS = ("ftsm", "tsm", "smc")


def _law(name: str) -> Scenario:
    return Scenario(controller=CONTROLLER_SCHEMA.build(CONTROLLER_SCHEMA.read_file(controller_file(name)))[0])


def _fmt(v: float, unit: str = "") -> str:
    return "not settled" if math.isnan(v) else f"{v:.3g}{unit}"


def reproduce(out: Path) -> str:
    """Run every case, write the PNGs into `out`, return the markdown report."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    base = _law("ftsm")
    nominal = simulate(base)
    plot_runs([("FTSM", nominal.columns())], out / "fig3_step_response.png",
              signals=("x", "x_dot", "theta", "theta_dot"), title="Fig. 3: 1.5 m step, Table 1 gains")
    plot_runs([("FTSM", nominal.columns())], out / "fig4_sliding_and_voltage.png",
              signals=("s1", "s2", "S", "u"), title="Fig. 4: sliding functions and control input")
    ropes = {ln: simulate(replace(base, plant_crane=base.plant_crane.replace(l=ln))) for ln in (0.8, 1.0, 1.2)}
    masses = {mp: simulate(replace(base, plant_crane=base.plant_crane.replace(mp=mp))) for mp in (1.2, 2.24, 3.0)}
    plot_runs([(f"l = {k} m", v.columns()) for k, v in ropes.items()], out / "fig5a_rope_length.png",
              signals=("x", "theta"), title="Fig. 5(a): plant rope length, controller model l = 1 m")
    plot_runs([(f"mp = {k} kg", v.columns()) for k, v in masses.items()], out / "fig5b_payload_mass.png",
              signals=("x", "theta"), title="Fig. 5(b): plant payload mass, controller model mp = 2.24 kg")
    deadbands = {d: simulate(replace(base, plant=base.plant.replace(deadband=d))) for d in (0.5, 1.0, 1.5)}
    plot_runs([(f"Δ = {k} V", v.columns()) for k, v in deadbands.items()], out / "fig6_deadband.png",
              signals=("x", "theta", "u"), title="Fig. 6: input deadband (eq. 36)")
    plot_runs([(f"Δ = {k} V", v.columns()) for k, v in deadbands.items()], out / "fig6_deadband_zoom.png",
              signals=("theta",), title="Fig. 6 zoom: residual swing", xlim=(5.0, 10.0), reference=False)
    laws = {name: simulate(_law(name)) for name in LAWS}
    plot_runs([(k.upper(), v.columns()) for k, v in laws.items()], out / "fig7_ftsm_tsm_smc.png",
              signals=("x", "theta", "u"), title="Fig. 7: FTSM vs TSM vs SMC (Tables 1 and 2)")
    trap = simulate(replace(base, reference=ReferenceKind.TRAPEZOID))
    plot_runs([("FTSM", trap.columns())], out / "trapezoid.png", signals=("x", "x_dot", "theta", "u"),
              title="Table 3 trapezoidal reference (simulated)")
    elapsed = time.perf_counter() - started

    m = _metrics(nominal)
    mr = {ln: _metrics(v) for ln, v in ropes.items()}
    mm = {mp: _metrics(v) for mp, v in masses.items()}
    md = {d: (_metrics(v), float(np.max(np.abs(v.theta[v.t >= 6.0]))), v.x[-1] - 1.5) for d, v in deadbands.items()}
    ml = {k: _metrics(v) for k, v in laws.items()}
    late = nominal.t >= 8.0
    s_late = max(float(np.max(np.abs(s[late]))) for s in (nominal.s1, nominal.s2, nominal.S))
    gone = float(nominal.t[np.nonzero(np.abs(nominal.theta) > 0.01)[0][-1]])
    trap_swing = float(np.max(np.abs(trap.theta)))
    rows: list[tuple[str, str, str, str]] = [
        _row("step.settling_time", m.settling_time),
        _row("step.peak_speed", m.peak_speed),
        _row("step.peak_swing", m.peak_swing),
        _row("step.swing_gone", gone),
        _row("step.peak_voltage", m.peak_voltage),
        ("Fig. 4: s1, s2, S converge to 0", "yes", f"max |s| after 8 s = {s_late:.2g}",
         "agrees" if s_late < 0.01 else "differs: |s| stays above 0.01"),
        ("Fig. 5a: rope ±20 %, little change in the cart", "cart about 3.5 s",
         ", ".join(f"l = {k:g} m: {_fmt(v.settling_time, ' s')}" for k, v in mr.items()),
         _spread_verdict([v.settling_time for v in mr.values()])),
        _row("rope_0.8.peak_swing", mr[0.8].peak_swing),
        ("Fig. 5b: payload down to 1.2 kg, hardly any change", "slightly more swing",
         ", ".join(f"mp = {k:g} kg: {_fmt(v.peak_swing, ' rad')}, {_fmt(v.settling_time, ' s')}"
                   for k, v in mm.items()),
         payload_verdict(mm[1.2].peak_swing, mm[2.24].peak_swing)),
        ("Fig. 6: deadband, same transient", "yes",
         ", ".join(f"Δ = {k:g} V: peak swing {_fmt(v[0].peak_swing, ' rad')}" for k, v in md.items()),
         _spread_verdict([v[0].peak_swing for v in md.values()])),
        ("Fig. 6: residual swing (max |θ| after 6 s)",
         PAPER["deadband.residual_swing"].text + ", smaller for smaller Δ",
         ", ".join(f"Δ = {k:g} V: {v[1]:.2g} rad" for k, v in md.items()),
         "; ".join(f"{k:g} V {verdict(PAPER['deadband.residual_swing'], v[1])}" for k, v in md.items())),
        ("Fig. 6: cart error left by the deadband (not reported)", "-",
         ", ".join(f"Δ = {k:g} V: {v[2] * 1000:.0f} mm" for k, v in md.items()), "-"),
        ("Fig. 7: cart settling FTSM / TSM / SMC", " / ".join(PAPER[f"{k}.settling_time"].text for k in LAWS),
         " / ".join(_fmt(ml[k].settling_time, " s") for k in LAWS),
         "; ".join(f"{k.upper()} {verdict(PAPER[f'{k}.settling_time'], ml[k].settling_time)}" for k in LAWS)),
        ("Fig. 7: peak swing FTSM / TSM / SMC", "-", " / ".join(_fmt(ml[k].peak_swing, " rad") for k in LAWS), "-"),
        ("Table 3 trapezoid (experiment in the paper): swing", PAPER["trapezoid.peak_swing"].text,
         f"{math.degrees(trap_swing):.2g}°", verdict(PAPER["trapezoid.peak_swing"], trap_swing)),
        ("Table 3 trapezoid: voltage range", PAPER["trapezoid.voltage"].text + " (experiment)",
         f"{trap.u.min():.2g} to {trap.u.max():.2g} V",
         verdict(PAPER["trapezoid.voltage"], float(trap.u.max()), low=float(trap.u.min()))),
    ]
    findings = [
        law_order_sentence({k: ml[k].settling_time for k in LAWS}),
        rope_sentence({k: v.peak_swing for k, v in mr.items()}),
        deadband_sentence({k: v[1] for k, v in md.items()}),
        stall_sentence({k: v[2] for k, v in md.items()}),
    ]
    differing = [r[0] for r in rows if "differs" in r[3]]
    lines = [
        "# Reproduction of the paper's simulations",
        "",
        "Generated by `ftsm-crane reproduce --out docs/reproduction` "
        f"({elapsed:.1f} s of simulation on the machine that made it). Plant = the controller's model "
        "(Table 1 and the motor constants of the paper notes) unless a row says otherwise; ideal sensors, "
        "1 ms control period, RK4 with zero-order hold. Settling time is the last exit from the 2 % band "
        "of the move. The verdicts compare with the bands of `ftsm_crane_control.core.paper` (the tests' bands, "
        f"or ±{ABOUT:.0%} for \"about\").",
        "",
        "| figure, quantity | paper | this project | verdict |",
        "|---|---|---|---|",
        *["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows],
        "",
        ("Rows that differ from the paper: " + "; ".join(differing) + "." if differing
         else "Every row agrees with the paper within its band."),
        "",
        *[f"- {f}" for f in findings],
        "",
        *[f"![{p.stem}]({p.name})" for p in sorted(out.glob("*.png"))],
        "",
    ]
    return "\n".join(lines)


def _row(key: str, measured: float) -> tuple[str, str, str, str]:
    fig = PAPER[key]
    return (f"{fig.source}: {fig.quantity}", fig.text, _fmt(measured, f" {fig.unit}"), verdict(fig, measured))


def _spread_verdict(values: list[float]) -> str:
    """"Little change" judged by the spread of the values against their mean (ABOUT or less agrees)."""
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < len(values):
        return "differs: a run did not settle"
    mean = sum(finite) / len(finite)
    spread = (max(finite) - min(finite)) / mean
    return f"{'agrees' if spread <= ABOUT else 'differs'}: spread {spread:.0%} of the mean"


def law_order_sentence(settling: dict[str, float]) -> str:
    """The paper's order of the cart settling times, FTSM < TSM < SMC, against ours."""
    paper = " < ".join(k.upper() for k in sorted(LAWS, key=lambda k: PAPER[f"{k}.settling_time"].value))
    ours = " < ".join(k.upper() for k in sorted(LAWS, key=lambda k: settling[k]))
    values = ", ".join(f"{k.upper()} {settling[k]:.3g} s" for k in LAWS)
    paper_values = ", ".join(f"{k.upper()} {PAPER[f'{k}.settling_time'].value:g} s" for k in LAWS)
    if ours == paper:
        return f"Settling order {ours} as in the paper ({values} against {paper_values})."
    first = "FTSM is first in both" if ours.startswith("FTSM") else "FTSM is not first here"
    return (f"Settling order: the paper has {paper} ({paper_values}), this project {ours} ({values}) with "
            f"the paper's Table 2 gains; {first}.")


def payload_verdict(light: float, nominal: float) -> str:
    """Fig. 5b: a lighter payload (1.2 kg) swings slightly more than the nominal 2.24 kg."""
    rel = relative(light, nominal)
    return (f"agrees: {rel} swing at 1.2 kg" if light > nominal
            else f"differs: {rel} swing at 1.2 kg, the paper shows slightly more")


def rope_sentence(swing: dict[float, float]) -> str:
    """Fig. 5a: the shortest rope should swing the most, up to the paper's 0.5 rad."""
    fig = PAPER["rope_0.8.peak_swing"]
    largest = max(swing, key=lambda k: swing[k])
    order = ("the largest of the three lengths, as in the paper" if largest == 0.8
             else f"not the largest: l = {largest:g} m swings {swing[largest]:.3g} rad")
    return (f"l = 0.8 m swings {swing[0.8]:.3g} rad against the paper's {fig.text}: "
            f"{relative(swing[0.8], fig.value)} ({'within' if fig.agrees(swing[0.8]) else 'outside'} the band "
            f"{fig.lo:g}-{fig.hi:g} rad); it is {order}.")


def deadband_sentence(residual: dict[float, float]) -> str:
    """Fig. 6: residual swing about 0.005 rad, smaller for a smaller deadband."""
    fig = PAPER["deadband.residual_swing"]
    ds = sorted(residual)
    size = ("within" if all(fig.agrees(residual[d]) for d in ds) else "not all within")
    pairs = list(zip(ds, ds[1:], strict=False))
    broken = [(a, b) for a, b in pairs if not residual[a] < residual[b]]
    if not broken:
        order = "and it grows with Δ, as the paper says"
    else:
        order = "but it does not always grow with Δ: " + ", ".join(
            f"Δ = {b:g} V swings {relative(residual[b], residual[a])} than Δ = {a:g} V "
            f"({residual[b]:.2g} against {residual[a]:.2g} rad)" for a, b in broken)
    values = ", ".join(f"{residual[d]:.2g}" for d in ds)
    return (f"Residual swing with Δ = {' / '.join(f'{d:g}' for d in ds)} V: {values} rad, {size} the band "
            f"{fig.lo:g}-{fig.hi:g} rad around the paper's {fig.text}, {order}.")


def stall_sentence(error: dict[float, float]) -> str:
    """The cart error a deadband leaves (the paper does not report it)."""
    parts = ", ".join(f"{abs(e) * 1000:.0f} mm {'short of' if e < 0 else 'beyond'} the target at Δ = {d:g} V"
                      for d, e in sorted(error.items()))
    return f"A deadband leaves the cart off target ({parts}), which the paper does not discuss."


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="regenerate the paper's simulation figures and the comparison table")
    p.add_argument("--out", type=Path, required=True, help="output folder (e.g. docs/reproduction)")
    p.add_argument("--experiments", action="store_true",
                   help="the paper's experiments on the lab crane over the hardware path instead "
                        "(ftsm_crane_sim.tools.experiments; e.g. --out docs/experiments)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.experiments:
        from ftsm_crane_sim.tools.experiments import reproduce_experiments

        print(reproduce_experiments(args.out))
        return 0
    report = reproduce(args.out)
    (args.out / "README.md").write_text(report)
    print(report)
    return 0
