"""Parameter files: the ROS 2 YAML (`node_name: ros__parameters: ...`) read without ROS.

Nested keys flatten with dots, exactly as rclpy names them (`model: {l: 1.0}` -> `model.l`), so one
file drives the node (`--ros-args --params-file`) and the command-line tools alike.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_control.law import ControllerConfig, Gains
from ftsm_crane_control.model import CraneParams

__all__ = [
    "flatten",
    "load_ros_params",
    "controller_config_from_params",
    "controller_params_to_yaml",
    "LIMIT_NAMES",
    "MODEL_PREFIX",
]

MODEL_PREFIX = "model."
LIMIT_NAMES = ("u_max", "theta_max", "singularity_margin", "e_floor")


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def load_ros_params(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of one node from a ROS 2 parameter file.

    With node_name None the file must hold exactly one node (or the `/**` wildcard).
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"parameter file {path} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f"parameter file {path} must map node names to 'ros__parameters'")
    candidates = {k.lstrip("/"): v for k, v in doc.items()}
    if node_name is None:
        if len(candidates) != 1:
            raise ValueError(f"parameter file {path} holds several nodes {sorted(candidates)}; name one")
        node_name = next(iter(candidates))
    section = candidates.get(node_name.lstrip("/"), candidates.get("**"))
    if not isinstance(section, dict) or "ros__parameters" not in section:
        raise ValueError(f"parameter file {path} has no '{node_name}: ros__parameters:' section")
    return flatten(section["ros__parameters"] or {})


def controller_config_from_params(params: Mapping[str, Any]) -> ControllerConfig:
    """Build the validated controller configuration; raises ValueError naming the bad value."""
    gains = Gains.from_mapping(params)
    model = CraneParams.from_mapping(params, prefix=MODEL_PREFIX)
    limits = {n: float(params[n]) for n in LIMIT_NAMES if n in params}
    return ControllerConfig(gains=gains, model=model, **limits)


def controller_params_to_yaml(cfg: ControllerConfig, node_name: str = "ftsm_controller") -> str:
    """A parameter file that reproduces `cfg` (used by tuning to write its result)."""
    g = cfg.gains
    params: dict[str, Any] = {}
    for name, value in g.__dict__.items():
        params[name] = value.value if hasattr(value, "value") else value
    params["model"] = dict(cfg.model.__dict__)
    for name in LIMIT_NAMES:
        params[name] = getattr(cfg, name)
    for key, value in list(params.items()):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"cannot write non-finite parameter {key}={value}")
    return yaml.safe_dump({node_name: {"ros__parameters": params}}, sort_keys=False)
