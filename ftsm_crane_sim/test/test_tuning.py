"""Gain tuning: the search improves ITSE, the constraints are penalised, the result loads as it is."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.law import ControllerConfig, Gains, Law
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.simulator import Scenario, simulate
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.tuning import (
    INVALID_FITNESS,
    LIMIT_WEIGHT,
    SWING_BAND,
    VOLTAGE_OFFSET,
    Objective,
    Robust,
    TuningProblem,
    confidence_variants,
    evaluate,
    goal_problem,
    pareto_front,
    plant_variants,
    tune,
)

POOR = {"k1": 2.0, "k2": 1.0, "alpha1": 0.3, "alpha2": 0.1, "beta1": 0.2, "beta2": 0.1}
SHORT = Scenario(duration=6.0, dt=2e-3)  # the tuning run of the tests: 1.5 m step
PAPER = Objective.paper()


def itse(sc: Scenario, cfg: ControllerConfig) -> float:
    """ITSE of the scalar simulator: an independent check of the batch's fitness."""
    r = simulate(replace(sc, controller=cfg))
    return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=sc.target, start=sc.x0).itse


@pytest.mark.timeout(120)
def test_seeded_tuning_from_poor_gains_beats_the_start_and_table_1(tmp_path: Path) -> None:
    out = tmp_path / "tuned.yaml"
    sets = [a for name, v in POOR.items() for a in ("--set", f"{name}={v}")]
    rc = main(["tune", "--objective", "paper", "--duration", "6", "--dt", "0.002", "--population", "12",
               "--generations", "6", "--seed", "1", "--quiet", "--out", str(out), *sets])
    assert rc == 0
    params = load_ros_params(out)
    tuned = controller_config_from_params(params)  # what `simulate --params` and the controller node build
    _assert_the_controller_node_accepts(params)
    assert tuned.gains.law is Law.FTSM
    assert (tuned.gains.q1, tuned.gains.p1, tuned.gains.eta, tuned.gains.K) == (9, 11, 0.5, 1.0)
    start = replace(ControllerConfig(), gains=Gains(**POOR))
    j_tuned, j_start, j_table1 = itse(SHORT, tuned), itse(SHORT, start), itse(SHORT, ControllerConfig())
    assert j_tuned < j_start
    assert j_tuned < j_table1
    assert (tmp_path / "tuned_convergence.png").stat().st_size > 10_000
    assert "Fitness (1 x ITSE + penalties)" in out.read_text()


def _assert_the_controller_node_accepts(params: dict[str, object]) -> None:
    """Every written parameter is one the node declares, within its declared range or choices."""
    from ftsm_crane_control.nodes.ros_params import CONTROLLER_SPECS, build_controller

    specs = {spec.name: spec for spec in CONTROLLER_SPECS}
    for name, value in params.items():
        spec = specs[name]
        if spec.lo is not None and spec.hi is not None:
            assert spec.lo <= value <= spec.hi, name  # type: ignore[operator]
        if spec.choices:
            assert value in spec.choices, name
    build_controller(params)


def _tiny_problem(**kw: object) -> TuningProblem:
    """A 2 s run on ITSE alone (there the search moves off the paper's gains within a few generations)."""
    return TuningProblem(scenario=Scenario(duration=2.0, dt=5e-3), **{"objective": PAPER, **kw})  # type: ignore[arg-type]


def test_same_seed_same_result_and_history_is_monotonic() -> None:
    a = tune(_tiny_problem(), population=6, generations=3, seed=7)
    b = tune(_tiny_problem(), population=6, generations=3, seed=7)
    c = tune(_tiny_problem(), population=6, generations=3, seed=8)
    assert a.gains == b.gains and a.fitness == b.fitness
    assert a.gains != c.gains
    best = [g.best for g in a.history]
    assert best == sorted(best, reverse=True)
    assert len(a.history) == 4 and a.history[-1].evaluations == 24
    assert a.fitness <= a.start_fitness


def test_fitness_threshold_stops_early() -> None:
    r = tune(_tiny_problem(), population=6, generations=50, seed=1, fitness_threshold=1e3)
    assert r.stopped_by == "threshold"
    assert len(r.history) == 2  # the initial population and one generation


def test_fitness_is_the_itse_of_the_scalar_simulator() -> None:
    pb = TuningProblem(scenario=SHORT, objective=PAPER)
    table1 = [getattr(Gains(), n) for n in pb.names]
    scaled = [v * 1.3 for v in table1]
    ev = evaluate(pb, [table1, scaled])
    assert ev.rejected == (None, None)
    assert ev.fitness[0] == pytest.approx(itse(SHORT, ControllerConfig()), rel=1e-9)
    assert ev.fitness[1] == pytest.approx(itse(SHORT, pb.config(scaled)), rel=1e-9)


def test_rejected_gains_get_the_invalid_fitness_with_the_reason() -> None:
    pb = TuningProblem(scenario=SHORT)
    # k1 = k2; k1 l close to k2 cos(theta) (condition 14); and a valid one
    ev = evaluate(pb, [[5.0, 5.0, 1, 0.1, 1, 0.1], [5.0, 4.9, 1, 0.1, 1, 0.1], [6.8, 5.4, 1.75, 0.01, 0.8, 0.4]])
    assert ev.fitness[0] == ev.fitness[1] == INVALID_FITNESS
    assert "k1 and k2 must differ" in (ev.rejected[0] or "")
    assert "condition (14)" in (ev.rejected[1] or "")
    assert ev.rejected[2] is None and ev.fitness[2] < 10.0
    assert math.isnan(ev.itse[0, 0]) and np.isfinite(ev.itse[2, 0])


def test_voltage_limit_penalises_by_the_excess() -> None:
    table1 = [6.8, 5.4, 1.75, 0.01, 0.8, 0.4]  # peaks near 8.5 V on this run
    loose = evaluate(TuningProblem(scenario=SHORT, objective=PAPER, voltage_limit=9.5), [table1])
    tight = evaluate(TuningProblem(scenario=SHORT, objective=PAPER, voltage_limit=6.0), [table1])
    tighter = evaluate(TuningProblem(scenario=SHORT, objective=PAPER, voltage_limit=5.0), [table1])
    peak = loose.peak_voltage[0, 0]
    assert 6.0 < peak < 9.5
    assert loose.fitness[0] == pytest.approx(loose.itse[0, 0])
    assert tight.fitness[0] == pytest.approx(tight.itse[0, 0] + VOLTAGE_OFFSET + 100.0 * (peak - 6.0))
    assert tighter.fitness[0] > tight.fitness[0] > VOLTAGE_OFFSET


def test_robust_fitness_is_the_worst_or_mean_over_the_plant_variants() -> None:
    variants = plant_variants(CraneParams(), PlantOptions(), rope_lengths=[0.8, 1.2], deadbands=[0.0, 1.0])
    assert len(variants) == 4
    table1 = [[6.8, 5.4, 1.75, 0.01, 0.8, 0.4]]
    worst = evaluate(TuningProblem(scenario=SHORT, robust=Robust.WORST, variants=variants, objective=PAPER), table1)
    mean = evaluate(TuningProblem(scenario=SHORT, robust="mean", variants=variants, objective=PAPER), table1)  # type: ignore[arg-type]
    per_plant = [itse(replace(SHORT, plant_crane=v.crane, plant=v.options), ControllerConfig()) for v in variants]
    np.testing.assert_allclose(worst.itse[0], per_plant, rtol=1e-9)
    assert worst.fitness[0] == pytest.approx(max(per_plant), rel=1e-9)
    assert mean.fitness[0] == pytest.approx(float(np.mean(per_plant)), rel=1e-9)
    # the shorter rope swings more: the worst plant is not the nominal one
    assert max(per_plant) > itse(SHORT, ControllerConfig())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bounds": {"k1": (0.0, 5.0)}}, "0 < low < high"),
        ({"bounds": {"K": (0.1, 5.0)}}, "unknown gain"),
        ({"voltage_limit": -1.0}, "positive number of volts"),
        ({"robust": Robust.WORST}, "at least one plant variant"),
        ({"robust": "best"}, "robust must be one of"),
        ({"variants": plant_variants(CraneParams(), PlantOptions(), rope_lengths=[0.9])}, "only used by robust"),
    ],
)
def test_problem_validation(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _tiny_problem(**kwargs)


def test_tune_argument_checks() -> None:
    with pytest.raises(ValueError, match="population"):
        tune(_tiny_problem(), population=4, generations=1)
    with pytest.raises(ValueError, match="outside its bounds"):
        tune(_tiny_problem(bounds={"k1": (10.0, 20.0)}), population=5, generations=1)
    with pytest.raises(ValueError, match="plant variant l=-1"):
        plant_variants(CraneParams(), PlantOptions(), rope_lengths=[-1.0])


def test_cli_errors_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "--rope-lengths", "0.8,1.2", "--quiet"]) == 2
    assert "need --robust worst or mean" in capsys.readouterr().err
    assert main(["tune", "--bounds", "k1=5", "--quiet"]) == 2
    assert "NAME=LOW:HIGH" in capsys.readouterr().err


def test_chattering_weight_adds_the_total_variation_of_u() -> None:
    table1 = [[6.8, 5.4, 1.75, 0.01, 0.8, 0.4]]
    plain = evaluate(TuningProblem(scenario=SHORT, objective=PAPER), table1)
    weighted = evaluate(TuningProblem(scenario=SHORT, objective=replace(PAPER, chattering=1e-3)), table1)
    r = simulate(SHORT)
    tv = compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref).chattering
    assert weighted.chattering[0, 0] == pytest.approx(tv, rel=1e-9)
    assert weighted.fitness[0] == pytest.approx(plain.fitness[0] + 1e-3 * tv, rel=1e-9)
    with pytest.raises(ValueError, match="weight chattering must be a number >= 0"):
        Objective(chattering=-1.0)


def test_crane_objective_adds_residual_swing_and_swing_settling_as_the_metrics_measure_them() -> None:
    table1 = [[6.8, 5.4, 1.75, 0.01, 0.8, 0.4]]
    crane = evaluate(TuningProblem(scenario=SHORT), table1)
    paper = evaluate(TuningProblem(scenario=SHORT, objective=PAPER), table1)
    r = simulate(SHORT)
    m = compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref)
    assert crane.residual_swing[0, 0] == pytest.approx(m.residual_swing, rel=1e-12)
    late = np.nonzero(np.abs(r.theta) > SWING_BAND)[0]
    assert crane.swing_settling[0, 0] == pytest.approx(r.t[late[-1] + 1], rel=1e-12)
    o = Objective()
    expected = (o.itse * m.itse + o.residual_swing * m.residual_swing + o.swing_settling * r.t[late[-1] + 1]
                + o.chattering * m.chattering)
    assert crane.fitness[0] == pytest.approx(expected, rel=1e-6)
    assert crane.fitness[0] > paper.fitness[0]


def test_residual_swing_and_chattering_limits_penalise_by_the_relative_excess() -> None:
    table1 = [[6.8, 5.4, 1.75, 0.01, 0.8, 0.4]]
    free = evaluate(TuningProblem(scenario=SHORT), table1)
    rs, tv = free.residual_swing[0, 0], free.chattering[0, 0]
    ok = evaluate(TuningProblem(scenario=SHORT, residual_swing_limit=2 * rs, chattering_limit=2 * tv), table1)
    assert ok.fitness[0] == pytest.approx(free.fitness[0])
    swing = evaluate(TuningProblem(scenario=SHORT, residual_swing_limit=0.5 * rs), table1)
    assert swing.fitness[0] == pytest.approx(free.fitness[0] + VOLTAGE_OFFSET + LIMIT_WEIGHT * 1.0)
    chat = evaluate(TuningProblem(scenario=SHORT, chattering_limit=0.5 * tv), table1)
    assert chat.fitness[0] == pytest.approx(free.fitness[0] + VOLTAGE_OFFSET + LIMIT_WEIGHT * 1.0)


def test_pareto_front_is_the_non_dominated_set() -> None:
    pts = [[1, 5, 1], [2, 4, 1], [3, 3, 3], [2, 6, 1], [1, 5, 1.5], [0.5, 9, 9]]
    assert pareto_front(pts).tolist() == [0, 1, 2, 5]


def test_confidence_box_corners_and_faces() -> None:
    box = confidence_variants(CraneParams(), PlantOptions(), {"l": (0.9, 0.01), "mp": (2.0, 0.1)}, z=2.0)
    assert len(box) == 5 and box[0].label == "centre" and box[0].crane.l == 0.9
    np.testing.assert_allclose(sorted((v.crane.l, v.crane.mp) for v in box[1:]),
                               [(0.88, 1.8), (0.88, 2.2), (0.92, 1.8), (0.92, 2.2)], rtol=1e-12)
    many = {n: (v, 0.01 * v) for n, v in (("l", 1.0), ("mp", 2.0), ("mc", 3.0), ("friction_fc", 0.5),
                                          ("deadband", 0.4))}
    faces = confidence_variants(CraneParams(), PlantOptions(friction=True, friction_fs=0.8), many)
    assert len(faces) == 1 + 2 * 5


def test_cli_pareto_writes_table_plot_and_the_chosen_point(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.yaml"
    rc = main(["tune", "--duration", "3", "--dt", "0.005", "--population", "6", "--generations", "2", "--seed", "1",
               "--quiet", "--pareto", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Pareto front" in text and "| # | ITSE | TV(u) [V] | residual swing [rad] |" in text
    assert (tmp_path / "p_pareto.png").stat().st_size > 10_000
    assert (tmp_path / "p_pareto.md").read_text().count("\n") >= 3
    controller_config_from_params(load_ros_params(out))


def test_cli_plant_from_identify_json_tunes_on_its_confidence_box(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"l": {"value": 0.85, "stderr": 0.005}, "mp": {"value": 2.0, "stderr": 0.02},
                               "x0": {"value": 0.0, "stderr": 1e-4}, "_fit": {"rms_x": 1e-4}}))
    out = tmp_path / "r.yaml"
    rc = main(["tune", "--duration", "2", "--dt", "0.005", "--population", "5", "--generations", "1", "--quiet",
               "--plant-from", str(fit), "--robust", "worst", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "l=0.8402, mp=1.961" in text and "centre" in text  # the box's corners, value -+ 1.96 stderr
    assert "robust worst (5 plant(s))" in out.read_text()


def test_spread_keeps_the_initial_population_near_the_start() -> None:
    pb = _tiny_problem()
    r = tune(pb, population=6, generations=1, seed=3, spread=0.1)
    first = r.archive.gains[:6]
    ratio = np.log10(first / pb.start)
    assert np.all(np.abs(ratio) <= 0.1 + 1e-12)
    with pytest.raises(ValueError, match="spread must be a positive number of decades"):
        tune(pb, population=6, generations=1, spread=0.0)


def test_goal_limits_are_the_start_gains_worst_case_over_the_plant_set() -> None:
    variants = plant_variants(CraneParams(), PlantOptions(), rope_lengths=[0.8, 1.2], deadbands=[0.0, 1.0])
    pb = goal_problem(TuningProblem(scenario=SHORT, robust=Robust.WORST, variants=variants, voltage_limit=9.0))
    assert pb.objective == PAPER and pb.voltage_limit == 9.0
    start = evaluate(pb, [pb.start])
    assert pb.residual_swing_limit == pytest.approx(np.max(start.residual_swing[0]), rel=1e-12)
    assert pb.chattering_limit == pytest.approx(np.max(start.chattering[0]), rel=1e-12)
    assert start.fitness[0] == pytest.approx(np.max(start.itse[0]))  # the start meets its own limits: no penalty
    kept = goal_problem(TuningProblem(scenario=SHORT), chattering_limit=123.0)
    assert kept.chattering_limit == 123.0 and kept.residual_swing_limit is not None


@pytest.mark.timeout(120)
def test_default_objective_is_the_goal_and_its_result_meets_it(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Least ITSE with no more residual swing and TV(u) than the start (Table 1) gains, checked on
    the written file's gains against the start, as docs/results checks the paper's."""
    out = tmp_path / "goal.yaml"
    rc = main(["tune", "--duration", "6", "--dt", "0.002", "--population", "10", "--generations", "6", "--seed", "1",
               "--quiet", "--out", str(out)])
    assert rc == 0
    assert "goal: least ITSE with residual swing <=" in capsys.readouterr().out
    tuned = controller_config_from_params(load_ros_params(out))
    pb = goal_problem(TuningProblem(scenario=SHORT))
    ev = evaluate(pb, [pb.start, [getattr(tuned.gains, n) for n in pb.names]])
    assert ev.itse[1, 0] < ev.itse[0, 0]
    assert ev.residual_swing[1, 0] <= ev.residual_swing[0, 0] * (1 + 1e-9)
    assert ev.chattering[1, 0] <= ev.chattering[0, 0] * (1 + 1e-9)
    assert ev.itse[0, 0] == pytest.approx(itse(SHORT, ControllerConfig()), rel=1e-9)


def test_identify_json_lies_on_the_base_file_identify_was_given(tmp_path: Path) -> None:
    from ftsm_crane_control.core.resources import config_path
    from ftsm_crane_sim.core.config import SIM_SCHEMA
    from ftsm_crane_sim.tools.cmd_tune import load_identified

    lab = config_path("ftsm_crane_sim", "lab_crane.yaml")
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"l": {"value": 0.9, "stderr": 0.01}, "friction_fc": {"value": 0.2, "stderr": 0.02}}))
    sim, box = load_identified(fit, lab)
    base = SIM_SCHEMA.read_file(lab)
    assert sim["crane.l"] == 0.9 and sim["plant.friction_fc"] == 0.2 and box == {"l": (0.9, 0.01),
                                                                               "friction_fc": (0.2, 0.02)}
    assert sim["plant.u_sat"] == base["plant.u_sat"] and sim["sensors.enabled"] is True  # the rest: the lab's
    with pytest.raises(ValueError, match="already gives the whole plant"):
        load_identified(lab, lab)


def test_confidence_box_keeps_stiction_above_coulomb_and_a_deadband_at_zero_or_more() -> None:
    opts = PlantOptions(friction=True, friction_fc=0.16, friction_fs=0.2, deadband=0.2)
    box = confidence_variants(CraneParams(), opts, {"friction_fc": (0.16, 0.03), "deadband": (0.2, 0.15)})
    assert min(v.options.deadband for v in box) == 0.0  # 0.2 - 1.96 x 0.15 < 0: the deadband off
    for v in box:  # fs / fc stays 1.25, as identify fits them, so the upper corner stays valid
        assert v.options.friction_fs == pytest.approx(1.25 * v.options.friction_fc)
    assert max(v.options.friction_fc for v in box) == pytest.approx(0.16 + 1.959963984540054 * 0.03)


def test_a_confidence_interval_reaching_an_invalid_value_keeps_its_valid_half() -> None:
    # Coulomb friction 0.3 +- 0.2 N at z = 1.96 reaches below 0, which no plant can have
    opts = PlantOptions(friction=True)
    box = confidence_variants(CraneParams(), opts, {"friction_fc": (0.3, 0.2), "l": (1.0, 0.01)})
    fcs = sorted({v.options.friction_fc for v in box})
    assert fcs[0] == 0.3 and fcs[-1] == pytest.approx(0.3 + 1.959963984540054 * 0.2)
    assert {v.crane.l for v in box} > {1.0}, "the other parameter still spans its whole interval"
