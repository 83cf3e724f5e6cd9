"""`ftsm-crane analyze BAG`: the metrics of a recorded run, as `ftsm-crane simulate` prints them.

The signals are rebuilt from joint_states, controller_state and voltage_cmd (see
`ftsm_crane_sim.core.trace`; u is the command that answered each sample). By default the metrics cover
the last move in the bag (from where the reference leaves a hold); `--whole` takes every sample.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ftsm_crane_control.core.interface import CART_JOINT, SWING_JOINT
from ftsm_crane_sim.tools.bag_reader import read_trace
from ftsm_crane_sim.tools.plotting import plot_runs

__all__ = ["register", "run", "print_metrics"]


def register(sub: Any) -> None:
    p = sub.add_parser("analyze", help="metrics (and a plot) of a recorded bag",
                       description="Read a rosbag2 bag (MCAP or sqlite3) of a crane run and print its metrics.")
    p.add_argument("bag", type=Path, help="bag directory (or its .mcap/.db3 file)")
    p.add_argument("--namespace", help="crane namespace in the bag, e.g. /crane1 (needed if it holds several)")
    p.add_argument("--cart-joint", default=CART_JOINT, help=f"cart joint name (default {CART_JOINT})")
    p.add_argument("--swing-joint", default=SWING_JOINT, help=f"swing joint name (default {SWING_JOINT})")
    p.add_argument("--whole", action="store_true", help="analyse every sample, not only the last move")
    p.add_argument("--plot", type=Path, help="write x, theta, u, S against t as PNG")
    p.add_argument("--metrics-json", type=Path, help="write the metrics as JSON")
    p.add_argument("--csv", type=Path, help="write t,x,theta,x_dot,theta_dot,u,x_ref,s1,s2,S (SI units)")
    p.set_defaults(func=run)


def print_metrics(metrics: dict[str, float | None], file: Any = None) -> None:
    """The metric lines exactly as `ftsm-crane simulate` prints them."""
    for key, value in metrics.items():
        print(f"  {key:15s} {'not settled' if value is None else f'{value:.6g}'}", file=file or sys.stdout)


def run(args: argparse.Namespace) -> int:
    full = read_trace(args.bag, namespace=args.namespace, cart_joint=args.cart_joint, swing_joint=args.swing_joint)
    trace = full if args.whole else full.move()
    m = trace.metrics().as_dict()
    t = trace.t
    print(f"{args.bag}: {len(full)} samples, analysed {len(trace)} from t = {t[0]:.6g} s to {t[-1]:.6g} s, "
          f"{trace.x[0]:g} -> {trace.x_ref[-1]:g} m")
    print_metrics(m)
    if trace.late_commands:
        print(f"  note: {trace.late_commands} of {len(trace)} samples: voltage_cmd reached the recorder after the "
              f"next sample (in real time: commands later than one period)", file=sys.stderr)
    if full.unmatched:
        print(f"  warning: {full.unmatched} samples without a controller_state of the same stamp "
              f"(reference held from the previous one)", file=sys.stderr)
    if args.metrics_json:
        args.metrics_json.write_text(json.dumps(m, indent=2) + "\n")
    if args.csv:
        trace.to_csv(args.csv)
    if args.plot:
        cols = trace.columns()
        cols["t"] = t - t[0]
        plot_runs([(args.bag.name, cols)], args.plot, title=f"{args.bag}: move to {trace.x_ref[-1]:g} m")
    return 0
