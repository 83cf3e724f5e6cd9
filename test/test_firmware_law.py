"""The C control law (firmware/ftsm_law.c) equals the Python core: on shared vectors and in closed loop.

Vectors (test/vectors/make_law_vectors.py, expectations from the public Python API) are checked
twice: by the strict-C99 host program firmware/test/test_ftsm_law.c, and in-process through the
ctypes wrapper `FirmwareLaw` that software-in-the-loop runs use. The tolerance and why it has that
size are at `make_law_vectors.TOL`. Then the compiled law closes the loop on the plant model in
place of `SlidingModeController` and must reproduce `simulate`.
"""

from __future__ import annotations

import ctypes
import importlib.util
import math
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import numpy.typing as npt
import pytest

from ftsm_crane_bridge.core import firmware
from ftsm_crane_bridge.core.firmware import (
    GUARD_SWING_LIMIT,
    GUARD_UNCONFIGURED,
    FirmwareError,
    FirmwareEstimator,
    FirmwareLaw,
    FirmwareLawSettings,
    reference_eval,
    volts_to_mv,
)
from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Gains, Guard, Law, Switching
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.core.simulator import Scenario, SimResult, simulate

FIRMWARE = Path(__file__).resolve().parents[1] / "ftsm_crane_bridge" / "firmware"
VECTORS = Path(__file__).resolve().parents[1] / "ftsm_crane_bridge" / "test" / "vectors"
# Closed-loop tolerance on the traces: a 1-ulp relative error injected into the measured cart
# position at every sample moves the 10 s traces by < 1e-14 (m, rad, m/s, rad/s) and u by < 2e-12 V
# (measured on this law, default gains, step and trapezoid, sgn and sat), so 1e-9 leaves three
# orders of magnitude for libm and kernel rounding and still fails on any change of the formula.
TRACE_ATOL = 1e-9  # [m, rad, m/s, rad/s]
VOLTAGE_ATOL = 1e-6  # [V]


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


vectors = _load("make_law_vectors", VECTORS / "make_law_vectors.py")


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    try:
        path = firmware.build_library(cache=tmp_path_factory.mktemp("fwcache"))
    except FirmwareError as exc:
        if "no C compiler" in str(exc):
            pytest.skip(str(exc))
        raise
    return firmware.load_library(path)


@pytest.fixture(scope="module")
def law_test(tmp_path_factory: pytest.TempPathFactory) -> Path:
    try:
        cc = firmware.find_compiler()
    except FirmwareError as exc:
        pytest.skip(str(exc))
    exe = tmp_path_factory.mktemp("lawtest") / "test_ftsm_law"
    cmd = [*cc, *firmware.CFLAGS, "-Wconversion", "-I", str(FIRMWARE), str(FIRMWARE / "ftsm_law.c"),
           str(FIRMWARE / "test" / "test_ftsm_law.c"), "-o", str(exe), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stderr}"
    assert result.stderr == "", f"compiler warnings:\n{result.stderr}"
    return exe


def run_c(exe: Path, path: Path) -> tuple[int, str, str]:
    result = subprocess.run([str(exe), str(path)], capture_output=True, text=True, timeout=120, check=False)
    return result.returncode, result.stdout, result.stderr


def test_c_program_agrees_with_fresh_python_vectors(law_test: Path, tmp_path: Path) -> None:
    lines = vectors.all_records()
    path = tmp_path / "law_vectors.txt"
    path.write_text("\n".join(lines) + "\n")
    rc, out, err = run_c(law_test, path)
    assert rc == 0, err[-4000:]
    match = re.search(r"checks=(\d+) failures=0", out)
    assert match, out
    per_record = {"CONST": 1, "CFG": 1, "UPD": 1, "LAW": 5, "TERMS": 4, "EST": 1, "REF": 3, "TARGET": 1, "STEP": 10,
                  "ADC": 10, "MV": 1}
    assert int(match[1]) == sum(per_record.get(line.split(" ", 1)[0], 0) for line in lines)


def test_committed_vectors_are_current_and_pass_in_c(law_test: Path, tmp_path: Path) -> None:
    committed = (VECTORS / "law_vectors.txt").read_text().splitlines()
    fresh = vectors.all_records(**vectors.COMMITTED)
    assert [line.split(" ", 1)[0] for line in committed] == [line.split(" ", 1)[0] for line in fresh], (
        "law_vectors.txt is stale: run python ftsm_crane_bridge/test/vectors/make_law_vectors.py")
    rc, _, err = run_c(law_test, VECTORS / "law_vectors.txt")
    assert rc == 0, err[-4000:]


def _bump(m: re.Match[str]) -> str:
    return f"{m[1]}{float(m[2]) * (1 + 1e-9) + 1e-9!r}"


@pytest.mark.parametrize(
    ("pattern", "complaint"),
    [(r"^(LAW(?: \S+){7} )(\S+)", "u"), (r"^(STEP(?: \S+){5} \S+ )(\S+)", "s1"),
     (r"^(ADC(?: \S+){3} )(\S+)", "u"),
     (r"^(EST \S+ \S+ )(\S+)", "estimated rate"), (r"^(REF(?: \S+){7} )(\S+)", "x_d")],
    ids=["law", "step", "adc", "estimator", "reference"],
)
def test_c_program_detects_a_difference_above_tolerance(law_test: Path, tmp_path: Path, pattern: str,
                                                        complaint: str) -> None:
    lines = vectors.all_records(configs=2, states=5, steps=20)
    index = next(i for i, line in enumerate(lines) if re.match(pattern, line))
    lines[index] = re.sub(pattern, _bump, lines[index])
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    rc, _, err = run_c(law_test, path)
    assert rc == 1
    assert f"line {index + 1}: {complaint}:" in err


# --- the same vectors in-process, through ctypes ----------------------------------------------


def _close(got: float, want: float) -> bool:
    if math.isnan(want):
        return math.isnan(got)
    return got == want or abs(got - want) <= vectors.TOL * max(1.0, abs(want))


def _settings_from(tokens: list[str]) -> FirmwareLawSettings:
    v = dict(zip(vectors.CONFIG_FIELDS, tokens, strict=True))
    g = Gains(law=list(Law)[int(v["law"])], switching=list(Switching)[int(v["switching"])],
              **{n: float(v[n]) for n in ("alpha1", "alpha2", "beta1", "beta2", "k1", "k2", "eta", "K", "phi")},
              **{n: int(v[n]) for n in ("q1", "p1", "q2", "p2")})
    model = CraneParams(**{n: float(v[n]) for n in ("mp", "mc", "l", "g", "kT", "kb", "Ra", "r")})
    ctrl = ControllerConfig(gains=g, model=model, u_max=float(v["u_max"]), theta_max=float(v["theta_max"]),
                            singularity_margin=float(v["singularity_margin"]), e_floor=float(v["e_floor"]))
    return FirmwareLawSettings(ctrl, track_min=float(v["track_min"]), track_max=float(v["track_max"]),
                               swing_limit=float(v["swing_limit"]),
                               velocity=VelocitySource.ESTIMATED if v["estimate_velocity"] == "1"
                               else VelocitySource.MEASURED,
                               ts=float(v["ts"]), velocity_cutoff_hz=float(v["cutoff_hz"]),
                               trapezoid_t1=float(v["trapezoid_t1"]), trapezoid_t2=float(v["trapezoid_t2"]))


def test_ctypes_wrapper_agrees_with_python_vectors(lib: ctypes.CDLL) -> None:
    law = FirmwareLaw(library=lib)
    est = FirmwareEstimator(1e-3, 50.0, library=lib)
    kinds = list(ReferenceKind)
    cal = (Potentiometer(1.0, 0.0), Potentiometer(1.0, 0.0))
    checked = 0
    bad: list[str] = []

    def check(n: int, got: tuple[float, ...], want: list[str]) -> None:
        nonlocal checked
        checked += 1
        if not all(_close(float(a), float(b)) for a, b in zip(got, want, strict=True)):
            bad.append(f"line {n}: ctypes {got} != python {want}")

    lines = vectors.all_records()
    for n, line in enumerate(lines, start=1):
        t = line.split()
        if t[0] in ("CFG", "UPD") and t[1] == "0":
            (law.configure if t[0] == "CFG" else law.update)(_settings_from(t[2:]))
        elif t[0] == "LAW":
            o = law.compute(*map(float, t[1:8]))
            check(n, (o.u, o.s1, o.s2, o.S, int(o.guard)), t[8:13])
        elif t[0] == "TERMS":
            check(n, law.terms(*map(float, t[1:4])), t[4:8])
        elif t[0] == "ESTI":
            est = FirmwareEstimator(float(t[1]), float(t[2]), library=lib)
        elif t[0] == "EST":
            check(n, (est.update(float(t[1]), float(t[2])),), t[3:4])
        elif t[0] == "REF":
            check(n, reference_eval(kinds[int(t[1])], *map(float, t[2:8]), library=lib), t[8:11])
        elif t[0] == "ENABLE":
            law.enable(t[1] == "1")
        elif t[0] == "RESET":
            law.reset()
        elif t[0] == "TARGET":
            try:
                law.set_target(kinds[int(t[1])], float(t[2]))
                accepted = 1
            except ValueError:
                accepted = 0
            check(n, (accepted,), t[3:4])
        elif t[0] == "STEP":
            o = law.step(*map(float, t[1:6]))
            check(n, (o.u, o.s1, o.s2, o.S, o.guard, o.x_ref, o.x_ref_dot, o.x_dot, o.theta_dot, o.voltage_mv),
                  t[6:16])
        elif t[0] == "CAL":
            cal = (Potentiometer(float(t[1]), float(t[2])), Potentiometer(float(t[3]), float(t[4])))
        elif t[0] == "ADC":
            o = law.step_adc(float(t[1]), int(t[2]), int(t[3]), *cal)
            check(n, (o.u, o.s1, o.s2, o.S, o.guard, o.x_ref, o.x_ref_dot, o.x_dot, o.theta_dot, o.voltage_mv),
                  t[4:14])
        elif t[0] == "MV":
            check(n, (volts_to_mv(float(t[1]), library=lib),), t[2:3])
    assert not bad, "\n".join(bad[:20])
    checked_kinds = ("LAW", "TERMS", "EST", "REF", "TARGET", "STEP", "ADC", "MV")
    assert checked == sum(line.split(" ", 1)[0] in checked_kinds for line in lines)


def test_refused_configuration_keeps_the_old_one(lib: ctypes.CDLL) -> None:
    good = FirmwareLawSettings()
    law = FirmwareLaw(good, library=lib)
    law.enable(True)
    before = law.compute(0.1, 0.05, 0.2, -0.1, 1.5)
    bad = FirmwareLawSettings(track_min=3.0, track_max=2.0)
    with pytest.raises(ValueError, match="track_min must be below track_max"):
        law.configure(bad)
    assert law.settings is good
    assert law.compute(0.1, 0.05, 0.2, -0.1, 1.5) == before


def test_unconfigured_law_outputs_zero(lib: ctypes.CDLL) -> None:
    law = FirmwareLaw(library=lib)
    law.enable(True)
    out = law.step(0.0, 0.5, 0.0, 0.0, 0.0)
    assert out.u == 0.0 and out.guard == GUARD_UNCONFIGURED


def test_guard_bits_match_the_python_numbers() -> None:
    header = (FIRMWARE / "ftsm_law.h").read_text()
    defined = {m[1]: int(m[2], 16) for m in re.finditer(r"#define FTSM_GUARD_(\w+) 0x([0-9A-Fa-f]+)u", header)}
    # every bit the MCU uses is law.Guard's; the host-only ones (stale, bad state, ...) it does not define
    expected = {g.name: int(g) for g in Guard if g.name and g.value and g.name in defined}
    expected |= {"DISABLED": itf.GUARD_DISABLED, "TRACK_LIMIT": itf.GUARD_TRACK_LIMIT,
                 "SWING_LIMIT": GUARD_SWING_LIMIT, "UNCONFIGURED": GUARD_UNCONFIGURED}
    assert defined == expected
    abi = re.search(r"#define FTSM_LAW_ABI_VERSION (\d+)u", header)
    assert abi and int(abi[1]) == firmware.ABI_VERSION == vectors.CONSTANTS["ABI_VERSION"]
    # the MCU's own bits do not collide with the controller node's
    assert not (GUARD_SWING_LIMIT | GUARD_UNCONFIGURED) & (itf.GUARD_STALE | itf.GUARD_BAD_STATE | 0xFF)


# --- closed loop: the compiled law in place of the Python one -----------------------------------


Columns = dict[str, npt.NDArray[np.float64]]


def run_with_firmware(sc: Scenario, lib: ctypes.CDLL, settings: FirmwareLawSettings | None = None) -> Columns:
    """`simulate`'s loop with the C law: sensors -> FirmwareLaw.step (or step_adc) -> plant, one period a step."""
    fw = FirmwareLaw(settings or FirmwareLawSettings(sc.controller, velocity=sc.velocity, ts=sc.dt,
                                                       velocity_cutoff_hz=sc.velocity_cutoff_hz,
                                                       trapezoid_t1=sc.trapezoid_t1, trapezoid_t2=sc.trapezoid_t2),
                     library=lib)
    fw.enable(True)
    fw.set_target(sc.reference, sc.target)
    plant = Plant(sc.plant_crane, sc.plant, dt=sc.dt, substeps=sc.substeps,
                  state=PlantState(x=sc.x0, theta=sc.theta0))
    sens = sc.sensors
    noise = np.random.default_rng(sc.seed).normal(0.0, sens.noise_counts, size=(sc.steps + 1, 2))
    rows = []
    for k in range(sc.steps + 1):
        t = k * sc.dt
        st = plant.state
        if sens.enabled:  # the MCU's path: ADC counts, calibrated in C
            ca, sa = sens.cart.to_raw(st.x, noise[k, 0]), sens.swing.to_raw(st.theta, noise[k, 1])
            o = fw.step_adc(t, ca, sa, sens.cart, sens.swing)
        else:
            o = fw.step(t, st.x, st.theta, st.x_dot, st.theta_dot)
        rows.append((t, st.x, st.theta, st.x_dot, st.theta_dot, o.u, o.x_ref, o.s1, o.s2, o.S))
        if k < sc.steps:
            plant.step(o.u)
    data = np.array(rows)
    return {name: data[:, i] for i, name in enumerate(("t", "x", "theta", "x_dot", "theta_dot", "u", "x_ref", "s1",
                                                        "s2", "S"))}


def trace_differences(c: Columns, py: SimResult) -> dict[str, float]:
    return {name: float(np.max(np.abs(c[name] - getattr(py, name))))
            for name in ("x", "theta", "x_dot", "theta_dot", "u", "x_ref", "s1", "s2", "S")}


def within(diff: dict[str, float]) -> bool:
    return all(v <= (VOLTAGE_ATOL if k == "u" else TRACE_ATOL) for k, v in diff.items())


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "ftsm_step_sgn": lambda: Scenario(),  # the paper's 1.5 m step, Table 1 gains
    "ftsm_trapezoid_sat": lambda: Scenario(controller=ControllerConfig(gains=Gains(switching=Switching.SAT)),
                                           reference=ReferenceKind.TRAPEZOID),
    "tsm_step": lambda: Scenario(controller=ControllerConfig(gains=Gains(law=Law.TSM))),
    "smc_step_sat": lambda: Scenario(controller=ControllerConfig(gains=Gains(law=Law.SMC, switching=Switching.SAT))),
    # the hardware path: potentiometers through 12-bit ADCs, velocities estimated, a 12-bit DAC
    "ftsm_step_adc_estimated_dac": lambda: Scenario(  # step_adc: counts in, calibrated and estimated in C
        sensors=SensorOptions(enabled=True, noise_counts=0.5), velocity=VelocitySource.ESTIMATED,
        plant=PlantOptions(dac_bits=12)),
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_closed_loop_with_the_c_law_matches_simulate(lib: ctypes.CDLL, name: str) -> None:
    sc = SCENARIOS[name]()
    assert sc.duration == 10.0
    py = simulate(sc)
    c = run_with_firmware(sc, lib)
    diff = trace_differences(c, py)
    assert within(diff), diff
    mc = compute_metrics(c["t"], c["x"], c["theta"], c["x_dot"], c["u"], c["x_ref"])
    mp = compute_metrics(py.t, py.x, py.theta, py.x_dot, py.u, py.x_ref)
    assert mc.settling_time == mp.settling_time  # sample-quantised: equal traces settle on the same sample
    for field in ("peak_speed", "peak_swing", "residual_swing", "peak_voltage", "final_error", "ise", "itse"):
        assert getattr(mc, field) == pytest.approx(getattr(mp, field), rel=1e-9, abs=1e-12), field
    assert math.isfinite(mp.settling_time) and mp.settling_time < 8.0  # the move did settle


def test_closed_loop_comparison_detects_a_small_gain_change(lib: ctypes.CDLL) -> None:
    sc = Scenario()
    py = simulate(sc)
    g = sc.controller.gains
    off = FirmwareLawSettings(ControllerConfig(gains=g.replace(eta=g.eta * (1 + 1e-4))))
    diff = trace_differences(run_with_firmware(sc, lib, off), py)
    assert not within(diff), diff


def test_firmware_law_stops_the_crane_at_the_track_limit(lib: ctypes.CDLL) -> None:
    """Driving the plant model: a target beyond the soft limit is refused, a cart pushed past it gets 0 V."""
    fw = FirmwareLaw(FirmwareLawSettings(track_min=-0.1, track_max=1.0), library=lib)
    fw.enable(True)
    with pytest.raises(ValueError, match="within the track limits"):
        fw.set_target(ReferenceKind.STEP, 1.5)
    plant = Plant(state=PlantState(x=0.9, x_dot=3.0))  # 3 m/s, 0.1 m before the end: cannot stop in time
    guards = 0
    for k in range(3000):
        st = plant.state
        o = fw.step(k * 1e-3, st.x, st.theta, st.x_dot, st.theta_dot)
        guards |= o.guard
        if st.x > 1.0:
            assert o.u == 0.0
        plant.step(o.u)
    assert guards & itf.GUARD_TRACK_LIMIT


# --- what the object file needs: the firmware's rules, checked on the symbols ----------------

ALLOWED_EXTERNALS = {"pow", "sin", "cos", "fabs", "memcpy", "memset"}  # struct copies may call mem*


def undefined_symbols(cc: list[str], flags: list[str], tmp_path: Path) -> set[str]:
    name = Path(cc[0]).name
    nm = shutil.which(name[: -len("gcc")] + "nm" if name.endswith("-gcc") else "nm")  # arm-none-eabi-nm
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    obj = tmp_path / "ftsm_law.o"
    subprocess.run([*cc, *flags, "-c", str(FIRMWARE / "ftsm_law.c"), "-o", str(obj)], check=True,
                   capture_output=True, text=True)
    out = subprocess.run([nm, "-u", str(obj)], check=True, capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def test_law_uses_no_malloc_and_only_pow_sin_cos_fabs_from_libm(tmp_path: Path) -> None:
    try:
        cc = firmware.find_compiler()
    except FirmwareError as exc:
        pytest.skip(str(exc))
    # -O0 -fno-builtin: every call the source makes stays a call (at -O2 GCC inlines fabs and merges
    # sin and cos of one angle into glibc's sincos, which says nothing about the source)
    flags = [*firmware.CFLAGS, "-Wconversion", "-O0", "-fno-builtin", "-fno-stack-protector"]
    needed = undefined_symbols(cc, flags, tmp_path)
    assert needed <= ALLOWED_EXTERNALS, needed - ALLOWED_EXTERNALS
    assert {"pow", "sin", "cos"} <= needed  # the check sees the calls it is meant to see


def test_law_builds_for_a_cortex_m4f_without_other_externals(tmp_path: Path) -> None:
    cc = shutil.which("arm-none-eabi-gcc")
    if cc is None:
        pytest.skip("arm-none-eabi-gcc not installed (Debian: gcc-arm-none-eabi)")
    flags = [*firmware.CFLAGS, "-Wconversion", "-Os", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
             "-mfloat-abi=hard"]
    needed = undefined_symbols([cc], flags, tmp_path)
    assert {s for s in needed if not s.startswith("__aeabi_")} <= ALLOWED_EXTERNALS  # __aeabi_*: libgcc doubles


def test_update_keeps_the_move_and_configure_restarts_it(lib: ctypes.CDLL) -> None:
    law = FirmwareLaw(FirmwareLawSettings(), library=lib)
    law.enable(True)
    law.set_target(ReferenceKind.TRAPEZOID, 1.5)
    for k in range(500):
        law.step(k * 1e-3, 0.0, 0.0, 0.0, 0.0)
    t = 0.5
    expected = reference_eval(ReferenceKind.TRAPEZOID, 0.0, 1.5, 0.0, 1.5, 3.5, t, library=lib)
    faster = FirmwareLawSettings(ControllerConfig(gains=Gains(K=2.0)))
    law.update(faster)
    out = law.step(t, 0.01, 0.0, 0.0, 0.0)
    assert (out.x_ref, out.x_ref_dot) == expected[:2] and out.guard & itf.GUARD_DISABLED == 0
    law.configure(faster)  # a fresh configuration holds where the cart is
    out = law.step(t + 1e-3, 0.01, 0.0, 0.0, 0.0)
    assert (out.x_ref, out.x_ref_dot) == (0.01, 0.0)
