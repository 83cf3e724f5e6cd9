"""`ftsm-crane simulate`: options, files and errors."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.simulator import Scenario
from ftsm_crane_sim.tools import cmd_simulate
from ftsm_crane_sim.tools.cli import build_parser, main
from ftsm_crane_sim.tools.scenario_options import scenario_from_args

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
    mid = int(np.searchsorted(data["t"], 1.0))  # t = 1 s, whatever the control period
    assert data["x_ref"][-1] == pytest.approx(1.0) and 0.0 < data["x_ref"][mid] < 1.0


def _scenario(*argv: str) -> Scenario:
    return scenario_from_args(build_parser().parse_args(["simulate", *argv]))  # type: ignore[no-any-return]


def test_set_changes_a_gain(tmp_path: Path) -> None:
    base, changed = _scenario(), _scenario("--set", "K=3")
    assert base.controller.gains.K == 1.0 and changed.controller.gains.K == 3.0
    # K and nothing else: the rest of the scenario is the default one
    assert replace(changed, controller=replace(changed.controller, gains=changed.controller.gains.replace(K=1.0))) \
        == base
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["simulate", "--duration", "5", "--metrics-json", str(a)]) == 0
    assert main(["simulate", "--duration", "5", "--set", "K=3", "--metrics-json", str(b)]) == 0
    assert json.loads(a.read_text())["itse"] != json.loads(b.read_text())["itse"]


def test_every_file_value_is_used(tmp_path: Path) -> None:
    ctrl, sim = tmp_path / "c.yaml", tmp_path / "s.yaml"
    ctrl.write_text("/**:\n  ros__parameters:\n    law: smc\n    k1: 4.2\n    k2: 2.9\n    alpha1: 1.45\n"
                    "    alpha2: 0.05\n    velocity_source: estimated\n    velocity_cutoff_hz: 20.0\n"
                    "    reference: trapezoid\n    trapezoid_t1: 1.0\n    trapezoid_t2: 2.5\n"
                    "    initial_target: 1.2\n")
    sim.write_text("crane_sim:\n  ros__parameters:\n    dt: 0.002\n    control_period: 0.0\n"
                   "    substeps: 2\n    seed: 7\n"
                   "    initial: {x: 0.3, theta: 0.05}\n    crane: {l: 0.8}\n    plant: {deadband: 0.5}\n")
    sc = _scenario("--params", str(ctrl), "--sim-params", str(sim))
    assert (sc.velocity, sc.velocity_cutoff_hz, sc.reference, sc.trapezoid_t1, sc.trapezoid_t2, sc.target) == (
        VelocitySource.ESTIMATED, 20.0, ReferenceKind.TRAPEZOID, 1.0, 2.5, 1.2)
    assert (sc.dt, sc.substeps, sc.seed, sc.x0, sc.theta0) == (0.002, 2, 7, 0.3, 0.05)
    assert (sc.plant_crane.l, sc.plant.deadband, sc.controller.model.l) == (0.8, 0.5, 1.0)
    # options given on the command line win over the files
    sc = _scenario("--params", str(ctrl), "--sim-params", str(sim), "--reference", "step", "--target", "1.5",
                   "--dt", "0.001", "--start", "0.0", "--velocity", "measured")
    assert (sc.reference, sc.target, sc.dt, sc.x0, sc.velocity) == (
        ReferenceKind.STEP, 1.5, 0.001, 0.0, VelocitySource.MEASURED)


def test_an_unexpected_exception_stays_a_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(sc: object) -> object:
        raise ValueError("operands could not be broadcast together")  # e.g. a numpy bug

    monkeypatch.setattr(cmd_simulate, "simulate", broken)
    with pytest.raises(ValueError, match="broadcast"):
        main(["simulate", "--duration", "1"])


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
        (["--set", "u_max=1000"], "parameter u_max = 1000.0 is outside its range [0, 100]"),
        (["--set", "q1=twelve"], "parameter q1 must be an integer, got 'twelve'"),
        (["--set", "etaa=1.0"], "did you mean 'eta'?"),
        (["--set", "sensors.noise_count=2"], "did you mean 'sensors.noise_counts'?"),
    ],
)
def test_errors_are_one_line_and_non_zero(args: list[str], message: str) -> None:
    proc = subprocess.run([str(BIN), "simulate", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


CTRL = "ftsm_controller:\n  ros__parameters:\n"
SIM = "crane_sim:\n  ros__parameters:\n"


@pytest.mark.parametrize(("option", "text", "message"), [
    ("--params", CTRL + "    etaa: 0.5\n", "'etaa' (did you mean 'eta'?)"),
    ("--params", CTRL + "    kk1: 6.8\n", "'kk1' (did you mean 'k1'?)"),
    ("--params", CTRL + "    model:\n      lenght: 1.0\n", "'model.lenght' (did you mean 'model.l'?)"),
    ("--params", CTRL + "    u_max: 1000.0\n", "parameter u_max = 1000.0 is outside its range [0, 100]"),
    ("--params", CTRL + "    q1: 5.0\n", "parameter q1 must be an integer, got 5.0"),
    ("--params", "ftsm_controler:\n  ros__parameters:\n    k1: 6.8\n", "did you mean 'ftsm_controler'?"),
    ("--sim-params", SIM + "    crane:\n      ll: 1.0\n", "'crane.ll' (did you mean 'crane.l'?)"),
    ("--sim-params", SIM + "    sensors:\n      noise_count: 1.0\n", "did you mean 'sensors.noise_counts'?"),
    ("--sim-params", SIM + "    dtt: 0.001\n", "'dtt' (did you mean 'dt'?)"),
])
def test_files_are_read_with_the_node_schemas(tmp_path: Path, option: str, text: str, message: str) -> None:
    f = tmp_path / "p.yaml"
    f.write_text(text)
    proc = subprocess.run([str(BIN), "simulate", option, str(f)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(f) in lines[0], proc.stderr
