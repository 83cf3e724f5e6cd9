"""launch_support: launch arguments and parameter files that follow the node, without ROS."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.tools.launch_support import (
    flag,
    fully_qualified,
    node_parameters,
    number,
    parameter_file,
    section_matches,
)


@pytest.mark.parametrize(("text", "value"), [("1.5", 1.5), (".nan", math.nan), ("nan", math.nan), ("NaN", math.nan),
                                             ("-.inf", -math.inf), ("0", 0.0)])
def test_number_reads_python_and_yaml_floats(text: str, value: float) -> None:
    got = number("initial_target", text)
    assert (math.isnan(got) and math.isnan(value)) or got == value


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="launch argument initial_target must be a number"):
        number("initial_target", "one")
    with pytest.raises(ValueError, match="launch argument record must be true or false"):
        flag("record", "yes")


@pytest.mark.parametrize(("key", "fqn", "applies"), [
    ("/**", "/crane1/ftsm_controller", True),
    ("**", "/ftsm_controller", True),
    ("ftsm_controller", "/crane1/ftsm_controller", True),  # the bare name follows the launch namespace
    ("/crane1/ftsm_controller", "/crane1/ftsm_controller", True),
    ("/crane2/ftsm_controller", "/crane1/ftsm_controller", False),
    ("/*/ftsm_controller", "/crane1/ftsm_controller", True),
    ("/*/ftsm_controller", "/ftsm_controller", False),
    ("/**/ftsm_controller", "/a/b/ftsm_controller", True),
    ("ftsm_controler", "/ftsm_controller", False),
    ("crane_sim", "/crane1/ftsm_controller", False),
])
def test_which_sections_apply(key: str, fqn: str, applies: bool) -> None:
    assert section_matches(key, fqn) is applies


def test_the_nodes_own_section_wins_over_the_wildcard(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump({"ftsm_controller": {"ros__parameters": {"k1": 9.0}},
                                    "/**": {"ros__parameters": {"k1": 1.0, "model": {"l": 0.9}}},
                                    "crane_sim": {"ros__parameters": {"dt": 0.002}}}))
    assert node_parameters(path, fully_qualified("crane1", "ftsm_controller"), "controller_params") == {
        "k1": 9.0, "model.l": 0.9}


def test_a_file_that_cannot_be_used_stops_the_launch(tmp_path: Path) -> None:
    fqn = "/crane1/ftsm_controller"
    with pytest.raises(ValueError, match="controller_params: no such parameter file '/nonexistent.yaml'"):
        node_parameters("/nonexistent.yaml", fqn, "controller_params")
    typo = tmp_path / "typo.yaml"
    typo.write_text("ftsm_controler:\n  ros__parameters:\n    k1: 7.0\n")
    with pytest.raises(ValueError, match=r"has no section for node /crane1/ftsm_controller \(its keys: "
                                         r"ftsm_controler\); key it '/\*\*:' or 'ftsm_controller:'"):
        node_parameters(typo, fqn, "controller_params")
    bad = tmp_path / "bad.yaml"
    bad.write_text("ftsm_controller: [\n")
    with pytest.raises(ValueError, match="is not valid YAML"):
        node_parameters(bad, fqn, "controller_params")


@pytest.mark.parametrize("name", ["ftsm.yaml", "tsm.yaml", "smc.yaml", "tuned_example.yaml"])
def test_shipped_files_follow_a_namespaced_node(name: str) -> None:
    path = config_path("ftsm_crane_control", name)
    assert set(yaml.safe_load(path.read_text())) == {"/**"}
    values = node_parameters(path, "/crane1/ftsm_controller", "controller")
    assert values == load_ros_params(path)


def test_the_written_file_keeps_types(tmp_path: Path) -> None:
    values = {"bag": "123", "initial_target": math.nan, "model.l": 1.0, "q1": 9, "enabled": True}
    doc = yaml.safe_load(Path(parameter_file(values, "/crane1/crane_recorder")).read_text())
    got = doc["/**"]["ros__parameters"]
    assert got["bag"] == "123" and math.isnan(got["initial_target"]) and got["q1"] == 9 and got["enabled"] is True
