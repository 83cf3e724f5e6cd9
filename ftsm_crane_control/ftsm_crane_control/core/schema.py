"""One parameter schema per node, and the one parser of parameter files and `--ros-args`.

A node's typed settings (frozen dataclasses) define its parameter names, types, ranges and
descriptions once (`specs_from_dataclass`); a `Schema` adds how the checked values become the
settings. The same schema is read by the node (it declares from it, ros_params) and by the
command-line tool (it parses files and `--set NAME=VALUE` with it), so both refuse the same
keys, types and ranges with the same message. No rclpy here: the node side is in ros_params.

Parameter files are ROS 2 YAML (`node: ros__parameters: ...`); sections are matched against the
node's fully qualified name as rcl does (`/**`, `/*/name`, `name`, `/ns/name`, nested namespaces),
and nested keys flatten with dots (`model: {l: 1.0}` -> `model.l`) as rclpy names them.
"""

from __future__ import annotations

import difflib
import enum
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Generic, TypeVar

import yaml

from ftsm_crane_control.core.choices import as_enum
from ftsm_crane_control.errors import ControlError

__all__ = [
    "Scalar",
    "Range",
    "ParamSpec",
    "specs_from_dataclass",
    "labelled",
    "Schema",
    "FOREIGN_PARAMETERS",
    "flatten",
    "unflatten",
    "read_params_file",
    "file_sections",
    "section_for",
    "RosArgs",
    "parse_ros_args",
    "nearest",
    "Reliability",
    "NODE_COMMON_TABLE",
    "check_node_common",
    "check_joint_names",
]

Scalar = bool | int | float | str | tuple[str, ...]
Range = tuple[float, float, str]  # (lowest, highest, description with units)

# Parameters every rclpy node may carry besides ours: accepted everywhere, never reported as unknown.
FOREIGN_PARAMETERS = ("use_sim_time", "start_type_description_service", "qos_overrides.")

T = TypeVar("T")


def nearest(name: str, known: Iterable[str]) -> str | None:
    """The closest known name (difflib), or None when nothing is close."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return close[0] if close else None


def _did_you_mean(name: str, known: Iterable[str]) -> str:
    best = nearest(name, known)
    return f"did you mean {best!r}?" if best is not None else f"known: {', '.join(sorted(known))}"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, typed default, description, optional range or choices."""

    name: str
    default: Scalar
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False  # fixed after start-up (topics, QoS, joint names)

    @property
    def kind(self) -> str:
        if isinstance(self.default, bool):
            return "a boolean (true or false)"
        if isinstance(self.default, int):
            return "an integer"
        if isinstance(self.default, float):
            return "a floating-point number"
        if isinstance(self.default, tuple):
            return "a list of strings"
        return f"a string, one of: {', '.join(self.choices)}" if self.choices else "a string"

    @property
    def ros_default(self) -> bool | int | float | str | list[str]:
        """The default as rclpy declares it (string arrays as lists)."""
        return list(self.default) if isinstance(self.default, tuple) else self.default

    def problem(self, value: Any) -> str | None:
        """Why `value` is not valid for this parameter (as rclpy would refuse it), or None."""
        d = self.default
        if isinstance(d, bool):
            ok = isinstance(value, bool)
        elif isinstance(d, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(d, float):
            ok = isinstance(value, float)
        elif isinstance(d, tuple):
            ok = isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
        else:
            ok = isinstance(value, str)
        if not ok:
            hint = (f": write {float(value)!r}, not {value!r}"
                    if isinstance(d, float) and isinstance(value, int) and not isinstance(value, bool)
                    else f", got {value!r}")
            return f"parameter {self.name} must be {self.kind}{hint} ({self.description})"
        if self.choices and str(value).lower() not in self.choices:
            return (f"parameter {self.name} must be one of {', '.join(self.choices)}, got {value!r}: "
                    f"{_did_you_mean(str(value).lower(), self.choices)}")
        if (self.lo is not None and self.hi is not None and isinstance(value, (int, float))
                and not isinstance(value, bool) and not self.lo <= value <= self.hi):
            return (f"parameter {self.name} = {value!r} is outside its range [{self.lo:g}, {self.hi:g}] "
                    f"({self.description})")
        return None

    def parse_text(self, text: str) -> Any:
        """A command-line value (`--set NAME=TEXT`) read as this parameter's type; ControlError if not."""
        d = self.default
        raw = text.strip()
        try:
            if isinstance(d, bool):
                low = raw.lower()
                if low not in ("true", "false"):
                    raise ValueError
                return low == "true"
            if isinstance(d, int):
                return int(raw)
            if isinstance(d, float):
                return float(raw)
        except ValueError:
            raise ControlError(f"parameter {self.name} must be {self.kind}, got {text!r} "
                               f"({self.description})") from None
        if isinstance(d, tuple):
            return tuple(t.strip() for t in raw.split(",") if t.strip())
        return raw


def specs_from_dataclass(
    cls: type,
    table: Mapping[str, Range | str],
    *,
    prefix: str = "",
    only: Sequence[str] | None = None,
    read_only: Sequence[str] = (),
    rename: Mapping[str, str] | None = None,
) -> tuple[ParamSpec, ...]:
    """One spec per field of `cls` (or the fields in `only`), defaults from the dataclass.

    `table` maps each field to (lo, hi, description) or, for booleans, strings and enums, to its
    description; a field missing from the table is a programming error, reported at import.
    `rename` gives a field a parameter name of its own (`initial_x` -> `initial.x`).
    """
    out: list[ParamSpec] = []
    for f in fields(cls):
        if only is not None and f.name not in only:
            continue
        if f.name not in table:
            raise KeyError(f"{cls.__name__}.{f.name} has no entry in the parameter table; add its range")
        default: Any = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[operator]
        entry = table[f.name]
        choices: tuple[str, ...] = ()
        if isinstance(default, enum.Enum):
            choices = tuple(str(m.value) for m in type(default))
            default = default.value
        name = prefix + (rename or {}).get(f.name, f.name)
        if isinstance(entry, str):
            out.append(ParamSpec(name, default, entry, choices=choices, read_only=f.name in read_only))
        else:
            lo, hi, desc = entry
            out.append(ParamSpec(name, default, desc, lo, hi, choices, f.name in read_only))
    return tuple(out)


def labelled(table: Mapping[str, Range | str], label: str) -> dict[str, Range | str]:
    """The same table with `label` in front of every description."""
    return {k: (label + v if isinstance(v, str) else (v[0], v[1], label + v[2])) for k, v in table.items()}


@dataclass(frozen=True)
class Schema(Generic[T]):
    """The parameters of one node and how their values become its settings."""

    node: str  # the node's default name, the key of its section in a parameter file
    specs: tuple[ParamSpec, ...]
    build: Callable[[Mapping[str, Any]], T]  # checked flat values -> settings; ControlError if invalid
    _by_name: dict[str, ParamSpec] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {s.name: s for s in self.specs})
        if len(self._by_name) != len(self.specs):
            raise KeyError(f"{self.node}: duplicate parameter names in the schema")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def spec(self, name: str) -> ParamSpec:
        """The spec of `name`; ControlError with the nearest valid name if there is none."""
        try:
            return self._by_name[name]
        except KeyError:
            raise ControlError(self.unknown_message([name])) from None

    def unknown_message(self, names: Sequence[str], source: str = "") -> str:
        where = f" in {source}" if source else ""
        parts = [f"{n!r} ({_did_you_mean(n, self.names)})" for n in names]
        return f"unknown parameter(s) for {self.node}{where}: {', '.join(parts)}"

    def defaults(self) -> dict[str, Any]:
        return {s.name: s.default for s in self.specs}

    def check(self, values: Mapping[str, Any], *, source: str = "") -> dict[str, Any]:
        """Every default overlaid with `values`; one ControlError listing every unknown, mistyped
        or out-of-range value (what the node refuses at start-up, in the same words)."""
        problems: list[str] = []
        unknown = [n for n in values if n not in self._by_name and not n.startswith(FOREIGN_PARAMETERS)]
        for name, value in values.items():
            spec = self._by_name.get(name)
            if spec is not None and (why := spec.problem(value)) is not None:
                problems.append(why)
        if unknown:
            problems.append(self.unknown_message(unknown, source))
        if problems:
            where = f"{source}: " if source and not unknown else ""
            raise ControlError(where + "; ".join(problems))
        out = self.defaults()
        out.update({k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in self._by_name})
        return out

    def load(self, values: Mapping[str, Any], *, source: str = "") -> T:
        """Checked and built settings from flat values (missing ones take the defaults)."""
        return self.build(self.check(values, source=source))

    def read_file(self, path: str | Path) -> dict[str, Any]:
        """The flat, checked values of this node's section of a parameter file (any namespace)."""
        return self.check(section_for(path, self.node), source=str(path))


# --- parameter files --------------------------------------------------------------------------


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """The nested tree of dotted names, as a parameter file holds it (the inverse of `flatten`)."""
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def read_params_file(path: str | Path) -> Any:
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ControlError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ControlError(f"parameter file {path} is not valid YAML: {exc}".replace("\n", " ")) from None


def file_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """(node key, flat parameters) of every `ros__parameters` section, in file order; nested
    namespace keys are joined with '/' (`crane1: {ftsm_controller: ...}` -> `/crane1/ftsm_controller`)."""
    doc = read_params_file(path)
    out: list[tuple[str, dict[str, Any]]] = []

    def walk(tree: Mapping[str, Any], ns: str) -> None:
        for key, value in tree.items():
            name = f"{ns}/{str(key).strip('/')}"
            if not isinstance(value, Mapping):
                raise ControlError(f"parameter file {path}: {name} must map to 'ros__parameters:', got {value!r}")
            if "ros__parameters" in value:
                params = value["ros__parameters"] or {}
                if not isinstance(params, Mapping):
                    raise ControlError(f"parameter file {path}: {name}/ros__parameters must be a mapping")
                out.append((name, flatten(params)))
            else:
                walk(value, name)

    if not isinstance(doc, Mapping) or not doc:
        raise ControlError(f"parameter file {path} must map node names to 'ros__parameters:' sections")
    walk(doc, "")
    return out


def _key_regex(key: str) -> re.Pattern[str]:
    parts = []
    for seg in key.strip("/").split("/"):
        parts.append("(/[^/]+)*" if seg == "**" else "/[^/]+" if seg == "*" else "/" + re.escape(seg))
    return re.compile("".join(parts))


def _matches(key: str, fqn: str | None, name: str) -> bool:
    if fqn is not None:
        return _key_regex(key).fullmatch(fqn) is not None
    last = key.rstrip("/").rsplit("/", 1)[-1]  # the tool has no namespace: any namespace will do
    return last in ("**", "*", name)


def section_for(path: str | Path, name: str, fqn: str | None = None) -> dict[str, Any]:
    """The parameters a parameter file gives node `name` (fully qualified `fqn`; None = any
    namespace, for the command-line tool), merged in file order as rcl does. A file with no
    section for the node is an error naming what it holds and the nearest key."""
    sections = file_sections(path)
    out: dict[str, Any] = {}
    matched = False
    for key, params in sections:
        if _matches(key, fqn, name):
            matched = True
            out.update(params)
    if not matched:
        keys = [k for k, _ in sections]
        best = nearest(name, [k.rsplit("/", 1)[-1] for k in keys])
        hint = f"; did you mean {best!r}?" if best is not None and best != name else ""
        raise ControlError(
            f"parameter file {path} has no section for node {fqn or name}: it holds {keys}{hint} "
            f"(key the section '/**:' or '{fqn or name}:')"
        )
    return out


# --- the node's own --ros-args -----------------------------------------------------------------

_WITH_VALUE = ("-r", "--remap", "-p", "--param", "--params-file", "-e", "--enclave", "--log-level",
               "--log-config-file", "--log-file-name")
_FLAGS = ("--enable-rosout-logs", "--disable-rosout-logs", "--enable-stdout-logs", "--disable-stdout-logs",
          "--enable-external-lib-logs", "--disable-external-lib-logs")


@dataclass(frozen=True)
class RosArgs:
    """What a node's `--ros-args` give it: parameter files and `-p` values, in order."""

    params_files: tuple[Path, ...] = ()
    params: tuple[tuple[str, str, Any], ...] = ()  # (node pattern or '', name, value)

    def parameters(self, name: str, fqn: str) -> dict[str, Any]:
        """The values rcl gives the node `fqn` (files in order, then -p); refuses a file without
        a section for it."""
        out: dict[str, Any] = {}
        for path in self.params_files:
            out.update(section_for(path, name, fqn))
        for node, key, value in self.params:
            if not node or _matches(node, fqn, name):
                out[key] = value
        return out


def parse_ros_args(argv: Sequence[str]) -> RosArgs:
    """The `--ros-args ... [--]` parts of a command line, checked as rcl would (one ControlError
    naming the bad argument); parameter files are read, so a bad one is reported before rclpy starts."""
    files: list[Path] = []
    params: list[tuple[str, str, Any]] = []
    inside = False
    args = list(argv)
    i = 0
    while i < len(args):
        a = args[i]
        i += 1
        if a == "--ros-args":
            inside = True
            continue
        if not inside:
            continue
        if a == "--":
            inside = False
            continue
        if a in _FLAGS:
            continue
        if a not in _WITH_VALUE:
            raise ControlError(f"unknown ROS argument {a!r}: {_did_you_mean(a, _WITH_VALUE + _FLAGS)} "
                               f"(see `ros2 run --help` and the ROS 2 command-line arguments)")
        if i >= len(args) or args[i] in ("--", "--ros-args"):
            raise ControlError(f"ROS argument {a} needs a value")
        value = args[i]
        i += 1
        if a == "--params-file":
            files.append(Path(value))
            file_sections(value)  # readable, valid YAML, node sections
        elif a in ("-p", "--param"):
            rule, sep, text = value.rpartition(":=")
            if not sep or not rule:
                raise ControlError(f"ROS argument {a} {value}: expected NAME:=VALUE")
            node, _, key = rule.rpartition(":")
            try:
                parsed = yaml.safe_load(text) if text else ""
            except yaml.YAMLError:
                raise ControlError(f"ROS argument {a} {value}: the value is not valid YAML") from None
            params.append((node, key, parsed))
        elif a in ("-r", "--remap") and ":=" not in value:
            raise ControlError(f"ROS argument {a} {value}: expected FROM:=TO")
    return RosArgs(tuple(files), tuple(params))


# --- settings every crane node shares ----------------------------------------------------------


class Reliability(enum.Enum):
    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


NODE_COMMON_TABLE: dict[str, Range | str] = {  # the same three settings on every crane node
    "qos_reliability": "QoS of the control topics (joint_states, voltage_cmd, ...): reliable or best_effort",
    "qos_depth": (1, 10000, "QoS keep-last depth of the control topics' readers (writers keep at least 100)"),
    "diagnostics_period": (0.0, 3600.0, "period of /diagnostics [s]"),
}


def check_node_common(settings: Any) -> None:
    """Normalise and check the NODE_COMMON_TABLE fields of a node's settings dataclass (frozen)."""
    object.__setattr__(settings, "qos_reliability",
                       as_enum(Reliability, settings.qos_reliability, "qos_reliability"))
    if not 1 <= settings.qos_depth <= 10000:
        raise ControlError(f"qos_depth must be in 1..10000, got {settings.qos_depth}")
    if not (math.isfinite(settings.diagnostics_period) and settings.diagnostics_period > 0.0):
        raise ControlError(f"diagnostics_period must be > 0 s, got {settings.diagnostics_period!r}")


def check_joint_names(cart_joint: Any, swing_joint: Any) -> None:
    """The two JointState names of a crane node: non-empty strings that differ."""
    for name, value in (("cart_joint", cart_joint), ("swing_joint", swing_joint)):
        if not isinstance(value, str) or not value.strip():
            raise ControlError(f"{name} must be a non-empty joint name, got {value!r}")
    if cart_joint == swing_joint:
        raise ControlError(f"cart_joint and swing_joint must differ, both are {cart_joint!r}")
