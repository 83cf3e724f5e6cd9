"""`ftsm-crane simulate`: one closed-loop run in-process, with CSV, metrics JSON and a plot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_sim.core.simulator import simulate
from ftsm_crane_sim.tools.plotting import plot_runs
from ftsm_crane_sim.tools.scenario_options import add_scenario_arguments, scenario_from_args

__all__ = ["register", "run"]


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="run one closed-loop simulation in-process",
                       description="Run one closed-loop simulation and print its metrics.")
    add_scenario_arguments(p)
    p.add_argument("--csv", type=Path, help="write t,x,theta,x_dot,theta_dot,u,x_ref,s1,s2,S (SI units)")
    p.add_argument("--metrics-json", type=Path, help="write the metrics as JSON")
    p.add_argument("--plot", type=Path, help="write x, theta, u, S against t as PNG")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    res = simulate(sc)
    m = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=sc.target, start=sc.x0)
    metrics = m.as_dict()
    law = sc.controller.gains.law.value
    print(f"{law} {sc.reference.value} {sc.x0:g} -> {sc.target:g} m over {sc.duration:g} s")
    for key, value in metrics.items():
        print(f"  {key:15s} {'not settled' if value is None else f'{value:.6g}'}")
    if res.guards:
        print("  guards fired: " + ", ".join(f"{k} x{v}" for k, v in sorted(res.guards.items())), file=sys.stderr)
    if args.csv:
        res.to_csv(args.csv)
    if args.metrics_json:
        args.metrics_json.write_text(json.dumps(metrics, indent=2) + "\n")
    if args.plot:
        plot_runs([(law, res.columns())], args.plot, title=f"{law}: {sc.reference.value} to {sc.target:g} m")
    return 0
