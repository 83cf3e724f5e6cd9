"""Simulator parameters from the same ROS 2 YAML the `crane_sim` node reads.

Layout (flattened): `crane.<name>` plant crane constants (defaults: the controller's model),
`plant.<option>` non-ideal effects, `sensors.*` the potentiometer/ADC model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from ftsm_crane_control.model import CraneParams
from ftsm_crane_sim.plant import PlantOptions
from ftsm_crane_sim.sensors import Potentiometer, SensorOptions

__all__ = ["CRANE_PREFIX", "PLANT_PREFIX", "plant_from_params", "sensors_from_params", "PLANT_OPTION_NAMES"]

CRANE_PREFIX = "crane."
PLANT_PREFIX = "plant."
PLANT_OPTION_NAMES = tuple(f.name for f in fields(PlantOptions))


def plant_from_params(params: Mapping[str, Any]) -> tuple[CraneParams, PlantOptions]:
    crane = CraneParams.from_mapping(params, prefix=CRANE_PREFIX)
    opts = {k[len(PLANT_PREFIX):]: v for k, v in params.items() if k.startswith(PLANT_PREFIX)}
    unknown = set(opts) - set(PLANT_OPTION_NAMES)
    if unknown:
        raise ValueError(f"unknown plant option(s) {sorted(unknown)}; known: {list(PLANT_OPTION_NAMES)}")
    return crane, PlantOptions.from_mapping(opts)


def sensors_from_params(params: Mapping[str, Any]) -> SensorOptions:
    d = SensorOptions()
    bits = int(params.get("sensors.adc_bits", d.cart.bits))
    return SensorOptions(
        enabled=bool(params.get("sensors.enabled", d.enabled)),
        cart=Potentiometer(float(params.get("sensors.cart_gain", d.cart.gain)),
                           float(params.get("sensors.cart_offset", d.cart.offset)), bits),
        swing=Potentiometer(float(params.get("sensors.swing_gain", d.swing.gain)),
                            float(params.get("sensors.swing_offset", d.swing.offset)), bits),
        noise_counts=float(params.get("sensors.noise_counts", d.noise_counts)),
    )
