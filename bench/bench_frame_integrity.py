"""Frame integrity and decoder cost of the serial protocol, measured in one run.

Not a test: prints figures measured now on this machine.

A. False acceptance under random byte corruption (issue 13's campaign: 5 % of the bytes
   replaced by another value, 0x00 included). FRAMES COMMAND and FRAMES SAMPLE frames of random
   content are streamed through the C decoder of firmware/ftsm_proto.c (protocol v2: CRC-32, a
   delimiter before and after every frame) and, as the baseline in the same run, through a
   re-implementation of protocol v1 (CRC-16/CCITT-FALSE, one trailing delimiter). A decoded
   frame that differs from the one sent with its sequence number is a false acceptance.
   Goal (issue 13): none in at least 10 M frames.
B. The Python decoder's cost per byte for different contents (random bytes as the baseline, a
   flood of 0x00, alternating short runs, good frames), each fed in 100-byte reads as a port gives.
   Goal: no content costs much more per byte than good frames do (v1: a 0x00 flood cost 100x random).

    python bench/bench_frame_integrity.py [FRAMES]
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ftsm_crane_bridge.core.protocol import Command, FrameDecoder, Sample, StatusFlags, encode

FRAMES = 10_000_000
SHARE = 0.05
SEED = 13
HERE = Path(__file__).resolve().parent
FIRMWARE = HERE.parent / "ftsm_crane_bridge" / "firmware"
DECODE_BYTES = 1_000_000
REPEATS = 5


def integrity(frames: int) -> list[dict[str, object]]:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("no C compiler (cc or gcc) on PATH")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench_frame_integrity"
        subprocess.run([cc, "-std=c99", "-O2", "-I", str(FIRMWARE), str(FIRMWARE / "ftsm_proto.c"),
                        str(HERE / "bench_frame_integrity.c"), "-o", str(exe)], check=True)
        out = subprocess.run([str(exe), str(frames), str(SHARE), str(SEED)], check=True, capture_output=True,
                             text=True).stdout
    return [json.loads(line) for line in out.splitlines()]


def decode_cost() -> dict[str, float]:
    good = b"".join(encode(Sample(1000 * k, 2048, 2000, 1.5, StatusFlags.ENABLED), k % 65536) +
                    encode(Command(2.0, True), k % 65536) for k in range(30_000))
    contents = {
        "random bytes (baseline)": os.urandom(DECODE_BYTES),
        "0x00 flood": bytes(DECODE_BYTES),
        "alternating 0x01 0x00": b"\x01\x00" * (DECODE_BYTES // 2),
        "runs of 8 bytes (too short for a frame)": (b"\x07" * 8 + b"\x00") * (DECODE_BYTES // 9),
        "good frames (SAMPLE + COMMAND)": good[:DECODE_BYTES],
    }
    cost = {name: math.inf for name in contents}
    for _ in range(REPEATS):  # interleaved, best of REPEATS: the machine's load hits every content alike
        for name, data in contents.items():
            dec = FrameDecoder()
            t = time.perf_counter()
            for i in range(0, len(data), 100):
                dec.feed(data[i:i + 100])
            cost[name] = min(cost[name], (time.perf_counter() - t) / len(data) * 1e9)
    return cost


def main() -> int:
    frames = int(sys.argv[1]) if len(sys.argv) > 1 else FRAMES
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"A. {frames} frames per type, {SHARE:.0%} of the bytes replaced (seed {SEED}):")
    for r in integrity(frames):
        worst = (f", worst false COMMAND {int(r['worst_false_command_mv']) / 1000:+.3f} V"
                 if r["type"] == "COMMAND" and r["false_accepts"] else "")
        if r["type"] == "SAMPLE" and r["false_accepts"]:
            worst += f", worst false ADC count {r['worst_false_adc']}"
        base = " (baseline, CRC-16)" if r["version"] == 1 else " (CRC-32)"
        print(f"   v{r['version']}{base} {r['type']:8s}: {r['corrupted']} frames hit, {r['accepted']} accepted, "
              f"{r['false_accepts']} FALSELY accepted{worst}")
    print(f"B. Python FrameDecoder, {DECODE_BYTES} bytes each in 100-byte reads, best of {REPEATS} [ns/byte]:")
    cost = decode_cost()
    base = cost["random bytes (baseline)"]
    for name, ns in cost.items():
        print(f"   {name:42s} {ns:7.1f} ns/B  ({ns / base:5.2f} x random)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
