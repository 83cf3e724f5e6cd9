"""What the launch files share: their arguments' parsing, and parameter files that follow the node.

Pure Python (no `launch`, no rclpy), so it is tested without a ROS install. A launch argument that
cannot be used raises ValueError; `ros2 launch` then stops before any node starts and prints the
message on one line (`[ERROR] [launch]: Caught exception in launch ...: <message>`, exit 1).
"""

from __future__ import annotations

import math
import re
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ftsm_crane_control.core.config import flatten

__all__ = ["flag", "number", "choice", "fully_qualified", "section_matches", "node_parameters", "parameter_file"]

_YAML_FLOATS = {".nan": math.nan, "nan": math.nan, ".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf}


def flag(name: str, text: str) -> bool:
    value = text.strip().lower()
    if value not in ("true", "false"):
        raise ValueError(f"launch argument {name} must be true or false, got {text!r}")
    return value == "true"


def number(name: str, text: str) -> float:
    """A float written as Python or YAML writes it (`1.5`, `nan`, `.nan`, `.inf`)."""
    value = text.strip().lower()
    if value in _YAML_FLOATS:
        return _YAML_FLOATS[value]
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"launch argument {name} must be a number (or .nan), got {text!r}") from None


def choice(name: str, text: str, allowed: tuple[str, ...]) -> str:
    if text not in allowed:
        raise ValueError(f"launch argument {name} must be one of {', '.join(allowed)}, got {text!r}")
    return text


def fully_qualified(namespace: str, name: str) -> str:
    """`/crane1/ftsm_controller` from namespace `crane1` (or `/crane1`, or '') and the node name."""
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def _pattern(key: str) -> re.Pattern[str]:
    # rcl's node-name patterns: `*` is one name token, `**` any number of tokens (none included).
    parts: list[str] = []
    for token in key.strip("/").split("/"):
        if token == "**":
            parts.append("(/[^/]+)*")
        elif token == "*":
            parts.append("/[^/]+")
        else:
            parts.append("/" + re.escape(token))
    return re.compile("".join(parts) + r"\Z")


def section_matches(key: str, fqn: str) -> bool:
    """Whether a parameter file's top-level key applies to the node `fqn` started by a launch file.

    As rcl: the node's full name or a wildcard pattern (`/**`, `/*/ftsm_controller`). Also the
    node's bare name (`ftsm_controller:`, as `ftsm-crane tune` writes), whatever the namespace:
    the launch file's `namespace` argument moves a whole crane, and its files go with it.
    """
    name = fqn.rsplit("/", 1)[-1]
    if key.strip("/") == name:
        return True
    return _pattern(key).match(fqn) is not None


def node_parameters(path: str | Path, fqn: str, argument: str) -> dict[str, Any]:
    """The flat parameters a file gives the node `fqn`: every matching section, wildcards first
    (so the node's own section wins), as rcl merges them. ValueError names `argument` and the problem."""
    p = Path(path).expanduser()
    try:
        doc = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"launch argument {argument}: no such parameter file {str(p)!r}") from None
    except OSError as exc:
        raise ValueError(f"launch argument {argument}: cannot read {str(p)!r}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        text = str(exc).replace("\n", " ")
        raise ValueError(f"launch argument {argument}: {str(p)!r} is not valid YAML: {text}") from None
    if not isinstance(doc, Mapping) or not doc:
        raise ValueError(f"launch argument {argument}: {str(p)!r} must map node names to 'ros__parameters:'")
    name = fqn.rsplit("/", 1)[-1]
    keys = [str(k) for k in doc if section_matches(str(k), fqn)]
    keys.sort(key=lambda k: ("*" not in k, k.strip("/") == fqn.strip("/")))  # wildcards, bare name, full name
    if not keys:
        raise ValueError(
            f"launch argument {argument}: {str(p)!r} has no section for node {fqn} (its keys: "
            f"{', '.join(map(str, doc))}); key it '/**:' or '{name}:'")
    values: dict[str, Any] = {}
    for key in keys:
        section = doc[key]
        if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters", {}), Mapping):
            raise ValueError(f"launch argument {argument}: {str(p)!r}: section {key!r} must hold 'ros__parameters:'")
        values.update(flatten(section.get("ros__parameters") or {}))
    return values


def parameter_file(values: Mapping[str, Any], stem: str) -> str:
    """A temporary parameter file keyed `/**` holding `values`, for one node of a launch file.

    launch_ros gets a path rather than a dict: the values keep their YAML types (launch_ros
    re-parses the strings of a dict, so a bag named `123` would become an integer).
    """
    with tempfile.NamedTemporaryFile("w", prefix=f"{stem.strip('/').replace('/', '_')}_", suffix=".yaml",
                                     delete=False) as fh:
        yaml.safe_dump({"/**": {"ros__parameters": dict(values)}}, fh, sort_keys=False)
    return fh.name


def shut_down_with_any(nodes: Sequence[Any]) -> list[Any]:
    """Event handlers that end the launch when any of `nodes` ends (so a node refusing its
    parameters, or the simulator reaching its duration, stops the others), unless the launch is
    already shutting down: a second Shutdown event makes launch_ros stop its ROS adapter (used for
    lifecycle events) twice, and launch then exits 1 after a clean Ctrl-C."""
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.launch_context import LaunchContext

    def handler(node: Any) -> Any:
        def on_exit(event: Any, context: LaunchContext) -> list[Any]:
            if context.is_shutdown:
                return []
            return [EmitEvent(event=Shutdown(reason=f"{node.node_executable} ended"))]

        return RegisterEventHandler(OnProcessExit(target_action=node, on_exit=on_exit))

    return [handler(node) for node in nodes]
