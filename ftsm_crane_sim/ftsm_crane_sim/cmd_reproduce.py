"""`ftsm-crane reproduce`: the paper's simulation figures (Fig. 3-7) and a table against its numbers."""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ftsm_crane_control.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.metrics import Metrics, compute_metrics
from ftsm_crane_control.reference import ReferenceKind
from ftsm_crane_sim.plotting import plot_runs
from ftsm_crane_sim.setup_run import controller_file
from ftsm_crane_sim.simulator import Scenario, SimResult, simulate

__all__ = ["register", "run", "reproduce"]


def _metrics(r: SimResult) -> Metrics:
    sc = r.scenario
    return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=sc.target, start=sc.x0)


def _law(name: str) -> Scenario:
    return Scenario(controller=controller_config_from_params(load_ros_params(controller_file(name))))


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
    ropes = {f"l = {ln} m": simulate(replace(base, plant_crane=base.plant_crane.replace(l=ln)))
             for ln in (0.8, 1.0, 1.2)}
    masses = {f"mp = {m} kg": simulate(replace(base, plant_crane=base.plant_crane.replace(mp=m)))
              for m in (1.2, 2.24, 3.0)}
    plot_runs([(k, v.columns()) for k, v in ropes.items()], out / "fig5a_rope_length.png",
              signals=("x", "theta"), title="Fig. 5(a): plant rope length, controller model l = 1 m")
    plot_runs([(k, v.columns()) for k, v in masses.items()], out / "fig5b_payload_mass.png",
              signals=("x", "theta"), title="Fig. 5(b): plant payload mass, controller model mp = 2.24 kg")
    deadbands = {f"Δ = {d} V": simulate(replace(base, plant=base.plant.replace(deadband=d))) for d in (0.5, 1.0, 1.5)}
    plot_runs([(k, v.columns()) for k, v in deadbands.items()], out / "fig6_deadband.png",
              signals=("x", "theta", "u"), title="Fig. 6: input deadband (eq. 36)")
    plot_runs([(k, v.columns()) for k, v in deadbands.items()], out / "fig6_deadband_zoom.png",
              signals=("theta",), title="Fig. 6 zoom: residual swing", xlim=(5.0, 10.0), reference=False)
    laws = {name.upper(): simulate(_law(name)) for name in ("ftsm", "tsm", "smc")}
    plot_runs([(k, v.columns()) for k, v in laws.items()], out / "fig7_ftsm_tsm_smc.png",
              signals=("x", "theta", "u"), title="Fig. 7: FTSM vs TSM vs SMC (Tables 1 and 2)")
    trap = simulate(replace(base, reference=ReferenceKind.TRAPEZOID))
    plot_runs([("FTSM", trap.columns())], out / "trapezoid.png", signals=("x", "x_dot", "theta", "u"),
              title="Table 3 trapezoidal reference (simulated)")
    elapsed = time.perf_counter() - started

    m = _metrics(nominal)
    mr = {k: _metrics(v) for k, v in ropes.items()}
    mm = {k: _metrics(v) for k, v in masses.items()}
    md = {k: (_metrics(v), float(np.max(np.abs(v.theta[v.t >= 6.0]))), v.x[-1] - 1.5) for k, v in deadbands.items()}
    ml = {k: _metrics(v) for k, v in laws.items()}
    late = nominal.t >= 8.0
    s_late = max(float(np.max(np.abs(s[late]))) for s in (nominal.s1, nominal.s2, nominal.S))
    rows: list[tuple[str, str, str]] = [
        ("Fig. 3: cart reaches 1.5 m (2 % settling)", "about 3.5 s", _fmt(m.settling_time, " s")),
        ("Fig. 3: peak cart speed", "about 1 m/s", _fmt(m.peak_speed, " m/s")),
        ("Fig. 3: peak swing", "about 0.3 rad", _fmt(m.peak_swing, " rad")),
        ("Fig. 3: swing gone by", "about 3 s",
         _fmt(float(nominal.t[np.nonzero(np.abs(nominal.theta) > 0.01)[0][-1]]), " s (last |θ| > 0.01 rad)")),
        ("Fig. 4: peak voltage, smooth", "about 8 V", _fmt(m.peak_voltage, " V")),
        ("Fig. 4: s1, s2, S converge to 0", "yes", f"max |s| after 8 s = {s_late:.2g}"),
        ("Fig. 5a: rope ±20 %, little change", "cart 3.5 s except l = 0.8 m",
         ", ".join(f"{k}: {_fmt(v.settling_time, ' s')}" for k, v in mr.items())),
        ("Fig. 5a: largest swing at l = 0.8 m", "up to 0.5 rad",
         ", ".join(f"{k}: {_fmt(v.peak_swing, ' rad')}" for k, v in mr.items())),
        ("Fig. 5b: payload down to 1.2 kg, hardly any change", "slightly more swing",
         ", ".join(f"{k}: {_fmt(v.peak_swing, ' rad')}, {_fmt(v.settling_time, ' s')}" for k, v in mm.items())),
        ("Fig. 6: deadband, same transient", "yes",
         ", ".join(f"{k}: peak swing {_fmt(v[0].peak_swing, ' rad')}" for k, v in md.items())),
        ("Fig. 6: residual swing (max |θ| after 6 s)", "about 0.005 rad, smaller for smaller Δ",
         ", ".join(f"{k}: {v[1]:.2g} rad" for k, v in md.items())),
        ("Fig. 6: cart error left by the deadband (not reported)", "-",
         ", ".join(f"{k}: {v[2] * 1000:.0f} mm" for k, v in md.items())),
        ("Fig. 7: cart settling FTSM / TSM / SMC", "3.5 / 4.5 / 5 s",
         " / ".join(_fmt(v.settling_time, " s") for v in ml.values())),
        ("Fig. 7: peak swing FTSM / TSM / SMC", "-", " / ".join(_fmt(v.peak_swing, " rad") for v in ml.values())),
        ("Table 3 trapezoid (experiment in the paper): swing", "below 3°",
         f"{math.degrees(float(np.max(np.abs(trap.theta)))):.2g}°"),
        ("Table 3 trapezoid: voltage range", "-2 to 4 V (experiment)", f"{trap.u.min():.2g} to {trap.u.max():.2g} V"),
    ]
    lines = [
        "# Reproduction of the paper's simulations",
        "",
        "Generated by `ftsm-crane reproduce --out docs/reproduction` "
        f"({elapsed:.1f} s of simulation on the machine that made it). Plant = the controller's model "
        "(Table 1 and the motor constants of the paper notes) unless a row says otherwise; ideal sensors, "
        "1 ms control period, RK4 with zero-order hold. Settling time is the last exit from the 2 % band "
        "of the move.",
        "",
        "| figure, quantity | paper | this project |",
        "|---|---|---|",
        *["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows],
        "",
        "Where we differ: with the paper's Table 2 gains our SMC settles before our TSM, while the paper "
        "reports TSM (4.5 s) before SMC (5 s); FTSM is first in both. A deadband stalls the cart "
        "centimetres short of the target (the law's output near the target is below Δ), which the paper "
        "does not discuss; the residual swing it reports is reproduced.",
        "",
        *[f"![{p.stem}]({p.name})" for p in sorted(out.glob("*.png"))],
        "",
    ]
    return "\n".join(lines)


def register(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="regenerate the paper's simulation figures and the comparison table")
    p.add_argument("--out", type=Path, required=True, help="output folder (e.g. docs/reproduction)")
    p.add_argument("--experiments", action="store_true",
                   help="the paper's experiments on the lab crane over the hardware path instead "
                        "(ftsm_crane_sim.experiments; e.g. --out docs/experiments)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.experiments:
        from ftsm_crane_sim.experiments import reproduce_experiments

        print(reproduce_experiments(args.out))
        return 0
    report = reproduce(args.out)
    (args.out / "README.md").write_text(report)
    print(report)
    return 0
