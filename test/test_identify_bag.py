"""`ftsm-crane identify` on a bag that the real `crane_recorder` wrote from real `crane_sim` and
`ftsm_controller` processes: the hidden rope length and payload are found within their intervals.

The crane: the shipped simulator file with a hidden rope length and payload, potentiometers on a
12-bit ADC with 1 count of noise (cart 0.56 mm, swing 1.15 mrad per count) and a 12-bit DAC; the
controller runs its nominal model (l = 1 m, mp = 2.24 kg) on the paper's 1.5 m step. Lockstep makes
the run deterministic (one plant step per command, each command held over its period, which is
what identify's replay assumes). identify knows what a lab knows (sensors, DAC) from a file with
the nominal l and mp, its starting point.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from std_msgs.msg import Float64

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.config import SIM_SCHEMA
from ftsm_crane_sim.tools.bag_reader import read_trace

pytestmark = [pytest.mark.ros]

CTRL_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
SIM_YAML = config_path("ftsm_crane_sim", "crane_sim.yaml")
HIDDEN = {"l": 0.85, "mp": 1.6}  # [m], [kg]: the crane the controller's model does not know
DURATION = 8.0  # [s] the move and 4 s of residual swing


def _sim_file(path: Path, crane: dict[str, float]) -> Path:
    doc = yaml.safe_load(SIM_YAML.read_text())
    p = doc["/**"]["ros__parameters"]
    p["crane"].update(crane)
    p["plant"]["dac_bits"] = 12
    p["sensors"].update(enabled=True, adc_bits=12, noise_counts=1.0)
    p["seed"] = 7
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.timeout(180)
def test_identify_finds_the_hidden_rope_and_payload_from_a_recorded_bag(start_node: Any, probe: Any,
                                                                        ros_env: dict[str, str],
                                                                        tmp_path: Path) -> None:
    hidden = _sim_file(tmp_path / "hidden.yaml", HIDDEN)
    known = _sim_file(tmp_path / "known.yaml", {})  # the lab's file: sensors and DAC, nominal l and mp
    bag = tmp_path / "run"
    ctrl = start_node("ftsm_controller", params_file=CTRL_YAML, params={
        "enabled": True, "initial_target": 1.5, "reference": "step", "qos_depth": 1000, "state_timeout": 5.0})
    rec = start_node("crane_recorder", params={"bag": str(bag)})
    # the recorder must hear the first command: wait until it and the probe match the controller
    probe.collect(Float64, itf.VOLTAGE_CMD)
    probe.spin_until(lambda: probe.matched(itf.VOLTAGE_CMD) >= 1
                     and probe.node.count_subscribers(itf.VOLTAGE_CMD) >= 2, 20.0,
                     "the recorder on voltage_cmd", lambda: ctrl.describe() + rec.describe())
    sim = start_node("crane_sim", params_file=hidden, params={
        "mode": "lockstep", "duration": DURATION, "wait_for_subscribers": 2, "qos_depth": 1000,
        "lockstep_timeout": 5.0})
    assert probe.wait_exit(sim, 120.0) == 0, sim.describe()
    probe.spin_for(0.5)  # the last command in flight to the recorder
    assert rec.stop(15.0) == 0, rec.describe()

    trace = read_trace(bag)
    assert len(trace.t) >= DURATION / 0.005 and max(trace.x) > 1.3, "the bag holds the whole move"
    fit = tmp_path / "fit.json"
    out = tmp_path / "fitted.yaml"
    cp = subprocess.run([str(Path(sys.executable).parent / "ftsm-crane"), "identify", str(bag), "--fit", "l",
                         "--fit", "mp", "--sim-params", str(known), "--json", str(fit), "--out", str(out)],
                        env=ros_env, capture_output=True, text=True, timeout=120)
    assert cp.returncode == 0, cp.stdout + cp.stderr
    est = json.loads(fit.read_text())
    report = cp.stdout
    for name, truth in HIDDEN.items():
        value, se = est[name]["value"], est[name]["stderr"]
        # 95 % interval: the estimate's own claim of accuracy, checked against the truth
        assert abs(value - truth) <= 1.959963984540054 * se, f"{name}: {value} +- {se} vs {truth}\n{report}"
        # and informative: a reading error of 0.56 mm / 1.15 mrad rms (quantisation + 1 count of noise)
        # over 1600 samples of a move that swings 0.3 rad puts both within 0.5 % (measured: l 0.003 %,
        # mp 0.09 %; standard errors 0.03 % and 0.08 %), a 95 % interval within +-1 % for l, +-5 % for mp
        assert abs(value - truth) <= 0.005 * truth, f"{name}: {value} vs {truth}\n{report}"
        assert 1.96 * se <= {"l": 0.01, "mp": 0.05}[name] * truth, f"{name}: stderr {se}\n{report}"
    fitted = SIM_SCHEMA.read_file(out)  # what crane_sim and simulate --sim-params load
    assert fitted["crane.l"] == pytest.approx(est["l"]["value"], rel=1e-5)
    assert fitted["crane.mp"] == pytest.approx(est["mp"]["value"], rel=1e-5)
    print(report)
