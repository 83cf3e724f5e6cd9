"""The paper's experiments on the lab crane: the preset loads everywhere, the figures and the table
come from the runs (the hardware-path run itself: test/test_experiments_hardware.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.nodes.virtual_mcu import load_setup
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.experiments import (
    LAWS,
    PAPER,
    Experiment,
    comparison_rows,
    figures,
    lab_crane_file,
    lab_params,
    run_in_process,
)
from ftsm_crane_sim.tools.runs import run_from_columns


def test_the_lab_crane_preset_has_what_a_bench_crane_adds_and_the_mcu_loads_it() -> None:
    params = lab_params()
    setup = load_setup(params)
    assert setup.plant.friction and setup.plant.deadband > 0.0 and setup.plant.dac_bits == 12
    assert setup.sensors.enabled and setup.sensors.noise_counts > 0.0
    assert setup.options.period_us == 1000  # the MCU's 1 kHz loop
    assert main(["simulate", "--duration", "1", "--sim-params", str(lab_crane_file())]) == 0


def _fake(law: str, ref: ReferenceKind, t_settle: float, swing: float) -> Experiment:
    t = np.arange(0.0, 8.0, 1e-3)
    x = np.where(t < t_settle, 1.5 * t / t_settle, 1.5)
    th = swing * np.sin(3 * t) * np.exp(-t)
    cols = {"t": t, "x": x, "theta": th, "x_dot": np.gradient(x, t), "theta_dot": np.gradient(th, t),
            "u": np.where(t < 1.0, 3.0, -1.0), "x_ref": np.full_like(t, 1.5), "s1": t * 0, "s2": t * 0, "S": t * 0}
    return Experiment(law, ref, run_from_columns(law, cols), "test")


def test_figures_and_the_comparison_table_are_computed_from_the_runs() -> None:
    exps = [_fake("ftsm", ReferenceKind.STEP, 4.9, 0.3), _fake("tsm", ReferenceKind.STEP, 5.4, 0.3),
            _fake("smc", ReferenceKind.STEP, 6.1, 0.3), _fake("ftsm", ReferenceKind.TRAPEZOID, 5.0, 0.02)]
    f = figures(exps)
    assert f["ftsm_settling"] == pytest.approx(exps[0].metrics().settling_time)
    assert f["ftsm_settling"] < f["tsm_settling"] < f["smc_settling"]
    assert f["trapezoid_u_min"] == -1.0 and f["trapezoid_u_max"] == 3.0
    rows = {r[0]: r for r in comparison_rows(f)}
    assert rows["step: settling order"][2] == "FTSM, TSM, SMC" and rows["step: settling order"][3] == "yes"
    assert rows["trapezoid: commanded voltage range"][3] == "yes"
    assert rows["step: FTSM settling (2 % band)"][1] == "5.00 s"


def test_in_process_twin_runs_every_law_on_the_preset() -> None:
    exps = run_in_process(lab_params(), references=(ReferenceKind.STEP,), duration=2.0)
    assert [e.law for e in exps] == list(LAWS)
    f = figures(exps)
    assert all(math.isfinite(f[f"{law}_itse"]) for law in LAWS)
    assert 0.0 < f["peak_swing"] < 0.5 and f["peak_speed"] < 2.0
    assert set(PAPER) >= {"ftsm_settling", "peak_speed", "peak_swing", "residual_swing"}
