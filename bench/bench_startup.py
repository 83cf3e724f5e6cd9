"""Start-up cost of the compiled kernel per node: the first start on a machine (compiles into the
cache) and later starts (load from the cache), each a fresh interpreter with a fresh cache folder.

Not a test: prints figures measured now, with the load average beside them. What each node loads
before its first sample: ftsm_controller the loop step, crane_sim and virtual_mcu the plant too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

NODES = {
    "ftsm_controller": "from ftsm_crane_control.core.loop import warm_up; warm_up()",
    "crane_sim, virtual_mcu": "from ftsm_crane_sim.core.kernel import warm_up; warm_up()",
    "simulate_batch (tuning, results)": "from ftsm_crane_sim.core.kernel import warm_up; warm_up(batch=True)",
}
PROBE = "import json, time; t = time.perf_counter(); {code}; print(json.dumps(time.perf_counter() - t))"


def timed(code: str, cache: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", PROBE.format(code=code)], env=env, capture_output=True, text=True,
                         check=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.2f} at start (2 cores)")
    print(f"{'node':34s} {'first start':>12s} {'later starts (best of 3)':>26s}")
    for name, code in NODES.items():
        with tempfile.TemporaryDirectory() as cache:
            first = timed(code, cache)
            later = min(timed(code, cache) for _ in range(3))
        print(f"{name:34s} {first:>10.2f} s {later:>24.2f} s")
    print(f"load average {os.getloadavg()[0]:.2f} at end; times include importing numpy and numba")


if __name__ == "__main__":
    main()
