"""Generate protocol_vectors.json from the Python codec and watchdog.

    python3 make_vectors.py            # rewrite protocol_vectors.json next to this file
    python3 make_vectors.py --check    # exit 1 if the committed file is out of date

The vectors pin the wire format: a change here that is not a deliberate protocol change
(with a PROTOCOL_VERSION bump and docs/protocol.md updated) is a bug. Field values are
in wire units (millivolts, raw integers) so the C test reads them without float parsing.
Nothing here is random, so every Python version produces the same file.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
from dataclasses import astuple
from pathlib import Path
from typing import Any

_PKG_ROOT = Path(__file__).resolve().parents[2]
if str(_PKG_ROOT) not in sys.path:  # run from a source checkout without installing
    sys.path.insert(0, str(_PKG_ROOT))

from ftsm_crane_bridge.core.protocol import (  # noqa: E402
    CRC_LEN,
    DELIMITER,
    PROTOCOL_VERSION,
    Ack,
    AckStatus,
    Command,
    ConfigApply,
    ConfigChunk,
    ControlMode,
    FrameDecoder,
    Heartbeat,
    Hello,
    McuState,
    Message,
    MsgType,
    RefKind,
    Sample,
    SequenceWindow,
    SetControl,
    SetTarget,
    Status,
    StatusFlags,
    cobs_encode,
    crc32,
    encode,
)
from ftsm_crane_bridge.core.watchdog import Watchdog, WatchdogConfig  # noqa: E402

VECTORS_PATH = Path(__file__).with_name("protocol_vectors.json")

Fields = dict[str, int]
_MCU_STATE_FLOATS = ("x_dot", "theta_dot", "x_ref", "s1", "s2", "S")


def f64_bits(value: float) -> int:
    """The IEEE-754 binary64 bits of value, as the wire carries them."""
    return int(struct.unpack("<Q", struct.pack("<d", value))[0])


def f32_bits(value: float) -> int:
    """The binary32 bits the codec sends for value (finite values beyond range clamp, as encode)."""
    if math.isfinite(value) and abs(value) > 3.4028234663852886e38:
        value = math.copysign(3.4028234663852886e38, value)
    return int(struct.unpack("<I", struct.pack("<f", value))[0])


def _f64(bits: int) -> float:
    return float(struct.unpack("<d", struct.pack("<Q", bits))[0])


def _f32(bits: int) -> float:
    return float(struct.unpack("<f", struct.pack("<I", bits))[0])


def wire_fields(msg: Message) -> tuple[MsgType, Fields]:
    """Type and field values of msg in wire units."""
    match msg:
        case Hello():
            return MsgType.HELLO, {
                "protocol_version": msg.protocol_version,
                "sample_period_us": msg.sample_period_us,
                "session_id": msg.session_id,
                "voltage_limit_mv": round(msg.voltage_limit * 1000),
            }
        case Status():
            return MsgType.STATUS, {f"c{i}": v for i, v in enumerate(astuple(msg))}
        case Heartbeat():
            return MsgType.HEARTBEAT, {}
        case Command():
            return MsgType.COMMAND, {
                "voltage_mv": round(msg.voltage * 1000),
                "enable": int(msg.enable),
            }
        case Sample():
            return MsgType.SAMPLE, {
                "t_us": msg.t_us,
                "cart_adc": msg.cart_adc,
                "swing_adc": msg.swing_adc,
                "applied_mv": round(msg.applied_voltage * 1000),
                "flags": int(msg.flags),
            }
        case ConfigChunk():
            return MsgType.CONFIG_CHUNK, {"index": msg.index,
                                          **{f"v{i}": f64_bits(v) for i, v in enumerate(msg.values)}}
        case ConfigApply():
            return MsgType.CONFIG_APPLY, {"version": msg.version, "crc": msg.crc}
        case SetTarget():
            return MsgType.SET_TARGET, {"kind": int(msg.kind), "target": f64_bits(msg.target),
                                        "move_id": msg.move_id}
        case SetControl():
            return MsgType.SET_CONTROL, {"mode": int(msg.mode), "enable": int(msg.enable)}
        case Ack():
            return MsgType.ACK, {"acked_type": msg.acked_type, "acked_seq": msg.acked_seq,
                                 "status": int(msg.status), "config_version": msg.config_version,
                                 "config_crc": msg.config_crc}
        case McuState():
            return MsgType.MCU_STATE, {"t_us": msg.t_us,
                                       **{n: f32_bits(getattr(msg, n)) for n in _MCU_STATE_FLOATS},
                                       "guard": msg.guard, "config_version": msg.config_version}
    raise TypeError(f"not a message: {msg!r}")


def from_wire_fields(msg_type: MsgType, f: Fields) -> Message:
    """Inverse of wire_fields."""
    if msg_type is MsgType.HELLO:
        return Hello(f["protocol_version"], f["sample_period_us"], f["session_id"],
                     f["voltage_limit_mv"] / 1000)
    if msg_type is MsgType.STATUS:
        return Status(*(f[f"c{i}"] for i in range(8)))
    if msg_type is MsgType.HEARTBEAT:
        return Heartbeat()
    if msg_type is MsgType.COMMAND:
        return Command(f["voltage_mv"] / 1000, bool(f["enable"]))
    if msg_type is MsgType.CONFIG_CHUNK:
        return ConfigChunk(f["index"], (_f64(f["v0"]), _f64(f["v1"]), _f64(f["v2"])))
    if msg_type is MsgType.CONFIG_APPLY:
        return ConfigApply(f["version"], f["crc"])
    if msg_type is MsgType.SET_TARGET:
        return SetTarget(RefKind(f["kind"]), _f64(f["target"]), f["move_id"])
    if msg_type is MsgType.SET_CONTROL:
        return SetControl(ControlMode(f["mode"]), bool(f["enable"]))
    if msg_type is MsgType.ACK:
        return Ack(f["acked_type"], f["acked_seq"], AckStatus(f["status"]), f["config_version"],
                   f["config_crc"])
    if msg_type is MsgType.MCU_STATE:
        return McuState(f["t_us"], *(_f32(f[n]) for n in _MCU_STATE_FLOATS), f["guard"], f["config_version"])
    return Sample(
        f["t_us"], f["cart_adc"], f["swing_adc"], f["applied_mv"] / 1000,
        StatusFlags(f["flags"]),
    )


def raw_frame(body: bytes) -> bytes:
    """A frame around arbitrary header+payload bytes, with a correct CRC."""
    crc = crc32(body).to_bytes(CRC_LEN, "little")
    return DELIMITER + cobs_encode(body + crc) + DELIMITER


FRAMES: list[tuple[str, Message, int]] = [
    ("hello_default", Hello(), 0),
    ("hello_500us", Hello(PROTOCOL_VERSION, 500, 0x1234_5678, 5.0), 1),
    ("hello_max", Hello(0xFF, 0xFFFF_FFFF, 0xFFFF_FFFF, 32.767), 0xFFFF),
    ("hello_no_limit", Hello(PROTOCOL_VERSION, 1000, 1, 0.0), 7),
    ("status_zero", Status(), 3),
    ("status_typical", Status(1000, 3, 2, 5, 7, 11, 13, 1), 0x0102),
    ("status_max", Status(*[0xFFFF_FFFF] * 8), 0xFFFF),
    ("heartbeat", Heartbeat(), 2),
    ("heartbeat_seq_max", Heartbeat(), 0xFFFF),
    ("command_disabled_zero", Command(0.0, False), 0),
    ("command_positive", Command(5.0, True), 3),
    ("command_negative", Command(-12.345, True), 0x1234),
    ("command_min", Command(-32.768, True), 0xFFFF),
    ("command_max", Command(32.767, True), 0x8000),
    ("command_disabled_nonzero", Command(1.0, False), 0x0100),
    ("sample_zero", Sample(0, 0, 0, 0.0), 0),
    ("sample_typical", Sample(123_456_789, 2048, 1987, 3.3, StatusFlags.ENABLED), 42),
    (
        "sample_max",
        Sample(0xFFFF_FFFF, 0xFFFF, 0xFFFF, 32.767, StatusFlags(0xFFFF)),
        0xFFFF,
    ),
    (
        "sample_tripped",
        Sample(
            1000, 4095, 0, -32.768,
            StatusFlags.WATCHDOG_TRIPPED | StatusFlags.LIMIT_SWITCH | StatusFlags.FAULT,
        ),
        0x00FF,
    ),
    ("sample_rx_error", Sample(0x0100_0000, 0x0100, 0x00FF, -0.001, StatusFlags.RX_ERROR), 256),
    ("config_chunk_first", ConfigChunk(0, (0.0, 1.0, 0.001)), 10),
    ("config_chunk_last_nan", ConfigChunk(12, (math.nan, -math.inf, -0.0)), 0xFFFF),
    ("config_chunk_tiny", ConfigChunk(5, (5e-324, 1.7976931348623157e308, -1e-300)), 0x8001),
    ("config_apply", ConfigApply(1, 0xCBF4_3926), 11),
    ("config_apply_max", ConfigApply(0xFFFF, 0xFFFF_FFFF), 0xFFFE),
    ("set_target_step", SetTarget(RefKind.STEP, 1.5, 1), 12),
    ("set_target_trapezoid_nan", SetTarget(RefKind.TRAPEZOID, math.nan, 0xFFFF), 13),
    ("set_control_mcu_on", SetControl(ControlMode.MCU, True), 14),
    ("set_control_host_off", SetControl(ControlMode.HOST, False), 15),
    ("ack_ok", Ack(MsgType.CONFIG_APPLY, 11, AckStatus.OK, 1, 0x1234_5678), 3),
    ("ack_refused", Ack(MsgType.CONFIG_APPLY, 0xFFFF, AckStatus.CFG_CONDITION_14, 0, 0), 4),
    ("ack_target_refused", Ack(MsgType.SET_TARGET, 12, AckStatus.TARGET_REFUSED, 0xFFFF, 0xFFFF_FFFF), 5),
    ("mcu_state_typical", McuState(123_456, 0.25, -0.5, 1.5, 0.125, -2.0, 3.0, 0x0001, 7), 6),
    ("mcu_state_nan_ref", McuState(0xFFFF_FFFF, 0.0, -0.0, math.nan, 1e40, -1e40, math.inf, 0x0210, 0xFFFF),
     0xFFFF),
]

CRC_INPUTS = [b"", b"123456789", b"\x00", b"\xff\xff", bytes(range(32))]

COBS_INPUTS = [
    b"",
    b"\x00",
    b"\x00\x00",
    b"\x11\x22\x00\x33",
    b"\x11\x22\x33\x44",
    b"\x11\x00\x00\x00",
    bytes(range(1, 255)),  # 254 non-zero bytes: one full block
    bytes(range(0, 255)),
    bytes(range(1, 256)),  # 255 non-zero bytes: full block plus one
    bytes(range(1, 255)) + b"\x00",
    bytes(range(2, 256)) + b"\x00\x01",
]


def _frame(name: str) -> bytes:
    for n, msg, seq in FRAMES:
        if n == name:
            return encode(msg, seq)
    raise KeyError(name)


def _streams() -> list[tuple[str, bytes]]:
    good = _frame("sample_typical")
    cmd = _frame("command_positive")
    flipped = bytearray(good)
    flipped[8] ^= 0x04  # a payload byte, stays non-zero
    merged = good[:-1] + b"\x01" + cmd[1:]  # delimiters between corrupted: two frames merge
    body = bytes([PROTOCOL_VERSION, MsgType.COMMAND, 5, 0])
    crc_be = body + b"\x88\x13\x01" + crc32(body + b"\x88\x13\x01").to_bytes(4, "big")
    return [
        ("all_frames", b"".join(encode(m, s) for _, m, s in FRAMES)),
        (
            "seq_wrap",
            b"".join(encode(Sample(s, 1, 2, 0.5), s) for s in (65534, 65535, 0, 1)),
        ),
        ("leading_garbage", bytes(range(1, 16)) + b"\x00\x07\x42" + good + cmd),
        ("garbage_between", good + b"\x13\x37\x00\x00\xfe" + b"\x00" + cmd),
        ("bit_flip_payload", bytes(flipped) + cmd),
        ("bit_flip_delimiter", merged + good),
        ("truncated", good[:7] + DELIMITER + good),
        ("truncated_no_delimiter", good[:9] + cmd + good),
        ("garbage_no_delimiter", b"\x17\x42\x99" + good + b"\x05" * 10 + cmd),
        ("oversize", b"\x55" * 60 + DELIMITER + good),
        ("oversize_exact_limit", b"\x01" * 41 + DELIMITER + b"\x01" * 42 + DELIMITER + cmd),
        ("oversize_unterminated", good + b"\xaa" * 50),
        ("zero_flood", bytes(100) + good + bytes(50)),
        ("short_runs", b"\x01\x00" * 20 + b"\x02" * 8 + DELIMITER + good),
        ("pending_tail", good + cmd[:5]),
        ("bad_version", raw_frame(bytes([PROTOCOL_VERSION + 1, MsgType.HEARTBEAT, 9, 0]))),
        ("version_1_frame", cobs_encode(bytes([1, MsgType.HEARTBEAT, 9, 0, 0x12, 0x34])) + DELIMITER + cmd),
        ("unknown_type", raw_frame(bytes([PROTOCOL_VERSION, 0x7F, 9, 0])) + cmd),
        ("application_type", raw_frame(bytes([PROTOCOL_VERSION, 0x10, 9, 0, 1, 2, 3, 4])) + cmd),
        ("hello_limit_too_large",
         raw_frame(bytes([PROTOCOL_VERSION, MsgType.HELLO, 1, 0, 2, 0xE8, 3, 0, 0, 1, 0, 0, 0, 0, 0x80])) + cmd),
        (
            "wrong_length",
            raw_frame(bytes([PROTOCOL_VERSION, MsgType.COMMAND, 9, 0, 1, 2, 3, 4])) + cmd,
        ),
        (
            "heartbeat_with_payload",
            raw_frame(bytes([PROTOCOL_VERSION, MsgType.HEARTBEAT, 9, 0, 0])),
        ),
        (
            "enable_not_bool",
            raw_frame(bytes([PROTOCOL_VERSION, MsgType.COMMAND, 9, 0, 0x10, 0, 2])) + cmd,
        ),
        ("short_frame", cobs_encode(b"\x01\x02\x03\x04\x05\x06\x07\x08\x09") + DELIMITER + cmd),
        ("bad_cobs", b"\x09\x01\x02\x03" + DELIMITER + cmd),
        ("crc_big_endian", cobs_encode(crc_be) + DELIMITER + cmd),
        ("empty_runs", b"\x00\x00" + good + b"\x00\x00\x00" + cmd),
        ("empty", b""),
    ]


def _watchdog() -> dict[str, Any]:
    config = WatchdogConfig()
    wd = Watchdog(config)
    steps: list[dict[str, Any]] = []

    def command(now_us: int, mv: int, enable: bool) -> None:
        wd.command(now_us, Command(mv / 1000, enable))
        steps.append({"op": "command", "now_us": now_us, "voltage_mv": mv,
                      "enable": int(enable)})

    def update(now_us: int) -> None:
        out = wd.update(now_us)
        steps.append({"op": "update", "now_us": now_us,
                      "voltage_mv": round(out.voltage * 1000), "flags": int(out.flags),
                      "mode": out.mode.name, "clamped": wd.clamped, "trips": wd.trips})

    def limit(mv: int) -> None:
        steps.append({"op": "limit", "limit_mv": mv,
                      "in_force_mv": round(wd.set_limit(mv / 1000) * 1000)})

    wrap = 1 << 32
    update(0)  # IDLE: 0 V, no flag, no timeout without a first COMMAND
    update(1_000_000)
    command(2_000, 1_500, True)
    update(2_000)
    update(51_999)  # 49.999 ms after the COMMAND
    update(52_000)  # exactly the timeout: trips
    command(60_000, 0, False)  # enable=0 keeps the latch
    update(60_000)
    command(61_000, 4_000, False)
    update(61_000)
    command(70_000, 2_000, True)  # enable=1 clears it
    update(70_001)
    command(80_000, 2_500, False)  # enable=0 always means 0 V
    update(80_000)
    update(129_999)
    update(130_000)  # a silent host trips the DISABLED watchdog too
    command(wrap - 10_000, -3_000, True)
    update(wrap - 1)
    update(39_999)  # the u32 clock wrapped; 49.999 ms elapsed
    update(40_000)
    command(41_000, -32_768, True)
    update(41_000)
    command(41_500, 32_767, True)
    update(41_500)  # cut to the 10 V hardware limit
    limit(5_000)  # the host asks for 5 V: the held 10 V is cut at once
    update(41_600)
    command(41_700, -7_000, True)
    update(41_700)
    command(41_800, 4_999, True)
    update(41_800)
    limit(20_000)  # asking for more than the hardware gives the hardware's
    command(41_900, 12_000, True)
    update(41_900)
    limit(0)  # 0 V limit: every enabled COMMAND applies 0 V
    command(42_000, 1, True)
    update(42_000)
    return {"timeout_us": config.timeout_us, "steps": steps}


def _sequence() -> list[dict[str, Any]]:
    """Steps of one SequenceWindow: new, gaps, duplicates, late, replayed, wrap, reset."""
    w = SequenceWindow()
    steps: list[dict[str, Any]] = []
    seqs = [10, 11, 11, 13, 12, 12, 9, 14, 14 - 63, 14 - 64, 14 + 32767, 14 + 32768, 200, 100,
            65_530, 65_535, 0, 65_534, 3, 3 - 64]
    for i, seq in enumerate(seqs):
        if i == 16:
            steps.append({"op": "reset"})
            w.reset()
        verdict, _ = w.check(seq % 65_536)
        steps.append({"op": "check", "seq": seq % 65_536, "verdict": verdict.name, "lost": w.lost})
    return steps


def build() -> dict[str, Any]:
    """The whole vector document."""
    streams = []
    for name, data in _streams():
        dec = FrameDecoder()
        got = dec.feed(data)
        messages = []
        for d in got:
            msg_type, fields = wire_fields(d.msg)
            messages.append({"type": msg_type.name, "seq": d.seq, "fields": fields})
        counters = dec.counters
        streams.append({
            "name": name,
            "stream": data.hex(),
            "messages": messages,
            "counters": {
                "frames_ok": counters.frames_ok,
                "crc_errors": counters.crc_errors,
                "framing_errors": counters.framing_errors,
                "version_errors": counters.version_errors,
                "unknown_types": counters.unknown_types,
                "bytes_discarded": counters.bytes_discarded,
                "oversize": counters.oversize,
            },
        })
    frames = []
    for name, msg, seq in FRAMES:
        msg_type, fields = wire_fields(msg)
        frames.append({"name": name, "type": msg_type.name, "seq": seq, "fields": fields,
                       "frame": encode(msg, seq).hex()})
    return {
        "protocol_version": PROTOCOL_VERSION,
        "generated_by": "ftsm_crane_bridge/test/vectors/make_vectors.py",
        "crc32": [{"data": d.hex(), "crc": crc32(d)} for d in CRC_INPUTS],
        "cobs": [{"raw": d.hex(), "encoded": cobs_encode(d).hex()} for d in COBS_INPUTS],
        "frames": frames,
        "streams": streams,
        "watchdog": _watchdog(),
        "sequence": _sequence(),
    }


def render() -> str:
    """The file content, byte for byte."""
    return json.dumps(build(), indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="compare with the committed file instead of writing it")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not VECTORS_PATH.exists() or VECTORS_PATH.read_text() != text:
            print(f"{VECTORS_PATH} is out of date; run {Path(__file__).name}",
                  file=sys.stderr)
            return 1
        return 0
    VECTORS_PATH.write_text(text)
    print(f"wrote {VECTORS_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
