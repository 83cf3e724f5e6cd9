"""Firmware law speed on this host: native C step, the ctypes wrapper, against the Python law, same run.

Not a test: prints figures measured now on this machine (an x86 PC, not an MCU: on a Cortex-M the
step has to be timed with the DWT cycle counter, see firmware/README.md). Baseline: the Python
`SlidingModeController.compute` and `simulate` in the same process.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import timeit
from collections.abc import Callable
from pathlib import Path

from ftsm_crane_bridge.core import firmware
from ftsm_crane_bridge.core.firmware import FirmwareLaw, FirmwareLawSettings
from ftsm_crane_control.core.law import ControllerConfig, SlidingModeController
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.plant import Plant
from ftsm_crane_sim.core.simulator import Scenario, simulate

N = 20000
# A native timing loop: ftsm_law_step with estimated velocities on a moving trapezoid reference.
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "ftsm_law.h"
int main(void)
{
    static ftsm_law_t law;
    ftsm_law_config_t c;
    ftsm_law_input_t in;
    ftsm_law_output_t o;
    struct timespec a, b;
    const long n = 2000000;
    long k;
    double best = 1e30, acc = 0.0;
    int rep;
    ftsm_law_init(&law);
    ftsm_law_default_config(&c);
    c.estimate_velocity = 1;
    ftsm_law_configure(&law, &c);
    ftsm_law_enable(&law, true);
    for (rep = 0; rep < 5; ++rep) {
        ftsm_law_reset(&law);
        ftsm_law_set_target(&law, FTSM_REF_TRAPEZOID, 1.5);
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (k = 0; k < n; ++k) {
            in.t = (double)k * 1e-3;
            in.x = 0.3 + 1e-7 * (double)(k % 1000);
            in.theta = 0.01;
            in.x_dot = in.theta_dot = 0.0;
            ftsm_law_step(&law, &in, &o);
            acc += o.u;
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        {
            const double ns = ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (double)n;
            best = ns < best ? ns : best;
        }
    }
    printf("%.1f %g\n", best, acc);
    return 0;
}
"""


def best_of(fn: Callable[[], object], repeats: int = 5) -> float:
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def native_step_ns() -> float:
    src = firmware.firmware_dir()
    with tempfile.TemporaryDirectory() as tmp:
        c, exe = Path(tmp) / "bench.c", Path(tmp) / "bench"
        c.write_text(HARNESS)
        subprocess.run([*firmware.find_compiler(), *firmware.CFLAGS, "-I", str(src), str(c), str(src / "ftsm_law.c"),
                        "-o", str(exe), "-lm"], check=True)
        return float(subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()[0])


def per_call(fn: Callable[[], object]) -> float:
    def run() -> None:
        for _ in range(N):
            fn()
    return best_of(run) / N


def closed_loop_with_firmware(sc: Scenario) -> None:
    fw = FirmwareLaw(FirmwareLawSettings(sc.controller, ts=sc.dt))
    fw.enable(True)
    fw.set_target(ReferenceKind.STEP, sc.target)
    plant = Plant(sc.plant_crane, sc.plant, dt=sc.dt)
    for k in range(sc.steps + 1):
        st = plant.state
        plant.step(fw.step(k * sc.dt, st.x, st.theta, st.x_dot, st.theta_dot).u)


def main() -> None:
    native = native_step_ns() * 1e-9
    fw = FirmwareLaw(FirmwareLawSettings())
    fw.enable(True)
    py = SlidingModeController(ControllerConfig())
    t_fw = per_call(lambda: fw.step(0.5, 0.3, 0.01, 0.1, 0.0))
    t_py = per_call(lambda: py.compute(0.3, 0.01, 0.1, 0.0, 1.5))
    sc = Scenario()
    loop_fw = best_of(lambda: closed_loop_with_firmware(sc), repeats=3)
    loop_py = best_of(lambda: simulate(sc), repeats=3)
    rows = [
        ("C ftsm_law_step, native", f"{native * 1e6:.3f} us", f"{1e-3 / native:.0f} steps per 1 ms period"),
        ("C step through ctypes (FirmwareLaw)", f"{t_fw * 1e6:.2f} us", f"{t_fw / native:.0f}x the native call"),
        ("baseline: Python compute", f"{t_py * 1e6:.2f} us", f"{t_py / native:.0f}x the native C step"),
        ("10 s loop, C law via ctypes", f"{loop_fw:.3f} s", f"{sc.duration / loop_fw:.0f}x real time"),
        ("baseline: simulate (Python law)", f"{loop_py:.3f} s", f"{sc.duration / loop_py:.0f}x real time"),
    ]
    print(f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'what':38s} {'time':>12s}  ratio")
    for what, t, ratio in rows:
        print(f"{what:38s} {t:>12s}  {ratio}")


if __name__ == "__main__":
    main()
