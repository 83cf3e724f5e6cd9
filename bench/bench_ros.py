"""The closed loop over real DDS: crane_sim + ftsm_controller as two processes, measured in one run.

Not a test: prints figures measured now on this machine.
1. Real time at 1 kHz for REALTIME_S: latency from the simulator sending sample k to it receiving
   the first command after it (p50/p99/max, the simulator's own monotonic clock), and the share of
   samples whose command arrived before the next sample (goal: >= 99 %). Also the controller's
   own state-to-command compute time (its diagnostics, per 1 s window).
2. Lockstep for LOCKSTEP_S of sim time: steps per second against the in-process `simulate` of the
   same scenario as baseline (goal: lockstep at least 2x faster than real time).
3. For context, the bare rclpy round trip on this machine now: two minimal processes bouncing a
   Float64 (this one and an echo child), no work per message. Lockstep cannot beat it.
The node figures come from their final /diagnostics; this process only listens to /diagnostics.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from ftsm_crane_control.resources import config_path
from ftsm_crane_sim.simulator import Scenario, simulate

REALTIME_S = 12.0
LOCKSTEP_S = 10.0
BIN = Path(sys.executable).parent


class Run:
    """The two nodes on a private domain, and a listener for their diagnostics."""

    def __init__(self, sim_params: dict[str, str], ctrl_params: dict[str, str], log_dir: Path) -> None:
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
        self.diag: dict[str, dict[str, str]] = {}
        self.windows: dict[str, list[dict[str, str]]] = {}
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("bench_ros_listener", context=self.context)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.procs: list[subprocess.Popen[bytes]] = []
        self.logs: list[Path] = []
        for exe, pkg_file, params in (("ftsm_controller", ("ftsm_crane_control", "ftsm.yaml"), ctrl_params),
                                      ("crane_sim", ("ftsm_crane_sim", "crane_sim.yaml"), sim_params)):
            args = [str(BIN / exe), "--ros-args", "--params-file", str(config_path(*pkg_file))]
            for k, v in params.items():
                args += ["-p", f"{k}:={v}"]
            log = log_dir / f"{exe}.log"
            self.logs.append(log)
            self.procs.append(subprocess.Popen(args, env=self.env, stdout=log.open("wb"), stderr=subprocess.STDOUT))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            self.diag[st.name] = values
            self.windows.setdefault(st.name, []).append(values)

    def wait_sim(self, timeout: float) -> dict[str, str]:
        """Spin until the simulator has ended and reported 'finished'; its final values."""
        sim = self.procs[1]
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.1)
            if sim.poll() is not None and self.diag.get("/crane_sim", {}).get("state") == "finished":
                for _ in range(5):
                    self.executor.spin_once(timeout_sec=0.1)
                return self.diag["/crane_sim"]
        raise RuntimeError("simulator did not finish; logs:\n" + "\n".join(p.read_text() for p in self.logs))

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(5.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def realtime(log_dir: Path) -> tuple[dict[str, str], list[dict[str, str]]]:
    run = Run({"mode": "realtime", "duration": repr(REALTIME_S), "wait_for_subscribers": "1"},
              {"enabled": "true", "initial_target": "1.5"}, log_dir)
    try:
        final = run.wait_sim(REALTIME_S + 60.0)
        return final, run.windows.get("/ftsm_controller", [])
    finally:
        run.close()


def lockstep(log_dir: Path) -> dict[str, str]:
    run = Run({"mode": "lockstep", "duration": repr(LOCKSTEP_S), "wait_for_subscribers": "1",
               "lockstep_timeout": "5.0"},
              {"enabled": "true", "initial_target": "1.5", "state_timeout": "5.0"}, log_dir)
    try:
        return run.wait_sim(LOCKSTEP_S * 10 + 60.0)
    finally:
        run.close()


PING_N = 3000


def echo() -> int:
    """Child process of the ping-pong baseline: publish every `ping` back on `pong`."""
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node("bench_ros_echo")
    pub = node.create_publisher(Float64, "pong", 1)
    node.create_subscription(Float64, "ping", pub.publish, 1)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_pong_round_trips_per_s() -> float:
    from std_msgs.msg import Float64

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    child = subprocess.Popen([sys.executable, __file__, "--echo"], env=env)
    context = Context()
    rclpy.init(context=context, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_ros_ping", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    count = [0]
    pub = node.create_publisher(Float64, "ping", 1)

    def on_pong(msg: Float64) -> None:
        count[0] += 1
        pub.publish(msg)

    node.create_subscription(Float64, "pong", on_pong, 1)
    try:
        end = time.monotonic() + 30.0
        while (pub.get_subscription_count() < 1 or node.count_publishers("pong") < 1) and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)  # both ends matched both ways
        pub.publish(Float64(data=0.0))
        while count[0] < 10 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        c0, t0 = count[0], time.perf_counter()
        while count[0] < c0 + PING_N and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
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


def in_process_steps_per_s() -> float:
    sc = Scenario(duration=LOCKSTEP_S)
    best = min(_timed(lambda: simulate(sc)) for _ in range(3))
    return sc.steps / best


def _timed(fn: Any) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> int:
    if sys.argv[1:] == ["--echo"]:
        return echo()
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="bench_ros_") as tmp:
        rt, ctrl_windows = realtime(Path(tmp))
        ls = lockstep(Path(tmp))
    base = in_process_steps_per_s()
    rtt = ping_pong_round_trips_per_s()
    steps = float(ls["steps_total"])
    ls_rate = steps / float(ls["total_wall_time_s"])
    busy = [w for w in ctrl_windows if w.get("compute_latency_p99_us", "nan") != "nan"]
    p50 = sorted(float(w["compute_latency_p50_us"]) for w in busy)
    p99 = max((float(w["compute_latency_p99_us"]) for w in busy), default=float("nan"))
    cmax = max((float(w["compute_latency_max_us"]) for w in busy), default=float("nan"))
    rt_wall = float(rt["total_wall_time_s"])
    rows = [
        ("real time, 1 kHz", f"{float(rt['steps_total']):.0f} steps in {rt_wall:.2f} s wall "
         f"(sim {float(rt['sim_time_s']):.1f} s; late steps {rt['late_total']})", ""),
        ("  sample -> command latency p50", f"{float(rt['total_command_latency_p50_us']):.0f} us", ""),
        ("  sample -> command latency p99", f"{float(rt['total_command_latency_p99_us']):.0f} us", ""),
        ("  sample -> command latency max", f"{float(rt['total_command_latency_max_us']):.0f} us", ""),
        ("  commands before the next sample", f"{float(rt['total_commands_on_time_pct']):.2f} %", "goal >= 99 %"),
        ("  controller compute p50 (median window)", f"{p50[len(p50) // 2] if p50 else float('nan'):.0f} us", ""),
        ("  controller compute p99 / max (worst window)", f"{p99:.0f} / {cmax:.0f} us", ""),
        ("lockstep", f"{steps:.0f} steps in {float(ls['total_wall_time_s']):.2f} s wall", ""),
        ("  lockstep steps/s", f"{ls_rate:.0f}", f"{ls_rate / 1000.0:.2f}x real time, goal >= 2x"),
        ("  in-process simulate steps/s (baseline)", f"{base:.0f}", ""),
        ("  lockstep / in-process", f"{ls_rate / base:.4f}", f"{1e6 / ls_rate:.0f} us per step over DDS"),
        ("bare rclpy ping-pong round trips/s", f"{rtt:.0f}", f"lockstep reaches {ls_rate / rtt:.0%} of it"),
    ]
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    for name, value, note in rows:
        print(f"{name:<{w0}}  {value:<{w1}}  {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
