"""Turn parameter files and command-line overrides into a simulation Scenario.

Override names (`--set NAME=VALUE`):
  gains and limits (`k1`, `law`, `u_max`, ...)        -> the controller
  crane constants (`l`, `mp`, ...)                   -> both the controller's model and the plant
  `model.<constant>`                                 -> the controller's model only
  plant options (`deadband`, `friction_fc`, ...)     -> the plant
  `sensors.<name>`                                   -> the sensor model
`--plant NAME=VALUE` takes crane constants and plant options for the plant only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_control.config import LIMIT_NAMES, MODEL_PREFIX, controller_config_from_params, load_ros_params
from ftsm_crane_control.law import Gains
from ftsm_crane_control.model import CraneParams
from ftsm_crane_control.resources import config_path
from ftsm_crane_sim.config import CRANE_PREFIX, PLANT_OPTION_NAMES, PLANT_PREFIX, plant_from_params, sensors_from_params
from ftsm_crane_sim.simulator import Scenario

__all__ = ["parse_assignment", "controller_file", "build_scenario", "SENSOR_NAMES"]

GAIN_NAMES = tuple(f.name for f in fields(Gains))
CRANE_NAMES = tuple(f.name for f in fields(CraneParams))
SENSOR_NAMES = ("enabled", "adc_bits", "cart_gain", "cart_offset", "swing_gain", "swing_offset", "noise_counts")


def parse_assignment(text: str) -> tuple[str, Any]:
    """`NAME=VALUE` with VALUE read as YAML (numbers, true/false, words)."""
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name or not raw.strip():
        raise ValueError(f"expected NAME=VALUE, got {text!r}")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ValueError(f"cannot read the value of {text!r}") from None
    if isinstance(value, str):
        try:
            value = float(value)  # 'nan', 'inf' and friends; validation rejects them with context
        except ValueError:
            pass
    return name, value


def controller_file(controller: str) -> Path:
    return config_path("ftsm_crane_control", f"{controller}.yaml")


def _known() -> str:
    return (
        f"gains/limits {list(GAIN_NAMES) + list(LIMIT_NAMES)}, crane {list(CRANE_NAMES)} "
        f"(or model.<name> for the controller only), plant options {list(PLANT_OPTION_NAMES)}, "
        f"sensors.<{'|'.join(SENSOR_NAMES)}>"
    )


def _apply(ctrl: dict[str, Any], sim: dict[str, Any], name: str, value: Any, *, plant_only: bool) -> None:
    if name in CRANE_NAMES:
        sim[CRANE_PREFIX + name] = value
        if not plant_only:
            ctrl[MODEL_PREFIX + name] = value
    elif name in PLANT_OPTION_NAMES:
        sim[PLANT_PREFIX + name] = value
    elif plant_only:
        raise ValueError(f"--plant takes crane constants {list(CRANE_NAMES)} or plant options, not {name!r}")
    elif name in GAIN_NAMES or name in LIMIT_NAMES:
        ctrl[name] = value
    elif name.startswith(MODEL_PREFIX) and name[len(MODEL_PREFIX):] in CRANE_NAMES:
        ctrl[name] = value
    elif name.startswith("sensors.") and name.split(".", 1)[1] in SENSOR_NAMES:
        sim[name] = value
    else:
        raise ValueError(f"unknown parameter {name!r}; known: {_known()}")


def build_scenario(
    *,
    controller_params: Mapping[str, Any],
    sim_params: Mapping[str, Any],
    overrides: Iterable[tuple[str, Any]] = (),
    plant_overrides: Iterable[tuple[str, Any]] = (),
    **scenario: Any,
) -> Scenario:
    ctrl = dict(controller_params)
    sim = dict(sim_params)
    for name, value in overrides:
        _apply(ctrl, sim, name, value, plant_only=False)
    for name, value in plant_overrides:
        _apply(ctrl, sim, name, value, plant_only=True)
    for key, value in scenario.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{key} must be finite, got {value}")
    crane, plant = plant_from_params(sim)
    return Scenario(
        controller=controller_config_from_params(ctrl),
        plant_crane=crane,
        plant=plant,
        sensors=sensors_from_params(sim),
        **scenario,
    )


def default_sim_params() -> dict[str, Any]:
    return load_ros_params(config_path("ftsm_crane_sim", "crane_sim.yaml"), "crane_sim")
