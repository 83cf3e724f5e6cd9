"""The C firmware codec (firmware/ftsm_proto.c) agrees byte for byte with protocol.py.

Compiles firmware/test/test_ftsm_proto.c with a strict C99 compiler and feeds it a
line-based vector file written here from protocol_vectors.json plus seeded random streams
and watchdog scenarios, with every expectation computed by the Python codec.
"""

from __future__ import annotations

import importlib.util
import json
import math
import random
import re
import shutil
import struct
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest

from ftsm_crane_bridge.core import protocol
from ftsm_crane_bridge.core.protocol import (
    DELIMITER,
    Ack,
    AckStatus,
    Command,
    ConfigApply,
    ConfigChunk,
    ControlMode,
    Decoded,
    FrameDecoder,
    Heartbeat,
    Hello,
    McuState,
    Message,
    MsgType,
    RefKind,
    Sample,
    SequenceWindow,
    SeqVerdict,
    SetControl,
    SetTarget,
    Status,
    StatusFlags,
    encode,
)
from ftsm_crane_bridge.core.watchdog import (
    DEFAULT_TIMEOUT_US,
    HW_VOLTAGE_LIMIT_MV,
    Watchdog,
    WatchdogConfig,
    WatchdogMode,
)

PKG_DIR = Path(__file__).resolve().parents[1]
FIRMWARE = PKG_DIR / "firmware"
VECTORS_DIR = Path(__file__).parent / "vectors"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
BUILTIN_CHECKS = 4  # builtin_checks() in test_ftsm_proto.c

# Field order on a vector line, per message type, in wire units.
FIELD_ORDER = {
    MsgType.HELLO: ("protocol_version", "sample_period_us", "session_id", "voltage_limit_mv"),
    MsgType.STATUS: tuple(f"c{i}" for i in range(8)),
    MsgType.HEARTBEAT: (),
    MsgType.COMMAND: ("voltage_mv", "enable"),
    MsgType.SAMPLE: ("t_us", "cart_adc", "swing_adc", "applied_mv", "flags"),
    MsgType.CONFIG_CHUNK: ("index", "v0", "v1", "v2"),
    MsgType.CONFIG_APPLY: ("version", "crc"),
    MsgType.SET_TARGET: ("kind", "target", "move_id"),
    MsgType.SET_CONTROL: ("mode", "enable"),
    MsgType.ACK: ("acked_type", "acked_seq", "status", "config_version", "config_crc"),
    MsgType.MCU_STATE: ("t_us", "x_dot", "theta_dot", "x_ref", "s1", "s2", "S", "guard", "config_version"),
}


def load_make_vectors() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "make_vectors", VECTORS_DIR / "make_vectors.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_vectors = load_make_vectors()


def hexa(data: bytes) -> str:
    return data.hex() or "-"


def msg_tokens(msg_type: MsgType, seq: int, fields: dict[str, int]) -> str:
    values = [str(fields[name]) for name in FIELD_ORDER[msg_type]]
    return " ".join([str(int(msg_type)), str(seq), *values])


def decoded_tokens(d: Decoded) -> str:
    msg_type, fields = make_vectors.wire_fields(d.msg)
    return msg_tokens(msg_type, d.seq, fields)


def dec_record(name: str, stream: bytes) -> Iterator[str]:
    """A DEC record with the messages and counters the Python decoder reports."""
    dec = FrameDecoder()
    got = dec.feed(stream)
    c = dec.counters
    yield f"DEC {name} {hexa(stream)}"
    for d in got:
        yield f"MSG {decoded_tokens(d)}"
    yield (
        f"CNT {c.frames_ok} {c.crc_errors} {c.framing_errors} {c.version_errors} "
        f"{c.unknown_types} {c.bytes_discarded} {c.oversize}"
    )


def constant_records() -> Iterator[str]:
    values = {
        "PROTOCOL_VERSION": protocol.PROTOCOL_VERSION,
        "HEADER_LEN": protocol.HEADER_LEN,
        "CRC_LEN": protocol.CRC_LEN,
        "MIN_ENCODED_LEN": protocol.MIN_ENCODED_LEN,
        "SEQ_WINDOW": protocol.SEQ_WINDOW,
        "HW_VOLTAGE_LIMIT_MV": HW_VOLTAGE_LIMIT_MV,
        "MAX_PAYLOAD_LEN": protocol.MAX_PAYLOAD_LEN,
        "MAX_FRAME_LEN": protocol.MAX_FRAME_LEN,
        "DEFAULT_SAMPLE_PERIOD_US": protocol.DEFAULT_SAMPLE_PERIOD_US,
        "WD_DEFAULT_TIMEOUT_US": DEFAULT_TIMEOUT_US,
    }
    values.update({f"MSG_{t.name}": int(t) for t in MsgType})
    values["CONFIG_CHUNKS"] = protocol.CONFIG_CHUNKS
    values.update({f"FLAG_{f.name}": int(f) for f in StatusFlags if f.name and f.value})
    values.update({f"WD_{m.name}": int(m) for m in WatchdogMode})
    values.update({f"SEQ_{v.name}": int(v) for v in SeqVerdict})
    for name, value in values.items():
        yield f"CONST {name} {value}"


def committed_records() -> Iterator[str]:
    doc = json.loads((VECTORS_DIR / "protocol_vectors.json").read_text())
    for v in doc["crc32"]:
        yield f"CRC {hexa(bytes.fromhex(v['data']))} {v['crc']}"
    for v in doc["cobs"]:
        yield f"COBS {hexa(bytes.fromhex(v['raw']))} {hexa(bytes.fromhex(v['encoded']))}"
    for v in doc["frames"]:
        msg_type = MsgType[v["type"]]
        yield f"ENC {msg_tokens(msg_type, v['seq'], v['fields'])} {v['frame']}"
    for v in doc["streams"]:
        yield from dec_record(v["name"], bytes.fromhex(v["stream"]))
    wd = doc["watchdog"]
    yield f"WDI {wd['timeout_us']}"
    for s in wd["steps"]:
        if s["op"] == "command":
            yield f"WDC {s['now_us']} {s['voltage_mv']} {s['enable']}"
        elif s["op"] == "limit":
            yield f"WDL {s['limit_mv']} {s['in_force_mv']}"
        else:
            mode = int(WatchdogMode[s["mode"]])
            yield f"WDU {s['now_us']} {s['voltage_mv']} {s['flags']} {mode} {s['clamped']} {s['trips']}"
    yield "SEQI"
    for s in doc["sequence"]:
        if s["op"] == "reset":
            yield "SEQR"
        else:
            yield f"SEQ {s['seq']} {int(SeqVerdict[s['verdict']])} {s['lost']}"


def random_f64(rng: random.Random) -> float:
    """Any binary64, NaN and inf included, most of them plausible gains and positions."""
    if rng.random() < 0.3:
        return float(struct.unpack("<d", rng.randbytes(8))[0])
    return rng.choice([0.0, -0.0, math.nan, math.inf, -math.inf, rng.uniform(-1e3, 1e3), rng.uniform(-2, 2)])


def random_f32(rng: random.Random) -> float:
    """A value the codec sends as binary32: beyond its range (clamped), inf, or ordinary."""
    return rng.choice([0.0, -0.0, math.inf, -math.inf, 1e39, -1e300, rng.uniform(-1e3, 1e3), rng.uniform(-2, 2)])


def random_control_message(rng: random.Random) -> Message:
    kind = rng.randrange(6)
    if kind == 0:
        return ConfigChunk(rng.randrange(protocol.CONFIG_CHUNKS), (random_f64(rng), random_f64(rng), random_f64(rng)))
    if kind == 1:
        return ConfigApply(rng.getrandbits(16), rng.getrandbits(32))
    if kind == 2:
        return SetTarget(rng.choice(list(RefKind)), random_f64(rng), rng.getrandbits(16))
    if kind == 3:
        return SetControl(rng.choice(list(ControlMode)), rng.random() < 0.5)
    if kind == 4:
        return Ack(rng.getrandbits(8), rng.getrandbits(16), rng.choice(list(AckStatus)), rng.getrandbits(16),
                   rng.getrandbits(32))
    return McuState(rng.getrandbits(32), *(random_f32(rng) for _ in range(6)), rng.getrandbits(16),
                    rng.getrandbits(16))


def random_message(rng: random.Random) -> Message:
    mv = rng.choice([0, 1, -1, 0x7FFF, -0x8000, rng.randint(-0x8000, 0x7FFF)])
    kind = rng.randrange(7)
    if kind >= 5:
        return random_control_message(rng)
    if kind == 0:
        return Hello(rng.randrange(256), rng.choice([0, 1000, rng.getrandbits(32)]), rng.getrandbits(32),
                     rng.randint(0, 0x7FFF) / 1000)
    if kind == 4:
        return Status(*(rng.getrandbits(rng.choice([1, 16, 32])) for _ in range(8)))
    if kind == 1:
        return Heartbeat()
    if kind == 2:
        return Command(mv / 1000, rng.random() < 0.5)
    return Sample(
        rng.getrandbits(32), rng.getrandbits(rng.choice([1, 12, 16])),
        rng.getrandbits(rng.choice([1, 12, 16])), mv / 1000,
        StatusFlags(rng.getrandbits(rng.choice([0, 5, 16]))),
    )


def random_stream(rng: random.Random) -> bytes:
    """Valid frames with garbage, bit flips, truncations and lost delimiters."""
    out = bytearray()
    for _ in range(rng.randint(0, 12)):
        frame = bytearray(encode(random_message(rng), rng.getrandbits(16)))
        action = rng.randrange(8)
        if action == 1:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif action == 2:
            frame = frame[: rng.randrange(len(frame))] + DELIMITER
        elif action == 3:
            frame = frame[:-1]  # delimiter lost: merges with the next frame
        elif action == 4:
            frame = bytearray(rng.randbytes(rng.randint(0, 40))) + frame
        elif action == 5:
            frame += bytes(rng.randint(1, 255) for _ in range(rng.randint(15, 80)))
        elif action == 6:
            frame = frame[1:]  # no leading delimiter: merges with what came before
        out += frame
    return bytes(out)


def random_watchdog(rng: random.Random) -> Iterator[str]:
    timeout = rng.choice([1, 1000, DEFAULT_TIMEOUT_US, rng.randint(1, 200_000)])
    wd = Watchdog(WatchdogConfig(timeout))
    now = rng.getrandbits(32)
    yield f"WDI {timeout}"
    for _ in range(200):
        gap = rng.choice([0, 1, timeout - 1, timeout, timeout + 1, rng.randrange(3 * timeout)])
        now = (now + gap) % 2**32  # starts anywhere on the u32 clock, so it wraps
        if rng.random() < 0.05:
            mv = rng.choice([0, 1, 5000, 0x7FFF, rng.randint(0, 0x7FFF)])
            yield f"WDL {mv} {round(wd.set_limit(mv / 1000) * 1000)}"
        elif rng.random() < 0.4:
            mv = rng.randint(-0x8000, 0x7FFF)
            enable = rng.random() < 0.6
            wd.command(now, Command(mv / 1000, enable))
            yield f"WDC {now} {mv} {int(enable)}"
        else:
            out = wd.update(now)
            yield (f"WDU {now} {round(out.voltage * 1000)} {int(out.flags)} {int(out.mode)} {wd.clamped} "
                   f"{wd.trips}")


def random_sequence(rng: random.Random) -> Iterator[str]:
    w = SequenceWindow()
    seq = rng.getrandbits(16)
    yield "SEQI"
    for _ in range(300):
        if rng.random() < 0.02:
            w.reset()
            yield "SEQR"
        seq = (seq + rng.choice([1, 1, 1, 2, 0, -1, -5, -63, -64, -65, 100, 32767, 32768, -2000])) % 65536
        verdict, _ = w.check(seq)
        yield f"SEQ {seq} {int(verdict)} {w.lost}"


def all_records(seed: int = 20240613) -> list[str]:
    rng = random.Random(seed)
    lines = ["# ftsm_proto vectors, written by test_firmware.py", *constant_records()]
    lines += committed_records()
    for i in range(300):
        msg = random_message(rng)
        seq = rng.getrandbits(16)
        msg_type, fields = make_vectors.wire_fields(msg)
        lines.append(f"ENC {msg_tokens(msg_type, seq, fields)} {encode(msg, seq).hex()}")
        lines += dec_record(f"random_{i}", random_stream(rng))
    lines += dec_record("garbage", rng.randbytes(5000))
    for _ in range(20):
        lines += random_watchdog(rng)
    for _ in range(10):
        lines += random_sequence(rng)
    return lines


@pytest.fixture(scope="module")
def firmware_test(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler found (cc or gcc on PATH); firmware cross-check skipped")
    exe = tmp_path_factory.mktemp("firmware") / "test_ftsm_proto"
    cmd = [
        cc, *CFLAGS, "-I", str(FIRMWARE), str(FIRMWARE / "ftsm_proto.c"),
        str(FIRMWARE / "test" / "test_ftsm_proto.c"), "-o", str(exe),
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stderr}"
    assert result.stderr == "", f"compiler warnings:\n{result.stderr}"
    return exe


def run(exe: Path, tmp_path: Path, lines: list[str]) -> subprocess.CompletedProcess[str]:
    vectors = tmp_path / "vectors.txt"
    vectors.write_text("\n".join(lines) + "\n")
    return subprocess.run(
        [str(exe), str(vectors)], capture_output=True, text=True, timeout=60, check=False
    )


def test_c_agrees_with_python(firmware_test: Path, tmp_path: Path) -> None:
    lines = all_records()
    result = run(firmware_test, tmp_path, lines)
    assert result.returncode == 0, result.stderr[-4000:]
    match = re.search(r"checks=(\d+) failures=0", result.stdout)
    assert match, result.stdout
    # every record with an expectation was checked, plus the program's built-in checks
    per_record = {"CRC": 1, "COBS": 3, "ENC": 3, "MSG": 1, "CNT": 2, "WDI": 1, "WDU": 1,
                  "WDL": 1, "SEQ": 1, "CONST": 1}
    expected = sum(per_record.get(line.split(" ", 1)[0], 0) for line in lines)
    assert int(match.group(1)) == expected + BUILTIN_CHECKS


@pytest.mark.parametrize(
    ("mutate", "complaint"),
    [
        (lambda s: re.sub(r"^(ENC .* )(\w\w)(\w+)$", lambda m: m[1] + "ff" + m[3], s),
         "ftsm_encode differs"),
        (lambda s: re.sub(r"^CNT (\d+)", lambda m: f"CNT {int(m[1]) + 1}", s),
         "decoder counters differ"),
        (lambda s: re.sub(r"^WDU (\d+) (-?\d+)", lambda m: f"WDU {m[1]} {int(m[2]) + 1}", s),
         "watchdog differs"),
        (lambda s: re.sub(r"^SEQ (\d+) (\d+)", lambda m: f"SEQ {m[1]} {(int(m[2]) + 1) % 4}", s),
         "sequence window differs"),
        (lambda s: re.sub(r"^MSG (\d+) (\d+)", lambda m: f"MSG {m[1]} {int(m[2]) ^ 1}", s),
         "decoded message differs"),
    ],
    ids=["encode", "counters", "watchdog", "sequence", "message"],
)
def test_c_test_detects_a_mismatch(
    firmware_test: Path, tmp_path: Path, mutate: Callable[[str], str], complaint: str
) -> None:
    lines = list(committed_records())
    index = next(i for i, line in enumerate(lines) if mutate(line) != line)
    lines[index] = mutate(lines[index])
    result = run(firmware_test, tmp_path, lines)
    assert result.returncode == 1
    assert complaint in result.stderr
