"""MCU-side loop against host-side loop over the virtual MCU, in one run (issue 14).

Not a test: prints figures measured now on this machine, with the load average beside them.

Both runs: `virtual_mcu` on a pty at 1 kHz (real time, absolute deadlines), the paper's 1.5 m
step then holding, for RUN_S seconds, and the host end as `serial_bridge` runs it (`SerialLink`:
the sans-I/O session and its reader thread; no DDS, so the host side is at its best).

- MCU side (`--law firmware`, `control_on: mcu`): the compiled firmware law computes every tick;
  the host only configures, starts the move and observes MCU_STATE. Figure: ticks whose voltage the
  MCU law computed / ticks elapsed (1.0 = every tick), MCU_STATEs the host received per second.
- Host side (baseline, `control_on: host`): the host computes the law (`SlidingModeController`) on
  every SAMPLE it receives and sends a COMMAND. Figure: share of MCU ticks at which a COMMAND had
  arrived since the previous tick (`on_time_share` of the virtual MCU, crane_sim's definition).

Both also report the virtual MCU's own late ticks and stalls (the process not scheduled: a loaded
machine), which bound what either loop can show here; a real MCU has neither.
"""

from __future__ import annotations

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
from ftsm_crane_bridge.nodes.link import ReceivedSample, SerialLink
from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController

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


def mcu_side(tmp: Path) -> dict[str, Any]:
    proc, link, stats = _mcu(tmp, "mcu_side", "--law", "firmware")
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
    proc, link, stats = _mcu(tmp, "host_side")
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


def main() -> int:
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mcu = mcu_side(tmp)
        host = host_side(tmp)
    load_after = os.getloadavg()
    ticks = mcu["ticks"]
    print(f"load average (1/5/15 min) before {load_before[0]:.2f}/{load_before[1]:.2f}/{load_before[2]:.2f}, "
          f"after {load_after[0]:.2f}/{load_after[1]:.2f}/{load_after[2]:.2f}; {os.cpu_count()} CPUs; "
          f"{RUN_S:g} s per run at 1 kHz")
    print(f"MCU side : law computed at {mcu['law_ticks']} of {ticks} ticks: every tick in MCU mode "
          f"(the rest: before the handshake handed it the loop); "
          f"host received {mcu['states_received_per_s']:.0f} MCU_STATE/s; "
          f"MCU time / wall time {mcu['plant_time_s'] / mcu['wall_time_s']:.4f}; "
          f"host-silent trips {mcu['host_silent_trips']}; MCU late ticks {mcu['late_ticks']}, stalls "
          f"{mcu['stalls']} ({mcu['stalled_s']:.3f} s)")
    share = host["on_time_share"]
    print(f"host side: a new COMMAND at {100 * share:.1f} % of {host['ticks_controlled']} controlled ticks "
          f"({host['commands']} commands); MCU time / wall time {host['plant_time_s'] / host['wall_time_s']:.4f}; "
          f"MCU late ticks {host['late_ticks']}, stalls {host['stalls']} "
          f"({host['stalled_s']:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
