"""Host <-> MCU serial protocol, version 1: messages, frames and a streaming decoder.

Pure bytes in, messages out: no serial port, no ROS. The wire format is specified in
docs/protocol.md and mirrored byte for byte by firmware/ftsm_proto.c.

Frame on the wire::

    COBS(version u8 | type u8 | seq u16 | payload | crc16 u16) | 0x00

All integers are little-endian. The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF,
no reflection, no final xor) over header and payload. Voltages travel as int16 millivolts.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from types import MappingProxyType
from typing import Final, TypeAlias

from ftsm_crane_bridge.errors import BridgeError

__all__ = [
    "PROTOCOL_VERSION",
    "DELIMITER",
    "HEADER_LEN",
    "CRC_LEN",
    "CRC_INIT",
    "MAX_PAYLOAD_LEN",
    "MAX_FRAME_LEN",
    "FRAME_LEN",
    "SEQ_MODULUS",
    "MIN_VOLTAGE",
    "MAX_VOLTAGE",
    "DEFAULT_BAUD",
    "DEFAULT_SAMPLE_PERIOD_US",
    "MsgType",
    "StatusFlags",
    "Hello",
    "Heartbeat",
    "Command",
    "Sample",
    "Message",
    "Decoded",
    "DecoderCounters",
    "FrameDecoder",
    "SequenceTracker",
    "encode",
    "next_seq",
    "crc16",
    "cobs_encode",
    "cobs_decode",
]

PROTOCOL_VERSION: Final = 1
DELIMITER: Final = b"\x00"  # ends every frame; COBS guarantees it appears nowhere else
HEADER_LEN: Final = 4  # version u8, type u8, seq u16
CRC_LEN: Final = 2
CRC_INIT: Final = 0xFFFF  # CRC-16/CCITT-FALSE; binascii.crc_hqx implements poly 0x1021
SEQ_MODULUS: Final = 1 << 16  # sequence numbers are u16 and wrap
MIN_VOLTAGE: Final = -32.768  # [V] int16 millivolts on the wire
MAX_VOLTAGE: Final = 32.767  # [V]
DEFAULT_BAUD: Final = 921_600  # 8N1: 10 bits per byte, 92 160 bytes/s
DEFAULT_SAMPLE_PERIOD_US: Final = 1000  # [µs] 1 kHz


class MsgType(IntEnum):
    """Message type byte of the header."""

    HELLO = 0x01  # both ways: handshake
    HEARTBEAT = 0x02  # host -> MCU: link alive while no COMMAND flows
    COMMAND = 0x03  # host -> MCU: motor voltage set point
    SAMPLE = 0x04  # MCU -> host: one sampling period's measurements


class StatusFlags(IntFlag):
    """MCU status bits carried by every SAMPLE (u16; unknown bits are kept)."""

    NONE = 0
    ENABLED = 1 << 0  # output stage applies the commanded voltage
    WATCHDOG_TRIPPED = 1 << 1  # no COMMAND for the timeout: 0 V, latched until enable=1
    LIMIT_SWITCH = 1 << 2  # a cart end-of-travel switch is pressed
    FAULT = 1 << 3  # motor driver reports a fault
    RX_ERROR = 1 << 4  # MCU dropped a host frame (CRC/framing) since the last SAMPLE


_HEADER = struct.Struct("<BBH")
_HELLO = struct.Struct("<BI")  # protocol_version, sample_period_us
_COMMAND = struct.Struct("<hB")  # voltage_mv, enable
_SAMPLE = struct.Struct("<IHHhH")  # t_us, cart_adc, swing_adc, applied_mv, flags

_PAYLOAD_LEN: Final[Mapping[MsgType, int]] = MappingProxyType(
    {
        MsgType.HELLO: _HELLO.size,
        MsgType.HEARTBEAT: 0,
        MsgType.COMMAND: _COMMAND.size,
        MsgType.SAMPLE: _SAMPLE.size,
    }
)
MAX_PAYLOAD_LEN: Final = max(_PAYLOAD_LEN.values())
# COBS adds exactly one byte to any input of at most 254 bytes; the delimiter adds one more.
FRAME_LEN: Final[Mapping[MsgType, int]] = MappingProxyType(
    {t: HEADER_LEN + n + CRC_LEN + 2 for t, n in _PAYLOAD_LEN.items()}
)
MAX_FRAME_LEN: Final = max(FRAME_LEN.values())  # on the wire, delimiter included
_MAX_ENCODED_LEN: Final = MAX_FRAME_LEN - 1  # longest run of non-delimiter bytes


@dataclass(frozen=True, slots=True)
class Hello:
    """Handshake, sent both ways. Host: the period it expects; MCU: the period it runs."""

    protocol_version: int = PROTOCOL_VERSION  # u8, the sender's protocol version
    sample_period_us: int = DEFAULT_SAMPLE_PERIOD_US  # u32 [µs]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Host -> MCU when no COMMAND flows. Proves the link; does not feed the watchdog."""


@dataclass(frozen=True, slots=True)
class Command:
    """Host -> MCU voltage set point. NaN is representable here; encode() refuses it."""

    voltage: float  # [V], sent as int16 mV rounded to nearest (ties to even)
    enable: bool  # False: the MCU applies 0 V whatever `voltage` says


@dataclass(frozen=True, slots=True)
class Sample:
    """MCU -> host, once per sampling period."""

    t_us: int  # u32 [µs] MCU clock at the ADC conversion; wraps every 71.6 min
    cart_adc: int  # u16 raw ADC counts, cart position potentiometer
    swing_adc: int  # u16 raw ADC counts, swing angle potentiometer
    applied_voltage: float  # [V] voltage actually applied to the motor, int16 mV
    flags: StatusFlags = StatusFlags.NONE


Message: TypeAlias = Hello | Heartbeat | Command | Sample


@dataclass(frozen=True, slots=True)
class Decoded:
    """One frame that passed every check."""

    seq: int
    msg: Message


@dataclass(frozen=True, slots=True)
class DecoderCounters:
    """What a FrameDecoder accepted and dropped since it was created.

    Every non-empty run of bytes between delimiters ends up in exactly one of frames_ok,
    crc_errors, framing_errors or oversize, and every byte of a dropped run in
    bytes_discarded. An oversized run is counted when it exceeds the limit, before its
    delimiter arrives; a shorter unterminated run is pending and not counted yet.
    """

    frames_ok: int = 0
    crc_errors: int = 0  # CRC mismatch
    framing_errors: int = 0  # bad COBS, too short, bad version, unknown type, bad length
    version_errors: int = 0  # of framing_errors: good CRC but another PROTOCOL_VERSION
    bytes_discarded: int = 0  # bytes of dropped runs, delimiters not included
    oversize: int = 0  # runs longer than MAX_FRAME_LEN - 1 bytes without a delimiter


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of data (check value of b"123456789" is 0x29B1)."""
    return binascii.crc_hqx(data, CRC_INIT)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: data without any 0x00, one byte longer per 254."""
    out = bytearray()
    blocks = data.split(DELIMITER)
    last = len(blocks) - 1
    for i, block in enumerate(blocks):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
            if not block and i == last:
                return bytes(out)
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def _cobs_decode(data: bytes) -> bytes | None:
    """COBS-decoded data, or None if data is not a valid COBS encoding."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            return None
        block = data[i + 1 : end]
        if 0 in block:
            return None
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; raises ValueError on a malformed encoding."""
    out = _cobs_decode(data)
    if out is None:
        raise BridgeError(f"not a valid COBS encoding: {data.hex(' ')}")
    return out


def next_seq(seq: int) -> int:
    """The sequence number after seq (u16, wraps 65535 -> 0)."""
    return (seq + 1) % SEQ_MODULUS


def _uint(owner: str, name: str, value: int, bits: int) -> int:
    top = (1 << bits) - 1
    if not 0 <= value <= top:
        raise BridgeError(f"{owner}.{name}={value!r} is outside the u{bits} range 0..{top}")
    return value


def _millivolts(owner: str, name: str, volts: float) -> int:
    if not math.isfinite(volts):
        raise BridgeError(
            f"{owner}.{name}={volts!r} V is not finite; sanitise it before encoding "
            "(send 0.0 V with enable=False to stop the motor)"
        )
    mv = round(volts * 1000.0)
    if not -0x8000 <= mv <= 0x7FFF:
        raise BridgeError(
            f"{owner}.{name}={volts!r} V is outside [{MIN_VOLTAGE}, {MAX_VOLTAGE}] V, "
            "the int16 millivolt range of the wire format; clamp it to the amplifier "
            "limit first"
        )
    return mv


def _payload(msg: Message) -> tuple[MsgType, bytes]:
    match msg:
        case Sample():
            return MsgType.SAMPLE, _SAMPLE.pack(
                _uint("Sample", "t_us", msg.t_us, 32),
                _uint("Sample", "cart_adc", msg.cart_adc, 16),
                _uint("Sample", "swing_adc", msg.swing_adc, 16),
                _millivolts("Sample", "applied_voltage", msg.applied_voltage),
                _uint("Sample", "flags", int(msg.flags), 16),
            )
        case Command():
            mv = _millivolts("Command", "voltage", msg.voltage)
            return MsgType.COMMAND, _COMMAND.pack(mv, 1 if msg.enable else 0)
        case Hello():
            return MsgType.HELLO, _HELLO.pack(
                _uint("Hello", "protocol_version", msg.protocol_version, 8),
                _uint("Hello", "sample_period_us", msg.sample_period_us, 32),
            )
        case Heartbeat():
            return MsgType.HEARTBEAT, b""
    raise TypeError(
        f"cannot encode {type(msg).__name__}; expected Hello, Heartbeat, Command or Sample"
    )


def encode(msg: Message, seq: int) -> bytes:
    """One complete frame, delimiter included, ready for the port.

    Raises ValueError for a value the wire cannot carry (non-finite or out-of-range
    voltage, integer outside its field) and for seq outside 0..65535 (see next_seq).
    """
    msg_type, payload = _payload(msg)
    body = _HEADER.pack(PROTOCOL_VERSION, msg_type, _uint("frame", "seq", seq, 16))
    body += payload
    return cobs_encode(body + crc16(body).to_bytes(CRC_LEN, "little")) + DELIMITER


def _parse(msg_type: int, payload: bytes) -> Message | None:
    """The message in payload, or None if type or length is wrong."""
    if msg_type == MsgType.SAMPLE and len(payload) == _SAMPLE.size:
        t_us, cart, swing, mv, flags = _SAMPLE.unpack(payload)
        return Sample(t_us, cart, swing, mv / 1000.0, StatusFlags(flags))
    if msg_type == MsgType.COMMAND and len(payload) == _COMMAND.size:
        mv, enable = _COMMAND.unpack(payload)
        if enable > 1:
            return None
        return Command(mv / 1000.0, enable == 1)
    if msg_type == MsgType.HEARTBEAT and not payload:
        return Heartbeat()
    if msg_type == MsgType.HELLO and len(payload) == _HELLO.size:
        version, period = _HELLO.unpack(payload)
        return Hello(version, period)
    return None


class FrameDecoder:
    """Streaming decoder: feed it whatever the port returned, get the valid frames.

    Never raises on any input. Resynchronises at every delimiter, so after any corruption
    the first frame that starts after an intact delimiter is decoded again.
    """

    __slots__ = (
        "_pending",
        "_discarding",
        "_ok",
        "_crc",
        "_framing",
        "_version",
        "_discarded",
        "_oversize",
    )

    def __init__(self) -> None:
        self._pending = bytearray()  # bytes of the unterminated run so far
        self._discarding = False  # the unterminated run is oversized: drop until delimiter
        self._ok = self._crc = self._framing = self._version = 0
        self._discarded = self._oversize = 0

    @property
    def counters(self) -> DecoderCounters:
        """A snapshot of the counters."""
        return DecoderCounters(
            frames_ok=self._ok,
            crc_errors=self._crc,
            framing_errors=self._framing,
            version_errors=self._version,
            bytes_discarded=self._discarded,
            oversize=self._oversize,
        )

    def feed(self, data: bytes | bytearray | memoryview) -> list[Decoded]:
        """Valid frames completed by data, in arrival order."""
        out: list[Decoded] = []
        *complete, tail = bytes(data).split(DELIMITER)
        for part in complete:
            self._append(part)
            if self._pending:
                self._finish(bytes(self._pending), out)
                self._pending.clear()
            self._discarding = False
        self._append(tail)
        return out

    def _append(self, part: bytes) -> None:
        if self._discarding:
            self._discarded += len(part)
        elif len(self._pending) + len(part) > _MAX_ENCODED_LEN:
            self._oversize += 1
            self._discarded += len(self._pending) + len(part)
            self._pending.clear()
            self._discarding = True
        else:
            self._pending += part

    def _finish(self, run: bytes, out: list[Decoded]) -> None:
        raw = _cobs_decode(run)
        if raw is None or len(raw) < HEADER_LEN + CRC_LEN:
            self._framing += 1
        elif crc16(raw[:-CRC_LEN]) != int.from_bytes(raw[-CRC_LEN:], "little"):
            self._crc += 1
        else:
            version, msg_type, seq = _HEADER.unpack_from(raw)
            msg = _parse(msg_type, raw[HEADER_LEN:-CRC_LEN])
            if version != PROTOCOL_VERSION:
                self._version += 1
                self._framing += 1
            elif msg is None:
                self._framing += 1
            else:
                self._ok += 1
                out.append(Decoded(seq, msg))
                return
        self._discarded += len(run)


class SequenceTracker:
    """Counts frames lost between consecutive sequence numbers of one direction.

    A step forward by up to half the u16 range counts the skipped numbers as lost; a
    repeat or a step backwards counts as out of order and restarts tracking there. Call
    reset() when the peer says HELLO, since it restarts its numbering.
    """

    __slots__ = ("_last", "_received", "_lost", "_out_of_order")

    def __init__(self) -> None:
        self._last: int | None = None
        self._received = self._lost = self._out_of_order = 0

    @property
    def received(self) -> int:
        return self._received

    @property
    def lost(self) -> int:
        return self._lost

    @property
    def out_of_order(self) -> int:
        return self._out_of_order

    def update(self, seq: int) -> int:
        """Record seq; returns how many frames were lost just before it."""
        self._received += 1
        last, self._last = self._last, seq
        if last is None:
            return 0
        step = (seq - last) % SEQ_MODULUS
        if step == 0 or step > SEQ_MODULUS // 2:
            self._out_of_order += 1
            return 0
        self._lost += step - 1
        return step - 1

    def reset(self) -> None:
        """Forget the last sequence number (counts are kept)."""
        self._last = None
