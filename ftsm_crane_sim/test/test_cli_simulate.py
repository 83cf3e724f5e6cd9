"""`ftsm-crane simulate`: options, files and errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ftsm_crane_sim.cli import main

BIN = Path(sys.executable).parent / "ftsm-crane"


def test_files_and_metrics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv, js, png = tmp_path / "r.csv", tmp_path / "m.json", tmp_path / "p.png"
    assert main(["simulate", "--duration", "6", "--csv", str(csv), "--metrics-json", str(js), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "settling_time" in out
    metrics = json.loads(js.read_text())
    assert set(metrics) == {"settling_time", "peak_speed", "peak_swing", "residual_swing", "peak_voltage",
                            "final_error", "ise", "itse", "iae", "overshoot", "control_effort", "chattering"}
    assert 3.0 <= metrics["settling_time"] <= 4.0
    header = csv.read_text().splitlines()[0]
    assert header == "t,x,theta,x_dot,theta_dot,u,x_ref,s1,s2,S"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plant_override_differs_from_the_controller_model(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["simulate", "--duration", "5", "--metrics-json", str(a)]) == 0
    assert main(["simulate", "--duration", "5", "--plant", "l=0.8", "--metrics-json", str(b)]) == 0
    assert json.loads(b.read_text())["peak_swing"] > json.loads(a.read_text())["peak_swing"]


def test_controller_and_reference_options(tmp_path: Path) -> None:
    csv = tmp_path / "trap.csv"
    assert main(["simulate", "--controller", "smc", "--reference", "trapezoid", "--target", "1.0",
                 "--duration", "6", "--deadband", "0.5", "--friction", "--csv", str(csv)]) == 0
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert data["x_ref"][-1] == pytest.approx(1.0) and 0.0 < data["x_ref"][1000] < 1.0


def test_set_changes_a_gain(tmp_path: Path) -> None:
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    main(["simulate", "--duration", "5", "--metrics-json", str(a)])
    main(["simulate", "--duration", "5", "--set", "K=3", "--metrics-json", str(b)])
    assert json.loads(a.read_text())["itse"] != json.loads(b.read_text())["itse"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--controller", "pid"], "invalid choice"),
        (["--set", "p1=10"], "odd integers"),
        (["--target", "far"], "not a number"),
        (["--set", "k1"], "NAME=VALUE"),
        (["--set", "rope=2"], "unknown parameter 'rope'"),
        (["--plant", "k1=3"], "--plant takes"),
        (["--set", "model.l=0.8"], "condition (14)"),
        (["--params", "/nonexistent.yaml"], "cannot read"),
        (["--duration", "nan"], "finite"),
    ],
)
def test_errors_are_one_line_and_non_zero(args: list[str], message: str) -> None:
    proc = subprocess.run([str(BIN), "simulate", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
