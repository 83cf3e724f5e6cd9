"""The serial hardware path over a pseudo-terminal at the default 921600 baud, measured in one run.

Not a test: prints figures measured now on this machine. A pty moves bytes as fast as the
kernel copies them; it does not enforce the baud rate, so nothing here includes the wire time
of a real UART (217 µs per SAMPLE, 119 µs per COMMAND at 921600 baud, docs/protocol.md sec. 4),
and the rate ceiling of phase C can exceed the 4608 SAMPLE/s a real link carries.

A. Baselines, this run: a 20-byte frame through the bare pty (write -> read in another thread);
   one DDS hop between two rclpy processes (this one -> an echo node, and back).
B. The bridge at 1 kHz for BRIDGE_S: this process plays the MCU on the pty (SAMPLE frames at
   absolute deadlines, the sample number coded in the cart counts), the echo node answers every
   joint_states with a voltage_cmd carrying the position, so every COMMAND read back names its
   sample. Figures: zero loss (every frame decoded, every state published), sample -> state and
   voltage_cmd -> serial bytes (from outside: our pty write / the echo's receive, all on the one
   monotonic clock; and the bridge's own histograms), the loop (sample written -> its COMMAND read),
   and the share of samples whose own COMMAND was back before the next sample (strict: a loop
   slower than one period scores low even when a command arrives every period).
C. Rate ceiling: the same bridge fed at RATES for RATE_S each: decoded and published per second,
   with or without loss.
D. The whole hardware path: virtual_mcu + serial_bridge + ftsm_controller for LOOP_S (1.5 m step,
   then holding): share of MCU ticks at which a new COMMAND had arrived since the previous tick
   (on time at 1 kHz; crane_sim's definition), against the same controller driving crane_sim over
   DDS for the same time (baseline).
"""

from __future__ import annotations

import array
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from ftsm_crane_bridge.core.protocol import PROTOCOL_VERSION, Command, FrameDecoder, Hello, Sample, StatusFlags, encode
from ftsm_crane_control.core.resources import config_path

BRIDGE_S = 30.0
RATES = (2000, 4000, 8000, 16000)  # [SAMPLE/s]
RATE_S = 5.0
LOOP_S = 30.0
BASELINE_N = 3000
BIN = Path(sys.executable).parent
QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)  # the control topics' QoS
RESIDUES = 3900  # sample number mod this, +50, is the cart count: 1 count = 1 mm = 1 mV back
OFFSET = 50
WALL_MINUS_MONO = time.time_ns() - time.monotonic_ns()  # the bridge stamps diagnostics with the wall clock


def pct(values: Any, p: float) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, p)) if a.size else float("nan")


# --- the echo node (a child process) -----------------------------------------------------------


def echo_main(out: str) -> int:
    """joint_states -> voltage_cmd = position[0]; receive and publish times dumped on SIGUSR1 and at exit."""
    rclpy.init()
    node = rclpy.create_node("bench_echo")
    pub = node.create_publisher(Float64, "voltage_cmd", QOS)
    recv, xs = array.array("q"), array.array("d")
    dump = threading.Event()
    stop = threading.Event()

    def on_state(msg: JointState) -> None:
        t = time.monotonic_ns()
        x = msg.position[0]
        pub.publish(Float64(data=x))
        recv.append(t)
        xs.append(x)

    node.create_subscription(JointState, "joint_states", on_state, QOS)
    signal.signal(signal.SIGUSR1, lambda *_: dump.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    part = 0
    while not stop.is_set():
        ex.spin_once(timeout_sec=0.05)
        if dump.is_set() or stop.is_set():
            Path(f"{out}.{part}.json").write_text(json.dumps({"recv": list(recv), "x": list(xs)}))
            Path(f"{out}.{part}.done").touch()
            recv, xs = array.array("q"), array.array("d")
            part += 1
            dump.clear()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


class Echo:
    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        self.base = tmp / "echo"
        self.part = 0
        self.proc = subprocess.Popen([sys.executable, __file__, "--echo", str(self.base)], env=env)

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """Everything the echo received since the last take: (receive times [ns], positions)."""
        self.proc.send_signal(signal.SIGUSR1)
        done = Path(f"{self.base}.{self.part}.done")
        end = time.monotonic() + 10
        while not done.exists() and time.monotonic() < end:
            time.sleep(0.02)
        data = json.loads(Path(f"{self.base}.{self.part}.json").read_text())
        self.part += 1
        return np.array(data["recv"], dtype=np.int64), np.array(data["x"])

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(10)


# --- this process: listener, DDS baseline, MCU emulator ----------------------------------------


class Listener:
    def __init__(self, domain: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_serial", context=self.context)
        self.diag: dict[str, dict[str, str]] = {}
        self.cmd_times: list[tuple[int, float]] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.cmd_sub = self.node.create_subscription(Float64, "voltage_cmd", self._on_cmd, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.pub = self.node.create_publisher(JointState, "joint_states", QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = False
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for st in msg.status:
            d = {kv.key: kv.value for kv in st.values}
            d["_message"] = st.message
            d["_mono_ns"] = str(stamp - WALL_MINUS_MONO)  # when the counters were read, on our clock
            self.diag[st.name] = d

    def _on_cmd(self, msg: Float64) -> None:
        self.cmd_times.append((time.monotonic_ns(), msg.data))

    def wait_diag(self, node: str, timeout: float = 30.0, **where: str) -> dict[str, str]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            d = self.diag.get(node)
            if d is not None and all(d.get(k) == v for k, v in where.items()):
                return d
            time.sleep(0.05)
        raise RuntimeError(f"no diagnostics from {node} with {where}: {self.diag.get(node)}")

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def pty_baseline(n: int = 2000) -> np.ndarray:
    """One-way latency of a 20-byte frame through a bare pty (writer and reader threads) [ns]."""
    master, slave = os.openpty()
    tty.setraw(slave)
    sent: list[int] = []
    got: list[int] = []
    frame = encode(Sample(0, 1, 1, 0.0), 0)

    def reader() -> None:
        buf = b""
        while len(got) < n:
            ready, _, _ = select.select([slave], [], [], 1.0)
            if not ready:
                return
            buf += os.read(slave, 4096)
            while len(buf) >= len(frame):
                buf = buf[len(frame):]
                got.append(time.monotonic_ns())

    th = threading.Thread(target=reader)
    th.start()
    deadline = time.monotonic_ns()
    for _ in range(n):
        deadline += 1_000_000
        time.sleep(max(deadline - time.monotonic_ns(), 0) * 1e-9)
        sent.append(time.monotonic_ns())
        os.write(master, frame)
    th.join()
    os.close(master)
    os.close(slave)
    return np.array(got[: len(sent)]) - np.array(sent[: len(got)])


def dds_baseline(listener: Listener, echo: Echo, n: int = BASELINE_N) -> tuple[np.ndarray, np.ndarray]:
    """(this process -> echo, echo -> this process) one-way DDS latencies [ns], 1 kHz."""
    end = time.monotonic() + 20
    while listener.pub.get_subscription_count() < 1 and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(0.5)
    listener.cmd_times.clear()
    echo.take()
    sent = np.zeros(n, dtype=np.int64)
    msg = JointState(name=["cart", "swing"], position=[0.0, 0.0], velocity=[0.0, 0.0])
    deadline = time.monotonic_ns()
    for k in range(n):
        deadline += 1_000_000
        time.sleep(max(deadline - time.monotonic_ns(), 0) * 1e-9)
        msg.position = [float(k), 0.0]
        sent[k] = time.monotonic_ns()
        listener.pub.publish(msg)
    time.sleep(0.5)
    recv, xs = echo.take()
    idx = xs.astype(np.int64)
    there = recv - sent[idx]
    back = np.array([t for t, _ in listener.cmd_times], dtype=np.int64)
    back_idx = np.array([int(v) for _, v in listener.cmd_times])
    echo_recv = dict(zip(idx.tolist(), recv.tolist(), strict=True))
    ret = np.array([t - echo_recv[k] for t, k in zip(back, back_idx, strict=True) if k in echo_recv])
    listener.node.destroy_publisher(listener.pub)  # from here on only the bridge publishes joint_states
    listener.node.destroy_subscription(listener.cmd_sub)  # and this process stays out of the loop
    return there, ret


class EmulatedMcu:
    """The MCU side of the pty in this process: SAMPLEs at absolute deadlines, HELLO answers, COMMANDs timed."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.period_ns = 1_000_000
        self.t_write = array.array("q")  # write time of each streamed SAMPLE [ns]
        self.all_writes = array.array("q")  # of every SAMPLE, streamed or not [ns]
        self.commands = array.array("q")  # read time [ns]
        self.command_mv = array.array("i")
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._streaming = threading.Event()
        self._t_us = 0
        self.handshakes = 0
        threading.Thread(target=self._reader, daemon=True).start()
        threading.Thread(target=self._writer, daemon=True).start()

    def _send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.master, view):]

    def written_between(self, a_ns: int, b_ns: int) -> int:
        with self._lock:
            w = np.array(self.all_writes, dtype=np.int64)
        return int(np.searchsorted(w, b_ns, side="right") - np.searchsorted(w, a_ns, side="right"))

    def _reader(self) -> None:
        dec = FrameDecoder()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.1)
            if not ready:
                continue
            t = time.monotonic_ns()
            for f in dec.feed(os.read(self.master, 4096)):
                if isinstance(f.msg, Hello):
                    self.handshakes += 1
                    with self._lock:
                        self._send(encode(Hello(PROTOCOL_VERSION, 1000, 0xBE7C, f.msg.voltage_limit), self._seq))
                        self._seq = (self._seq + 1) % 65536
                elif isinstance(f.msg, Command) and f.msg.enable:
                    self.commands.append(t)
                    self.command_mv.append(round(f.msg.voltage * 1000))

    def _writer(self) -> None:
        """Frames at absolute deadlines; above 2 kHz those due are written together every 0.5 ms."""
        due = time.monotonic_ns()
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if due > now:
                time.sleep((due - now) * 1e-9 if self.period_ns >= 500_000 else 0.0005)
                continue
            if now - due > 50_000_000:  # far behind (not scheduled): drop the backlog
                due = now
            burst = bytearray()
            n = 0
            while due <= now and n < 64:
                period = self.period_ns
                self._t_us = (self._t_us + period // 1000) % (1 << 32)
                k = len(self.t_write) + n
                # Between phases the counts say 40 mm: the echo's answers to those match no sample.
                cart = OFFSET + k % RESIDUES if self._streaming.is_set() else OFFSET - 10
                with self._lock:
                    burst += encode(Sample(self._t_us, cart, 2048, 0.0, StatusFlags.ENABLED), self._seq)
                    self._seq = (self._seq + 1) % 65536
                n += 1
                due += period
            with self._lock:
                self._send(bytes(burst))
                t = time.monotonic_ns()
                self.all_writes.extend([t] * n)
                if self._streaming.is_set():
                    self.t_write.extend([t] * n)

    def stream(self, on: bool) -> None:
        if on:
            self._streaming.set()
        else:
            self._streaming.clear()

    def close(self) -> None:
        self._stop.set()
        time.sleep(0.2)
        os.close(self.master)
        os.close(self.slave)


def sample_of(residue: np.ndarray, t: np.ndarray, t_write: np.ndarray) -> np.ndarray:
    """Index of the latest sample with that residue written no later than t."""
    last = np.searchsorted(t_write, t, side="right") - 1
    return last - np.mod(last - residue, RESIDUES)


def phase_b(listener: Listener, echo: Echo, env: dict[str, str], tmp: Path) -> tuple[dict[str, Any], Any]:
    mcu = EmulatedMcu()
    log = open(tmp / "bridge.log", "wb")
    bridge = subprocess.Popen([str(BIN / "serial_bridge"), "--ros-args", "--params-file",
                               str(config_path("ftsm_crane_bridge", "serial_bridge.yaml")), "-p", f"port:={mcu.path}",
                               "-p", "cart_gain:=1000.0", "-p", "cart_offset:=0.0", "-p", "diagnostics_period:=0.25",
                               # the sample number travels in the cart counts: more than a 12-bit ADC gives
                               "-p", "adc_bits:=16", "-p", "autostart:=true"],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
    listener.wait_diag("/serial_bridge", state="connected")
    time.sleep(1.0)  # discovery of the echo and the bridge
    echo.take()
    base = listener.wait_diag("/serial_bridge", state="connected")
    n0 = len(mcu.commands)
    mcu.stream(True)
    time.sleep(BRIDGE_S)
    mcu.stream(False)
    time.sleep(0.5)
    end = listener.wait_diag("/serial_bridge", state="connected")
    recv, xs = echo.take()
    with mcu._lock:
        t_write = np.array(mcu.t_write, dtype=np.int64)
    sent = len(t_write)
    # sample -> state, from outside: our write -> the echo's receive
    res = np.round(xs * 1000).astype(np.int64) - OFFSET
    keep = (res >= 0) & (recv >= t_write[0])
    k_state = sample_of(res[keep], recv[keep], t_write)
    to_state = recv[keep] - t_write[k_state]
    # command -> serial bytes: the echo's publish (its receive time) -> our read
    t_cmd = np.array(mcu.commands[n0:], dtype=np.int64)
    mv = np.array(mcu.command_mv[n0:], dtype=np.int64) - OFFSET
    ok = (mv >= 0) & (t_cmd >= t_write[0])
    t_cmd, mv = t_cmd[ok], mv[ok]
    k_cmd = sample_of(mv, t_cmd, t_write)
    echo_at = dict(zip(sample_of(res[keep], recv[keep], t_write).tolist(), recv[keep].tolist(), strict=False))
    to_serial = np.array([t - echo_at[k] for t, k in zip(t_cmd.tolist(), k_cmd.tolist(), strict=True)
                          if k in echo_at])
    loop = t_cmd - t_write[k_cmd]
    next_write = np.where(k_cmd + 1 < sent, t_write[np.minimum(k_cmd + 1, sent - 1)], np.iinfo(np.int64).max)
    answered = np.unique(k_cmd[t_cmd < next_write])
    d = {k: float(end[k]) - float(base[k]) for k in ("samples_total", "states_published_total", "frames_lost_total",
                                                      "crc_errors_total", "framing_errors_total", "oversize_total",
                                                      "late_samples_total")}
    window = mcu.written_between(int(base["_mono_ns"]), int(end["_mono_ns"]))
    out = {
        "sent": sent, "rate": sent / BRIDGE_S, "delta": d, "window_written": window,
        "states_at_echo": int(keep.sum()), "commands_back": len(t_cmd),
        "to_state": to_state, "to_serial": to_serial, "loop": loop,
        "on_time": len(answered) / sent,
        "internal": {k: float(end[k]) for k in ("total_sample_to_state_p50_us", "total_sample_to_state_p99_us",
                                                "total_command_to_serial_p50_us", "total_command_to_serial_p99_us")},
    }
    return out, (mcu, bridge, log)


def phase_c(listener: Listener, mcu: EmulatedMcu) -> list[dict[str, float]]:
    rows = []
    keys = ("samples_total", "states_published_total", "frames_lost_total", "crc_errors_total",
            "framing_errors_total", "oversize_total")
    for rate in RATES:
        mcu.period_ns = round(1e9 / rate)
        time.sleep(1.0)
        a = listener.wait_diag("/serial_bridge")
        time.sleep(RATE_S)
        b = listener.wait_diag("/serial_bridge")
        t_a, t_b = int(a["_mono_ns"]), int(b["_mono_ns"])
        span = (t_b - t_a) * 1e-9
        d = {k: float(b[k]) - float(a[k]) for k in keys}
        rows.append({"rate": rate, "sent_per_s": mcu.written_between(t_a, t_b) / span,
                     "decoded_per_s": d["samples_total"] / span, "published_per_s": d["states_published_total"] / span,
                     "lost": d["frames_lost_total"] + d["crc_errors_total"] + d["framing_errors_total"]
                     + d["oversize_total"], "state": b["state"]})
    mcu.period_ns = 1_000_000
    return rows


def phase_d(listener: Listener, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    ctrl_args = ["--params-file", str(config_path("ftsm_crane_control", "ftsm.yaml")), "-p", "enabled:=true",
                 "-p", "initial_target:=1.5"]
    # The hardware path.
    stats = tmp / "mcu_stats.json"
    mcu = subprocess.Popen([str(BIN / "virtual_mcu"), "--link", str(tmp / "mcu"), "--stats", str(stats), "--epoch",
                            "first-command", "--duration", str(LOOP_S), "--quiet"], env=env, stdout=subprocess.PIPE,
                           text=True)
    assert mcu.stdout is not None
    mcu.stdout.readline()
    procs = [subprocess.Popen([str(BIN / "serial_bridge"), "--ros-args", "-p", f"port:={tmp / 'mcu'}",
                               "-p", "autostart:=true"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
             subprocess.Popen([str(BIN / "ftsm_controller"), "--ros-args", *ctrl_args], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    mcu.wait(LOOP_S + 60)
    for p in procs:
        p.send_signal(signal.SIGINT)
        p.wait(10)
    out["hw"] = json.loads(stats.read_text())
    # Baseline: the same controller against crane_sim over DDS.
    listener.diag.pop("/crane_sim", None)
    sim = subprocess.Popen([str(BIN / "crane_sim"), "--ros-args", "--params-file",
                            str(config_path("ftsm_crane_sim", "crane_sim.yaml")), "-p", f"duration:={LOOP_S}",
                            "-p", "diagnostics_period:=1.0"], env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    ctrl = subprocess.Popen([str(BIN / "ftsm_controller"), "--ros-args", *ctrl_args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sim.wait(LOOP_S + 60)
    ctrl.send_signal(signal.SIGINT)
    ctrl.wait(10)
    time.sleep(0.3)
    out["sim"] = listener.diag.get("/crane_sim", {})
    return out


def us(ns: float) -> str:
    return f"{ns / 1000:8.0f}"


def main() -> int:
    if "--echo" in sys.argv:
        return echo_main(sys.argv[sys.argv.index("--echo") + 1])
    if "--quick" in sys.argv:  # a shorter run to try the bench itself; figures need the full one
        global BRIDGE_S, RATE_S, LOOP_S
        BRIDGE_S, RATE_S, LOOP_S = 5.0, 2.0, 8.0
    sys.setswitchinterval(0.0002)  # the emulator's threads must not wait 5 ms for the GIL
    domain = 80 + os.getpid() % 20
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_serial_") as td:
        tmp = Path(td)
        pty = pty_baseline()
        listener = Listener(domain)
        echo = Echo(tmp, env)
        try:
            there, back = dds_baseline(listener, echo)
            b, (mcu, bridge, log) = phase_b(listener, echo, env, tmp)
            c = phase_c(listener, mcu)
            bridge.send_signal(signal.SIGINT)
            bridge.wait(10)
            log.close()
            mcu.close()
            echo.stop()
            d = phase_d(listener, env, tmp)
        finally:
            if echo.proc.poll() is None:
                echo.stop()
            listener.close()
    load1 = os.getloadavg()[0]

    print(f"bench_serial: pty at 921600 baud (a pty does not enforce the baud rate: no wire time below), "
          f"2 rclpy processes + this one; load average {load0:.1f} -> {load1:.1f}")
    print("\nA. baselines (this run)                          p50 [us]  p99 [us]")
    print(f"   bare pty, 20-byte frame, thread to thread      {us(pct(pty, 50))}  {us(pct(pty, 99))}")
    print(f"   DDS one hop, this process -> echo              {us(pct(there, 50))}  {us(pct(there, 99))}")
    print(f"   DDS one hop, echo -> this process              {us(pct(back, 50))}  {us(pct(back, 99))}")
    dl = b["delta"]
    lost = dl["frames_lost_total"] + dl["crc_errors_total"] + dl["framing_errors_total"] + dl["oversize_total"]
    # Zero loss: no sequence gap, no decode error, everything decoded published; decoded and written may
    # differ by the frame or two in flight when the bridge read its counters.
    zero_b = lost == 0 and dl["samples_total"] == dl["states_published_total"] and abs(
        dl["samples_total"] - b["window_written"]) <= 2
    print(f"\nB. serial_bridge at 1 kHz for {BRIDGE_S:g} s: {b['sent']} SAMPLE frames streamed ({b['rate']:.1f}/s); "
          f"between two of its diagnostics {b['window_written']} written, {dl['samples_total']:.0f} decoded, "
          f"{dl['states_published_total']:.0f} published, {lost:.0f} lost ({'zero loss' if zero_b else 'LOSS'}); "
          f"the echo took "
          f"{b['states_at_echo']} states (keep-last 1), {b['commands_back']} COMMANDs came back")
    print("                                                   p50 [us]  p99 [us]   vs baseline (p50)")
    ts, tc, lp = b["to_state"], b["to_serial"], b["loop"]
    print(f"   sample on the pty -> state at a subscriber      {us(pct(ts, 50))}  {us(pct(ts, 99))}   "
          f"{pct(ts, 50) / pct(there, 50):.2f}x one DDS hop")
    print(f"     of which in the bridge (bytes read -> published) {b['internal']['total_sample_to_state_p50_us']:5.0f}"
          f"  {b['internal']['total_sample_to_state_p99_us']:8.0f}   (its own histogram)")
    print(f"   voltage_cmd published -> COMMAND on the pty     {us(pct(tc, 50))}  {us(pct(tc, 99))}   "
          f"{pct(tc, 50) / pct(back, 50):.2f}x one DDS hop")
    print(f"     of which in the bridge (callback -> written)  {b['internal']['total_command_to_serial_p50_us']:8.0f}"
          f"  {b['internal']['total_command_to_serial_p99_us']:8.0f}   (its own histogram)")
    print(f"   loop: sample written -> its COMMAND read        {us(pct(lp, 50))}  {us(pct(lp, 99))}   "
          f"{pct(lp, 50) / (pct(there, 50) + pct(back, 50)):.2f}x a DDS round trip")
    added = (pct(ts, 50) - pct(there, 50) - pct(pty, 50)) + (pct(tc, 50) - pct(back, 50) - pct(pty, 50))
    print(f"   bridge-added to the round trip (p50 differences)  {added / 1000:5.0f}")
    print(f"   COMMAND back before the next SAMPLE: {100 * b['on_time']:.1f} % of samples")
    print("\nC. rate ceiling (one bridge, HELLO says 1000 us; a real 921600-baud link stops at 4608/s)")
    print("   target/s    sent/s  decoded/s  published/s   lost  state")
    for r in c:
        print(f"   {r['rate']:8d}  {r['sent_per_s']:8.0f}  {r['decoded_per_s']:9.0f}  {r['published_per_s']:11.0f}  "
              f"{r['lost']:5.0f}  {r['state']}")
    zero = [r for r in c if r["lost"] == 0 and r["decoded_per_s"] >= 0.99 * r["sent_per_s"]
            and r["published_per_s"] >= 0.99 * r["decoded_per_s"]]
    if zero:
        best = max(zero, key=lambda r: r["decoded_per_s"])
        print(f"   highest sustained with zero loss (decoded and published as fast as sent): "
              f"{best['decoded_per_s']:.0f} SAMPLE/s; above, the Python MCU emulator itself runs out of time")
    hw, sim = d["hw"], d["sim"]
    sim_pct = float(sim.get("total_commands_on_time_pct", "nan"))
    hw_pct = 100 * (hw["on_time_share"] or float("nan"))
    print(f"\nD. whole loop at 1 kHz for {LOOP_S:g} s (1.5 m step, then holding)")
    print(f"   virtual_mcu + serial_bridge + ftsm_controller: {hw_pct:.1f} % of ticks had a new COMMAND "
          f"({hw['ticks_controlled']} ticks, {hw['late_ticks']} late ticks, {hw['overruns']} MCU overruns, "
          f"{hw['watchdog_trips']} watchdog trips)")
    print(f"   baseline crane_sim + ftsm_controller (DDS only): {sim_pct:.1f} % on time -> ratio "
          f"{hw_pct / sim_pct:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
