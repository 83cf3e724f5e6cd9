"""Every node's command line: bad --ros-args and parameter files for another node are one line and exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

BIN = Path(sys.executable).parent
NODES = ("ftsm_controller", "crane_sim", "serial_bridge", "crane_recorder")
_NEAR = {"ftsm_controller": "ftsm_controler", "crane_sim": "crane_simm", "serial_bridge": "serial_brige",
         "crane_recorder": "crane_recoder"}


def _run(ros_env: dict[str, str], exe: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / exe), *args], env=ros_env, capture_output=True, text=True, timeout=60)


def _one_line_exit_2(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("exe", NODES)
def test_an_unknown_ros_argument_is_one_line(ros_env: dict[str, str], exe: str) -> None:
    line = _one_line_exit_2(_run(ros_env, exe, "--ros-args", "--foo"))
    assert "unknown ROS argument '--foo'" in line and exe in line


@pytest.mark.parametrize("exe", NODES)
def test_a_file_for_another_node_is_refused(ros_env: dict[str, str], exe: str, tmp_path: Path) -> None:
    wrong = _NEAR[exe]
    f = tmp_path / "params.yaml"
    f.write_text(f"{wrong}:\n  ros__parameters:\n    qos_depth: 2\n")
    line = _one_line_exit_2(_run(ros_env, exe, "--ros-args", "--params-file", str(f)))
    assert str(f) in line and f"'/{wrong}'" in line and f"node /{exe}" in line
    assert f"did you mean '{wrong}'?" in line


def test_a_missing_parameter_file_is_one_line(ros_env: dict[str, str], tmp_path: Path) -> None:
    line = _one_line_exit_2(_run(ros_env, "ftsm_controller", "--ros-args", "--params-file",
                                 str(tmp_path / "nope.yaml")))
    assert "cannot read parameter file" in line and "nope.yaml" in line
