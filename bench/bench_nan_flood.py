"""A NaN flood through the real `ftsm_controller` process: answers/s for normal, NaN and +-inf states, one run.

Not a test: prints figures measured now on this machine, with the load average beside them.
Issue 13 (item 7): a NaN flood slowed the controller to about 112 answers/s from about 500. Here the
shipped controller (ftsm.yaml, enabled, the paper's 1.5 m step) runs as its own process; this
process plays the simulator in ping-pong: it publishes one JointState, waits for that state's
voltage_cmd and its controller_state row (same stamp; a refused state is answered with 0 V and the
NONFINITE_INPUT guard), then sends the next, as fast as the controller answers. The kinds take turns
in ROUNDS segments of SEGMENT_S each, so a load change on the machine hits them all alike; normal
states are the baseline of the same run. Besides answers/s (wall time, load-sensitive) it prints the
controller process's CPU time per answer (/proc, 10 ms ticks), and then the node's JointState
callback timed in this process without DDS (ControllerNode._on_state, best of IN_PROCESS_REPEATS),
which the other agents' load disturbs least. Goal: every bad kind answers at >= 0.9x the normal rate
(a flood does not slow the controller).
Usage: bench_nan_flood.py [--rounds N] [--segment S]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import rclpy
from builtin_interfaces.msg import Time
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from ftsm_crane_control.core import interface as itf
from ftsm_crane_control.core.law import Guard
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.nodes.hot_path import HOT_PATH, Waiter
from ftsm_crane_sim.tools.cmd_demo import NodeProcess

ROUNDS = 20
SEGMENT_S = 0.5  # [s] of ping-pong per kind and round: short turns, so load bursts hit every kind
DT = 0.005  # [s] between stamps, the shipped dt: no state is late, missed or a stamp jump
ANSWER_TIMEOUT_NS = 1_000_000_000  # a state unanswered after 1 s is counted lost and the next one sent
BIN = Path(sys.executable).parent
COL = {name: i for i, name in enumerate(itf.CONTROLLER_STATE_LAYOUT)}
NAN, INF = math.nan, math.inf
KINDS: dict[str, tuple[float, float, float, float]] = {  # x [m], theta [rad], x_dot [m/s], theta_dot [rad/s]
    "normal": (0.0, 0.0, 0.0, 0.0),
    "NaN": (NAN, NAN, NAN, NAN),
    "+inf": (INF, INF, INF, INF),
    "-inf": (-INF, -INF, -INF, -INF),
}
GOAL = 0.9  # bad-state answers/s over normal, at least
IN_PROCESS_REPEATS = 40
IN_PROCESS_STATES = 1000  # per timed repeat (about 20 ms: short, so some repeat runs undisturbed)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (5 min {five:.2f}) on {os.cpu_count()} CPUs"


def cpu_s(pid: int) -> float:
    """User + system CPU time of process `pid` [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class PingPong:
    """This process's end: one JointState out, its voltage_cmd and controller_state back."""

    def __init__(self) -> None:
        rclpy.init(domain_id=int(os.environ["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("bench_nan_flood")
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(JointState, itf.JOINT_STATES, reliable)
        self.sub_u = self.node.create_subscription(Float64, itf.VOLTAGE_CMD, lambda m: None, reliable,
                                                   callback_group=HOT_PATH)
        self.sub_st = self.node.create_subscription(Float64MultiArray, itf.CONTROLLER_STATE, lambda m: None,
                                                    reliable, callback_group=HOT_PATH)
        self.waiter = Waiter(self.node.context, [self.sub_u, self.sub_st])
        self.msg = JointState()
        self.msg.name = [itf.CART_JOINT, itf.SWING_JOINT]
        self.k = 0  # stamps k * DT
        self.volts: deque[float] = deque()  # voltage_cmd not yet paired with its controller_state row
        self.rows: deque[list[float]] = deque()
        self.wrong = 0  # answers whose voltage or guard does not fit the state's kind
        self.examples: list[str] = []

    def matched(self) -> bool:
        return (self.pub.get_subscription_count() >= 1 and self.node.count_publishers(itf.VOLTAGE_CMD) >= 1
                and self.node.count_publishers(itf.CONTROLLER_STATE) >= 1)

    def exchange(self, state: tuple[float, float, float, float]) -> bool:
        """Send one state; True once both of its answers arrived, False after ANSWER_TIMEOUT_NS."""
        self.k += 1
        ns = round(self.k * DT * 1e9)
        sec, nanosec = divmod(ns, 1_000_000_000)
        self.msg.header.stamp = Time(sec=sec, nanosec=nanosec)
        stamp = sec + nanosec * 1e-9  # as the controller reads it, to the last bit
        self.msg.position = [state[0], state[1]]
        self.msg.velocity = [state[2], state[3]]
        self.pub.publish(self.msg)
        end = time.monotonic_ns() + ANSWER_TIMEOUT_NS
        while True:
            left = end - time.monotonic_ns()
            if left <= 0:
                return False
            self.waiter.wait(left)
            while (u := self.waiter.take(self.sub_u)) is not None:
                self.volts.append(u[0].data)
            while (st := self.waiter.take(self.sub_st)) is not None:
                self.rows.append(list(st[0].data))
            answer = None
            while self.volts and self.rows:  # the n-th row follows the n-th voltage (stale-state 0 V too)
                volt, row = self.volts.popleft(), self.rows.popleft()
                # A stale-state row (the watchdog's 0 V) repeats the last stamp: the state's own row is the first.
                if answer is None and row[COL["stamp"]] == stamp and not int(row[COL["guard"]]) & int(Guard.STALE):
                    answer = volt, row
            if answer is not None:
                break
        volt, row = answer
        bad = not all(map(math.isfinite, state))
        guard = int(row[COL["guard"]])
        if bad != bool(guard & int(Guard.NONFINITE_INPUT)) or (bad and volt != 0.0) or volt != row[COL["u"]]:
            self.wrong += 1
            if len(self.examples) < 3:
                self.examples.append(f"state {state}: {volt} V, row {row}")
        return True

    def close(self) -> None:
        self.waiter.close()
        self.node.destroy_node()
        rclpy.try_shutdown()


def in_process() -> dict[str, float]:
    """ControllerNode._on_state per call [s] for each kind, best of IN_PROCESS_REPEATS, kinds interleaved.

    Its publishers go out on ROS_DOMAIN_ID with nobody listening (the ping-pong is over by then)."""
    from rclpy.parameter import Parameter

    from ftsm_crane_control.nodes.controller_node import ControllerNode

    rclpy.init(domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    node = ControllerNode(parameter_overrides=[Parameter("enabled", value=True),
                                               Parameter("initial_target", value=1.5)])
    msgs = {}
    for kind, (x, theta, x_dot, theta_dot) in KINDS.items():
        m = JointState()
        m.name, m.position, m.velocity = [itf.CART_JOINT, itf.SWING_JOINT], [x, theta], [x_dot, theta_dot]
        msgs[kind] = m
    k = 0
    best = dict.fromkeys(KINDS, math.inf)
    try:
        for _ in range(IN_PROCESS_REPEATS):
            for kind, m in msgs.items():
                t0 = time.perf_counter()
                for _ in range(IN_PROCESS_STATES):
                    k += 1
                    m.header.stamp = Time(sec=k // 200, nanosec=(k % 200) * 5_000_000)  # DT apart
                    node._on_state(m)
                best[kind] = min(best[kind], (time.perf_counter() - t0) / IN_PROCESS_STATES)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=ROUNDS, help="segments per kind")
    ap.add_argument("--segment", type=float, default=SEGMENT_S, help="length of one segment [s]")
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}; {load()} at the start", flush=True)
    answers = dict.fromkeys(KINDS, 0)
    lost = dict.fromkeys(KINDS, 0)
    wall = dict.fromkeys(KINDS, 0.0)
    cpu = dict.fromkeys(KINDS, 0.0)
    with tempfile.TemporaryDirectory(prefix="bench_nan_flood_") as tmp:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        ctrl = NodeProcess("ftsm_controller", [str(BIN / "ftsm_controller"), "--ros-args", "--params-file",
                                               str(config_path("ftsm_crane_control", "ftsm.yaml")),
                                               "-p", "enabled:=true", "-p", "initial_target:=1.5",
                                               "-p", f"dt:={DT!r}"], env, Path(tmp))
        ctrl.start()
        assert ctrl.proc is not None
        pp = PingPong()
        try:
            end = time.monotonic() + 60.0
            while not pp.matched():
                if not ctrl.running or time.monotonic() > end:
                    raise ctrl.failure("did not match the bench's topics")
                rclpy.spin_once(pp.node, timeout_sec=0.05)
            while not pp.exchange(KINDS["normal"]):  # the first states may go before the match is both ways
                if not ctrl.running or time.monotonic() > end:
                    raise ctrl.failure("did not answer")
            for _ in range(200):  # warm both ends
                pp.exchange(KINDS["normal"])
            load_start = os.getloadavg()[0]
            names = list(KINDS)
            for r in range(args.rounds):
                for kind in names[r % len(names):] + names[:r % len(names)]:  # rotate who goes first
                    c0, t0 = cpu_s(ctrl.proc.pid), time.perf_counter()
                    while time.perf_counter() - t0 < args.segment:
                        if pp.exchange(KINDS[kind]):
                            answers[kind] += 1
                        else:
                            lost[kind] += 1
                    wall[kind] += time.perf_counter() - t0
                    cpu[kind] += cpu_s(ctrl.proc.pid) - c0
            load_end = os.getloadavg()[0]
            if not ctrl.running:
                raise ctrl.failure("exited during the run")
        finally:
            pp.close()
            ctrl.stop()
        warnings = Path(ctrl.log_path).read_text(errors="replace").count("non-finite state")
    base = answers["normal"] / wall["normal"]
    print(f"{args.rounds} rounds x {args.segment:g} s per kind, kinds interleaved; load average "
          f"{load_start:.2f} at start, {load_end:.2f} at end (2 cores)")
    print(f"{'states':8s} {'answers/s':>10s} {'vs normal':>10s} {'CPU/answer':>11s} {'answers':>8s} {'lost':>5s}")
    met = True
    for kind in KINDS:
        rate = answers[kind] / wall[kind]
        per = cpu[kind] / answers[kind] * 1e6 if answers[kind] else math.nan
        met &= kind == "normal" or rate >= GOAL * base
        print(f"{kind:8s} {rate:10.0f} {rate / base:9.2f}x {per:8.0f} us {answers[kind]:8d} {lost[kind]:5d}")
    print(f"answers not fitting their state (voltage, guard): {pp.wrong}; controller warnings "
          f"'non-finite state' logged: {warnings} (throttled to 1/s)")
    for text in pp.examples:
        print(f"  e.g. {text}")
    cb = in_process()
    print(f"the node's JointState callback in this process, no DDS (best of {IN_PROCESS_REPEATS} x "
          f"{IN_PROCESS_STATES}; {load()}):")
    print("  " + ", ".join(f"{kind} {t * 1e6:.2f} us ({t / cb['normal']:.2f}x)" for kind, t in cb.items()))
    print(f"goal: every bad kind >= {GOAL}x the normal rate: {'MET' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
