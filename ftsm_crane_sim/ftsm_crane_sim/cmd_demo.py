"""`ftsm-crane demo`: the paper's 1.5 m step over real ROS 2, recorded, measured, compared with the paper.

Three separate processes with the shipped parameter files: `crane_recorder`, `ftsm_controller`
(enabled, the move starts at its first state) and `crane_sim` (runs `--duration` s and stops by
itself). The simulator's clock starts only once the controller, the recorder and this command's own
monitor are connected to it (and each other), so every sample from t = 0 reaches all three. The metrics are
computed live from what the monitor receives, and again from the bag; both go beside the paper's figures.
Every process is stopped with SIGINT (SIGKILL after a grace period), also on Ctrl-C or an error.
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

from ftsm_crane_control.interface import CONTROLLER_STATE, JOINT_STATES, VOLTAGE_CMD
from ftsm_crane_control.law import Law
from ftsm_crane_control.metrics import Metrics
from ftsm_crane_control.paper import PAPER as FIGURES
from ftsm_crane_control.resources import config_path
from ftsm_crane_sim.bag import read_trace
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.plotting import plot_runs
from ftsm_crane_sim.trace import Trace, TraceBuilder, stamp_seconds

__all__ = ["register", "run", "PAPER", "NodeProcess", "find_executable", "NodeFailed"]

# What the paper reports for the simulated 1.5 m step (ftsm_crane_control.paper): metric -> (figure, text).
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
# joint_states readers the simulator waits for: controller, recorder, monitor, and a last one this
# command adds once everyone is connected (see _Monitor.release_simulator).
_SIM_SUBSCRIBERS = 4
_MATCH_GRACE = 0.5  # [s] after the graph shows every endpoint, for the other processes' matching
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
                   help="realtime: 1 kHz wall clock; lockstep: one step per command, deterministic (default realtime)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time [s] (default 10)")
    p.add_argument("--target", type=float, default=1.5, help="cart target of the step [m] (default 1.5)")
    p.add_argument("--out", type=Path, help="output directory (default out/demo_<timestamp>); the bag is OUT/bag")
    p.add_argument("--startup-timeout", type=float, default=30.0,
                   help="seconds for the nodes to come up and connect (default 30)")
    p.set_defaults(func=run)


class _Monitor:
    """This command's own subscriber: the live metrics come from what it receives."""

    def __init__(self) -> None:
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, Float64MultiArray

        from ftsm_crane_sim.ros_drain import receive_time, subscribe_draining

        self.node = Node("ftsm_demo_monitor")
        self.trace = TraceBuilder()
        self.received = 0
        qos = QoSProfile(depth=10000)  # reliable, volatile: as the crane nodes publish

        def on_state(msg: Any, info: dict[str, Any]) -> None:
            stamp = stamp_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec)
            self.trace.add_joint_state(receive_time(info), stamp, msg.name, msg.position, msg.velocity)
            self.received += 1

        def on_command(msg: Any, info: dict[str, Any]) -> None:
            self.trace.add_command(receive_time(info), msg.data)
            self.received += 1

        def on_controller(msg: Any, info: dict[str, Any]) -> None:
            self.trace.add_controller_state(msg.data)
            self.received += 1

        self._subs = [subscribe_draining(self.node, JointState, JOINT_STATES, on_state, qos),
                      subscribe_draining(self.node, Float64, VOLTAGE_CMD, on_command, qos),
                      subscribe_draining(self.node, Float64MultiArray, CONTROLLER_STATE, on_controller, qos)]
        self._msg_type = JointState
        self._trigger: Any = None

    def matched(self) -> bool:
        """This process's readers know the simulator's and the controller's writers."""
        return all(sub.get_publisher_count() >= 1 for sub in self._subs)

    def release_simulator(self) -> None:
        """The simulator's last awaited joint_states reader: its clock starts when this one is matched.

        A publisher can match a reader before the reader has matched it; samples sent in between
        are lost to that reader (and a keep-last-1 writer cannot resend them). Starting the clock
        only after every process has had time to match makes sample 0 reach everyone.
        """
        self._trigger = self.node.create_subscription(self._msg_type, JOINT_STATES, lambda data: None, 1, raw=True)

    def drop_trigger(self) -> None:
        if self._trigger is not None:
            self.node.destroy_subscription(self._trigger)
            self._trigger = None

    def subscribers(self, topic: str) -> int:
        return int(self.node.count_subscribers(topic))

    def publishers(self, topic: str) -> int:
        return int(self.node.count_publishers(topic))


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


def format_table(controller: str, live: Metrics, from_bag: Metrics | None) -> str:
    paper = PAPER.get(controller, {})
    rows = [("metric", "paper (simulation)", "this run (live)", "from the bag")]
    ld, bd = live.as_dict(), (from_bag.as_dict() if from_bag is not None else {})
    for key, label, unit in _ROWS:
        if key not in ld:
            continue
        rows.append((label, paper[key][1] if key in paper else "-", _fmt(ld[key], unit),
                     _fmt(bd[key], unit) if from_bag is not None else "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _wait(cond: Callable[[], bool], spin: Callable[[], None], procs: Sequence[NodeProcess], timeout: float,
          what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if not p.running:
                raise p.failure(f"stopped while waiting for {what}")
        if time.monotonic() > end:
            raise NodeFailed(f"timed out after {timeout:g} s waiting for {what}; outputs are in "
                             f"{procs[0].log_dir if procs else '.'}")
        spin()


def run(args: argparse.Namespace) -> int:
    duration = _check_finite("duration", args.duration, 0.5, 600.0)
    target = _check_finite("target", args.target, -100.0, 100.0)
    startup = _check_finite("startup-timeout", args.startup_timeout, 1.0, 600.0)
    ctrl_file = config_path("ftsm_crane_control", f"{args.controller}.yaml")
    sim_file = config_path("ftsm_crane_sim", "crane_sim.yaml")
    exes = {name: find_executable(pkg, name) for pkg, name in (
        ("ftsm_crane_sim", "crane_recorder"), ("ftsm_crane_control", "ftsm_controller"),
        ("ftsm_crane_sim", "crane_sim"))}
    out = _out_dir(args.out)
    bag = out / "bag"
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    recorder = NodeProcess("crane_recorder", [str(exes["crane_recorder"]), "--ros-args", "-p", f"bag:={bag}"],
                           env, out)
    ctrl_args = ["-p", "enabled:=true", "-p", f"initial_target:={target!r}", "-p", "reference:=step"]
    if args.mode == "lockstep":
        # The stale-state watchdog runs on the wall clock; in lockstep the simulator may pause longer
        # than the 50 ms real-time timeout on a loaded machine, and the watchdog's 0 V would then
        # race with the answer to the pending sample. Lockstep has its own timeout in the simulator.
        ctrl_args += ["-p", f"state_timeout:={_LOCKSTEP_STATE_TIMEOUT!r}"]
        # One state is outstanding at a time in lockstep, so a deep queue changes nothing for the
        # loop, but lets the reliable protocol resend what a stalled recorder or monitor missed.
        ctrl_args += ["-p", f"qos_depth:={_PUBLISHER_DEPTH}"]
    controller = NodeProcess("ftsm_controller", [
        str(exes["ftsm_controller"]), "--ros-args", "--params-file", str(ctrl_file), *ctrl_args], env, out)
    sim = NodeProcess("crane_sim", [
        str(exes["crane_sim"]), "--ros-args", "--params-file", str(sim_file), "-p", f"mode:={args.mode}",
        "-p", f"duration:={duration!r}", "-p", f"wait_for_subscribers:={_SIM_SUBSCRIBERS}",
        # Keep-last 1 cannot resend a sample a stalled reader missed (the shared-memory queue of a
        # process descheduled for ~0.3 s overflows on a loaded machine); the loop uses the newest anyway.
        "-p", f"qos_depth:={_PUBLISHER_DEPTH}"], env, out)

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    print(f"{args.controller} step to {target:g} m, {args.mode}, {duration:g} s; "
          f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}; output in {out}", flush=True)
    # Ctrl-C and SIGTERM become KeyboardInterrupt here (not rclpy's context shutdown), so the
    # children are always stopped in order below.
    _signals.clear()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    monitor = _Monitor()
    executor = SingleThreadedExecutor()
    executor.add_node(monitor.node)

    def spin() -> None:
        if _signals:
            raise KeyboardInterrupt
        executor.spin_once(timeout_sec=0.02)

    failed: NodeFailed | None = None
    interrupted = False
    started = time.monotonic()
    try:
        for p in (recorder, controller, sim):
            p.start()
        # readers: joint_states controller + recorder + monitor, voltage_cmd sim + recorder + monitor
        _wait(lambda: (monitor.subscribers(JOINT_STATES) >= 3 and monitor.subscribers(VOLTAGE_CMD) >= 3
                       and monitor.subscribers(CONTROLLER_STATE) >= 2 and monitor.matched()),
              spin, [recorder, controller, sim], startup, "the simulator, the controller and the recorder to connect")
        end = time.monotonic() + _MATCH_GRACE
        while time.monotonic() < end:
            spin()
        monitor.release_simulator()
        _wait(lambda: monitor.received > 0, spin, [recorder, controller, sim], startup, "the first sample")
        monitor.drop_trigger()
        _wait(lambda: not sim.running, spin, [recorder, controller], startup + 3.0 * duration + 30.0,
              f"{duration:g} s of simulated time")
        if sim.returncode != 0:
            raise sim.failure("failed")
        idle, count = time.monotonic(), monitor.received  # take what is still queued
        while time.monotonic() - idle < 0.3:
            spin()
            if monitor.received != count:
                idle, count = time.monotonic(), monitor.received
    except NodeFailed as exc:
        failed = exc
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    finally:
        codes = {p.name: p.stop() for p in (sim, controller, recorder)}
        monitor.node.destroy_node()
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
    return _report(args.controller, monitor.trace, bag, out, wall)


def _agreement(live_trace: Trace, bag_trace: Trace, live: Metrics, from_bag: Metrics) -> str:
    if live.as_dict() == from_bag.as_dict():
        return "its analysis gives the same metrics as the live ones"
    if len(live_trace) != len(bag_trace):
        return f"WARNING: the bag has {len(bag_trace)} samples of the move, the live monitor {len(live_trace)}"
    return (f"its analysis differs from the live metrics (metrics.json): samples without the controller's answer "
            f"{bag_trace.unmatched} in the bag, {live_trace.unmatched} live. The controller publishes keep-last 1, "
            f"so an answer the recorder or this monitor missed while descheduled is not resent (loaded machine)")


def _report(controller: str, builder: TraceBuilder, bag: Path, out: Path, wall: float) -> int:
    live_trace: Trace = builder.build().move()
    live = live_trace.metrics()
    bag_trace = read_trace(bag).move()
    from_bag = bag_trace.metrics()
    n = len(live_trace)
    print(f"\n{controller.upper()} step over ROS 2: {n} samples, "
          f"{live_trace.t[-1] - live_trace.t[0]:.3g} s simulated in {wall:.1f} s wall clock; the controller "
          f"answered {n - live_trace.unmatched}; {live_trace.late_commands} voltage_cmd reached this monitor "
          f"after the next sample\n")
    print(format_table(controller, live, from_bag))
    print(f"\nbag {bag}: {len(bag_trace)} samples; {_agreement(live_trace, bag_trace, live, from_bag)}")
    (out / "metrics.json").write_text(json.dumps({"live": live.as_dict(), "bag": from_bag.as_dict()}, indent=2)
                                      + "\n")
    live_trace.to_csv(out / "live.csv")
    cols = live_trace.columns()
    cols["t"] = live_trace.t - live_trace.t[0]
    plot_runs([(controller.upper(), cols)], out / "demo.png", signals=("x", "theta", "u", "S"),
              title=f"{controller.upper()}: step to {live_trace.x_ref[-1]:g} m over ROS 2")
    print(f"metrics: {out / 'metrics.json'}, live samples: {out / 'live.csv'}, plot: {out / 'demo.png'}, "
          f"node logs: {out}/*.log")
    print(f"again from the bag: ftsm-crane analyze {bag} --plot {out / 'bag.png'}")
    return 0
