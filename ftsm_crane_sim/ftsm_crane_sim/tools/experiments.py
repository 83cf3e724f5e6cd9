"""The paper's experiments (sec. 5, figs. 9-17) on the lab crane preset, through the hardware path.

The lab crane (`config/lab_crane.yaml`, a crane_sim parameter file that `virtual_mcu` loads): the
Table 1 crane with what a bench crane adds: LuGre cart friction, a deadband, a weaker drive,
pivot damping, potentiometers read by a 12-bit ADC with noise, a 12-bit DAC, the MCU's 1 kHz loop.
Its free constants (LAB_FIT) are fitted, `identify`-style, by least squares on what the paper
reports for its experiments (PAPER, from the paper notes sec. 4), with the controllers' model left
at Table 1, as the lab's controller would have it: `fit_lab_crane`.

A run as the lab did it (`run_on_hardware_path`): virtual_mcu (the plant behind a pty) +
serial_bridge + ftsm_controller over ROS 2, recorded by crane_recorder to a bag, analysed from
the bag. The bridge's command line lives in `HardwarePath` only (its protocol and node are moving).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from ftsm_crane_control.core.config import controller_config_from_params, load_ros_params
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.core.schema import unflatten
from ftsm_crane_sim.core.batch import simulate_batch
from ftsm_crane_sim.core.config import plant_from_params, sensors_from_params
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.runs import Run, run_from_columns
from ftsm_crane_sim.tools.setup_run import controller_file

__all__ = ["PAPER", "LAWS", "LAB_FIT", "lab_crane_file", "lab_params", "lab_scenario", "figures",
           "fit_lab_crane", "write_lab_crane", "HardwarePath", "run_on_hardware_path", "run_in_process",
           "Experiment", "TARGET", "DURATION"]

F64 = npt.NDArray[np.float64]
LAWS = ("ftsm", "tsm", "smc")
TARGET = 1.5  # [m]
DURATION = 10.0  # [s] of each run after the first command
HOLD_SAMPLES = 500  # controller answers seen before the move is commanded (0.5 s at 1 kHz): the data flow

# What the paper reports for its experiments (paper notes sec. 4); settling: 2 % band.
PAPER: Mapping[str, float] = {
    "ftsm_settling": 5.0,  # [s]
    "tsm_settling": 5.5,
    "smc_settling": 6.0,
    "peak_speed": 0.75,  # [m/s] FTSM step
    "peak_swing": 0.15,  # [rad] FTSM step
    "residual_swing": math.radians(0.25),  # [rad] FTSM step
    "trapezoid_swing_max": math.radians(3.0),  # [rad] upper bound
    "trapezoid_rate_max": math.radians(30.0),  # [rad/s] upper bound
    "trapezoid_u_min": -2.0,  # [V] range of the voltage
    "trapezoid_u_max": 4.0,
}
# Fitted lab-crane constants and their starting values; the rest of the preset is fixed.
LAB_FIT: Mapping[str, float] = {"plant.u_sat": 3.3, "crane.Ra": 1.2, "plant.friction_fc": 0.3,
                                "plant.swing_damping": 0.01}
STICTION_RATIO = 1.25  # friction_fs / friction_fc of the preset (kept while fc is fitted)
_FIT_SCALE = {"settling": 0.25, "peak_speed": 0.05, "peak_swing": 0.01, "residual_swing": math.radians(0.1)}


def lab_crane_file() -> Path:
    return config_path("ftsm_crane_sim", "lab_crane.yaml")


def lab_params(path: Path | None = None) -> dict[str, Any]:
    """Flat crane_sim parameters of the lab crane preset."""
    return load_ros_params(path if path is not None else lab_crane_file(), "crane_sim")


def lab_scenario(params: Mapping[str, Any], law: str, reference: ReferenceKind, *,
                 duration: float = DURATION) -> Any:
    """The in-process twin of one hardware-path run: sensors, DAC, friction as the MCU has them,
    velocities estimated from the positions (as the bridge does), the law's shipped parameters."""
    from ftsm_crane_sim.core.simulator import Scenario

    crane, plant = plant_from_params(params)
    if not plant.dac_bits:
        plant = plant.replace(dac_bits=12)
    cfg = controller_config_from_params(load_ros_params(controller_file(law)))
    return Scenario(controller=cfg, plant_crane=crane, plant=plant, sensors=sensors_from_params(params),
                    reference=reference, target=TARGET, duration=duration, dt=float(params.get("dt", 1e-3)),
                    seed=int(params.get("seed", 0)), velocity=VelocitySource.ESTIMATED)


@dataclass(frozen=True)
class Experiment:
    """One run: its signals from the move's start (a bag's last move, or a simulation)."""

    law: str
    reference: ReferenceKind
    run: Run
    source: str  # "hardware path (bag PATH)" or "in-process"

    def metrics(self) -> Metrics:
        r = self.run
        return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=TARGET, start=float(r.x[0]))


SMOOTH = 0.02  # [s] moving average of the recorded velocities for peak speed and swing rate


def _smooth(v: F64, dt: float) -> F64:
    """A centred SMOOTH-long moving average: the bridge's velocities are differences of ADC counts."""
    k = max(1, int(round(SMOOTH / dt)))
    return np.convolve(v, np.ones(k) / k, mode="same") if len(v) > k else v


def figures(exps: Sequence[Experiment]) -> dict[str, float]:
    """The paper's experiment figures computed from the runs (keys as PAPER, plus ISE/ITSE per law).

    Peak speed and swing rate from the recorded velocities averaged over SMOOTH; voltages are the
    commanded ones (the drive clips them at plant.u_sat)."""
    by = {(e.law, e.reference): e for e in exps}
    out: dict[str, float] = {}
    for law in LAWS:
        if (law, ReferenceKind.STEP) in by:
            m = by[(law, ReferenceKind.STEP)].metrics()
            out[f"{law}_settling"] = m.settling_time
            out[f"{law}_ise"] = m.ise
            out[f"{law}_itse"] = m.itse
            if law == "ftsm":
                r = by[(law, ReferenceKind.STEP)].run
                out["peak_speed"] = float(np.max(np.abs(_smooth(r.x_dot, float(np.median(np.diff(r.t)))))))
                out["peak_swing"] = m.peak_swing
                out["residual_swing"] = m.residual_swing
    if ("ftsm", ReferenceKind.TRAPEZOID) in by:
        r = by[("ftsm", ReferenceKind.TRAPEZOID)].run
        out["trapezoid_swing_max"] = float(np.max(np.abs(r.theta)))
        out["trapezoid_rate_max"] = float(np.max(np.abs(_smooth(r.theta_dot, float(np.median(np.diff(r.t)))))))
        out["trapezoid_u_min"] = float(np.min(r.u))
        out["trapezoid_u_max"] = float(np.max(r.u))
        out["trapezoid_arrival"] = float(r.t[np.argmax(np.abs(r.x - TARGET) <= 0.02 * TARGET)])
    return out


def run_in_process(params: Mapping[str, Any], laws: Sequence[str] = LAWS,
                   references: Sequence[ReferenceKind] = (ReferenceKind.STEP, ReferenceKind.TRAPEZOID),
                   *, duration: float = DURATION) -> list[Experiment]:
    """Every (law, reference) run on the lab crane in the batch simulator, one batch per reference."""
    out = []
    for ref in references:
        scs = [lab_scenario(params, law, ref, duration=duration) for law in laws]
        res = simulate_batch(scs)
        for i, law in enumerate(laws):
            out.append(Experiment(law, ref, run_from_columns(law.upper(), res.member(i).columns(),
                                                             source="in-process"), "in-process"))
    return out


def fit_lab_crane(base: Mapping[str, Any], *, start: Mapping[str, float] = LAB_FIT,
                  max_evaluations: int = 60) -> tuple[dict[str, Any], dict[str, float], dict[str, float]]:
    """Least squares of the lab-crane constants on the paper's step figures (settling of the three
    laws, FTSM peak speed, peak swing and residual swing, each over its _FIT_SCALE).

    Returns (flat parameters with the fitted values, the fitted values, the figures they give)."""
    from scipy.optimize import least_squares

    names = list(start)
    p0 = np.array([start[n] for n in names], dtype=float)

    def params_of(v: F64) -> dict[str, Any]:
        out = {**base, **dict(zip(names, (p0 * np.exp(v)).tolist(), strict=True))}
        out["plant.friction_fs"] = STICTION_RATIO * out["plant.friction_fc"]
        return out

    targets = [("ftsm_settling", "settling"), ("tsm_settling", "settling"), ("smc_settling", "settling"),
               ("peak_speed", "peak_speed"), ("peak_swing", "peak_swing"), ("residual_swing", "residual_swing")]

    def residuals(v: F64) -> F64:
        try:
            f = figures(run_in_process(params_of(v), references=(ReferenceKind.STEP,)))
        except ValueError:
            return np.full(len(targets), 1e3)
        # a run that never settles counts as settling at its end: the residual still says how far off
        f = {k: (DURATION if k.endswith("_settling") and not math.isfinite(v) else v) for k, v in f.items()}
        r = [(f[k] - PAPER[k]) / _FIT_SCALE[s] for k, s in targets]
        return np.array([x if math.isfinite(x) else 1e2 for x in r])

    # In log space (every constant positive); settling times move in whole samples, so the steps are wide.
    sol = least_squares(residuals, np.zeros(len(names)), diff_step=0.05, max_nfev=max_evaluations,
                        method="trf", x_scale=1.0)
    fitted = params_of(sol.x)
    values = {n: float(fitted[n]) for n in names}
    return fitted, values, figures(run_in_process(fitted, references=(ReferenceKind.STEP,)))


def write_lab_crane(path: Path, params: Mapping[str, Any], fitted: Mapping[str, float],
                    figs: Mapping[str, float]) -> Path:
    """The preset as a crane_sim parameter file, saying how its fitted constants were found."""
    tree = unflatten(params)
    head = ["# The lab crane: Table 1 crane + LuGre friction, deadband, weaker drive, pivot damping,",
            "# potentiometers on a 12-bit ADC with noise, 12-bit DAC, 1 kHz. For crane_sim, virtual_mcu and",
            "# `ftsm-crane simulate --sim-params`. Written by `python -m ftsm_crane_sim.tools.experiments --fit`:",
            "# " + ", ".join(f"{k} = {v:.5g}" for k, v in fitted.items()) + " fitted by least squares to the",
            "# paper's experiment figures; they give " + ", ".join(
                f"{k} {v:.4g}" for k, v in figs.items() if k in PAPER) + "."]
    path.write_text("\n".join(head) + "\n" + yaml.safe_dump({"crane_sim": {"ros__parameters": tree}},
                                                            sort_keys=False))
    return path


# --- the hardware path ----------------------------------------------------------------------------


@dataclass(frozen=True)
class HardwarePath:
    """Command lines of the processes of one lab run. Everything about the bridge is here."""

    bin: Path = Path(sys.executable).parent
    bridge_params: Path = config_path("ftsm_crane_bridge", "serial_bridge.yaml")

    def mcu(self, params: Path, link: Path, log: Path, duration: float = 0.0) -> list[str]:
        """duration 0: until stopped."""
        return [str(self.bin / "virtual_mcu"), "--params", str(params), "--link", str(link), "--log", str(log),
                "--epoch", "first-command", "--duration", str(duration), "--quiet"]

    def bridge(self, port: Path, params: Mapping[str, Any]) -> list[str]:
        """The serial bridge with the lab crane's potentiometer calibration (as `calibrate` would write)."""
        cal = {"cart_gain": params.get("sensors.cart_gain", 1800.0),
               "cart_offset": params.get("sensors.cart_offset", 200.0),
               "swing_gain": params.get("sensors.swing_gain", 869.0),
               "swing_offset": params.get("sensors.swing_offset", 2048.0)}
        # A managed node: it configures and activates itself here (autostart), and after a stall that
        # looks like a link loss it re-arms by itself, as the hardware-path tests run it.
        return [str(self.bin / "serial_bridge"), "--ros-args", "--params-file", str(self.bridge_params),
                "-p", f"port:={port}", "-p", "autostart:=true", "-p", "auto_rearm:=true",
                *[a for k, v in cal.items() for a in ("-p", f"{k}:={float(v)!r}")]]

    def controller(self, law: str) -> list[str]:
        """Enabled, holding where the cart is until a target arrives."""
        return [str(self.bin / "ftsm_controller"), "--ros-args", "--params-file", str(controller_file(law)),
                "-p", "enabled:=true"]

    def recorder(self, bag: Path) -> list[str]:
        return [str(self.bin / "crane_recorder"), "--ros-args", "-p", f"bag:={bag}"]


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def _stop(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _wait_for(cond: Any, timeout: float, what: str, logs: Sequence[Path]) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            tail = "\n".join(f"--- {p.name}:\n{p.read_text(errors='replace')[-1500:]}" for p in logs if p.exists())
            raise SimError(f"timed out after {timeout:g} s waiting for {what}\n{tail}")
        time.sleep(0.05)


def run_on_hardware_path(params_file: Path, law: str, reference: ReferenceKind, work: Path, *,
                         duration: float = DURATION, path: HardwarePath | None = None,
                         timeout: float = 120.0) -> Experiment:
    """One lab run: virtual MCU + serial bridge + controller over ROS, recorded to `work/bag`.

    The controller starts holding; once every node sees the others and samples flow, the move is
    commanded on target/<reference> (as an operator would), so a late recorder misses no part of it.
    The run lasts `duration` seconds of wall time (the MCU ticks in real time) after that command."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from std_msgs.msg import Float64, Float64MultiArray

    from ftsm_crane_control.core.interface import (
        CONTROLLER_STATE,
        DIAGNOSTICS,
        JOINT_STATES,
        TARGET_STEP,
        TARGET_TRAPEZOID,
        VOLTAGE_CMD,
    )
    from ftsm_crane_sim.tools.bag_reader import read_trace

    hp = path if path is not None else HardwarePath()
    work.mkdir(parents=True, exist_ok=True)
    env = _ros_env()
    params = lab_params(params_file)
    logs = {k: work / f"{k}.log" for k in ("recorder", "virtual_mcu", "serial_bridge", "ftsm_controller")}
    fhs = {k: open(p, "wb") for k, p in logs.items()}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    bag = work / "bag"
    if bag.exists():  # this run's own output of an earlier call (the recorder never overwrites a bag)
        shutil.rmtree(bag)
    link = work / "mcu"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env.get("ROS_DOMAIN_ID", "0")))
    node = Node("experiment_driver", context=context)
    answers = [0]  # controller_state messages: the controller answers (its kernel may take seconds to load)
    node.create_subscription(Float64MultiArray, "/controller_state",
                             lambda m: answers.__setitem__(0, answers[0] + 1), 10)
    recorded: dict[str, int] = {}  # the recorder's own count of what it wrote, per topic (its /diagnostics)

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == "/crane_recorder":
                recorded.update({kv.key.removeprefix("recorded "): int(kv.value) for kv in st.values
                                 if kv.key.startswith("recorded ")})

    node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diagnostics, 10)
    topic = TARGET_STEP if reference is ReferenceKind.STEP else TARGET_TRAPEZOID
    pub = node.create_publisher(Float64, "/" + topic, 10)
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)

    def spin_until(cond: Any, limit: float, what: str) -> None:
        deadline = time.monotonic() + limit
        while not cond():
            if time.monotonic() > deadline:
                tail = "\n".join(f"--- {p.name}:\n{p.read_text(errors='replace')[-1500:]}" for p in logs.values()
                                 if p.exists())
                raise SimError(f"timed out after {limit:g} s waiting for {what}\n{tail}")
            ex.spin_once(timeout_sec=0.05)

    def subs(name: str) -> int:
        return int(node.count_subscribers(name))

    try:
        procs["recorder"] = subprocess.Popen(hp.recorder(bag), env=env, stdout=fhs["recorder"],
                                             stderr=subprocess.STDOUT)
        procs["virtual_mcu"] = subprocess.Popen(hp.mcu(params_file, link, work / "mcu.csv", 0.0), env=env,
                                                stdout=subprocess.DEVNULL, stderr=fhs["virtual_mcu"])
        _wait_for(link.exists, timeout, "the virtual MCU's pty", list(logs.values()))
        procs["serial_bridge"] = subprocess.Popen(hp.bridge(link, params), env=env, stdout=fhs["serial_bridge"],
                                                  stderr=subprocess.STDOUT)
        procs["ftsm_controller"] = subprocess.Popen(hp.controller(law), env=env, stdout=fhs["ftsm_controller"],
                                                    stderr=subprocess.STDOUT)
        # joint_states: controller and recorder; voltage_cmd: bridge and recorder; controller_state:
        # recorder and this driver
        spin_until(lambda: subs("/joint_states") >= 2 and subs("/voltage_cmd") >= 2
                   and subs("/controller_state") >= 2 and pub.get_subscription_count() >= 1,
                   timeout, "the crane nodes and the recorder to discover each other")
        # The controller must be answering before the move, or the bag (which holds a topic from its
        # first message) could start the controller's part of the run in the middle of the move.
        spin_until(lambda: answers[0] >= HOLD_SAMPLES, timeout, "the controller's answers")
        # ... and the bag must hold all three streams: a subscription the driver sees may still be one the
        # publishers have not matched (seen: joint_states entering the bag 2.6 s after voltage_cmd).
        streams = ("/" + JOINT_STATES, "/" + VOLTAGE_CMD, "/" + CONTROLLER_STATE)
        spin_until(lambda: all(recorded.get(t, 0) > 0 for t in streams), timeout,
                   "the recorder to write joint_states, voltage_cmd and controller_state")
        pub.publish(Float64(data=TARGET))
        end = time.monotonic() + duration
        spin_until(lambda: time.monotonic() >= end, duration + timeout, "the end of the run")
        if procs["virtual_mcu"].poll() is not None:
            raise SimError(f"virtual_mcu stopped early: {logs['virtual_mcu'].read_text()[-1500:]}")
    finally:
        for name in ("ftsm_controller", "serial_bridge", "virtual_mcu", "recorder"):
            if name in procs:
                _stop(procs[name])
        for fh in fhs.values():
            fh.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    trace = read_trace(bag).move()
    end_i = int(np.searchsorted(trace.t, trace.t[0] + duration - 0.1))
    trace = trace.slice(0, end_i)
    return Experiment(law, reference, run_from_columns(law.upper(), trace.columns(), source=str(bag)),
                      f"hardware path (bag {bag})")


# --- the report -----------------------------------------------------------------------------------


def _cell(v: float, spec: str) -> str:
    return "not settled" if not math.isfinite(v) else format(v, spec)


def comparison_rows(figs: Mapping[str, float]) -> list[tuple[str, str, str, str]]:
    """(quantity, paper, this project, agrees?) computed from the figures."""
    rows: list[tuple[str, str, str, str]] = []

    def near(key: str, label: str, spec: str, unit: str, tol: float) -> None:
        v = figs.get(key, math.nan)
        ok = math.isfinite(v) and abs(v - PAPER[key]) <= tol
        rows.append((label, f"{format(PAPER[key], spec)}{unit}", _cell(v, spec) + (unit if math.isfinite(v) else ""),
                     "yes" if ok else f"no (±{tol:g}{unit})"))

    for law in LAWS:
        near(f"{law}_settling", f"step: {law.upper()} settling (2 % band)", ".2f", " s", 0.5)
    near("peak_speed", "step: FTSM peak cart speed", ".3g", " m/s", 0.1)
    near("peak_swing", "step: FTSM peak swing", ".3g", " rad", 0.03)
    rs = figs.get("residual_swing", math.nan)
    rows.append(("step: FTSM residual swing", f"{math.degrees(PAPER['residual_swing']):.2g}°",
                 f"{_cell(math.degrees(rs), '.2g')}°", "yes" if math.isfinite(rs) and rs <= 2 * PAPER["residual_swing"]
                 else "no (≤ 2 × paper)"))
    def settle(law: str) -> float:
        v = figs.get(f"{law}_settling", math.nan)
        return v if math.isfinite(v) else math.inf  # not settled: last

    order = sorted(LAWS, key=settle)
    rows.append(("step: settling order", "FTSM, TSM, SMC", ", ".join(x.upper() for x in order),
                 "yes" if order == list(LAWS) else "no"))
    for key, label, unit, f in (("trapezoid_swing_max", "trapezoid: max \\|swing\\|", "°", math.degrees),
                                ("trapezoid_rate_max", "trapezoid: max \\|swing rate\\|", "°/s", math.degrees)):
        v = figs.get(key, math.nan)
        rows.append((label, f"< {f(PAPER[key]):.3g}{unit}", f"{_cell(f(v), '.3g')}{unit}",
                     "yes" if v < PAPER[key] else "no"))
    lo, hi = figs.get("trapezoid_u_min", math.nan), figs.get("trapezoid_u_max", math.nan)
    rows.append(("trapezoid: commanded voltage range", "-2 to 4 V", f"{_cell(lo, '.2f')} to {_cell(hi, '.2f')} V",
                 "yes" if lo >= PAPER["trapezoid_u_min"] and hi <= PAPER["trapezoid_u_max"] else "no"))
    for metric in ("ise", "itse"):
        vals = {law: figs.get(f"{law}_{metric}", math.nan) for law in LAWS}
        order = sorted(LAWS, key=lambda law: vals[law])
        rows.append((f"fig. 17: {metric.upper()} (smallest first)", "FTSM, TSM, SMC (FTSM smallest)",
                     ", ".join(f"{x.upper()} {vals[x]:.3g}" for x in order), "yes" if order[0] == "ftsm" else "no"))
    return rows


def plot_experiments(exps: Sequence[Experiment], figs: Mapping[str, float], out: Path) -> list[Path]:
    """Fig. 9-16 style: the three laws per reference (x, theta, u), and fig. 17: ISE and ITSE bars
    (`figs`: `figures(exps)`)."""
    from ftsm_crane_sim.tools.plotting import plot_runs, pyplot, save_figure

    paths = []
    for ref in (ReferenceKind.STEP, ReferenceKind.TRAPEZOID):
        runs = [(e.law.upper(), e.run.columns()) for e in exps if e.reference is ref]
        if runs:
            p = out / f"experiment_{ref.value}.png"
            plot_runs(runs, p, signals=("x", "theta", "theta_dot", "u"),
                      title=f"lab crane over the hardware path: {ref.value} to {TARGET:g} m")
            paths.append(p)
    if all(f"{law}_ise" in figs for law in LAWS):
        fig, ax = pyplot().subplots(figsize=(6, 3.5))
        w = 0.35
        xs = np.arange(len(LAWS))
        ax.bar(xs - w / 2, [figs[f"{law}_ise"] for law in LAWS], w, label="ISE")
        ax.bar(xs + w / 2, [figs[f"{law}_itse"] for law in LAWS], w, label="ITSE")
        ax.set_xticks(xs, [law.upper() for law in LAWS])
        ax.set_title("fig. 17: ISE and ITSE of the step, lab crane")
        ax.legend()
        ax.grid(True, axis="y", alpha=0.3)
        paths.append(save_figure(fig, out / "fig17_ise_itse.png"))
    return paths


def reproduce_experiments(out: Path, *, params_file: Path | None = None, in_process: bool = False,
                          duration: float = DURATION, laws: Sequence[str] = LAWS, quiet: bool = False) -> str:
    """Run the experiments (over ROS unless in_process), write figures and README.md into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    pf = params_file if params_file is not None else lab_crane_file()
    params = lab_params(pf)
    t0 = time.perf_counter()
    refs = (ReferenceKind.STEP, ReferenceKind.TRAPEZOID)
    if in_process:
        exps = run_in_process(params, laws, refs, duration=duration)
    else:
        exps = []
        for ref in refs:
            for law in laws:
                if not quiet:
                    print(f"experiments: {law} {ref.value} over the hardware path", file=sys.stderr, flush=True)
                exps.append(run_on_hardware_path(pf, law, ref, out / "runs" / f"{law}_{ref.value}",
                                                 duration=duration))
    figs = figures(exps)
    # the in-process twins of the runs: the runs themselves when they were in-process
    twin = figs if in_process else figures(run_in_process(params, laws, refs, duration=duration))
    elapsed = time.perf_counter() - t0
    pngs = plot_experiments(exps, figs, out)
    how = ("in-process (batch simulator; `--in-process`)" if in_process else
           "through the hardware path: `virtual_mcu` (plant, 12-bit ADC and DAC, 1 kHz) ↔ pty ↔ `serial_bridge` "
           "↔ ROS 2 ↔ `ftsm_controller`, recorded by `crane_recorder` to bags (`runs/*/bag`) and analysed from "
           "the bags")
    lines = [
        "# The paper's experiments on the lab crane",
        "",
        f"Generated by `ftsm-crane reproduce --experiments --out {out}` in {elapsed:.0f} s; runs {how}. "
        f"Plant: the lab crane preset [`{pf.name}`](../../ftsm_crane_sim/config/lab_crane.yaml) "
        "(its header says how its constants were fitted to the paper's experiment figures); controllers: the "
        "shipped parameter files (Tables 1 and 2), their model Table 1. Each run: 1.5 m from rest, "
        f"{duration:g} s from the move's command. Figures computed from the recorded values by "
        f"`ftsm_crane_sim.tools.experiments.figures` (peak speed and swing rate: the recorded velocities averaged over "
        f"{SMOOTH * 1e3:g} ms; voltages: commanded, which the drive clips at {params.get('plant.u_sat', 10.0):.3g} V). "
        "Tolerances of the \"agrees?\" column: settling ±0.5 s, speed ±0.1 m/s, swing ±0.03 rad, residual swing "
        "at most twice the paper's, bounds and orders as stated.",
        "",
        "| quantity | paper (experiment) | this project | agrees? |",
        "|---|---|---|---|",
        *[f"| {a} | {b} | {c} | {d} |" for a, b, c, d in comparison_rows(figs)],
        "",
        "The same runs in the in-process simulator (same preset, same laws; no serial link, no ROS):",
        "",
        "| quantity | hardware path | in-process |",
        "|---|---:|---:|",
        *[f"| {k} | {_cell(figs.get(k, math.nan), '.4g')} | {_cell(v, '.4g')} |" for k, v in twin.items()],
        "",
        *[f"![{p.stem}]({p.name})" for p in pngs],
        "",
    ]
    text = "\n".join(lines)
    (out / "README.md").write_text(text)
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m ftsm_crane_sim.tools.experiments --fit [--evaluations N]`: refit the lab crane preset."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m ftsm_crane_sim.tools.experiments")
    p.add_argument("--fit", action="store_true", required=True, help="fit LAB_FIT to PAPER and rewrite the preset")
    p.add_argument("--evaluations", type=int, default=25, help="simulations of the three laws at most")
    p.add_argument("--out", type=Path, default=lab_crane_file())
    args = p.parse_args(argv)
    fitted, values, figs = fit_lab_crane(lab_params(), max_evaluations=args.evaluations)
    write_lab_crane(args.out, fitted, values, figs)
    print(f"wrote {args.out}: {values}; figures {figs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
