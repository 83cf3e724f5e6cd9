"""MCU-side loop against host-side loop over the virtual MCU, in one run (issue 14).

Not a test: prints figures measured now on this machine, with the load average beside them.

Both runs: `virtual_mcu` on a pty at 1 kHz (real time, absolute deadlines), the paper's 1.5 m
step then holding, for RUN_S seconds, and the host end as `serial_bridge` runs it (`SerialLink`:
the sans-I/O session and its reader thread; no DDS, so the host side is at its best).

- MCU side (`--law firmware`, `control_on: mcu`): the compiled MCU (firmware/ftsm_mcu.c and its
  law) computes every tick; the host only configures, starts the move and observes MCU_STATE.
  Figure: ticks whose voltage the MCU law computed / ticks elapsed (1.0 = every tick), MCU_STATEs
  the host received per second. The same with `--law python` (the Python MCU around the compiled
  law, the reference) for comparison.
- Host side (baseline, `control_on: host`, the same compiled MCU in host mode): the host computes
  the law (`SlidingModeController`) on every SAMPLE it receives and sends a COMMAND. Figure: share
  of MCU ticks at which a COMMAND had arrived since the previous tick (`on_time_share` of the
  virtual MCU, crane_sim's definition).

Both also report the virtual MCU's own late ticks and overruns (the process not scheduled: a loaded
machine), which bound what either loop can show here; a real MCU has neither. Last, in-process and
without a pty: the CPU time of one virtual-MCU tick in MCU mode (plant included) with the C MCU and
with the Python one, the median of five blocks of TICK_BLOCK ticks.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ftsm_crane_bridge.core.bridge_core import BridgeSettings, SampleConverter, mcu_configuration
from ftsm_crane_bridge.core.mcu_control import ConfigState, McuSupervisor
from ftsm_crane_bridge.core.protocol import McuState, RefKind
from ftsm_crane_bridge.core.session import SerialSession
from ftsm_crane_bridge.nodes.link import ReceivedSample, SerialLink
from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes.virtual_mcu import LawSource, McuOptions, VirtualMcu

RUN_S = float(os.environ.get("BENCH_MCU_RUN_S", "8"))
TARGET = 1.5  # [m]
BIN = Path(sys.executable).parent


def _mcu(tmp: Path, name: str, *args: str) -> tuple[subprocess.Popen[str], Path, Path]:
    link, stats = tmp / f"{name}.pty", tmp / f"{name}.json"
    proc = subprocess.Popen([str(BIN / "virtual_mcu"), "--link", str(link), "--stats", str(stats), "--quiet",
                             "--duration", str(RUN_S + 3.0), *args], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    proc.stdout.readline()
    return proc, link, stats


def _finish(proc: subprocess.Popen[str], stats: Path) -> dict[str, Any]:
    """Stop the MCU while the host still runs (so the MCU's counters cover the host's whole run)."""
    proc.send_signal(signal.SIGINT)
    proc.wait(30.0)
    data: dict[str, Any] = json.loads(stats.read_text())
    return data


def _wait(cond: Any, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise SystemExit(f"bench_mcu_loop: timed out waiting for {what}")
        time.sleep(0.005)


def mcu_side(tmp: Path, law: str) -> dict[str, Any]:
    proc, link, stats = _mcu(tmp, f"mcu_side_{law}", "--law", law)
    core = BridgeSettings(port=str(link))
    values, _ = mcu_configuration(core, "", 1.0)
    sup = McuSupervisor(values)
    received = []

    def on_state(rx: ReceivedSample, st: McuState) -> None:
        received.append(rx.rx_ns)

    ln = SerialLink(core.link_config, mcu=sup, on_mcu_state=on_state)
    ln.start()
    _wait(lambda: sup.state is ConfigState.CONFIRMED, 10.0, "the MCU to confirm its configuration")
    ln.send_mcu(lambda s: s.enable(True) + s.target(RefKind.STEP, TARGET))
    time.sleep(RUN_S)
    n = len(received)
    st = _finish(proc, stats)
    ln.stop()
    return {"states_received_per_s": n / RUN_S, **st}


def host_side(tmp: Path) -> dict[str, Any]:
    proc, link, stats = _mcu(tmp, "host_side", "--law", "firmware")
    core = BridgeSettings(port=str(link))
    conv = SampleConverter(core)
    law = SlidingModeController(ControllerConfig())
    box: list[SerialLink] = []
    started = threading.Event()

    def on_sample(rx: ReceivedSample) -> None:
        js = conv.convert(rx)
        if box and started.is_set():
            box[0].send_command(law.compute(js.x, js.theta, js.x_dot, js.theta_dot, TARGET).u)

    ln = SerialLink(core.link_config, on_sample=on_sample)
    box.append(ln)
    ln.start()
    _wait(lambda: ln.state.value == "connected", 10.0, "the handshake")
    started.set()
    time.sleep(RUN_S)
    st = _finish(proc, stats)
    ln.stop()
    return st


TICK_BLOCK = 2000


def tick_cost_us(law: LawSource) -> float:
    """Median CPU time of one MCU-mode tick [µs], the bridge's supervisor configuring it in-process."""
    mcu = VirtualMcu(CraneParams(), PlantOptions(dac_bits=12), SensorOptions(), McuOptions(law=law))
    core = BridgeSettings()
    values, _ = mcu_configuration(core, "", 1.0)
    sup = McuSupervisor(values)
    s = SerialSession(core.link_config, session_ids=itertools.count(0x5E55).__next__, mcu=sup)
    now, pending = 0, s.opened(0)

    def run(n: int) -> None:
        nonlocal now, pending
        for _ in range(n):
            mcu.receive(pending)
            out = mcu.tick()
            now += 1_000_000
            _, reply = s.receive(out, now)
            pending = reply + s.poll(now)
            s.take_mcu_states()

    run(50)
    _, data = s.mcu_send(sup.enable(True) + sup.target(RefKind.STEP, TARGET), now)
    pending += data
    blocks = []
    for _ in range(5):
        t0 = time.process_time_ns()
        run(TICK_BLOCK)
        blocks.append((time.process_time_ns() - t0) / TICK_BLOCK / 1000.0)
    assert mcu.counters.law_ticks > 5 * TICK_BLOCK, "the MCU did not run its law"
    return sorted(blocks)[2]  # includes the host session's share, the same in both


def main() -> int:
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mcu = mcu_side(tmp, "firmware")
        py = mcu_side(tmp, "python")
        host = host_side(tmp)
    costs = {law: tick_cost_us(law) for law in (LawSource.FIRMWARE, LawSource.PYTHON)}
    load_after = os.getloadavg()
    print(f"load average (1/5/15 min) before {load_before[0]:.2f}/{load_before[1]:.2f}/{load_before[2]:.2f}, "
          f"after {load_after[0]:.2f}/{load_after[1]:.2f}/{load_after[2]:.2f}; {os.cpu_count()} CPUs; "
          f"{RUN_S:g} s per run at 1 kHz")
    for name, r in (("MCU side (C MCU)", mcu), ("MCU side (Python MCU)", py)):
        print(f"{name}: law computed at {r['law_ticks']} of {r['ticks']} ticks: every tick in MCU mode "
              f"(the rest: before the handshake handed it the loop); "
              f"host received {r['states_received_per_s']:.0f} MCU_STATE/s; "
              f"MCU time / wall time {r['plant_time_s'] / r['wall_time_s']:.4f}; "
              f"host-silent trips {r['host_silent_trips']}; MCU late ticks {r['late_ticks']} "
              f"(max {r['max_late_us'] / 1000:.1f} ms), overruns {r['overruns']}")
    share = host["on_time_share"]
    print(f"host side (C MCU): a new COMMAND at {100 * share:.1f} % of {host['ticks_controlled']} controlled ticks "
          f"({host['commands']} commands); MCU time / wall time {host['plant_time_s'] / host['wall_time_s']:.4f}; "
          f"MCU late ticks {host['late_ticks']} (max {host['max_late_us'] / 1000:.1f} ms), "
          f"overruns {host['overruns']}")
    print(f"one MCU-mode tick in-process, plant and host session included: C MCU {costs[LawSource.FIRMWARE]:.1f} µs, "
          f"Python MCU {costs[LawSource.PYTHON]:.1f} µs of CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
