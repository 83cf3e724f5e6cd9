"""Plant identification: hidden parameter sets recovered from recordings, identifiability, the CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_bag import write_run

from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.config import plant_from_params
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.core.simulator import Scenario, SimResult, simulate
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.identify import Estimate, Identification, Recording, identify, recording_from_columns, replay

HIDDEN = CraneParams(l=0.83, mp=1.7, mc=3.1)  # the crane the recordings come from
HIDDEN_PLANT = PlantOptions(friction=True, friction_fc=0.6, friction_fs=0.8, deadband=0.4, dac_bits=12)
KNOWN_PLANT = PlantOptions(friction=True, dac_bits=12, deadband=0.3)  # what the fit starts from
TRUTH = {"l": 0.83, "mp": 1.7, "mc": 3.1, "friction_fc": 0.6, "deadband": 0.4, "theta_offset": 0.02}


def _recorded(res: SimResult, sensors: SensorOptions | None = None, seed: int = 0,
              theta_offset: float = 0.0) -> Recording:
    """What crane_sim publishes: the positions through the potentiometers when they are on."""
    cols = res.columns()
    x, th = cols["x"], cols["theta"] + theta_offset
    if sensors is not None:
        noise = np.random.default_rng(seed).normal(0.0, sensors.noise_counts, size=(len(x), 2))
        read = np.array([sensors.measure(a, b, n1, n2) for a, b, n1, n2 in zip(x, th, *noise.T, strict=True)])
        x, th = read[:, 0], read[:, 1]
    return recording_from_columns({**cols, "x": x, "theta": th})


def test_replay_with_the_true_plant_reproduces_the_run() -> None:
    res = simulate(Scenario(plant_crane=HIDDEN, plant=HIDDEN_PLANT, duration=3.0, dt=2e-3))
    xs, ths = replay(_recorded(res), HIDDEN, HIDDEN_PLANT)
    np.testing.assert_allclose(xs, res.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ths, res.theta, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("names", "crane", "plant", "start_plant", "theta_offset"), [
    (["l", "mp", "mc"], HIDDEN, PlantOptions(), PlantOptions(), 0.0),
    (["l", "mp", "mc", "friction_fc", "deadband"], HIDDEN, HIDDEN_PLANT, KNOWN_PLANT, 0.0),
    (["l", "theta_offset"], CraneParams(l=0.83), PlantOptions(), PlantOptions(), 0.02),
], ids=["masses", "friction-deadband", "swing-offset"])
def test_noise_free_recording_recovers_hidden_parameters_within_1_percent(
    names: list[str], crane: CraneParams, plant: PlantOptions, start_plant: PlantOptions, theta_offset: float
) -> None:
    res = simulate(Scenario(plant_crane=crane, plant=plant, duration=5.0, dt=2e-3))
    ident = identify(_recorded(res, theta_offset=theta_offset), names, crane=CraneParams(), options=start_plant)
    for name in names:
        e = ident[name]
        assert e.identifiable, ident.warnings
        assert abs(e.value - TRUTH[name]) <= 0.01 * abs(TRUTH[name]), (name, e)
    assert ident.rms_x < 1e-3 and ident.rms_theta < 1e-3
    assert ident.rms_x < ident.rms_x_start


def test_noisy_quantised_recordings_with_friction_intervals_cover_the_truth() -> None:
    """Sensor noise (1 count), 12-bit ADC and DAC, LuGre friction, deadband: the share of true values
    inside the reported 95 % intervals, over seeded runs, must be most of them."""
    sensors = SensorOptions(enabled=True, noise_counts=1.0)
    names = ["l", "mp", "mc", "friction_fc", "deadband"]
    inside = total = 0
    for seed in range(5):
        res = simulate(Scenario(plant_crane=HIDDEN, plant=HIDDEN_PLANT, sensors=sensors, duration=4.0, dt=2e-3,
                                seed=seed))
        ident = identify(_recorded(res, sensors, seed=100 + seed), names, crane=CraneParams(), options=KNOWN_PLANT)
        for name in names:
            lo, hi = ident[name].interval
            inside += lo <= TRUTH[name] <= hi
            total += 1
            assert abs(ident[name].value - TRUTH[name]) <= 0.05 * TRUTH[name], (seed, ident[name])
    print(f"true values inside the 95 % intervals: {inside} of {total}")
    assert inside >= 0.8 * total, f"only {inside} of {total} true values inside the reported 95 % intervals"


def test_motor_constants_that_only_act_together_are_reported_not_identifiable() -> None:
    res = simulate(Scenario(duration=3.0, dt=2e-3))
    ident = identify(_recorded(res), ["kT", "Ra"], crane=CraneParams(kT=0.06))
    assert not ident["kT"].identifiable and not ident["Ra"].identifiable
    assert any("rank-deficient" in w and "Ra, kT" in w for w in ident.warnings), ident.warnings
    # the combination a = kT / (Ra r) the data fix is still right
    assert ident.crane.a == pytest.approx(CraneParams().a, rel=1e-6)


def test_friction_from_a_run_that_never_stops_is_not_identifiable() -> None:
    """A constant 3 V push: the cart accelerates to its back-EMF speed and never comes back to rest."""
    res = simulate(Scenario(plant=HIDDEN_PLANT, duration=2.0, dt=2e-3))
    cols = res.columns()
    t = cols["t"]
    from ftsm_crane_sim.core.plant import Plant

    plant = Plant(CraneParams(), HIDDEN_PLANT, dt=2e-3)
    states = [plant.state] + [plant.step(3.0) for _ in t[1:]]
    rec = recording_from_columns({"t": t, "x": np.array([s.x for s in states]),
                                  "theta": np.array([s.theta for s in states]),
                                  "x_dot": np.array([s.x_dot for s in states]),
                                  "theta_dot": np.array([s.theta_dot for s in states]), "u": np.full(len(t), 3.0)})
    ident = identify(rec, ["friction_fc", "friction_fs"], options=replace(KNOWN_PLANT, deadband=0.4))
    assert any("never stops" in w and "friction_fs" in w for w in ident.warnings), ident.warnings


def test_unknown_names_and_irregular_recordings_are_refused() -> None:
    res = simulate(Scenario(duration=1.0, dt=2e-3))
    with pytest.raises(ValueError, match="cannot fit .*'rope'"):
        identify(_recorded(res), ["rope"])
    cols = res.columns()
    t = cols["t"].copy()
    t[50] = t[49]  # time stands still
    with pytest.raises(ValueError, match="times must increase"):
        recording_from_columns({**cols, "t": t})


def test_lost_samples_hold_the_command_and_leave_the_fit_unchanged() -> None:
    """A bag from a loaded machine misses samples; the MCU held the last command over them."""
    res = simulate(Scenario(plant_crane=CraneParams(l=0.83), duration=4.0, dt=2e-3))
    keep = np.random.default_rng(3).random(len(res.t)) > 0.3
    keep[0] = True
    cols = {k: v[keep] for k, v in res.columns().items()}
    rec = recording_from_columns(cols)
    assert len(rec) == len(res.t) and int(rec.seen.sum()) == int(keep.sum())
    held = np.maximum.accumulate(np.where(keep, np.arange(len(keep)), 0))
    np.testing.assert_array_equal(rec.u, res.u[held])
    ident = identify(rec, ["l"], crane=CraneParams())
    assert ident.samples == int(keep.sum())
    assert ident["l"].identifiable and abs(ident["l"].value - 0.83) < 0.01 * 0.83


def test_cli_csv_to_json_and_a_sim_params_file_simulate_loads(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    csv, js, out = tmp_path / "run.csv", tmp_path / "fit.json", tmp_path / "identified.yaml"
    assert main(["simulate", "--duration", "4", "--dt", "0.002", "--plant", "l=0.83", "--plant", "mc=3.1",
                 "--csv", str(csv)]) == 0
    capsys.readouterr()
    assert main(["identify", str(csv), "--fit", "l", "--fit", "mc", "--json", str(js), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "fit residual" in text and "l " in text
    fit = json.loads(js.read_text())
    assert fit["l"]["value"] == pytest.approx(0.83, rel=1e-3) and fit["l"]["stderr"] >= 0.0
    assert fit["mc"]["value"] == pytest.approx(3.1, rel=1e-3)
    crane, _ = plant_from_params(load_ros_params(out, "crane_sim"))
    assert crane.l == pytest.approx(0.83, rel=1e-3)
    assert "crane_sim" in yaml.safe_load(out.read_text())
    assert main(["simulate", "--duration", "1", "--sim-params", str(out)]) == 0


def test_cli_reads_a_recorder_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = simulate(Scenario(plant_crane=CraneParams(l=0.9), duration=3.0, dt=2e-3))
    write_run(tmp_path / "bag", res)
    js = tmp_path / "fit.json"
    assert main(["identify", str(tmp_path / "bag"), "--fit", "l", "--json", str(js)]) == 0
    assert json.loads(js.read_text())["l"]["value"] == pytest.approx(0.9, rel=1e-3)


def test_cli_bad_fit_name_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / "run.csv"
    assert main(["simulate", "--duration", "1", "--csv", str(csv)]) == 0
    capsys.readouterr()
    assert main(["identify", str(csv), "--fit", "rope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot fit" in err[0]


def test_json_layout_takes_numpy_values_from_the_fit() -> None:
    """The deadband scan gives a numpy bool and float64s: --json once crashed on them."""
    est = (Estimate("deadband", np.float64(0.89), np.float64(0.003), 0.2, "V", np.bool_(True)),
           Estimate("friction_fc", 0.04, math.inf, 0.11, "N", np.bool_(False)))
    ident = Identification(estimates=est, rms_x=np.float64(0.05), rms_theta=0.02, rms_x_start=0.27,
                           rms_theta_start=0.046, samples=np.int64(18987), condition=np.float64(3e3), warnings=(),
                           crane=CraneParams(), options=PlantOptions(), evaluations=10)
    doc = json.loads(json.dumps(ident.as_dict()))
    assert doc["deadband"] == {"value": 0.89, "stderr": 0.003, "unit": "V", "start": 0.2, "identifiable": True}
    assert doc["friction_fc"]["stderr"] is None and doc["friction_fc"]["identifiable"] is False
    assert doc["_fit"]["samples"] == 18987
