"""`ftsm-crane calibrate`: least-squares potentiometer fit (eq. 41) from readings, the bridge's YAML out."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
import yaml

from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.config import load_ros_params
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.cmd_calibrate import BRIDGE_NODE, calibrate, read_readings

CART = Potentiometer(gain=1765.0, offset=143.0)
SWING = Potentiometer(gain=-902.0, offset=2101.0)  # a pot mounted the other way round


def readings_csv(path: Path, *, noise: float = 1.0, seed: int = 3, repeats: int = 4,
                 extra: list[str] | None = None) -> Path:
    rng = random.Random(seed)
    rows = ["# bench readings, 2026-12-13", "joint,position,raw"]
    for k in range(11):
        x = 0.2 * k
        rows += [f"cart,{x:.3f},{CART.to_raw(x, rng.gauss(0.0, noise))}" for _ in range(repeats)]
    for k in range(-6, 7):
        th = 0.1 * k
        rows += [f"swing,{th:.3f},{SWING.to_raw(th, rng.gauss(0.0, noise))}" for _ in range(repeats)]
    path.write_text("\n".join(rows + (extra or [])) + "\n")
    return path


def test_fit_recovers_the_potentiometers_and_reports_the_residual(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    src = readings_csv(tmp_path / "r.csv", noise=1.5)
    out = tmp_path / "bridge.yaml"
    assert main(["calibrate", str(src), "--out", str(out)]) == 0
    params = load_ros_params(out, BRIDGE_NODE)
    assert set(params) == {"cart_gain", "cart_offset", "swing_gain", "swing_offset"}
    assert params["cart_gain"] == pytest.approx(CART.gain, rel=2e-3)
    assert params["cart_offset"] == pytest.approx(CART.offset, abs=2.0)
    assert params["swing_gain"] == pytest.approx(SWING.gain, rel=3e-3)
    assert params["swing_offset"] == pytest.approx(SWING.offset, abs=2.0)
    text = capsys.readouterr().out
    fits = {f.joint: f for f in calibrate(read_readings(src, adc_bits=12))}
    assert 1.0 < fits["cart"].fit.rms_residual < 2.2, "noise of 1.5 counts plus rounding"
    assert fits["cart"].rms_residual_si == pytest.approx(fits["cart"].fit.rms_residual / fits["cart"].fit.gain)
    assert f"{fits['cart'].fit.rms_residual:.3f}" in text and "m (rms / max)" in text and "rad (rms / max)" in text
    assert out.read_text().startswith("# serial_bridge potentiometer calibration")


def test_exact_readings_fit_exactly(tmp_path: Path) -> None:
    src = tmp_path / "r.csv"
    src.write_text("joint,position,raw\ncart,0,100\ncart,1,1100\ncart,2,2100\nswing,-0.5,1500\nswing,0.5,2500\n")
    fits = {f.joint: f.fit for f in calibrate(read_readings(src, adc_bits=12))}
    assert (fits["cart"].gain, fits["cart"].offset) == pytest.approx((1000.0, 100.0))
    assert (fits["swing"].gain, fits["swing"].offset) == pytest.approx((1000.0, 2000.0))
    assert fits["cart"].max_residual == pytest.approx(0.0, abs=1e-9)


def test_base_file_keeps_its_other_parameters(tmp_path: Path) -> None:
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump({BRIDGE_NODE: {"ros__parameters": {"port": "/dev/ttyUSB3", "cart_gain": 1.0,
                                                                      "voltage_max": 6.0}}}))
    out = tmp_path / "out.yaml"
    assert main(["calibrate", str(readings_csv(tmp_path / "r.csv")), "--out", str(out), "--base", str(base)]) == 0
    params = load_ros_params(out, BRIDGE_NODE)
    assert params["port"] == "/dev/ttyUSB3" and params["voltage_max"] == 6.0
    assert params["cart_gain"] == pytest.approx(CART.gain, rel=2e-3)


def test_one_potentiometer_alone_may_be_calibrated(tmp_path: Path) -> None:
    src = tmp_path / "r.csv"
    src.write_text("joint,position,raw\nswing,-0.4,1700\nswing,0.0,2050\nswing,0.4,2400\n")
    out = tmp_path / "out.yaml"
    assert main(["calibrate", str(src), "--out", str(out)]) == 0
    assert set(load_ros_params(out, BRIDGE_NODE)) == {"swing_gain", "swing_offset"}


@pytest.mark.parametrize(("content", "words"), [
    ("", "holds no readings"),
    ("joint,pos,raw\ncart,0,100\n", "missing \\['position'\\]"),
    ("joint,position,raw\ntrolley,0,100\n", "line 2: joint 'trolley' is neither"),
    ("joint,position,raw\ncart,zero,100\n", "line 2: position 'zero' and raw '100' must be numbers"),
    ("joint,position,raw\ncart,nan,100\n", "must be finite"),
    ("joint,position,raw\ncart,0,5000\ncart,1,1000\n", "outside the 12-bit ADC range"),
    ("joint,position,raw\ncart,0,100\ncart,2.2,4095\n", "sits at the ADC limit"),
    ("joint,position,raw\ncart,0.5,1000\ncart,0.5,1003\n", "only one position"),
    ("joint,position,raw\ncart,0,1000\ncart,1,1003\ncart,2,1005\n", "span only 5 counts"),
    ("joint,position,raw\ncart,0,100\ncart,1,1900\ncart,2,2000\ncart,3,3900\n", "not on a line"),
])
def test_unusable_readings_are_refused_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       content: str, words: str) -> None:
    src = tmp_path / "bad.csv"
    src.write_text(content)
    out = tmp_path / "out.yaml"
    assert main(["calibrate", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ftsm-crane calibrate: error: ")
    assert __import__("re").search(words, err), err
    assert not out.exists(), "nothing is written from unusable data"


def test_max_rms_raises_the_linearity_limit(tmp_path: Path) -> None:
    src = tmp_path / "r.csv"
    src.write_text("joint,position,raw\ncart,0,100\ncart,1,1150\ncart,2,2000\ncart,3,3100\n")
    assert main(["calibrate", str(src), "--out", str(tmp_path / "a.yaml")]) == 2
    assert main(["calibrate", str(src), "--out", str(tmp_path / "b.yaml"), "--max-rms", "100"]) == 0


def test_a_base_without_the_bridge_section_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "ctrl.yaml"
    base.write_text(yaml.safe_dump({"ftsm_controller": {"ros__parameters": {"k1": 6.8}}}))
    assert main(["calibrate", str(readings_csv(tmp_path / "r.csv")), "--out", str(tmp_path / "o.yaml"),
                 "--base", str(base)]) == 2
    assert "no 'serial_bridge: ros__parameters:' section" in capsys.readouterr().err
