"""`ftsm-crane compare`: runs from CSVs (and bags) overlaid, and their metrics tabulated exactly."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ftsm_crane_control.core.interface import CONTROLLER_STATE_LABEL
from ftsm_crane_control.core.law import ControllerConfig, Gains, Law
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_sim.core.simulator import CSV_COLUMNS, Scenario, SimResult, simulate
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.reports import TABLE_COLUMNS, metrics_table
from ftsm_crane_sim.tools.runs import load_run, read_csv

LAWS = {
    "ftsm": ControllerConfig(),
    "tsm": ControllerConfig(gains=Gains(law=Law.TSM, beta1=0.7, k1=9.5, beta2=0.03, k2=4.4)),
    "smc": ControllerConfig(gains=Gains(law=Law.SMC, alpha1=1.45, alpha2=0.05, k1=4.2, k2=2.9)),
}
BASE = Scenario(duration=6.0, dt=2e-3)


@pytest.fixture(scope="module")
def results() -> dict[str, SimResult]:
    return {name: simulate(replace(BASE, controller=cfg)) for name, cfg in LAWS.items()}


@pytest.fixture()
def csvs(tmp_path: Path, results: dict[str, SimResult]) -> list[Path]:
    paths = []
    for name, res in results.items():
        res.to_csv(tmp_path / f"{name}.csv")
        paths.append(tmp_path / f"{name}.csv")
    return paths


def _table_rows(md: str) -> dict[str, list[str]]:
    lines = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| run ")]
    return {cells[0]: cells[1:] for cells in ([c.strip() for c in ln.strip("|").split(" | ")] for ln in lines)}


def test_compare_tabulates_each_runs_metrics(tmp_path: Path, csvs: list[Path], results: dict[str, SimResult],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp"
    assert main(["compare", *map(str, csvs), "--out", str(out), "--json", str(tmp_path / "m.json")]) == 0
    printed = capsys.readouterr().out
    md = (out / "metrics.md").read_text()
    rows = _table_rows(md)
    assert set(rows) == set(LAWS) and rows == _table_rows(printed)
    data = json.loads((tmp_path / "m.json").read_text())
    for name, res in results.items():
        m = compute_metrics(res.t, res.x, res.theta, res.x_dot, res.u, res.x_ref, target=1.5, start=0.0)
        for cell, (_, field, scale, fmt) in zip(rows[name], TABLE_COLUMNS, strict=True):
            assert cell == format(getattr(m, field) * scale, fmt), field
        # the CSV keeps 9 significant digits: the metrics agree to about that
        for field in ("ise", "itse", "iae", "peak_swing", "control_effort", "chattering"):
            assert data[name][field] == pytest.approx(getattr(m, field), rel=1e-6), field
    assert (out / "compare.png").stat().st_size > 20_000
    assert "![x, theta, u, S](compare.png)" in md


def test_the_table_tells_the_controllers_apart(tmp_path: Path, csvs: list[Path]) -> None:
    # Physics, not formatting: FTSM settles first (paper), and at 1 ms sgn(S) chatters, so u varies a lot.
    m = {p.stem: load_run(p).metrics() for p in csvs}
    assert m["ftsm"].settling_time < m["tsm"].settling_time
    assert m["ftsm"].settling_time < m["smc"].settling_time
    assert m["ftsm"].peak_voltage > m["tsm"].peak_voltage
    for v in m.values():
        assert v.chattering > 2.0 * v.peak_voltage  # more variation than one rise and fall
        assert v.control_effort > 0.0 and v.iae > 0.0


def test_labels_and_duplicate_names(tmp_path: Path, csvs: list[Path], capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp"
    assert main(["compare", str(csvs[0]), str(csvs[1]), "--labels", "A", "B|C", "--out", str(out)]) == 0
    rows = _table_rows((out / "metrics.md").read_text())
    assert set(rows) == {"A", "B\\|C"}
    assert main(["compare", str(csvs[0]), str(csvs[0]), "--out", str(out)]) == 0
    assert set(_table_rows((out / "metrics.md").read_text())) == {"ftsm", "ftsm (2)"}
    capsys.readouterr()
    assert main(["compare", str(csvs[0]), "--labels", "A", "B", "--out", str(out)]) == 2
    assert "one label per run" in capsys.readouterr().err


def test_csv_round_trip_and_bad_files(tmp_path: Path, results: dict[str, SimResult],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    res = results["ftsm"]
    res.to_csv(tmp_path / "a.csv")
    cols = read_csv(tmp_path / "a.csv")
    for name in CSV_COLUMNS:
        np.testing.assert_allclose(cols[name], getattr(res, name), rtol=1e-8, atol=1e-12)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,u\n0,0,0\n")
    with pytest.raises(ValueError, match="header must be t,x,theta"):
        load_run(bad)
    bad.write_text(",".join(CSV_COLUMNS) + "\n0,1,2\n")
    with pytest.raises(ValueError, match="10 numbers"):
        load_run(bad)
    assert main(["compare", str(tmp_path / "missing.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "folder").mkdir()
    with pytest.raises(ValueError, match="not a rosbag2 bag"):
        load_run(tmp_path / "folder")


def test_metrics_table_marks_undefined_values() -> None:
    t = np.linspace(0.0, 1.0, 11)
    m = compute_metrics(t, 0 * t, 0 * t, 0 * t, 0 * t, np.ones_like(t), start=0.0)  # never reaches 1 m
    assert math.isnan(m.settling_time)
    row = metrics_table([("stuck", m)]).splitlines()[-1]
    assert row.split(" | ")[4] == "—"


def _write_bag(path: Path, res: SimResult) -> None:
    """The run as the nodes publish it: state k, then its command and controller state (1 ms apart)."""
    from ftsm_crane_control.tools.bag_writer import CRANE_TOPIC_TYPES, BagWriter, typestore

    ts = typestore()

    def cdr(msgtype: str, **fields: object) -> bytes:
        return bytes(ts.serialize_cdr(ts.types[msgtype](**fields), msgtype))

    dims = [ts.types["std_msgs/msg/MultiArrayDimension"](label=CONTROLLER_STATE_LABEL, size=8, stride=8)]
    layout = ts.types["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
    with BagWriter(path) as bag:
        for topic in ("joint_states", "voltage_cmd", "controller_state"):
            bag.add_topic("/" + topic, CRANE_TOPIC_TYPES[topic])
        for k, t in enumerate(res.t.tolist()):
            sec = math.floor(t)
            stamp = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
            header = ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id="")
            log = 1_700_000_000 * 10**9 + k * 1_000_000
            bag.write("/joint_states", log, cdr(
                "sensor_msgs/msg/JointState", header=header, name=["cart", "swing"], effort=np.array([], dtype=float),
                position=np.array([res.x[k], res.theta[k]]), velocity=np.array([res.x_dot[k], res.theta_dot[k]])))
            bag.write("/voltage_cmd", log + 300_000, cdr("std_msgs/msg/Float64", data=float(res.u[k])))
            state = [t, res.x_ref[k], 0.0, res.s1[k], res.s2[k], res.S[k], res.u[k], 0.0]
            bag.write("/controller_state", log + 301_000, cdr("std_msgs/msg/Float64MultiArray", layout=layout,
                                                               data=np.array(state)))


def test_a_bag_and_the_csv_of_the_same_run_compare_equal(tmp_path: Path, results: dict[str, SimResult]) -> None:
    res = results["smc"]
    _write_bag(tmp_path / "smc_bag", res)
    res.to_csv(tmp_path / "smc.csv")
    out = tmp_path / "cmp"
    assert main(["compare", str(tmp_path / "smc_bag"), str(tmp_path / "smc.csv"), "--out", str(out)]) == 0
    rows = _table_rows((out / "metrics.md").read_text())
    assert rows["smc_bag"] == rows["smc"]
    bag_run = load_run(tmp_path / "smc_bag")
    np.testing.assert_array_equal(bag_run.u, res.u)
    np.testing.assert_allclose(bag_run.t, res.t, atol=1e-9)
