"""Turn parameter files and command-line overrides into a simulation Scenario.

Both files are read with the nodes' schemas (ftsm_controller, crane_sim): unknown names are
refused with the nearest valid one, types and ranges as the nodes refuse them, and every value
is used: the controller file's velocity_source, velocity_cutoff_hz, reference, trapezoid times
and initial_target, the sim file's dt, substeps, initial.x, initial.theta and seed are the
scenario's defaults, which command-line options override.

Override names (`--set NAME=VALUE`):
  controller parameters (`k1`, `law`, `u_max`, `velocity_cutoff_hz`, ...)  -> the controller
  crane constants (`l`, `mp`, ...)                   -> both the controller's model and the plant
  `model.<constant>`                                 -> the controller's model only
  plant options (`deadband`, `friction_fc`, ...)     -> the plant (`plant.<option>`)
  other crane_sim parameters (`crane.l`, `sensors.<name>`, `initial.x`, ...) -> the simulator
`--plant NAME=VALUE` takes crane constants and plant options for the plant only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from ftsm_crane_control.core.config import CONTROLLER_SCHEMA, MODEL_PREFIX
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.core.schema import nearest
from ftsm_crane_sim.core.config import CRANE_PREFIX, PLANT_OPTION_NAMES, PLANT_PREFIX, SENSOR_NAMES, SIM_SCHEMA
from ftsm_crane_sim.core.simulator import Scenario
from ftsm_crane_sim.errors import SimError

__all__ = ["parse_assignment", "controller_file", "build_scenario", "scenario_defaults", "default_sim_params",
           "SENSOR_NAMES"]

CRANE_NAMES = tuple(f.name for f in fields(CraneParams))


def parse_assignment(text: str) -> tuple[str, str]:
    """`NAME=VALUE` split; the value stays text, read later with the type of the parameter."""
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name or not raw.strip():
        raise SimError(f"expected NAME=VALUE, got {text!r}")
    return name, raw.strip()


def controller_file(controller: str) -> Path:
    return config_path("ftsm_crane_control", f"{controller}.yaml")


def _typed(schema_names: Any, name: str, value: Any) -> Any:
    """Text from the command line read with the parameter's type; other values as given."""
    spec = schema_names.spec(name)
    return spec.parse_text(value) if isinstance(value, str) and not isinstance(spec.default, str) else value


def _apply(ctrl: dict[str, Any], sim: dict[str, Any], name: str, value: Any, *, plant_only: bool) -> None:
    if name in CRANE_NAMES:
        sim[CRANE_PREFIX + name] = _typed(SIM_SCHEMA, CRANE_PREFIX + name, value)
        if not plant_only:
            ctrl[MODEL_PREFIX + name] = _typed(CONTROLLER_SCHEMA, MODEL_PREFIX + name, value)
    elif name in PLANT_OPTION_NAMES:
        sim[PLANT_PREFIX + name] = _typed(SIM_SCHEMA, PLANT_PREFIX + name, value)
    elif plant_only:
        best = nearest(name, CRANE_NAMES + PLANT_OPTION_NAMES)
        raise SimError(f"--plant takes crane constants {list(CRANE_NAMES)} or plant options, not {name!r}"
                       + (f": did you mean {best!r}?" if best else ""))
    elif name in CONTROLLER_SCHEMA.names:
        ctrl[name] = _typed(CONTROLLER_SCHEMA, name, value)
    elif name in SIM_SCHEMA.names:
        sim[name] = _typed(SIM_SCHEMA, name, value)
    else:
        known = CONTROLLER_SCHEMA.names + SIM_SCHEMA.names + CRANE_NAMES + PLANT_OPTION_NAMES
        best = nearest(name, known)
        raise SimError(f"unknown parameter {name!r} for --set: "
                       + (f"did you mean {best!r}?" if best else "see the ftsm_controller and crane_sim "
                          "parameter files (config/*.yaml) for the names"))


def scenario_defaults(ctrl: Mapping[str, Any], sim: Mapping[str, Any]) -> dict[str, Any]:
    """The Scenario fields the two (checked) parameter sets define."""
    _, node = CONTROLLER_SCHEMA.build(ctrl)
    s = SIM_SCHEMA.build(sim).settings
    out: dict[str, Any] = dict(
        reference=node.reference, velocity=node.velocity_source, velocity_cutoff_hz=node.velocity_cutoff_hz,
        trapezoid_t1=node.trapezoid_t1, trapezoid_t2=node.trapezoid_t2,
        dt=s.period, substeps=s.steps_per_sample * s.substeps, x0=s.initial_x, theta0=s.initial_theta, seed=s.seed)
    if math.isfinite(node.initial_target):
        out["target"] = node.initial_target
    return out


def build_scenario(
    *,
    controller_params: Mapping[str, Any],
    sim_params: Mapping[str, Any],
    overrides: Iterable[tuple[str, Any]] = (),
    plant_overrides: Iterable[tuple[str, Any]] = (),
    controller_source: str = "the controller parameters",
    sim_source: str = "the simulator parameters",
    **scenario: Any,
) -> Scenario:
    """A Scenario from flat ftsm_controller and crane_sim parameters, `--set`/`--plant` overrides,
    and explicit Scenario fields (which win over the files' values)."""
    ctrl = dict(controller_params)
    sim = dict(sim_params)
    for name, value in overrides:
        _apply(ctrl, sim, name, value, plant_only=False)
    for name, value in plant_overrides:
        _apply(ctrl, sim, name, value, plant_only=True)
    for key, value in scenario.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise SimError(f"{key} must be finite, got {value}")
    ctrl = CONTROLLER_SCHEMA.check(ctrl, source=controller_source)
    sim = SIM_SCHEMA.check(sim, source=sim_source)
    config, _ = CONTROLLER_SCHEMA.build(ctrl)
    sim_cfg = SIM_SCHEMA.build(sim)
    return Scenario(
        controller=config,
        plant_crane=sim_cfg.crane,
        plant=sim_cfg.plant,
        sensors=sim_cfg.sensors,
        **{**scenario_defaults(ctrl, sim), **scenario},
    )


def default_sim_params() -> dict[str, Any]:
    """The shipped crane_sim.yaml, checked."""
    return SIM_SCHEMA.read_file(config_path("ftsm_crane_sim", "crane_sim.yaml"))
