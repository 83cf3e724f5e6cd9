"""The one parameter parser: specs from the dataclasses, files, sections, --ros-args (no ROS)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ftsm_crane_control.core.config import CONTROLLER_SCHEMA
from ftsm_crane_control.core.law import Law
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.core.schema import check_joint_names, parse_ros_args, section_for
from ftsm_crane_control.errors import ControlError


def _file(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(("values", "words"), [
    ({"etaa": 0.5}, "'etaa' (did you mean 'eta'?)"),
    ({"kk1": 6.8}, "'kk1' (did you mean 'k1'?)"),
    ({"model.lenght": 1.0}, "'model.lenght' (did you mean 'model.l'?)"),
    ({"u_max": 1000.0}, "parameter u_max = 1000.0 is outside its range [0, 100]"),
    ({"q1": 5.0}, "parameter q1 must be an integer, got 5.0"),
    ({"k1": 7}, "parameter k1 must be a floating-point number: write 7.0, not 7"),
    ({"law": "fstm"}, "parameter law must be one of ftsm, tsm, smc, got 'fstm': did you mean 'ftsm'?"),
])
def test_check_names_the_parameter_and_what_would_be_valid(values: dict[str, object], words: str) -> None:
    with pytest.raises(ControlError) as err:
        CONTROLLER_SCHEMA.check(values, source="f.yaml")
    assert words in str(err.value)


def test_check_fills_defaults_and_accepts_ros_parameters() -> None:
    values = CONTROLLER_SCHEMA.check({"law": "SMC", "use_sim_time": True, "qos_overrides./x.depth": 3})
    assert values["k1"] == 6.8 and "use_sim_time" not in values
    config, settings = CONTROLLER_SCHEMA.build(values)
    assert config.gains.law is Law.SMC and math.isnan(settings.initial_target)


def test_parse_text_reads_the_parameter_type() -> None:
    assert CONTROLLER_SCHEMA.spec("u_max").parse_text("10") == 10.0
    assert CONTROLLER_SCHEMA.spec("q1").parse_text("9") == 9
    assert CONTROLLER_SCHEMA.spec("enabled").parse_text("True") is True
    with pytest.raises(ControlError, match=r"parameter q1 must be an integer, got 'twelve' \(numerator"):
        CONTROLLER_SCHEMA.spec("q1").parse_text("twelve")
    with pytest.raises(ControlError, match="did you mean 'phi'"):
        CONTROLLER_SCHEMA.spec("phii")


@pytest.mark.parametrize("key", ["/**", "ftsm_controller", "/ftsm_controller", "/*/ftsm_controller",
                                 "/crane1/ftsm_controller", "/**/ftsm_controller"])
def test_sections_follow_the_node_as_rcl_matches_them(tmp_path: Path, key: str) -> None:
    p = _file(tmp_path, f"{key}:\n  ros__parameters:\n    k1: 7.5\n")
    assert section_for(p, "ftsm_controller", "/crane1/ftsm_controller" if "*" in key or "crane1" in key
                       else "/ftsm_controller") == {"k1": 7.5}
    assert section_for(p, "ftsm_controller") == {"k1": 7.5}  # the tool: any namespace


def test_nested_namespace_sections_and_file_order(tmp_path: Path) -> None:
    p = _file(tmp_path, "/**:\n  ros__parameters: {k1: 7.0, k2: 5.0}\n"
                        "crane1:\n  ftsm_controller:\n    ros__parameters: {k1: 8.0}\n")
    assert section_for(p, "ftsm_controller", "/crane1/ftsm_controller") == {"k1": 8.0, "k2": 5.0}
    assert section_for(p, "ftsm_controller", "/ftsm_controller") == {"k1": 7.0, "k2": 5.0}


def test_a_file_for_another_node_is_refused_with_the_nearest_key(tmp_path: Path) -> None:
    p = _file(tmp_path, "ftsm_controler:\n  ros__parameters:\n    k1: 7.5\n")
    with pytest.raises(ControlError) as err:
        section_for(p, "ftsm_controller", "/ftsm_controller")
    text = str(err.value)
    assert str(p) in text and "['/ftsm_controler']" in text and "node /ftsm_controller" in text
    assert "did you mean 'ftsm_controler'?" in text and "'/**:' or '/ftsm_controller:'" in text
    with pytest.raises(ControlError, match="has no section for node /crane2/ftsm_controller"):
        section_for(_file(tmp_path, "/crane1/ftsm_controller:\n  ros__parameters: {k1: 7.5}\n"),
                    "ftsm_controller", "/crane2/ftsm_controller")


def test_shipped_files_read_with_the_schema() -> None:
    for law in Law:
        values = CONTROLLER_SCHEMA.read_file(config_path("ftsm_crane_control", f"{law.value}.yaml"))
        assert CONTROLLER_SCHEMA.build(values)[0].gains.law is law


def test_ros_args_give_files_then_p_values(tmp_path: Path) -> None:
    p = _file(tmp_path, "/**:\n  ros__parameters: {k1: 7.0, law: smc}\n")
    args = parse_ros_args(["prog", "--user-option", "--ros-args", "-r", "__node:=ftsm_controller",
                           "--params-file", str(p), "-p", "k1:=8.0", "-p", "ftsm_controller:k2:=6",
                           "-p", "other:k2:=9", "--log-level", "warn", "--", "--not-ros"])
    assert args.parameters("ftsm_controller", "/ftsm_controller") == {"k1": 8.0, "law": "smc", "k2": 6}
    assert args.parameters("ftsm_controller", "/c1/ftsm_controller") == {"k1": 8.0, "law": "smc"}


@pytest.mark.parametrize(("argv", "words"), [
    (["--ros-args", "--foo"], "unknown ROS argument '--foo'"),
    (["--ros-args", "--param-file", "x.yaml"], "did you mean '--params-file'?"),
    (["--ros-args", "-p", "k1=7.0"], "expected NAME:=VALUE"),
    (["--ros-args", "-p"], "-p needs a value"),
    (["--ros-args", "--params-file", "/nonexistent/p.yaml"], "cannot read parameter file /nonexistent/p.yaml"),
])
def test_bad_ros_args_are_one_error(argv: list[str], words: str) -> None:
    with pytest.raises(ControlError, match=words.replace("(", r"\(").replace("?", r"\?")):
        parse_ros_args(["prog", *argv])


def test_joint_names_are_checked_once() -> None:
    check_joint_names("cart", "swing")
    with pytest.raises(ControlError, match="must differ"):
        check_joint_names("cart", "cart")
    with pytest.raises(ControlError, match="swing_joint must be a non-empty joint name"):
        check_joint_names("cart", " ")
