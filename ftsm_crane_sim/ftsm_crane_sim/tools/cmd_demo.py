"""`ftsm-crane demo`: the paper's 1.5 m step over real ROS 2, recorded, measured, compared with the paper.

Three separate processes with the shipped parameter files: `crane_recorder`, `ftsm_controller`
(enabled, the move starts at its first state) and `crane_sim` (runs `--duration` s and stops by
itself). The simulator starts once the controller and the recorder are connected, and its clock
once both read its samples, so every sample from t = 0 reaches both. Everything reported comes
from the bag: the metrics beside the paper's figures, and how well the loop held its rate (the
simulator's final diagnostics: samples answered before the next one, overruns, sim vs wall time),
with the CPU each process used (from /proc) and a plain statement when real time was not held.
This command subscribes to nothing, so it adds no load to the loop. Every process is stopped with
SIGINT (SIGKILL after a grace period), also on Ctrl-C or an error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from ftsm_crane_control.core.interface import CONTROLLER_STATE, DIAGNOSTICS, JOINT_STATES, VOLTAGE_CMD
from ftsm_crane_control.core.law import Law
from ftsm_crane_control.core.metrics import Metrics
from ftsm_crane_control.core.paper import PAPER as FIGURES
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.bag_reader import read_trace
from ftsm_crane_sim.tools.plotting import plot_runs

__all__ = ["register", "run", "PAPER", "NodeProcess", "find_executable", "NodeFailed", "LoopFigures",
           "CpuMeter", "final_diagnostics", "format_table"]

# What the paper reports for the simulated 1.5 m step (ftsm_crane_control.core.paper): metric -> (figure, text).
PAPER: dict[str, dict[str, tuple[float, str]]] = {
    "ftsm": {m: (FIGURES[f"step.{m}"].value, FIGURES[f"step.{m}"].text)
             for m in ("settling_time", "peak_speed", "peak_swing", "peak_voltage")},
    **{law: {"settling_time": (FIGURES[f"{law}.settling_time"].value, FIGURES[f"{law}.settling_time"].text)}
       for law in ("tsm", "smc")},
}
_ROWS = (  # metric, label, unit
    ("settling_time", "settling time (2 %)", "s"),
    ("peak_speed", "peak cart speed", "m/s"),
    ("peak_swing", "peak swing", "rad"),
    ("residual_swing", "residual swing", "rad"),
    ("peak_voltage", "peak voltage", "V"),
    ("final_error", "final error", "m"),
    ("overshoot", "overshoot", "m"),
    ("ise", "ISE", ""),
    ("itse", "ITSE", ""),
    ("iae", "IAE", ""),
    ("control_effort", "control effort (int u^2)", "V^2 s"),
    ("chattering", "chattering (sum |du|)", "V"),
)
_SIM_SUBSCRIBERS = 2  # joint_states readers the simulator waits for: the controller and the recorder
_PUBLISHER_DEPTH = 1000  # history of the simulator (and of the controller in lockstep), for resending
_LOCKSTEP_STATE_TIMEOUT = 5.0  # [s] controller's wall-clock stale-state timeout in lockstep runs


class NodeFailed(RuntimeError):
    """A child process did not come up or died; the message carries its output."""


def find_executable(package: str, executable: str) -> Path:
    """`lib/<package>/<executable>` of a colcon install (as `ros2 run` finds it), else the venv's script."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        try:
            candidate = Path(get_package_prefix(package)) / "lib" / package / executable
            if candidate.is_file():
                return candidate
        except (PackageNotFoundError, OSError, ValueError):
            pass
    except ImportError:
        pass
    for candidate in (Path(sys.executable).parent / executable, Path(shutil.which(executable) or "")):
        if candidate.name == executable and candidate.is_file():
            return candidate
    raise SimError(f"cannot find the executable {executable} of {package}: run ./dev.sh setup, "
                     f"or source install/setup.bash of a colcon build")


@dataclass
class NodeProcess:
    """One ROS node in a child process; its output goes to `<log_dir>/<name>.log`."""

    name: str
    argv: list[str]
    env: dict[str, str]
    log_dir: Path
    proc: subprocess.Popen[bytes] | None = None
    _log: IO[bytes] | None = None

    @property
    def log_path(self) -> Path:
        return self.log_dir / f"{self.name}.log"

    def start(self) -> None:
        self._log = open(self.log_path, "wb")
        # Own session: a Ctrl-C in the terminal reaches this command only, which then stops the
        # children in order (simulator first, recorder last, so the bag gets everything).
        self.proc = subprocess.Popen(self.argv, env=self.env, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def output(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(f"    {line}" for line in text[-lines:])

    def failure(self, what: str) -> NodeFailed:
        return NodeFailed(f"{self.name} {what} (exit code {self.returncode}); its output:\n{self.output()}")

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT, wait up to `grace` s, then SIGKILL; returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo", help="the paper's 1.5 m step over ROS 2: simulator + controller + recorder, metrics vs the paper",
        description="Start crane_sim, ftsm_controller and crane_recorder as separate ROS 2 processes with the "
                    "shipped parameter files, run the paper's step, record a bag, stop them and print the "
                    "metrics beside the paper's figures.")
    p.add_argument("--controller", choices=[law.value for law in Law], default="ftsm",
                   help="control law; its shipped parameter file (default ftsm)")
    p.add_argument("--mode", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime: wall clock; lockstep: one step per command, deterministic (default realtime)")
    p.add_argument("--control-period", type=float, default=None,
                   help="sample and control period [s] (default: control_period of the shipped crane_sim.yaml; "
                        "0.001 for 1 kHz)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time [s] (default 10)")
    p.add_argument("--target", type=float, default=1.5, help="cart target of the step [m] (default 1.5)")
    p.add_argument("--out", type=Path, help="output directory (default out/demo_<timestamp>); the bag is OUT/bag")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="run the three nodes under SCHED_FIFO at this priority (1-99, `chrt -f`; needs "
                        "CAP_SYS_NICE, e.g. root or an rtprio limit); 0 = the normal scheduler (default)")
    p.add_argument("--startup-timeout", type=float, default=30.0,
                   help="seconds for the nodes to come up and connect (default 30)")
    p.set_defaults(func=run)


_signals: list[int] = []  # SIGINT/SIGTERM received, checked between executor spins


def _interrupt(signum: int, frame: object) -> None:
    # Only note it: raised inside rclpy's C++ take(), an exception surfaces as a RuntimeError
    # from pybind11 instead; spin() raises KeyboardInterrupt between two spins.
    _signals.append(signum)


def _check_finite(name: str, value: float, lo: float, hi: float) -> float:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise SimError(f"--{name} must be in [{lo:g}, {hi:g}], got {value!r}")
    return value


def _out_dir(out: Path | None) -> Path:
    path = out if out is not None else Path("out") / time.strftime("demo_%Y%m%d-%H%M%S")
    if (path / "bag").exists():
        raise SimError(f"{path / 'bag'} exists already; choose another --out")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _fmt(value: float | None, unit: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "not settled"
    return f"{value:.4g} {unit}".strip()


def format_table(controller: str, metrics: Metrics) -> str:
    paper = PAPER.get(controller, {})
    rows = [("metric", "paper (simulation)", "this run (from the bag)")]
    md = metrics.as_dict()
    for key, label, unit in _ROWS:
        if key in md:
            rows.append((label, paper[key][1] if key in paper else "-", _fmt(md[key], unit)))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


class CpuMeter:
    """CPU time of the child processes, sampled from /proc while they run (Linux)."""

    _TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def __init__(self, procs: Sequence[NodeProcess]) -> None:
        self._procs = procs
        self.samples: list[tuple[float, dict[str, float]]] = []

    def _cpu_s(self, proc: NodeProcess) -> float | None:
        if proc.proc is None:
            return None
        try:
            stat = Path(f"/proc/{proc.proc.pid}/stat").read_text()
        except OSError:
            return None
        fields = stat[stat.rindex(")") + 2:].split()
        return (int(fields[11]) + int(fields[12])) / self._TICK  # utime + stime [ticks]

    def sample(self) -> None:
        now = time.monotonic()
        cpu = {p.name: c for p in self._procs if p.running and (c := self._cpu_s(p)) is not None}
        self.samples.append((now, cpu))

    def share(self, t0: float, t1: float) -> dict[str, float]:
        """CPU per process over [t0, t1] as a fraction of one core (from the samples nearest the ends)."""
        out: dict[str, float] = {}
        for p in self._procs:
            pts = [(t, c[p.name]) for t, c in self.samples if p.name in c]
            a = [pt for pt in pts if pt[0] >= t0][:1]
            b = [pt for pt in pts if pt[0] <= t1][-1:]
            if a and b and b[0][0] > a[0][0]:
                out[p.name] = (b[0][1] - a[0][1]) / (b[0][0] - a[0][0])
        return out


def _wait(cond: Callable[[], bool], procs: Sequence[NodeProcess], timeout: float, what: str,
          meter: CpuMeter | None = None) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if _signals:
            raise KeyboardInterrupt
        for p in procs:
            if not p.running:
                raise p.failure(f"stopped while waiting for {what}")
        if time.monotonic() > end:
            raise NodeFailed(f"timed out after {timeout:g} s waiting for {what}; outputs are in "
                             f"{procs[0].log_dir if procs else '.'}")
        if meter is not None:
            meter.sample()
        time.sleep(0.05)


def _shipped_control_period() -> float:
    from ftsm_crane_sim.core.config import SIM_SCHEMA

    return float(SIM_SCHEMA.read_file(config_path("ftsm_crane_sim", "crane_sim.yaml"))["control_period"])


def run(args: argparse.Namespace) -> int:
    duration = _check_finite("duration", args.duration, 0.5, 600.0)
    target = _check_finite("target", args.target, -100.0, 100.0)
    startup = _check_finite("startup-timeout", args.startup_timeout, 1.0, 600.0)
    period = (_check_finite("control-period", args.control_period, 1e-4, 0.1) if args.control_period is not None
              else _shipped_control_period())
    ctrl_file = config_path("ftsm_crane_control", f"{args.controller}.yaml")
    sim_file = config_path("ftsm_crane_sim", "crane_sim.yaml")
    exes = {name: find_executable(pkg, name) for pkg, name in (
        ("ftsm_crane_control", "crane_recorder"), ("ftsm_crane_control", "ftsm_controller"),
        ("ftsm_crane_sim", "crane_sim"))}
    if not 0 <= args.rt_priority <= 99:
        raise ValueError(f"--rt-priority must be in 0..99 (0 = off), got {args.rt_priority}")
    prefix: list[str] = []
    if args.rt_priority:
        chrt = shutil.which("chrt")
        if chrt is None:
            raise ValueError("--rt-priority needs chrt (util-linux) on the PATH")
        prefix = [chrt, "-f", str(args.rt_priority)]
    out = _out_dir(args.out)
    bag = out / "bag"
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    recorder = NodeProcess("crane_recorder", [*prefix, str(exes["crane_recorder"]), "--ros-args", "-p",
                                              f"bag:={bag}"], env, out)
    ctrl_args = ["-p", "enabled:=true", "-p", f"initial_target:={target!r}", "-p", "reference:=step",
                 "-p", f"dt:={period!r}"]
    if args.mode == "lockstep":
        # The stale-state watchdog runs on the wall clock; in lockstep the simulator may pause longer
        # than the 50 ms real-time timeout on a loaded machine, and the watchdog's 0 V would then
        # race with the answer to the pending sample. Lockstep has its own timeout in the simulator.
        ctrl_args += ["-p", f"state_timeout:={_LOCKSTEP_STATE_TIMEOUT!r}"]
        # One state is outstanding at a time in lockstep, so a deep queue changes nothing for the
        # loop, but lets the reliable protocol resend what a stalled recorder missed.
        ctrl_args += ["-p", f"qos_depth:={_PUBLISHER_DEPTH}"]
    controller = NodeProcess("ftsm_controller", [
        *prefix, str(exes["ftsm_controller"]), "--ros-args", "--params-file", str(ctrl_file), *ctrl_args], env, out)
    sim = NodeProcess("crane_sim", [
        *prefix, str(exes["crane_sim"]), "--ros-args", "--params-file", str(sim_file), "-p", f"mode:={args.mode}",
        "-p", f"duration:={duration!r}", "-p", f"control_period:={period!r}",
        "-p", f"wait_for_subscribers:={_SIM_SUBSCRIBERS}",
        # Keep-last 1 cannot resend a sample a stalled reader missed (the shared-memory queue of a
        # process descheduled for ~0.3 s overflows on a loaded machine); the loop uses the newest anyway.
        "-p", f"qos_depth:={_PUBLISHER_DEPTH}"], env, out)

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    print(f"{args.controller} step to {target:g} m, {args.mode}, {duration:g} s at a control period of "
          f"{period * 1e3:g} ms{f', SCHED_FIFO priority {args.rt_priority}' if prefix else ''}; "
          f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}; load average "
          f"{os.getloadavg()[0]:.2f}; output in {out}", flush=True)
    # Ctrl-C and SIGTERM become KeyboardInterrupt here (not rclpy's context shutdown), so the
    # children are always stopped in order below.
    _signals.clear()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    # Only the graph is read here (who is connected): no subscription, so no sample costs this process anything.
    graph = rclpy.create_node("ftsm_demo")
    meter = CpuMeter([sim, controller, recorder])

    def connected() -> bool:
        return (graph.count_subscribers(JOINT_STATES) >= 2 and graph.count_subscribers(VOLTAGE_CMD) >= 1
                and graph.count_subscribers(CONTROLLER_STATE) >= 1 and graph.count_publishers(VOLTAGE_CMD) >= 1
                and graph.count_publishers(CONTROLLER_STATE) >= 1)

    failed: NodeFailed | None = None
    interrupted = False
    started = time.monotonic()
    sim_end = started
    try:
        for p in (recorder, controller):
            p.start()
        _wait(connected, [recorder, controller], startup, "the controller and the recorder to connect")
        sim.start()
        _wait(lambda: not sim.running, [recorder, controller], startup + 3.0 * duration + 30.0,
              f"{duration:g} s of simulated time", meter)
        sim_end = time.monotonic()
        if sim.returncode != 0:
            raise sim.failure("failed")
        _wait(lambda: time.monotonic() - sim_end > 0.3, [recorder, controller], 5.0, "the last messages", meter)
    except NodeFailed as exc:
        failed = exc
    except KeyboardInterrupt:
        interrupted = True
    finally:
        codes = {p.name: p.stop() for p in (sim, controller, recorder)}
        graph.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - started
    if interrupted:
        print("interrupted; every process stopped", file=sys.stderr)
        return 130
    if failed is not None:
        print(f"ftsm-crane demo: {failed}", file=sys.stderr)
        return 1
    if codes["crane_recorder"] != 0:
        print(f"ftsm-crane demo: {recorder.failure('did not close the bag cleanly')}", file=sys.stderr)
        return 1
    try:
        return _report(args.controller, args.mode, bag, out, wall, meter, sim_end, args.rt_priority)
    except NodeFailed as exc:
        print(f"ftsm-crane demo: {exc}", file=sys.stderr)
        return 1


def final_diagnostics(bag: Path) -> dict[str, dict[str, str]]:
    """The last /diagnostics values of each node recorded in the bag (node name -> key -> value)."""
    from rosbags.highlevel import AnyReader

    from ftsm_crane_control.tools.bag_writer import typestore

    found: dict[str, dict[str, str]] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == DIAGNOSTICS]
        for conn, _log_ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            for st in msg.status:
                found[st.name] = {kv.key: kv.value for kv in st.values}
    return found


def _node_diag(diags: dict[str, dict[str, str]], name: str) -> dict[str, str]:
    for key, values in diags.items():
        if key == name or key.endswith("/" + name.lstrip("/")):
            return values
    return {}


@dataclass(frozen=True)
class LoopFigures:
    """How well the loop kept its rate in one run (from the simulator's final diagnostics and the bag)."""

    mode: str
    control_period: float  # [s]
    samples_published: int
    samples_in_bag: int
    answered_on_time_pct: float  # samples whose command arrived before the next sample [%]
    sim_time: float  # [s]
    wall_time: float  # simulator's wall time from its first sample [s]
    overruns: int
    real_time_factor: float
    cpu: dict[str, float]  # process -> fraction of one core

    @property
    def lost_in_bag(self) -> int:
        return self.samples_published - self.samples_in_bag

    @property
    def real_time_held(self) -> bool:
        """Real time: no overrun, sim time within 1 % of wall time, >= 99.9 % answered before the next sample."""
        return (self.mode == "realtime" and self.overruns == 0 and abs(self.real_time_factor - 1.0) <= 0.01
                and self.answered_on_time_pct >= 99.9)

    def lines(self) -> list[str]:
        rate = 1.0 / self.control_period
        cpu = ", ".join(f"{k} {v:.0%}" for k, v in self.cpu.items()) or "not measured"
        out = [f"rate: {rate:.0f} Hz (control period {self.control_period * 1e3:g} ms); {self.sim_time:.3f} s "
               f"simulated in {self.wall_time:.3f} s of the simulator's wall clock "
               f"({self.sim_time / self.wall_time if self.wall_time else math.nan:.3f}x real time)",
               f"samples answered before the next one: {self.answered_on_time_pct:.2f} % (goal >= 99.9 %)",
               f"bag: {self.samples_in_bag} of {self.samples_published} samples ({self.lost_in_bag} lost)",
               f"CPU per process (share of one core): {cpu}; load average {os.getloadavg()[0]:.2f}"]
        if self.mode == "realtime":
            if self.real_time_held:
                out.append("real time HELD: no overrun, sim time within 1 % of wall time, every sample answered "
                           "in time (>= 99.9 %)")
            else:
                why = []
                if self.overruns:
                    why.append(f"the simulator overran its period {self.overruns} times")
                if abs(self.real_time_factor - 1.0) > 0.01:
                    why.append(f"sim time ran at {self.real_time_factor:.3f}x the wall clock")
                if self.answered_on_time_pct < 99.9:
                    why.append(f"only {self.answered_on_time_pct:.2f} % of the samples were answered in time")
                out.append("REAL TIME NOT HELD: " + "; ".join(why) + ". These figures are NOT a real-time run; "
                           "try --rt-priority (SCHED_FIFO), a less busy machine or a longer --control-period.")
        return out


def _figures(mode: str, period: float, diags: dict[str, dict[str, str]], samples_in_bag: int,
             cpu: dict[str, float]) -> LoopFigures:
    d = _node_diag(diags, "crane_sim")
    if not d:
        raise NodeFailed("the bag holds no final diagnostics of crane_sim; was /diagnostics recorded?")

    def num(key: str, default: float = math.nan) -> float:
        try:
            return float(d.get(key, default))
        except ValueError:
            return default

    steps = int(num("steps_total", 0))
    resets = int(num("resets_total", 0))
    return LoopFigures(
        mode=mode, control_period=num("control_period_s", period), samples_published=steps + 1 + resets,
        samples_in_bag=samples_in_bag, answered_on_time_pct=num("total_commands_on_time_pct"),
        sim_time=steps * period, wall_time=num("total_wall_time_s"), overruns=int(num("overruns_total", 0)),
        real_time_factor=num("total_real_time_factor"), cpu=cpu)


def _report(controller: str, mode: str, bag: Path, out: Path, wall: float, meter: CpuMeter, sim_end: float,
            rt_priority: int) -> int:
    full = read_trace(bag)
    trace = full.move()
    metrics = trace.metrics()
    diags = final_diagnostics(bag)
    sim_wall = float(_node_diag(diags, "crane_sim").get("total_wall_time_s", "nan"))
    cpu = meter.share(sim_end - sim_wall, sim_end) if math.isfinite(sim_wall) else {}
    period = float(np.median(np.diff(full.t))) if len(full) > 1 else math.nan
    fig = _figures(mode, period, diags, len(full), cpu)
    print(f"\n{controller.upper()} step over ROS 2 ({mode}), from the bag: {len(trace)} samples of the move; "
          f"the demo took {wall:.1f} s\n")
    print(format_table(controller, metrics))
    print()
    for line in fig.lines():
        print(line)
    loop = {"mode": mode, "control_period_s": fig.control_period, "samples_published": fig.samples_published,
            "samples_in_bag": fig.samples_in_bag, "answered_on_time_pct": fig.answered_on_time_pct,
            "sim_time_s": fig.sim_time, "wall_time_s": fig.wall_time, "overruns": fig.overruns,
            "real_time_factor": fig.real_time_factor, "real_time_held": fig.real_time_held,
            "cpu_share": fig.cpu, "load_average": os.getloadavg()[0], "rt_priority": rt_priority}
    (out / "metrics.json").write_text(json.dumps({"bag": metrics.as_dict(), "loop": loop}, indent=2) + "\n")
    trace.to_csv(out / "bag.csv")
    cols = trace.columns()
    cols["t"] = trace.t - trace.t[0]
    plot_runs([(controller.upper(), cols)], out / "demo.png", signals=("x", "theta", "u", "S"),
              title=f"{controller.upper()}: step to {trace.x_ref[-1]:g} m over ROS 2")
    print(f"\nmetrics: {out / 'metrics.json'}, samples: {out / 'bag.csv'}, plot: {out / 'demo.png'}, "
          f"node logs: {out}/*.log")
    print(f"again from the bag: ftsm-crane analyze {bag} --plot {out / 'bag.png'}")
    return 0
