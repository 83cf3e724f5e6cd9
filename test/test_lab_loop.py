"""The README's lab loop end to end, as its commands run: calibrate, record, identify, tune, run, compare.

The "real" crane is the lab preset with a rope and payload its file does not know (HIDDEN), on
the virtual MCU over a pseudo-terminal, with serial_bridge, ftsm_controller and crane_recorder as
real processes in real time. The budgets are small (a 10 s recording, a tiny tuning): this test
keeps the loop's commands working together, it does not judge the fit (see the note at step 3).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA
from ftsm_crane_sim.tools.bag_reader import read_trace

pytestmark = [pytest.mark.ros]

BIN = Path(sys.executable).parent
LAB = config_path("ftsm_crane_sim", "lab_crane.yaml")
CTRL_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
BRIDGE_YAML = config_path("ftsm_crane_bridge", "serial_bridge.yaml")
HIDDEN = {"crane.l": 0.9, "crane.mp": 1.9}  # [m], [kg]: the crane differs from its preset (1 m, 2.24 kg)
RECORD = 10.0  # [s] of each run after the first command: the move and its residual swing
# 200 Hz instead of the lab's 1 kHz: on a loaded test machine a 1 ms round trip through DDS and a
# Python controller is often missed, and identify replays the command the controller sent, not the
# one the motor got; a 5 ms period leaves room for the round trip, so the bag is a fair recording
PERIOD_US = 5000


def _run(cmd: list[str], env: dict[str, str], cwd: Path, timeout: float = 300.0) -> str:
    cp = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert cp.returncode == 0, f"{' '.join(cmd)}\n{cp.stdout[-3000:]}\n{cp.stderr[-3000:]}"
    return cp.stdout + cp.stderr


def _record(start_node: Any, probe: Any, work: Path, env: dict[str, str], params_file: Path, bag: str) -> None:
    """Step 2 (and 5): virtual MCU + serial_bridge + crane_recorder + ftsm_controller, one move."""
    rec = start_node("crane_recorder", params={"bag": str(work / bag)})
    ctrl = start_node("ftsm_controller", params_file=params_file, params={"enabled": True, "initial_target": 1.5,
                                                                                 "dt": PERIOD_US * 1e-6})
    # both listen before the first sample exists, so the bag starts with the move
    probe.spin_until(lambda: probe.node.count_subscribers("/joint_states") >= 2, 30.0, "recorder and controller",
                     lambda: rec.describe() + ctrl.describe())
    link = work / f"mcu_{bag.replace('/', '_')}"
    sets = [a for k, v in HIDDEN.items() for a in ("--set", f"{k}={v}")]
    with open(work / f"{link.name}.log", "wb") as log:
        mcu = subprocess.Popen([str(BIN / "virtual_mcu"), "--params", str(LAB), *sets, "--link", str(link),
                                "--duration", str(RECORD), "--epoch", "first-command", "--period-us", str(PERIOD_US),
                                "--quiet"],
                               env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            probe.spin_until(link.exists, 30.0, "the virtual MCU's pty")
            bridge = start_node("serial_bridge", params_file=work / "calibrated.yaml",
                                params={"port": str(link), "autostart": True,
                                        "sample_period_us": PERIOD_US})
            end = time.monotonic() + 120.0
            probe.spin_until(lambda: mcu.poll() is not None or time.monotonic() > end, 125.0, "the MCU's run")
            assert mcu.poll() == 0, (work / f"{link.name}.log").read_text()[-2000:] + bridge.describe()
        finally:
            if mcu.poll() is None:
                mcu.kill()
            mcu.wait()
    probe.spin_for(0.5)  # the last samples in flight to the recorder
    assert rec.stop(15.0) == 0, rec.describe()
    ctrl.stop()
    bridge.stop()


@pytest.mark.timeout(900)
def test_the_readme_lab_loop_runs_end_to_end(start_node: Any, probe: Any, ros_env: dict[str, str],
                                             tmp_path: Path) -> None:
    work = tmp_path
    cli = str(BIN / "ftsm-crane")
    sets = [a for k, v in HIDDEN.items() for a in ("--set", f"{k}={v}")]
    # 1. calibrate the potentiometers from readings at known positions
    _run([str(BIN / "virtual_mcu"), "--params", str(LAB), *sets, "--calibration-readings", "readings.csv"],
         ros_env, work)
    _run([cli, "calibrate", "readings.csv", "--out", "calibrated.yaml", "--base", str(BRIDGE_YAML)], ros_env, work)
    cal = load_ros_params(work / "calibrated.yaml")
    lab = SIM_SCHEMA.read_file(LAB)
    # 105 cart and 65 swing readings with 1 count of noise: the gains within 0.5 %
    assert cal["cart_gain"] == pytest.approx(lab["sensors.cart_gain"], rel=5e-3)
    assert cal["swing_gain"] == pytest.approx(lab["sensors.swing_gain"], rel=5e-3)

    # 2. record a run with the paper's gains
    _record(start_node, probe, work, ros_env, CTRL_YAML, "out/lab1")
    lab1 = read_trace(work / "out/lab1")
    assert np.max(lab1.x) > 1.0, "the cart made the move"

    # 3. identify the crane from the bag, on top of the lab's preset
    report = _run([cli, "identify", "out/lab1", "--sim-params", str(LAB), "--fit", "l", "--fit", "mp",
                   "--fit", "friction_fc", "--fit", "deadband", "--json", "fit.json", "--out", "lab1_crane.yaml"],
                  ros_env, work)
    fit = json.loads((work / "fit.json").read_text())
    # The loop's contract, not the fit's accuracy: over DDS in real time the bag holds the command
    # the controller sent, which on a loaded machine is often not what the motor got (late or stale
    # commands, the MCU's watchdog), and the fit is then as wrong as the recording. Accuracy on a
    # faithful recording (lockstep, the same recorder and identify): test_identify_bag.py.
    names = ("l", "mp", "friction_fc", "deadband")
    assert all(set(fit[n]) >= {"value", "stderr", "identifiable"} for n in names), fit
    assert "fit residual (rms)" in report
    fitted = SIM_SCHEMA.read_file(work / "lab1_crane.yaml")
    assert fitted["crane.l"] == pytest.approx(fit["l"]["value"], rel=1e-5)

    # 4. tune on the identified crane, robust over its confidence box (a tiny budget)
    out = _run([cli, "tune", "--plant-from", "fit.json", "--sim-params", "lab1_crane.yaml", "--robust", "worst",
                "--duration", "8", "--population", "6", "--generations", "2", "--quiet", "--out", "lab_tuned.yaml"],
               ros_env, work)
    assert "goal: least ITSE" in out and "centre" in out, out
    controller_config_from_params(load_ros_params(work / "lab_tuned.yaml"))  # what the controller node loads

    # 5. run the tuned gains on the (virtual) crane
    _record(start_node, probe, work, ros_env, work / "lab_tuned.yaml", "out/lab2")
    assert np.max(read_trace(work / "out/lab2").x) > 1.0, "the cart made the move"

    # 6. compare the two runs
    text = _run([cli, "compare", "out/lab1", "out/lab2", "--labels", "paper", "tuned", "--out", "cmp"], ros_env, work)
    assert "| paper |" in text and "| tuned |" in text
    assert (work / "cmp/compare.png").stat().st_size > 10_000
