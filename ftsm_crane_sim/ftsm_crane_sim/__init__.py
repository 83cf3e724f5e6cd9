"""The simulated crane and its tools. Public API (imported on first use, so that importing a
submodule stays cheap):

    from ftsm_crane_sim import Scenario, simulate, simulate_batch
    result = simulate(Scenario(target=1.5, duration=10.0))    # arrays t, x, theta, ..., u, S
    print(result.metrics.settling_time)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ftsm_crane_sim.core.batch import BatchResult, BatchSummary, simulate_batch
    from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState
    from ftsm_crane_sim.core.sampled_plant import SampledPlant
    from ftsm_crane_sim.core.sensors import SensorNoise, SensorOptions
    from ftsm_crane_sim.core.simulator import Scenario, SimResult, simulate

__all__ = ["Scenario", "SimResult", "simulate", "simulate_batch", "BatchResult", "BatchSummary", "Plant",
           "PlantOptions", "PlantState", "SampledPlant", "SensorOptions", "SensorNoise"]

_HOME = {"Scenario": "simulator", "SimResult": "simulator", "simulate": "simulator", "simulate_batch": "batch",
         "BatchResult": "batch", "BatchSummary": "batch", "Plant": "plant", "PlantOptions": "plant",
         "PlantState": "plant", "SampledPlant": "sampled_plant", "SensorOptions": "sensors",
         "SensorNoise": "sensors"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.core.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
