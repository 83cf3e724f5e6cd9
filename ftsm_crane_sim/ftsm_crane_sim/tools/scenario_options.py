"""The command-line options of a simulation scenario, shared by `simulate` and `tune`: files, laws,
targets and overrides, turned into a Scenario by `setup_run.build_scenario`."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ftsm_crane_control.core.config import CONTROLLER_SCHEMA
from ftsm_crane_control.core.law import Law
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA
from ftsm_crane_sim.core.simulator import VelocitySource
from ftsm_crane_sim.tools.setup_run import build_scenario, controller_file, parse_assignment

__all__ = ["add_scenario_arguments", "scenario_from_args"]


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds a simulation scenario."""
    p.add_argument("--controller", choices=[law.value for law in Law], default="ftsm",
                   help="control law; loads the shipped parameter file of that law (default ftsm)")
    p.add_argument("--params", type=Path, help="controller parameter file (ROS 2 YAML), instead of --controller")
    p.add_argument("--sim-params", type=Path, help="simulator parameter file (default: the shipped crane_sim.yaml)")
    p.add_argument("--reference", choices=[k.value for k in ReferenceKind],
                   help="reference profile (default: the controller file's `reference`, step)")
    p.add_argument("--target", type=_finite_float,
                   help="cart target [m] (default: the controller file's initial_target, or 1.5 when it is .nan)")
    p.add_argument("--start", type=_finite_float, help="initial cart position [m] (default: the sim file's initial.x)")
    p.add_argument("--theta0", type=_finite_float, help="initial swing [rad] (default: the sim file's initial.theta)")
    p.add_argument("--duration", type=_finite_float, default=10.0, help="[s] (default 10)")
    p.add_argument("--dt", type=_finite_float, help="control period [s] (default: the sim file's control_period)")
    p.add_argument("--substeps", type=int, help="RK4 steps per control period (default: the sim file's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a gain, limit, crane constant (controller and plant), model.NAME "
                        "(controller only), plant option or sensors.NAME; repeatable")
    p.add_argument("--plant", dest="plant_overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="plant-only crane constant or option, e.g. --plant l=0.8; repeatable")
    p.add_argument("--deadband", type=_finite_float, help="input deadband Delta [V] (eq. 36)")
    p.add_argument("--friction", action=argparse.BooleanOptionalAction, default=None,
                   help="LuGre cart friction in the plant (default: as in the sim parameter file, off)")
    p.add_argument("--sensors", action=argparse.BooleanOptionalAction, default=None,
                   help="potentiometer + ADC model (default: as in the sim parameter file, off)")
    p.add_argument("--velocity", choices=[v.value for v in VelocitySource],
                   help="velocities for the controller: plant's (measured) or finite-difference estimate "
                        "(default: the controller file's velocity_source)")
    p.add_argument("--seed", type=int, help="sensor noise seed (default: the sim file's seed)")


def scenario_from_args(args: argparse.Namespace, *, sim_params: Mapping[str, Any] | None = None) -> Any:
    """The Scenario of the common options: both files read with the nodes' schemas, then --set,
    --plant and the explicit options on top (an option left out keeps the file's value);
    `sim_params` (flat crane_sim parameters, checked by the same schema) replaces --sim-params."""
    ctrl_file = args.params if args.params is not None else controller_file(args.controller)
    ctrl = CONTROLLER_SCHEMA.read_file(ctrl_file)
    sim_file: Path | str = "the identified plant"
    if sim_params is not None:
        sim = SIM_SCHEMA.check(sim_params, source=str(sim_file))
    else:
        sim_file = args.sim_params if args.sim_params is not None else config_path("ftsm_crane_sim", "crane_sim.yaml")
        sim = SIM_SCHEMA.read_file(sim_file)
    plant_over: list[tuple[str, Any]] = [parse_assignment(a) for a in args.plant_overrides]
    if args.deadband is not None:
        plant_over.append(("deadband", args.deadband))
    if args.friction is not None:
        plant_over.append(("friction", args.friction))
    overrides: list[tuple[str, Any]] = [parse_assignment(a) for a in args.overrides]
    if args.sensors is not None:
        overrides.append(("sensors.enabled", args.sensors))
    given = {"reference": args.reference, "target": args.target, "x0": args.start, "theta0": args.theta0,
             "dt": args.dt, "substeps": args.substeps, "seed": args.seed, "velocity": args.velocity}
    explicit: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    if "reference" in explicit:
        explicit["reference"] = ReferenceKind(explicit["reference"])
    if "velocity" in explicit:
        explicit["velocity"] = VelocitySource(explicit["velocity"])
    return build_scenario(
        controller_params=ctrl, sim_params=sim, overrides=overrides, plant_overrides=plant_over,
        controller_source=str(ctrl_file), sim_source=str(sim_file), duration=args.duration, **explicit,
    )
