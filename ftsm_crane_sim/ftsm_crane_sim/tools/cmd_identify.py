"""`ftsm-crane identify RECORDING --fit NAME ...`: fit plant parameters to a recorded run.

RECORDING is a `crane_recorder` bag or a `ftsm-crane simulate --csv` file. The recorded voltage
is replayed through the simulator's plant (`ftsm_crane_sim.tools.identify`); the parameters not fitted
come from `--sim-params` (default: the shipped crane_sim.yaml), as do the starting values.
`--out` writes a crane_sim parameter file that `crane_sim`, `virtual_mcu` and
`ftsm-crane simulate --sim-params` load.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_sim.core.config import SIM_SCHEMA, plant_from_params
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.identify import FITTABLE, Identification, identify, load_recording, sim_params_tree
from ftsm_crane_sim.tools.setup_run import default_sim_params, parse_assignment

__all__ = ["register", "run", "report_lines"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "identify", help="fit plant parameters to a recorded run (replay its voltage, least squares on x, theta)",
        description="Replay the recorded voltage through the plant model and fit the named parameters to the "
                    "recorded x and theta. Fittable: " + ", ".join(FITTABLE) + ".",
    )
    p.add_argument("recording", type=Path, help="crane_recorder bag (directory or .mcap) or simulate --csv file")
    p.add_argument("--fit", action="append", default=[], metavar="NAME", required=True,
                   help="parameter to fit, repeatable (e.g. --fit l --fit mp --fit friction_fc)")
    p.add_argument("--sim-params", type=Path,
                   help="simulator parameter file with the known values and starting guesses (default: shipped)")
    p.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                   help="starting value of a fitted parameter (default: its value in --sim-params)")
    p.add_argument("--namespace", help="crane namespace in a bag that holds several")
    p.add_argument("--start-time", type=float, metavar="S", help="ignore samples before S seconds (bags: e.g. "
                   "the wait before the move)")
    p.add_argument("--json", type=Path, help='write {"NAME": {"value": ..., "stderr": ...}, ..., "_fit": {...}}')
    p.add_argument("--out", type=Path, help="write a crane_sim parameter file with the fitted values")
    p.set_defaults(func=run)


def report_lines(ident: Identification) -> list[str]:
    lines = [f"{'parameter':16s} {'estimate':>12s} {'std error':>11s} {'95 % interval':>25s}  start"]
    for e in ident.estimates:
        if e.identifiable and math.isfinite(e.stderr):
            lo, hi = e.interval
            se, ci = f"{e.stderr:11.3g}", f"[{lo:.5g}, {hi:.5g}]"
        else:
            se, ci = f"{'—':>11s}", "not identifiable"
        lines.append(f"{e.name:16s} {e.value:12.6g} {se} {ci:>25s}  {e.start:.6g} {e.unit}")
    lines.append(f"fit residual (rms): x {ident.rms_x:.3g} m, theta {ident.rms_theta:.3g} rad "
                 f"(before: {ident.rms_x_start:.3g} m, {ident.rms_theta_start:.3g} rad); {ident.samples} samples, "
                 f"{ident.evaluations} replays, condition number {ident.condition:.3g}")
    for name in ("x_offset", "theta_offset"):
        try:
            e = ident[name]
        except KeyError:
            continue
        key = "cart" if name == "x_offset" else "swing"
        lines.append(f"note: {name} is a reading error, not a plant parameter: correct the calibration "
                     f"(sensors.{key}_offset += sensors.{key}_gain x {e.value:.4g})")
    return lines + [f"warning: {w}" for w in ident.warnings]


def run(args: argparse.Namespace) -> int:
    base = SIM_SCHEMA.read_file(args.sim_params) if args.sim_params else default_sim_params()
    crane, options = plant_from_params(base)
    start: dict[str, float] = {}
    for item in args.start:
        name, value = parse_assignment(item)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise SimError(f"--start {item}: the value must be a number")
        start[name] = float(value)
    rec = load_recording(args.recording, namespace=args.namespace)
    if args.start_time is not None:
        keep = (rec.t >= args.start_time) & rec.seen
        from ftsm_crane_sim.tools.identify import recording_from_columns

        rec = recording_from_columns({k: getattr(rec, k)[keep] for k in ("t", "x", "theta", "x_dot", "theta_dot", "u")},
                                     source=rec.source)
    ident = identify(rec, args.fit, crane=crane, options=options, start=start)
    for line in report_lines(ident):
        print(line)
    if args.json:
        args.json.write_text(json.dumps(ident.as_dict(), indent=2) + "\n")
    if args.out:
        tree = sim_params_tree(base, ident)
        header = (f"# Identified by `ftsm-crane identify {args.recording} "
                  + " ".join(f"--fit {n}" for n in args.fit) + "`\n# "
                  + "; ".join(f"{e.name} = {e.value:.6g} +- {e.stderr:.3g}" if e.identifiable
                              else f"{e.name} = {e.value:.6g} (not identifiable)" for e in ident.estimates) + "\n")
        args.out.write_text(header + yaml.safe_dump(tree, sort_keys=False))
    return 0
