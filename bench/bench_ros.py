"""The closed loop over real DDS: the shipped crane_sim + ftsm_controller + crane_recorder, measured in one run.

Not a test: prints figures measured now on this machine, with the load average beside each.
1. Real time, REALTIME_S at each control period of PERIODS (`ftsm-crane demo`, three processes
   with the shipped parameter files, recorder running): sim time against wall time, the share of
   samples answered before the next one, overruns, samples lost in the bag, CPU per process.
   Goals at the shipped rate: sim time within 1 % of wall time, >= 99.9 % answered, 0 lost.
2. Lockstep at 1 ms with the recorder running, LOCKSTEP_S of sim time: times real time (goal >= 2x).
3. The hardware path at the shipped rate and at 1 kHz, HARDWARE_S each: virtual_mcu (the plant at
   absolute deadlines on a pty) + serial_bridge + ftsm_controller + crane_recorder: the MCU's share
   of ticks with a command newer than the previous tick, its late ticks, samples in the bag, CPU.
4. Baselines, this run: a bare rclpy ping-pong between two processes (Float64 bounced, no work),
   once with `SingleThreadedExecutor.spin_once` on both ends and once with the loop's reused wait
   set and direct take (ftsm_crane_control.nodes.hot_path). The loop cannot beat the second.
Usage: bench_ros.py [--duration S] [--periods 0.005,0.002,0.001] [--lockstep-duration S] [--hardware-duration S]
                    [--parts sim,lockstep,hardware] [--rt-priority N]
The baselines always run, first, so every part has its same-run reference.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64

from ftsm_crane_control.core.interface import CONTROL_PERIOD

REALTIME_S = 60.0
PERIODS = (0.005, 0.002, 0.001)  # [s], slowest first (at 10 ms the paper's step moves by > 1 %)
LOCKSTEP_S = 10.0
HARDWARE_S = 30.0
PING_S = 5.0
PARTS = ("sim", "lockstep", "hardware")
BIN = Path(sys.executable).parent


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (5 min {five:.2f}) on {os.cpu_count()} CPUs"


def demo(mode: str, period: float, duration: float, out: Path, rt_priority: int = 0) -> dict[str, Any]:
    """One `ftsm-crane demo` run; its metrics.json 'loop' figures (raises with its output when it fails)."""
    proc = subprocess.run([str(BIN / "ftsm-crane"), "demo", "--mode", mode, "--control-period", repr(period),
                           "--duration", repr(duration), "--out", str(out), "--rt-priority", str(rt_priority)],
                          capture_output=True, text=True, timeout=duration * 10 + 120, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"demo {mode} at {period} s failed:\n{proc.stdout}\n{proc.stderr}")
    loop: dict[str, Any] = json.loads((out / "metrics.json").read_text())["loop"]
    return loop


def hardware(period: float, duration: float, tmp: Path, rt_priority: int = 0) -> dict[str, Any]:
    """virtual_mcu + serial_bridge + ftsm_controller + crane_recorder at `period` for `duration` s."""
    from ftsm_crane_sim.tools.bag_reader import read_trace
    from ftsm_crane_sim.tools.cmd_demo import CpuMeter, NodeProcess

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    tmp.mkdir(parents=True, exist_ok=True)
    period_us = round(period * 1e6)
    pre = ["chrt", "-f", str(rt_priority)] if rt_priority else []
    stats = tmp / "mcu_stats.json"
    bag = tmp / "bag"
    mcu = NodeProcess("virtual_mcu", [*pre, str(BIN / "virtual_mcu"), "--link", str(tmp / "mcu"), "--stats", str(stats),
                                      "--period-us", str(period_us), "--epoch", "first-command", "--duration",
                                      repr(duration), "--quiet"], env, tmp)
    nodes = [NodeProcess("crane_recorder", [*pre, str(BIN / "crane_recorder"), "--ros-args", "-p", f"bag:={bag}"],
                         env, tmp),
             NodeProcess("serial_bridge", [*pre, str(BIN / "serial_bridge"), "--ros-args", "-p", f"port:={tmp / 'mcu'}",
                                           "-p", f"sample_period_us:={period_us}",  # a managed node: activate now
                                           "-p", "autostart:=true", "-p", "auto_rearm:=true"], env, tmp),
             NodeProcess("ftsm_controller", [*pre, str(BIN / "ftsm_controller"), "--ros-args", "--params-file",
                                             str(_ctrl_yaml()),
                                             "-p", "enabled:=true", "-p", "initial_target:=1.5",
                                             "-p", f"dt:={period!r}"], env, tmp)]
    meter = CpuMeter([mcu, *nodes])
    try:
        nodes[0].start()
        time.sleep(2.0)  # the recorder's readers up before the first sample
        mcu.start()
        end = time.monotonic() + 20.0
        while not (tmp / "mcu").exists() and time.monotonic() < end:
            time.sleep(0.05)
        for n in nodes[1:]:
            n.start()
        end = time.monotonic() + duration + 90.0
        while mcu.running and time.monotonic() < end:
            meter.sample()
            time.sleep(0.1)
        t1 = time.monotonic()
    finally:
        for n in (mcu, *reversed(nodes)):
            n.stop()
    out: dict[str, Any] = json.loads(stats.read_text())
    wall = float(out["wall_time_s"])
    out["cpu_share"] = meter.share(t1 - wall, t1)
    t = read_trace(bag).t if (bag / "metadata.yaml").exists() else []
    out["samples_in_bag"] = len(t)
    # The stamps are the MCU's sample times (period apart): a gap between the first and the last is a lost sample.
    out["samples_lost_in_bag"] = round((t[-1] - t[0]) / period) + 1 - len(t) if len(t) else None
    return out


def _hardware_row(hw: dict[str, Any], period: float) -> str:
    """One hardware-path run in words: the MCU's view, the bag, CPU per process and per sample."""
    # CPU per sample [us] = share of a core x period: what one sample costs each process.
    cpu = ", ".join(f"{k} {v:.0%} ({v * period * 1e6:.0f} us/sample)" for k, v in hw["cpu_share"].items())
    share = hw["on_time_share"]
    return (f"ticks with a fresh command {100 * share if share is not None else float('nan'):.2f} %, "
            f"late ticks {hw['late_ticks']} (max {hw['max_late_us']:.0f} us), overruns {hw['overruns']}, "
            f"plant/wall {hw['plant_time_s'] / hw['wall_time_s']:.4f}, samples in bag "
            f"{hw['samples_in_bag']} of {hw['ticks']} MCU ticks, {hw['samples_lost_in_bag']} missing between the "
            f"bag's first and last; CPU {cpu}")


def _ctrl_yaml() -> Path:
    from ftsm_crane_control.core.resources import config_path

    return config_path("ftsm_crane_control", "ftsm.yaml")


# --- the ping-pong baselines ---------------------------------------------------------------------

def echo(style: str) -> int:
    """Child process of a ping-pong baseline: publish every `ping` back on `pong`."""
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node("bench_ros_echo")
    pub = node.create_publisher(Float64, "pong", 1)
    try:
        if style == "executor":
            node.create_subscription(Float64, "ping", pub.publish, 1)
            rclpy.spin(node)
        else:
            _lean_echo(node, pub)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _lean_echo(node: Any, pub: Any) -> None:
    from ftsm_crane_control.nodes.hot_path import HOT_PATH, LoopStopped, Waiter

    sub = node.create_subscription(Float64, "ping", lambda m: None, 1, callback_group=HOT_PATH)
    waiter = Waiter(node.context, [sub])
    try:
        while True:
            waiter.wait(-1)
            while (taken := waiter.take(sub)) is not None:
                pub.publish(taken[0])
    except LoopStopped:
        pass


def ping_pong(style: str) -> float:
    """Round trips per second between this process and an echo child, both in `style`."""
    from ftsm_crane_control.nodes.hot_path import HOT_PATH, Waiter

    child = subprocess.Popen([sys.executable, __file__, "--echo", style])
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_ros_ping", context=context)
    pub = node.create_publisher(Float64, "ping", 1)
    count = [0]
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def on_pong(msg: Float64) -> None:
        count[0] += 1
        pub.publish(msg)

    if style == "executor":
        node.create_subscription(Float64, "pong", on_pong, 1)

        def spin() -> None:
            executor.spin_once(timeout_sec=0.1)
    else:
        sub = node.create_subscription(Float64, "pong", lambda m: None, 1, callback_group=HOT_PATH)
        waiter = Waiter(context, [sub])

        def spin() -> None:
            waiter.wait(100_000_000)
            while (taken := waiter.take(sub)) is not None:
                on_pong(taken[0])
    try:
        end = time.monotonic() + 30.0
        while (pub.get_subscription_count() < 1 or node.count_publishers("pong") < 1) and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)  # both ends matched both ways
        pub.publish(Float64(data=0.0))
        while count[0] < 10 and time.monotonic() < end:
            spin()
        c0, t0 = count[0], time.perf_counter()
        while time.perf_counter() - t0 < PING_S:
            spin()
        return float(count[0] - c0) / (time.perf_counter() - t0)
    finally:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def main() -> int:
    if sys.argv[1:2] == ["--echo"]:
        return echo(sys.argv[2])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=REALTIME_S, help="real-time run length [s]")
    ap.add_argument("--periods", default=",".join(repr(p) for p in PERIODS), help="control periods [s]")
    ap.add_argument("--lockstep-duration", type=float, default=LOCKSTEP_S, help="lockstep sim time [s]")
    ap.add_argument("--hardware-duration", type=float, default=HARDWARE_S, help="hardware-path run length [s]")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"which parts to run, of {','.join(PARTS)}")
    ap.add_argument("--rt-priority", type=int, default=0, help="run the nodes under SCHED_FIFO (demo --rt-priority)")
    args = ap.parse_args()
    periods = [float(p) for p in args.periods.split(",") if p]
    parts = {p for p in args.parts.split(",") if p}
    if not parts <= set(PARTS):
        ap.error(f"--parts: unknown {', '.join(sorted(parts - set(PARTS)))}; choose from {', '.join(PARTS)}")
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}; {load()} at the start", flush=True)
    rows: list[tuple[str, str]] = []
    base_exec = ping_pong("executor")
    base_lean = ping_pong("waitset")
    rows.append(("ping-pong, executor spin_once (baseline)", f"{base_exec:.0f} round trips/s; {load()}"))
    rows.append(("ping-pong, reused wait set + take (baseline)", f"{base_lean:.0f} round trips/s; {load()}"))
    with tempfile.TemporaryDirectory(prefix="bench_ros_") as tmp:
        held: list[float] = []
        fifo = f", SCHED_FIFO {args.rt_priority}" if args.rt_priority else ""
        for i, period in enumerate(periods if "sim" in parts else []):
            f = demo("realtime", period, args.duration, Path(tmp) / f"rt{i}", args.rt_priority)
            # The three goals; overruns are reported beside them (a run with any is marked not real time).
            ok = (abs(f["real_time_factor"] - 1.0) <= 0.01 and f["answered_on_time_pct"] >= 99.9
                  and f["samples_in_bag"] == f["samples_published"])
            if ok:
                held.append(period)
            cpu = ", ".join(f"{k.split('_')[-1]} {v:.0%}" for k, v in f["cpu_share"].items())
            rows.append((f"real time {1 / period:.0f} Hz, {args.duration:g} s{fifo}",
                         f"sim/wall {f['sim_time_s'] / f['wall_time_s']:.4f}, answered in time "
                         f"{f['answered_on_time_pct']:.2f} %, overruns {f['overruns']}, lost in bag "
                         f"{f['samples_published'] - f['samples_in_bag']} of {f['samples_published']}; "
                         f"CPU {cpu}; goals {'MET' if ok else 'NOT met'}; {load()}"))
            print(f"  {rows[-1][0]}: {rows[-1][1]}", flush=True)
        if "lockstep" in parts:
            ls = demo("lockstep", 0.001, args.lockstep_duration, Path(tmp) / "ls", args.rt_priority)
            speed = ls["sim_time_s"] / ls["wall_time_s"]
            rows.append((f"lockstep 1 ms with the recorder{fifo}",
                         f"{speed:.2f}x real time ({1000 * speed:.0f} steps/s, goal >= 2x), lost in bag "
                         f"{ls['samples_published'] - ls['samples_in_bag']}; "
                         f"{speed * 1000 / base_lean:.0%} of the wait-set ping-pong; {load()}"))
        for i, period in enumerate(sorted({CONTROL_PERIOD, 0.001}, reverse=True) if "hardware" in parts else []):
            hw = hardware(period, args.hardware_duration, Path(tmp) / f"hw{i}", args.rt_priority)
            rows.append((f"hardware path {1 / period:.0f} Hz, {args.hardware_duration:g} s{fifo}",
                         _hardware_row(hw, period) + f"; {load()}"))
            print(f"  {rows[-1][0]}: {rows[-1][1]}", flush=True)
    if "sim" in parts:
        rows.append(("highest rate meeting the real-time goals",
                     f"{1 / min(held):.0f} Hz" if held else "none of the rates measured"))
    w = max(len(r[0]) for r in rows)
    print()
    for name, value in rows:
        print(f"{name:<{w}}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
