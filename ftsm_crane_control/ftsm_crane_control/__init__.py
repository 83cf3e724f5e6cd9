"""The crane model, the three sliding-mode laws, references, the control loop and metrics. Public
API (imported on first use, so that importing a submodule stays cheap):

    from ftsm_crane_control import ControlLoop, ControllerConfig, LoopConfig, ReferenceKind
    loop = ControlLoop(ControllerConfig(), LoopConfig(), move=(ReferenceKind.STEP, 1.5))
    out = loop.step(stamp, x, theta, x_dot, theta_dot)        # out.u [V], out.guard
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ftsm_crane_control.core.estimation import VelocityEstimator, VelocitySource
    from ftsm_crane_control.core.law import (
        ControllerConfig,
        ControlOutput,
        Gains,
        Guard,
        Law,
        SlidingModeController,
        Switching,
    )
    from ftsm_crane_control.core.loop import ControlLoop, LoopConfig, LoopOutput
    from ftsm_crane_control.core.metrics import Metrics, compute_metrics
    from ftsm_crane_control.core.model import CraneParams, accelerations, crane_terms
    from ftsm_crane_control.core.reference import ReferenceKind, StepReference, TrapezoidReference, make_reference

__all__ = ["CraneParams", "crane_terms", "accelerations", "Law", "Switching", "Guard", "Gains", "ControllerConfig",
           "ControlOutput", "SlidingModeController", "ControlLoop", "LoopConfig", "LoopOutput", "ReferenceKind",
           "StepReference", "TrapezoidReference", "make_reference", "VelocityEstimator", "VelocitySource",
           "Metrics", "compute_metrics"]

_HOME = {"CraneParams": "model", "crane_terms": "model", "accelerations": "model", "Law": "law",
         "Switching": "law", "Guard": "law", "Gains": "law", "ControllerConfig": "law", "ControlOutput": "law",
         "SlidingModeController": "law", "ControlLoop": "loop", "LoopConfig": "loop", "LoopOutput": "loop",
         "ReferenceKind": "reference", "StepReference": "reference", "TrapezoidReference": "reference",
         "make_reference": "reference", "VelocityEstimator": "estimation", "VelocitySource": "estimation",
         "Metrics": "metrics", "compute_metrics": "metrics"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.core.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
