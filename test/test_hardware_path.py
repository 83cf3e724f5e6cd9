"""The hardware path end to end over a real pseudo-terminal: virtual_mcu <-pty-> serial_bridge <-DDS-> ftsm_controller.

Every run is the paper's 1.5 m step with the Table 1 gains. The virtual MCU logs the true plant
state and the voltage it applied at every tick; the metrics come from that log, from the first
COMMAND on (the move starts at the controller's first state). Faults are injected by the
virtual MCU (corrupted or dropped bytes, a restart, the port closing and coming back), by the
test (the bridge killed, NaN/inf/too large voltages on voltage_cmd) or by a relay between two
real ptys (issue 13's campaign: replay, duplicates, reorder, corruption, garbage, blackout). The
assertions are on physics, behaviour and exact counts; the waits are for conditions, with
generous deadlines for a loaded machine.

Only what needs real processes is here: the session's logic (sequence checks, restarts, the
latch, timers, back-off) and each fault of issue 13 are tested on a fake clock in
test/test_session.py.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import random
import select
import signal
import subprocess
import sys
import threading
import time
import tty
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from ftsm_crane_bridge.core.protocol import DELIMITER, SEQ_MODULUS, Command, FrameDecoder, Hello, Sample, StatusFlags
from ftsm_crane_bridge.core.watchdog import WatchdogMode
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_sim.core.simulator import Scenario, simulate

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

BIN = Path(sys.executable).parent
FTSM_YAML = config_path("ftsm_crane_control", "ftsm.yaml")
BRIDGE_YAML = config_path("ftsm_crane_bridge", "serial_bridge.yaml")
TARGET = 1.5  # [m]
RUN = 6.5  # [s] of MCU time after the first command: the move settles in about 3.5 s
LSB = 20.0 / 4096  # the virtual MCU's 12-bit DAC over +-10 V [V]
TRIPPED = int(StatusFlags.WATCHDOG_TRIPPED)

# The paper's simulation figures (sec. 4 of the paper notes), from the project's one table of them.
SETTLE = PAPER["step.settling_time"].band  # [s]
PEAK_SPEED = PAPER["step.peak_speed"].band  # [m/s]
PEAK_SWING = PAPER["step.peak_swing"].band  # [rad]
PEAK_VOLTAGE = PAPER["step.peak_voltage"].band  # [V]


@dataclass
class McuLog:
    t: npt.NDArray[np.float64]
    x: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    x_dot: npt.NDArray[np.float64]
    theta_dot: npt.NDArray[np.float64]
    u: npt.NDArray[np.float64]
    flags: npt.NDArray[np.int64]
    mode: npt.NDArray[np.int64]
    commands: npt.NDArray[np.int64]
    port_open: npt.NDArray[np.int64]

    @property
    def start(self) -> int:
        """Row of the first COMMAND: the move starts there."""
        idx = np.nonzero(self.commands > 0)[0]
        assert len(idx), "the virtual MCU never received a COMMAND"
        return int(idx[0])

    def energy(self) -> npt.NDArray[np.float64]:
        """Mechanical energy of the crane [J] (as Plant.energy), zero at rest with the payload hanging."""
        p = CraneParams()
        kin = 0.5 * (p.mc + p.mp) * self.x_dot**2 + p.mp * p.l * np.cos(self.theta) * self.x_dot * self.theta_dot
        kin += 0.5 * p.mp * p.l**2 * self.theta_dot**2
        return np.asarray(kin + p.mp * p.g * p.l * (1.0 - np.cos(self.theta)), dtype=np.float64)

    def metrics(self) -> Metrics:
        i = self.start
        return compute_metrics(self.t[i:], self.x[i:], self.theta[i:], self.x_dot[i:], self.u[i:],
                               np.full(len(self.t) - i, TARGET), target=TARGET, start=float(self.x[i]))


class VirtualMcu:
    """The virtual_mcu program, with a symlinked pty, a tick log and its counters."""

    def __init__(self, tmp: Path, *args: str, run: float = RUN) -> None:
        self.link = tmp / "mcu"
        self.log_path, self.stats_path = tmp / "mcu.csv", tmp / "mcu_stats.json"
        self.err_path = tmp / "virtual_mcu.log"
        self._err = open(self.err_path, "w")
        self.proc = subprocess.Popen(
            [str(BIN / "virtual_mcu"), "--link", str(self.link), "--log", str(self.log_path), "--stats",
             str(self.stats_path), "--epoch", "first-command", "--duration", str(run), *args],
            stdout=subprocess.PIPE, stderr=self._err, text=True)
        assert self.proc.stdout is not None
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/pts/"), self.output()

    def done(self) -> bool:
        return self.proc.poll() is not None

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()
        return self.proc.returncode

    def output(self) -> str:
        self._err.flush()
        return self.err_path.read_text()

    def stats(self) -> dict[str, Any]:
        data: dict[str, Any] = json.loads(self.stats_path.read_text())
        return data

    def log(self) -> McuLog:
        with open(self.log_path) as fh:
            rows = list(csv.DictReader(fh))
        col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
        i = {k: col[k].astype(np.int64) for k in ("flags", "wd_mode", "commands", "port_open")}
        return McuLog(col["t"], col["x"], col["theta"], col["x_dot"], col["theta_dot"], col["applied_v"], i["flags"],
                      i["wd_mode"], i["commands"], i["port_open"])

@pytest.fixture
def mcu_factory(tmp_path: Path) -> Iterator[Any]:
    made: list[VirtualMcu] = []

    def make(*args: str, run: float = RUN) -> VirtualMcu:
        m = VirtualMcu(tmp_path, *args, run=run)
        made.append(m)
        return m

    yield make
    for m in made:
        m.stop()


class Diagnostics:
    """Every /diagnostics status of one node, oldest first, as {key: value} plus level and message."""

    def __init__(self, probe: Any) -> None:
        self.box: list[DiagnosticArray] = probe.collect(DiagnosticArray, "/diagnostics")

    def of(self, node: str) -> list[dict[str, str]]:
        out = []
        for arr in self.box:
            for st in arr.status:
                if st.name == node:
                    d = {kv.key: kv.value for kv in st.values}
                    d["_message"], d["_level"] = st.message, str(st.level[0])
                    out.append(d)
        return out

    def last(self, node: str, **where: str) -> dict[str, str]:
        matching = [d for d in self.of(node) if all(d.get(k) == v for k, v in where.items())]
        assert matching, f"no /diagnostics from {node} with {where}; got {self.of(node)[-3:]}"
        return matching[-1]


def start_bridge(start_node: Any, mcu: VirtualMcu, **bridge: object) -> Any:
    """serial_bridge on the MCU's pty, configured and activated by itself (a managed node otherwise waits)."""
    return start_node("serial_bridge", params_file=BRIDGE_YAML, params={"port": str(mcu.link), "autostart": True,
                                                                        **bridge})


def start_loop(start_node: Any, mcu: VirtualMcu, **bridge: object) -> tuple[Any, Any]:
    """Bridge and controller. These runs test the physics through a fault, so the bridge re-arms by
    itself after a link loss (a stall of a loaded machine can look like one); the latch is tested
    by test_port_closing_and_reappearing_latches_until_rearm and on a fake clock in test_session.py."""
    b = start_bridge(start_node, mcu, **{"auto_rearm": True, **bridge})
    c = start_node("ftsm_controller", params_file=FTSM_YAML, params={"enabled": True, "initial_target": TARGET})
    return b, c


def run_to_end(probe: Any, mcu: VirtualMcu, *nodes: Any, timeout: float = 60.0) -> None:
    probe.spin_until(mcu.done, timeout, "the virtual MCU to finish its run",
                     lambda: mcu.output()[-2000:] + "".join(n.output[-1500:] for n in nodes))
    assert mcu.proc.returncode == 0, mcu.output()
    probe.spin_for(0.3)  # the bridge reports the lost port at once; take that report too


def assert_paper_bounds(m: Metrics) -> None:
    assert SETTLE[0] <= m.settling_time <= SETTLE[1], m
    assert PEAK_SPEED[0] <= m.peak_speed <= PEAK_SPEED[1], m
    assert PEAK_SWING[0] <= m.peak_swing <= PEAK_SWING[1], m
    assert PEAK_VOLTAGE[0] <= m.peak_voltage <= PEAK_VOLTAGE[1], m
    assert abs(m.final_error) < 0.02 * TARGET, m


def assert_ridden_through(m: Metrics) -> None:
    """Under a link fault the loop must still finish the move safely, not reproduce the paper's
    simulation: 1 % bad bytes lose about 18 % of the 20-byte samples, which costs settling time.
    The bound is the paper's experimental settling (about 5 s); swing and voltage keep theirs."""
    assert m.settling_time <= 5.0, m
    assert m.peak_swing <= PEAK_SWING[1] and m.peak_voltage <= PEAK_VOLTAGE[1], m
    assert abs(m.final_error) < 0.02 * TARGET, m


@pytest.fixture(scope="module")
def simulated() -> Metrics:
    """The in-process simulator's run of the same step (ideal sensors, no delay)."""
    r = simulate(Scenario(target=TARGET, duration=RUN))
    return compute_metrics(r.t, r.x, r.theta, r.x_dot, r.u, r.x_ref, target=TARGET, start=0.0)


def test_closed_loop_over_the_pty_settles_like_the_simulator(start_node: Any, probe: Any, mcu_factory: Any,
                                                             simulated: Metrics) -> None:
    mcu = mcu_factory()
    diag = Diagnostics(probe)
    bridge, ctrl = start_loop(start_node, mcu)
    run_to_end(probe, mcu, bridge, ctrl)
    m = mcu.log().metrics()
    assert_paper_bounds(m)
    # Like the simulator: 12-bit ADC and DAC, estimated velocities and a one-period delay change little.
    assert abs(m.settling_time - simulated.settling_time) < 0.4, (m, simulated)
    for name in ("peak_speed", "peak_swing", "peak_voltage"):
        assert getattr(m, name) == pytest.approx(getattr(simulated, name), rel=0.15), name
    b = diag.last("/serial_bridge", state="connected")
    assert b["crc_errors_total"] == "0" and b["framing_errors_total"] == "0" and b["mcu_restarts_total"] == "0"
    assert int(b["states_published_total"]) > 1000 and b["mcu_protocol_version"] == "2"
    assert b["samples_duplicate_total"] == b["samples_reordered_total"] == b["samples_replayed_total"] == "0"
    assert b["mcu_cmd_replayed_total"] == b["mcu_cmd_duplicates_total"] == "0"
    assert diag.last("/ftsm_controller")["stamp_backwards_total"] == "0"


@pytest.mark.parametrize("fault", ["corrupt", "drop"])
def test_loop_settles_through_one_percent_bad_bytes(start_node: Any, probe: Any, mcu_factory: Any,
                                                    fault: str) -> None:
    mcu = mcu_factory(f"--{fault}", "0.01")
    diag = Diagnostics(probe)
    bridge, ctrl = start_loop(start_node, mcu)
    run_to_end(probe, mcu, bridge, ctrl)
    assert_ridden_through(mcu.log().metrics())
    b = diag.last("/serial_bridge", state="connected")
    st = mcu.stats()
    assert st["bytes_corrupted" if fault == "corrupt" else "bytes_dropped"] > 0
    assert int(b["frames_lost_total"]) > 0 and int(b["sequence_gaps_total"]) > 0
    assert int(b["bytes_discarded_total"]) > 0
    if fault == "corrupt":
        assert int(b["crc_errors_total"]) > 0, "bad CRCs are counted"
    assert int(b["crc_errors_total"]) + int(b["framing_errors_total"]) > 0


def test_mcu_restart_mid_move_is_ridden_through_with_auto_rearm(start_node: Any, probe: Any,
                                                                mcu_factory: Any) -> None:
    mcu = mcu_factory("--restart-at", "1.5")
    diag = Diagnostics(probe)
    bridge, ctrl = start_loop(start_node, mcu, auto_rearm=True)
    run_to_end(probe, mcu, bridge, ctrl)
    assert mcu.stats()["restarts"] == 1
    assert_ridden_through(mcu.log().metrics())
    b = diag.last("/serial_bridge", state="connected")
    # Recognised by the MCU's new boot id, not a lost port: the session never ended.
    assert b["mcu_restarts_total"] == "1" and b["link_losses_total"] == "0"
    assert int(b["trips_total"]) >= 1 and b["trips_total"] == b["rearms_total"], \
        "the restart latched, auto_rearm released it"
    assert diag.last("/ftsm_controller")["stamp_backwards_total"] == "0", "stamps stay monotonic across the reboot"


def test_port_closing_and_reappearing_latches_until_rearm(start_node: Any, probe: Any, mcu_factory: Any) -> None:
    mcu = mcu_factory("--reopen-gap", "0.5", run=10.0)
    diag = Diagnostics(probe)
    states = probe.collect(JointState, "/joint_states")
    bridge, ctrl = start_loop(start_node, mcu, auto_rearm=False)
    # The port goes away mid-move, once this probe hears the bridge's reports (SIGUSR2, not a fixed MCU
    # time: a probe still discovering the bridge would miss the report of the loss, not the bridge).
    probe.spin_until(lambda: any(d["state"] == "connected" for d in diag.of("/serial_bridge"))
                     and any(m.position[0] > 0.3 for m in states),
                     40, "the bridge reported connected and the cart passed 0.3 m", lambda: bridge.output[-2000:])
    mcu.proc.send_signal(signal.SIGUSR2)
    latched = 200  # 0 V COMMANDs the bridge sends after the reconnect before the test re-arms it
    probe.spin_until(lambda: any(d["state"] == "connected" and d["latched"] == "true" and
                                 int(d["link_losses_total"]) >= 1 and int(d["commands_latched_total"]) >= latched
                                 for d in diag.of("/serial_bridge")),
                     40, "the bridge reconnected after the port came back, latched", lambda: bridge.output[-2000:])
    resp = probe.call(Trigger, "/serial_bridge/rearm", Trigger.Request())
    assert resp.success, resp.message
    run_to_end(probe, mcu, bridge, ctrl)
    log = mcu.log()
    gone = np.nonzero(log.port_open == 0)[0]
    assert len(gone) > 400, "the port was gone for 0.5 s"
    tripped = gone[(log.flags[gone] & TRIPPED) != 0]
    assert len(tripped) and log.t[tripped[0]] - log.t[gone[0]] <= 0.051, "the MCU watchdog stopped the motor"
    assert np.all(log.u[tripped[0]:gone[-1] + 1] == 0.0)
    after = np.arange(gone[-1] + 1, len(log.t))
    resumed = after[log.mode[after] == WatchdogMode.ENABLED]
    assert len(resumed), "the move resumed after the re-arm"
    held = slice(gone[-1] + 1, int(resumed[0]))
    assert log.commands[int(resumed[0])] - log.commands[gone[-1]] >= latched, "commands came, as 0 V, until re-armed"
    assert np.all(log.u[held] == 0.0), "no voltage between the reconnect and the re-arm"
    i = log.start
    assert abs(log.x[-1] - TARGET) < 0.02 * TARGET, "the move completed after the re-arm"
    assert np.max(np.abs(log.theta[-500:])) < 0.03
    b = diag.last("/serial_bridge", state="connected", latched="false")
    # One port session ended; how many re-handshakes a loaded machine adds is the fake-clock tests' business.
    assert b["link_losses_total"] == "1" and int(b["io_errors_total"]) >= 1 and int(b["reconnects_total"]) >= 1
    assert int(b["rearms_total"]) >= 1
    lost = [d for d in diag.of("/serial_bridge") if d["state"] == "disconnected"]
    assert lost and lost[0]["_level"] == "2" and "port lost" in lost[0]["_message"], "reported when it happened"
    assert log.t[-1] - log.t[i] >= 9.9


def test_killed_bridge_lets_the_mcu_watchdog_zero_the_voltage(start_node: Any, probe: Any,
                                                              mcu_factory: Any) -> None:
    """The test drives the motor at 2 V through the bridge, then kills the bridge mid-stream."""
    # A 500 ms MCU watchdog and the bridge's command_timeout just below it: a test process stalled for
    # up to 0.45 s between its 5 ms commands must not make the bridge send 0 V itself (with the firmware's
    # 50 ms the bridge's limit would be 45 ms). The run is 0.5 s longer, so the braking after the trip
    # is as long as with 50 ms.
    mcu = mcu_factory("--watchdog-ms", "500", run=2.5)
    diag = Diagnostics(probe)
    bridge = start_bridge(start_node, mcu, command_timeout=0.45, mcu_watchdog_timeout=0.5)
    pub = probe.node.create_publisher(Float64, "voltage_cmd", QoSProfile(depth=1,
                                                                          reliability=ReliabilityPolicy.RELIABLE))
    probe.spin_until(lambda: pub.get_subscription_count() > 0 and any(
        d["state"] == "connected" for d in diag.of("/serial_bridge")), 40, "the bridge, connected",
        lambda: bridge.output[-2000:])
    for k in range(200):  # 2 V every 5 ms for a second; the bridge dies half way, with no goodbye
        pub.publish(Float64(data=2.0))
        probe.spin_for(0.005)
        if k == 100:
            bridge.proc.kill()
    run_to_end(probe, mcu, bridge)
    log = mcu.log()
    last = int(np.nonzero(np.diff(log.commands) > 0)[0][-1]) + 1  # row of the last COMMAND received
    assert log.u[last] == 410 * LSB and log.mode[last] == WatchdogMode.ENABLED, "2 V when the bridge died"
    trip = last + int(np.argmax(log.flags[last:] & TRIPPED))
    assert log.flags[trip] & TRIPPED and log.mode[trip] == WatchdogMode.TRIPPED
    assert log.t[trip] - log.t[last] == pytest.approx(0.500, abs=0.0015), "within the 500 ms timeout"
    assert np.all(log.u[last:trip] == 410 * LSB), "the last command is held until the timeout"
    assert np.all(log.u[trip:] == 0.0) and np.all(log.flags[trip:] & TRIPPED), "latched"
    e = log.energy()[trip:]
    assert np.all(np.diff(e) <= 1e-6), "at 0 V the crane only loses energy (back-EMF braking)"
    assert e[-1] < 0.5 * e[0]


def test_nan_inf_and_too_large_commands_never_reach_the_motor(start_node: Any, probe: Any, mcu_factory: Any) -> None:
    # Generous timeouts: a stalled test process must not look like a stale command here.
    mcu = mcu_factory("--watchdog-ms", "500", run=3.0)
    diag = Diagnostics(probe)
    bridge = start_bridge(start_node, mcu, voltage_max=5.0, command_timeout=0.2, mcu_watchdog_timeout=0.5)
    pub = probe.node.create_publisher(Float64, "voltage_cmd", QoSProfile(depth=1,
                                                                          reliability=ReliabilityPolicy.RELIABLE))
    probe.spin_until(lambda: pub.get_subscription_count() > 0 and any(
        d["state"] == "connected" for d in diag.of("/serial_bridge")), 40, "the bridge, connected",
        lambda: bridge.output[-2000:])
    plan = [(2.0, 0.4), (float("nan"), 0.3), (50.0, 0.3), (float("inf"), 0.3), (1.0, 0.3)]
    for volts, seconds in plan:
        n = int(seconds / 0.005)
        for _ in range(n):  # a command every 5 ms
            pub.publish(Float64(data=volts))
            probe.spin_for(0.005)
    run_to_end(probe, mcu, bridge)
    log = mcu.log()
    i = log.start
    runs = []  # (watchdog mode, applied voltage) in the order they occurred
    for mode, u in zip(log.mode[i:], log.u[i:], strict=True):
        if not runs or runs[-1] != (mode, u):
            runs.append((int(mode), float(u)))
    enabled, disabled = int(WatchdogMode.ENABLED), int(WatchdogMode.DISABLED)
    dac2 = 410 * LSB  # 2.0 V through the DAC
    expected = [(enabled, dac2), (disabled, 0.0), (enabled, 5.0), (disabled, 0.0), (enabled, 1.0009765625)]
    assert runs[:5] == expected, f"mode/voltage runs seen by the MCU: {runs}"
    assert np.max(np.abs(log.u)) <= 5.0, "nothing above voltage_max ever applied"
    assert runs[5:6] == [(disabled, 0.0)] and runs[-1] == (int(WatchdogMode.TRIPPED), 0.0), \
        "then the stale command gives 0 V at once, and the watchdog trips later"
    b = diag.last("/serial_bridge", state="connected")
    assert int(b["commands_nonfinite_total"]) >= 2 and int(b["commands_clamped_total"]) >= 1
    assert int(b["stale_zero_commands_total"]) == 1


class Relay:
    """A man in the middle on real ptys: opens the MCU's pty as the host would, offers the bridge a pty
    of its own, and forwards both ways, each direction through a fault (bytes read, when -> bytes to send).
    What the MCU sends before the bridge first writes is dropped, as by a UART with nobody listening:
    nothing of the MCU's boot is left in the pty, so the bridge's counters count only the faults."""

    def __init__(self, mcu_link: Path, bridge_link: Path, up: Any, down: Any) -> None:
        self.mcu_fd = os.open(mcu_link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.mcu_fd)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        bridge_link.symlink_to(os.ttyname(self.slave))
        self.up, self.down = up, down
        self.host_spoke = False
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            ready, _, _ = select.select([self.mcu_fd, self.master], [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except (BlockingIOError, OSError):
                    continue
                t = time.monotonic() - t0
                if fd == self.mcu_fd:
                    out = self.up(t, data)  # seen by the fault even when dropped: it keeps track of frames
                    if self.host_spoke:
                        self._write_all(self.master, out)
                else:
                    self.host_spoke = True
                    self._write_all(self.mcu_fd, self.down(t, data))

    def _write_all(self, fd: int, data: bytes) -> None:
        """Every byte, waiting while the reader is slow: a relay that drops bytes would test less."""
        view = memoryview(data)
        while view and not self.stop.is_set():
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                select.select([], [fd], [], 0.05)
            except OSError:
                return

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        for fd in (self.mcu_fd, self.master, self.slave):
            os.close(fd)


class ReplaySecond:
    """From `start` [s] after the first COMMAND (the move's start) on, for one second, send along with
    each read what was read one second earlier; counts the frames of `kind` it replayed."""

    def __init__(self, start: float, kind: type, moved: dict[str, float]) -> None:
        self.start = start
        self.kind = kind
        self.moved = moved  # {"t": time of the first COMMAND}, written by the host -> MCU direction
        self.history: list[tuple[float, bytes]] = []
        self.next = 0  # first history entry not replayed yet
        self.frames = 0

    def __call__(self, t: float, data: bytes) -> bytes:
        self.history.append((t, data))
        if "t" not in self.moved and any(isinstance(f.msg, Command) for f in FrameDecoder().feed(data)):
            self.moved["t"] = t
        first = self.moved.get("t")
        if first is None or not first + self.start <= t < first + self.start + 1.0:
            return data
        old = bytearray()
        begin = first + self.start - 1.0  # the replayed second starts one second before the replay
        while self.next < len(self.history) and self.history[self.next][0] < begin:
            self.next += 1
        while self.next < len(self.history) and self.history[self.next][0] <= t - 1.0:
            old += self.history[self.next][1]  # everything read one second ago, once
            self.next += 1
        self.frames += sum(isinstance(f.msg, self.kind) for f in FrameDecoder().feed(bytes(old)))
        return data + bytes(old)


def decode_run(run: bytes) -> tuple[type | None, int]:
    """The message class and sequence number of one run of bytes between delimiters; (None, -1) if it
    is no valid frame."""
    found = FrameDecoder().feed(DELIMITER + run + DELIMITER)
    return (type(found[0].msg), found[0].seq) if found else (None, -1)


class FrameFault:
    """A fault that sees whole frames, as the issue's campaign did: cuts one direction's bytes at the
    delimiters (a frame split across reads waits for its end) and hands each run between delimiters to
    `fault`, active from `start` to `end` [s] after the first COMMAND (the move's start, seen by the
    host -> MCU direction and shared through `moved`); outside that window frames pass unchanged. The
    window ends well before the MCU's run does, so every faulted byte reaches a receiver that counts it.
    What the relay itself never got is counted too, as it is no fault of this test's: `broken` runs
    that arrived as no valid frame and `missing` sequence numbers (a pty that overflowed because the
    relay was not scheduled in time drops bytes; a blocked write of the bridge is dropped)."""

    def __init__(self, moved: dict[str, float], start: float, end: float, seed: int) -> None:
        self.moved = moved
        self.start, self.end = start, end
        self.rnd = random.Random(seed)
        self._tail = b""
        self.frames = 0  # frames seen while active
        self.broken = 0
        self.broken_bytes = 0
        self.missing = 0
        self._seq: int | None = None

    def __call__(self, t: float, data: bytes) -> bytes:
        runs = (self._tail + data).split(DELIMITER)
        self._tail = runs.pop()
        out = bytearray()
        for run in runs:
            if not run:
                continue
            kind, seq = decode_run(run)
            if kind is None:
                self.broken += 1
                self.broken_bytes += len(run)
            elif kind is Hello:
                self._seq = seq  # a new session may number from 0
            else:
                if self._seq is not None:
                    self.missing += (seq - self._seq - 1) % SEQ_MODULUS
                self._seq = seq
            if "t" not in self.moved and kind is Command:
                self.moved["t"] = t
            first = self.moved.get("t")
            active = first is not None and first + self.start <= t < first + self.end
            self.frames += active
            out += self.fault(run, kind, active)
        return bytes(out)

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        return DELIMITER + run + DELIMITER


class Reorder(FrameFault):
    """Swaps `share` of adjacent frames: a frame held back is sent right after the next one. `swaps`
    counts (held frame's type, type of the frame sent before it)."""

    def __init__(self, moved: dict[str, float], start: float, end: float, seed: int, share: float = 0.2) -> None:
        super().__init__(moved, start, end, seed)
        self.share = share
        self.held: tuple[bytes, type | None] | None = None
        self.swaps: Counter[tuple[type | None, type | None]] = Counter()

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        wire = DELIMITER + run + DELIMITER
        if self.held is not None:  # also after the window: a held frame always goes out
            held, held_kind = self.held
            self.held = None
            self.swaps[held_kind, kind] += 1
            return wire + DELIMITER + held + DELIMITER
        if active and self.rnd.random() < self.share:
            self.held = run, kind
            return b""
        return wire

    def held_back(self, kind: type) -> int:
        return sum(n for (held, _), n in self.swaps.items() if held is kind)

    def sent_first(self, kind: type) -> int:
        return sum(n for (_, first), n in self.swaps.items() if first is kind)


class Corrupt(FrameFault):
    """Replaces `share` of the bytes (delimiters included) by any other value, 0x00 too (seeded).
    Knows what a receiver must discard: every non-delimiter byte of the frames it changed (a frame
    whose delimiter became another byte merges with its neighbour's run, which is ruined too)."""

    def __init__(self, moved: dict[str, float], start: float, end: float, seed: int, share: float = 0.05) -> None:
        super().__init__(moved, start, end, seed)
        self.share = share
        self.bytes_corrupted = 0
        self.ruined: Counter[type | None] = Counter()
        self.intact: Counter[type | None] = Counter()
        self.discard = 0  # [bytes] a receiver must drop of what this sent while active

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        wire = DELIMITER + run + DELIMITER
        if not active or kind is None:  # a broken run is counted in `broken`
            return wire
        rnd = self.rnd
        out = bytes(b ^ rnd.randrange(1, 256) if rnd.random() < self.share else b for b in wire)
        changed = sum(a != b for a, b in zip(wire, out, strict=True))
        self.bytes_corrupted += changed
        self.discard += len(out) - out.count(0)
        if changed:
            self.ruined[kind] += 1
        else:
            self.intact[kind] += 1
            self.discard -= len(run)
        return out


class Garbage(FrameFault):
    """Before `share` of the frames, a burst of 1-80 random bytes (its last byte not 0x00) or of 0x00
    bytes, never with a trailing delimiter. Knows what a receiver must count: each non-empty run of the
    bursts is one bad run (CRC, framing or oversize) and its bytes discarded; the 0x00 bursts cost nothing."""

    def __init__(self, moved: dict[str, float], start: float, end: float, seed: int, share: float = 0.05) -> None:
        super().__init__(moved, start, end, seed)
        self.share = share
        self.bursts: Counter[str] = Counter()
        self.bad_runs = 0
        self.discard = 0  # [bytes]

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        wire = DELIMITER + run + DELIMITER
        if not active or self.rnd.random() >= self.share:
            return wire
        n = self.rnd.randint(1, 80)
        if self.rnd.random() < 0.5:
            burst = self.rnd.randbytes(n - 1) + bytes([self.rnd.randrange(1, 256)])
            self.bursts["random"] += 1
        else:
            burst = bytes(n)
            self.bursts["zeros"] += 1
        pieces = [p for p in burst.split(DELIMITER) if p]
        self.bad_runs += len(pieces)
        self.discard += sum(map(len, pieces))
        return burst + wire


class Twice(FrameFault):
    """Every frame sent twice, the whole run."""

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        return 2 * (DELIMITER + run + DELIMITER)


class Blackout(FrameFault):
    """Drops every frame while active; counts the frames and bytes dropped."""

    def __init__(self, moved: dict[str, float], start: float, seconds: float) -> None:
        super().__init__(moved, start, start + seconds, seed=0)
        self.dropped_bytes = 0

    def fault(self, run: bytes, kind: type | None, active: bool) -> bytes:
        if active:
            self.dropped_bytes += len(run) + 2
            return b""
        return DELIMITER + run + DELIMITER


@contextlib.contextmanager
def relayed_loop(start_node: Any, probe: Any, mcu: VirtualMcu, tmp_path: Path, up: Any, down: Any,
                 **bridge: object) -> Iterator[tuple[Diagnostics, Any, Any]]:
    """The relay between the MCU's pty and the bridge's, bridge (an 8 V limit asked of the MCU) and
    controller; runs the body, then waits for the MCU's run to end."""
    relay = Relay(mcu.link, tmp_path / "relay", up, down)
    try:
        diag = Diagnostics(probe)
        b = start_bridge(start_node, mcu, **{"port": str(tmp_path / "relay"), "voltage_min": -8.0,
                                             "voltage_max": 8.0, "auto_rearm": True, **bridge})
        c = start_node("ftsm_controller", params_file=FTSM_YAML, params={"enabled": True, "initial_target": TARGET})
        yield diag, b, c
        run_to_end(probe, mcu, b, c)
    finally:
        relay.close()


def assert_safe_and_settled(log: McuLog) -> None:
    """Issue 13's bounds: never past the target by more than 2 %, never above the 8 V asked for, and
    the move finished: within the 2 % band over the last half second, the payload hanging still."""
    i = log.start
    assert np.max(log.x[i:]) <= TARGET * 1.02, f"the cart passed the target: peak {np.max(log.x[i:])} m"
    assert np.max(np.abs(log.u)) <= 8.0 + LSB, "the MCU applied more than the limit the bridge asked for"
    assert abs(log.x[-1] - TARGET) < 0.02 * TARGET, f"the move did not finish: x = {log.x[-1]} m"
    assert np.all(np.abs(log.x[-500:] - TARGET) < 0.02 * TARGET) and np.max(np.abs(log.theta[-500:])) < 0.03, \
        "not settled at the end"


def total(report: dict[str, str], *names: str) -> int:
    """The sum of the bridge's counters `names` (without _total) in one /diagnostics report."""
    return sum(int(report[f"{n}_total"]) for n in names)


@pytest.mark.parametrize("fault", ["replay", "duplicate"])
def test_faults_through_a_relay_on_real_ptys_never_pass_the_target(start_node: Any, probe: Any, mcu_factory: Any,
                                                                   tmp_path: Path, fault: str) -> None:
    """Issue 13's relay campaign on real processes: replayed (1 s old, both ways) or doubled traffic.
    Before protocol v2 the replay drove the cart to 1.77-1.98 m. The MCU is asked for an 8 V limit."""
    mcu = mcu_factory()
    moved: dict[str, float] = {}
    up, down = ((ReplaySecond(1.5, Sample, moved), ReplaySecond(1.5, Command, moved)) if fault == "replay"
                else (Twice(moved, 0.0, 0.0, seed=0), Twice(moved, 0.0, 0.0, seed=0)))
    with relayed_loop(start_node, probe, mcu, tmp_path, up, down) as (diag, _, _):
        pass
    log = mcu.log()
    i = log.start
    assert np.max(log.x[i:]) <= TARGET * 1.02, f"the cart passed the target: peak {np.max(log.x[i:])} m"
    assert np.max(np.abs(log.u)) <= 8.0 + LSB, "the MCU applied more than the limit the bridge asked for"
    assert abs(log.x[-1] - TARGET) < 0.02 * TARGET
    b = diag.last("/serial_bridge", state="connected")
    st = mcu.stats()
    if isinstance(up, ReplaySecond) and isinstance(down, ReplaySecond):
        # Every frame replayed is dropped as not newer: a replay when it is 64 or more frames old, a
        # duplicate or late frame when a loaded machine stalled the MCU so that a second held fewer.
        assert up.frames > 0 and down.frames > 0, (up.frames, down.frames)
        dropped = sum(int(b[f"samples_{k}_total"]) for k in ("duplicate", "reordered", "replayed"))
        assert 0.9 * up.frames <= dropped <= up.frames and int(b["samples_replayed_total"]) > 0, (up.frames, b)
        rejected = st["cmd_duplicates"] + st["cmd_reordered"] + st["cmd_replayed"]
        assert 0.9 * down.frames <= rejected <= down.frames and st["cmd_replayed"] > 0, (down.frames, st)
    else:  # the second copy of every frame is a duplicate; a report may fall between the two copies of
        # one SAMPLE, the MCU's run may end between those of one COMMAND
        assert 0 <= int(b["samples_total"]) - int(b["samples_duplicate_total"]) <= 1, b
        assert 0 <= st["commands"] - st["cmd_duplicates"] <= 1 and st["commands"] > 0, st
    assert b["mcu_restarts_total"] == "0", "old samples are not taken for a restart"


def test_reordered_frames_through_a_relay_are_dropped_as_late_not_taken_for_restarts(
        start_node: Any, probe: Any, mcu_factory: Any, tmp_path: Path) -> None:
    """20 % of adjacent frames swapped both ways for the first 4.5 s of the move (before the fix: 325
    false MCU restarts). Each swap delivers a frame after its successor: that frame is dropped as
    reordered, and its successor counts it as lost."""
    mcu = mcu_factory()
    moved: dict[str, float] = {}
    up, down = Reorder(moved, 0.0, 4.5, seed=11), Reorder(moved, 0.0, 4.5, seed=12)
    with relayed_loop(start_node, probe, mcu, tmp_path, up, down) as (diag, _, _):
        pass
    log = mcu.log()
    assert_safe_and_settled(log)
    last = diag.last("/serial_bridge", state="connected")
    st = mcu.stats()
    assert up.held_back(Sample) >= 20 and down.held_back(Command) >= 20, (up.swaps, down.swaps)
    assert total(last, "samples_reordered") == up.held_back(Sample), (up.swaps, last)
    # A SAMPLE sent before its predecessor finds that one missing (and the relay's own losses, if any).
    lost = up.sent_first(Sample), up.sent_first(Sample) + up.missing + up.broken
    assert lost[0] <= total(last, "sequence_gaps") <= total(last, "frames_lost") <= lost[1], (lost, last)
    assert total(last, "samples_duplicate", "samples_replayed", "mcu_restarts", "adc_out_of_range") == 0
    assert st["cmd_reordered"] == down.held_back(Command), (down.swaps, st)
    assert st["cmd_duplicates"] == st["cmd_replayed"] == st["restarts"] == 0
    assert int(last["mcu_cmd_reordered_total"]) > 0, "the MCU's STATUS told the bridge"
    assert diag.last("/ftsm_controller")["stamp_backwards_total"] == "0"


def test_five_percent_corrupted_bytes_through_a_relay_are_all_discarded(start_node: Any, probe: Any,
                                                                        mcu_factory: Any, tmp_path: Path) -> None:
    """5 % of the bytes replaced both ways (seeded) for the first 5 s of the move: about two of three
    SAMPLEs and half the COMMANDs are ruined. Every receiver discards exactly the bytes of the ruined
    frames and no more: no corrupted frame is taken (CRC-32), no good one lost beside it."""
    mcu = mcu_factory(run=8.0)
    moved: dict[str, float] = {}
    up, down = Corrupt(moved, 0.0, 5.0, seed=21), Corrupt(moved, 0.0, 5.0, seed=22)
    with relayed_loop(start_node, probe, mcu, tmp_path, up, down) as (diag, _, _):
        pass
    log = mcu.log()
    assert_safe_and_settled(log)
    last = diag.last("/serial_bridge", state="connected")
    st, rx = mcu.stats(), mcu.stats()["rx"]
    assert up.ruined[Sample] >= 50 and down.ruined[Command] >= 50, (up.ruined, down.ruined)
    assert total(last, "bytes_discarded") == up.discard + up.broken_bytes, (up.discard, up.broken_bytes, last)
    assert total(last, "crc_errors") > 0 and total(last, "framing_errors") > 0
    assert total(last, "frames_lost") > 0 and total(last, "sequence_gaps") > 0
    assert total(last, "samples_duplicate", "samples_reordered", "samples_replayed", "mcu_restarts",
                    "adc_out_of_range") == 0, "nothing forged got through"
    assert rx["bytes_discarded"] == down.discard + down.broken_bytes, (down.discard, down.broken_bytes, rx)
    assert rx["crc_errors"] > 0 and rx["framing_errors"] > 0
    assert st["cmd_duplicates"] == st["cmd_reordered"] == st["cmd_replayed"] == 0, "nothing forged got through"
    assert int(last["mcu_rx_crc_errors_total"]) > 0, "the MCU's STATUS told the bridge"


def test_garbage_between_frames_through_a_relay_costs_no_good_frame(start_node: Any, probe: Any,
                                                                    mcu_factory: Any, tmp_path: Path) -> None:
    """Before 5 % of the frames, both ways, for the first 4.5 s of the move: a burst of random bytes
    without a trailing delimiter, or of 0x00 (before protocol v2 the next good frame was always lost).
    The receivers count exactly the bursts' runs and bytes, and no SAMPLE is missing."""
    mcu = mcu_factory()
    moved: dict[str, float] = {}
    up, down = Garbage(moved, 0.0, 4.5, seed=31), Garbage(moved, 0.0, 4.5, seed=32)
    with relayed_loop(start_node, probe, mcu, tmp_path, up, down) as (diag, _, _):
        pass
    log = mcu.log()
    assert_safe_and_settled(log)
    last = diag.last("/serial_bridge", state="connected")
    rx = mcu.stats()["rx"]
    assert min(up.bursts["random"], up.bursts["zeros"], down.bursts["random"], down.bursts["zeros"]) >= 20, \
        (up.bursts, down.bursts)
    assert total(last, "bytes_discarded") == up.discard + up.broken_bytes, (up.discard, up.broken_bytes, last)
    assert total(last, "crc_errors", "framing_errors", "oversize") == up.bad_runs + up.broken, (up.bad_runs, last)
    # Every SAMPLE after a burst arrived: none missing but those the relay itself never got (normally none).
    assert total(last, "frames_lost") <= up.missing + up.broken, (up.missing, up.broken, last)
    assert total(last, "samples_duplicate", "samples_reordered", "samples_replayed", "mcu_restarts") == 0
    assert rx["bytes_discarded"] == down.discard + down.broken_bytes and rx["frames_ok"] > 0, (down.discard, rx)
    assert rx["crc_errors"] + rx["framing_errors"] + rx["oversize"] == down.bad_runs + down.broken, (down.bad_runs, rx)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("auto_rearm", [False, True])
def test_a_blackout_through_a_relay_latches_until_rearm(start_node: Any, probe: Any, mcu_factory: Any,
                                                        tmp_path: Path, auto_rearm: bool) -> None:
    """The relay drops everything both ways for 3 s from 1 s into the move (before the fix the move
    resumed by itself at full voltage). The MCU's watchdog stops the motor; the bridge latches; with
    auto_rearm false the crane stays at 0 V until the test calls ~/rearm, then the move completes."""
    mcu = mcu_factory(run=18.0 if not auto_rearm else 12.0)
    moved: dict[str, float] = {}
    up, down = Blackout(moved, 1.0, 3.0), Blackout(moved, 1.0, 3.0)
    latched = 200  # 0 V COMMANDs the bridge sends after the link came back before the test re-arms it
    with relayed_loop(start_node, probe, mcu, tmp_path, up, down, auto_rearm=auto_rearm) as (diag, bridge, _):
        if not auto_rearm:
            probe.spin_until(lambda: any(d["state"] == "connected" and d["latched"] == "true" and
                                         int(d["trips_total"]) >= 1 and int(d["commands_latched_total"]) >= latched
                                         for d in diag.of("/serial_bridge")),
                             60, "the bridge, connected again after the blackout and latched",
                             lambda: bridge.output[-2000:])
            resp = probe.call(Trigger, "/serial_bridge/rearm", Trigger.Request())
            assert resp.success, resp.message
    log = mcu.log()
    assert_safe_and_settled(log)
    assert up.dropped_bytes > 0 and down.dropped_bytes > 0
    got = np.nonzero(np.diff(log.commands) > 0)[0] + 1  # rows at which a new COMMAND arrived
    k = int(np.argmax(np.diff(log.t[got])))
    last_cmd, back = int(got[k]), int(got[k + 1])  # the last COMMAND before the blackout, the first after
    assert log.t[back] - log.t[last_cmd] > 1.0 and log.t[last_cmd] > log.t[log.start], "silent mid-move"
    trip = last_cmd + int(np.argmax(log.flags[last_cmd:] & TRIPPED))
    assert log.flags[trip] & TRIPPED and log.t[trip] - log.t[last_cmd] <= 0.051, "the MCU watchdog stopped the motor"
    assert np.all(log.u[trip:back] == 0.0)
    after = np.arange(back, len(log.t))
    resumed = after[log.mode[after] == WatchdogMode.ENABLED]
    assert len(resumed), "the move resumed"
    held = slice(back, int(resumed[0]))
    assert np.all(log.u[held] == 0.0), "no voltage between the link's return and the re-arm"
    st = mcu.stats()
    assert st["watchdog_trips"] >= 1 and st["restarts"] == 0
    b = diag.last("/serial_bridge", state="connected", latched="false")
    assert int(b["trips_total"]) >= 1 and int(b["rearms_total"]) >= 1 and int(b["mcu_watchdog_trips_total"]) >= 1
    assert any(d["state"] != "connected" for d in diag.of("/serial_bridge")), "the silence was reported"
    if auto_rearm:
        assert b["commands_latched_total"] == "0" and b["rearms_total"] == b["trips_total"], b
    else:
        assert log.commands[int(resumed[0])] - log.commands[back] >= latched, "0 V COMMANDs came until re-armed"
        assert int(b["commands_latched_total"]) >= latched
