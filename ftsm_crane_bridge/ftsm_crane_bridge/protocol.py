"""Host <-> MCU serial protocol, version 2: messages, frames, a streaming decoder, sequence windows.

Pure bytes in, messages out: no serial port, no ROS. The wire format is specified in
docs/protocol.md and mirrored byte for byte by firmware/ftsm_proto.c.

Frame on the wire::

    0x00 | COBS(version u8 | type u8 | seq u16 | payload | crc32 u32) | 0x00

All integers are little-endian. The CRC is CRC-32/ISO-HDLC (zlib's crc32: poly 0x04C11DB7
reflected, init and final xor 0xFFFFFFFF) over header and payload. The leading 0x00 ends any
garbage the receiver holds, so garbage without a trailing delimiter costs no good frame.
Voltages travel as int16 millivolts.

Message types (docs/protocol.md sec. 3): 0x01-0x0F link messages of this module, 0x10-0x3F
host -> MCU application messages, 0x40-0x6F MCU -> host application messages, 0x70-0xFF
reserved. A new message is one dataclass, one `MessageSpec` in `_SPECS` and one case in the
C codec; receivers count a well-formed frame of a type they do not know in `unknown_types`.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import astuple, dataclass
from enum import IntEnum, IntFlag
from types import MappingProxyType
from typing import Any, Final, TypeAlias

from ftsm_crane_bridge.errors import BridgeError

__all__ = [
    "PROTOCOL_VERSION",
    "DELIMITER",
    "HEADER_LEN",
    "CRC_LEN",
    "MIN_ENCODED_LEN",
    "MAX_PAYLOAD_LEN",
    "MAX_FRAME_LEN",
    "FRAME_LEN",
    "SEQ_MODULUS",
    "SEQ_WINDOW",
    "MIN_VOLTAGE",
    "MAX_VOLTAGE",
    "DEFAULT_BAUD",
    "DEFAULT_SAMPLE_PERIOD_US",
    "DEFAULT_VOLTAGE_LIMIT",
    "MsgType",
    "StatusFlags",
    "Hello",
    "Heartbeat",
    "Command",
    "Sample",
    "Status",
    "Message",
    "MessageSpec",
    "Decoded",
    "DecoderCounters",
    "FrameDecoder",
    "SeqVerdict",
    "SequenceWindow",
    "encode",
    "next_seq",
    "crc32",
    "cobs_encode",
    "cobs_decode",
]

PROTOCOL_VERSION: Final = 2
DELIMITER: Final = b"\x00"  # starts and ends every frame; COBS guarantees it appears nowhere else
HEADER_LEN: Final = 4  # version u8, type u8, seq u16
CRC_LEN: Final = 4
SEQ_MODULUS: Final = 1 << 16  # sequence numbers are u16 and wrap
SEQ_WINDOW: Final = 64  # [frames] how far back a late frame is told apart from a replay
MIN_VOLTAGE: Final = -32.768  # [V] int16 millivolts on the wire
MAX_VOLTAGE: Final = 32.767  # [V]
DEFAULT_VOLTAGE_LIMIT: Final = 10.0  # [V] the MCU's own clamp when the host asks for nothing else
DEFAULT_BAUD: Final = 921_600  # 8N1: 10 bits per byte, 92 160 bytes/s
DEFAULT_SAMPLE_PERIOD_US: Final = 1000  # [µs] 1 kHz


class MsgType(IntEnum):
    """Message type byte of the header (ranges: module docstring)."""

    HELLO = 0x01  # both ways: handshake, session id, the MCU's voltage limit
    HEARTBEAT = 0x02  # host -> MCU: link alive while no COMMAND flows
    COMMAND = 0x03  # host -> MCU: motor voltage set point
    SAMPLE = 0x04  # MCU -> host: one sampling period's measurements
    STATUS = 0x05  # MCU -> host: the MCU's receive and command counters, every status period


class StatusFlags(IntFlag):
    """MCU status bits carried by every SAMPLE (u16; unknown bits are kept)."""

    NONE = 0
    ENABLED = 1 << 0  # output stage applies the commanded voltage
    WATCHDOG_TRIPPED = 1 << 1  # no COMMAND for the timeout: 0 V, latched until enable=1
    LIMIT_SWITCH = 1 << 2  # a cart end-of-travel switch is pressed
    FAULT = 1 << 3  # motor driver reports a fault
    RX_ERROR = 1 << 4  # MCU dropped a host frame (CRC/framing) since the last SAMPLE
    UNSYNCED = 1 << 5  # no host HELLO answered since boot: the host must handshake
    CMD_REJECTED = 1 << 6  # MCU dropped a COMMAND that was not newer since the last SAMPLE
    CLAMPED = 1 << 7  # the applied voltage was cut to the MCU's voltage limit


@dataclass(frozen=True, slots=True)
class Hello:
    """Handshake, sent both ways.

    Host: the period it expects, its session id (new at every port open) and the voltage
    limit the MCU must enforce. MCU: the period it runs, its boot id (new at every boot)
    and the limit in force (the smaller of the host's and its own hardware limit).
    """

    protocol_version: int = PROTOCOL_VERSION  # u8, the sender's protocol version
    sample_period_us: int = DEFAULT_SAMPLE_PERIOD_US  # u32 [µs]
    session_id: int = 0  # u32, host: per port open; MCU: per boot
    voltage_limit: float = DEFAULT_VOLTAGE_LIMIT  # [V] u16 mV, 0..32.767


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


@dataclass(frozen=True, slots=True)
class Status:
    """MCU -> host every status period: what the MCU dropped and why (u32 counters since boot)."""

    rx_frames_ok: int = 0
    rx_crc_errors: int = 0
    rx_framing_errors: int = 0  # oversize runs included
    cmd_duplicates: int = 0  # COMMANDs whose sequence number was already seen
    cmd_reordered: int = 0  # COMMANDs older than the newest, within SEQ_WINDOW, not seen before
    cmd_replayed: int = 0  # COMMANDs further back than SEQ_WINDOW (or from another session)
    cmd_clamped: int = 0  # COMMANDs cut to the voltage limit
    watchdog_trips: int = 0


Message: TypeAlias = Hello | Heartbeat | Command | Sample | Status


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """How one message type travels: its struct, and its fields to and from wire integers."""

    cls: type[Any]
    layout: struct.Struct
    to_wire: Callable[[Any], tuple[int, ...]]
    from_wire: Callable[[tuple[int, ...]], Any | None]  # None: a value the type forbids


def _uint(owner: str, name: str, value: int, bits: int) -> int:
    top = (1 << bits) - 1
    if not 0 <= value <= top:
        raise BridgeError(f"{owner}.{name}={value!r} is outside the u{bits} range 0..{top}")
    return value


def _millivolts(owner: str, name: str, volts: float, lo: int = -0x8000) -> int:
    if not math.isfinite(volts):
        raise BridgeError(
            f"{owner}.{name}={volts!r} V is not finite; sanitise it before encoding "
            "(send 0.0 V with enable=False to stop the motor)"
        )
    mv = round(volts * 1000.0)
    if not lo <= mv <= 0x7FFF:
        raise BridgeError(
            f"{owner}.{name}={volts!r} V is outside [{lo / 1000}, {MAX_VOLTAGE}] V, "
            "the millivolt range of the wire format; clamp it to the amplifier limit first"
        )
    return mv


def _command_from_wire(w: tuple[int, ...]) -> Command | None:
    mv, enable = w
    return None if enable > 1 else Command(mv / 1000.0, enable == 1)


def _hello_from_wire(w: tuple[int, ...]) -> Hello | None:
    version, period, session, limit_mv = w
    return None if limit_mv > 0x7FFF else Hello(version, period, session, limit_mv / 1000.0)


_SPECS: Final[Mapping[MsgType, MessageSpec]] = MappingProxyType({
    MsgType.HELLO: MessageSpec(
        Hello, struct.Struct("<BIIH"),
        lambda m: (_uint("Hello", "protocol_version", m.protocol_version, 8),
                   _uint("Hello", "sample_period_us", m.sample_period_us, 32),
                   _uint("Hello", "session_id", m.session_id, 32),
                   _millivolts("Hello", "voltage_limit", m.voltage_limit, lo=0)),
        _hello_from_wire),
    MsgType.HEARTBEAT: MessageSpec(Heartbeat, struct.Struct("<"), lambda m: (), lambda w: Heartbeat()),
    MsgType.COMMAND: MessageSpec(
        Command, struct.Struct("<hB"),
        lambda m: (_millivolts("Command", "voltage", m.voltage), 1 if m.enable else 0),
        _command_from_wire),
    MsgType.SAMPLE: MessageSpec(
        Sample, struct.Struct("<IHHhH"),
        lambda m: (_uint("Sample", "t_us", m.t_us, 32), _uint("Sample", "cart_adc", m.cart_adc, 16),
                   _uint("Sample", "swing_adc", m.swing_adc, 16),
                   _millivolts("Sample", "applied_voltage", m.applied_voltage),
                   _uint("Sample", "flags", int(m.flags), 16)),
        lambda w: Sample(w[0], w[1], w[2], w[3] / 1000.0, StatusFlags(w[4]))),
    MsgType.STATUS: MessageSpec(
        Status, struct.Struct("<8I"),
        lambda m: tuple(_uint("Status", "counter", v, 32) for v in astuple(m)),
        lambda w: Status(*w)),
})
_BY_CLASS: Final = {spec.cls: (t, spec) for t, spec in _SPECS.items()}
_HEADER = struct.Struct("<BBH")

MAX_PAYLOAD_LEN: Final = max(s.layout.size for s in _SPECS.values())
# COBS adds exactly one byte to any input of at most 254 bytes; two delimiters add two more.
FRAME_LEN: Final[Mapping[MsgType, int]] = MappingProxyType(
    {t: HEADER_LEN + s.layout.size + CRC_LEN + 3 for t, s in _SPECS.items()}
)
MAX_FRAME_LEN: Final = max(FRAME_LEN.values())  # on the wire, both delimiters included
_MAX_ENCODED_LEN: Final = MAX_FRAME_LEN - 2  # longest run of non-delimiter bytes of a frame
MIN_ENCODED_LEN: Final = HEADER_LEN + CRC_LEN + 1  # shortest run that can be a frame (HEARTBEAT)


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
    bytes_discarded. An oversized run is counted by the end of the feed() that made it too
    long, before its delimiter arrives; a shorter unterminated run is pending.
    """

    frames_ok: int = 0
    crc_errors: int = 0  # CRC mismatch
    framing_errors: int = 0  # too short, bad COBS, bad version, unknown type, bad length or value
    version_errors: int = 0  # of framing_errors: good CRC but another PROTOCOL_VERSION
    unknown_types: int = 0  # of framing_errors: good CRC, this version, a type this receiver lacks
    bytes_discarded: int = 0  # bytes of dropped runs, delimiters not included
    oversize: int = 0  # runs longer than MAX_FRAME_LEN - 2 bytes without a delimiter


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC of data (zlib's; check value of b"123456789" is 0xCBF43926)."""
    return binascii.crc32(data)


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


def encode(msg: Message, seq: int) -> bytes:
    """One complete frame, both delimiters included, ready for the port.

    Raises ValueError for a value the wire cannot carry (non-finite or out-of-range
    voltage, integer outside its field) and for seq outside 0..65535 (see next_seq).
    """
    found = _BY_CLASS.get(type(msg))
    if found is None:
        raise TypeError(f"cannot encode {type(msg).__name__}; expected one of "
                        f"{', '.join(s.cls.__name__ for s in _SPECS.values())}")
    msg_type, spec = found
    body = _HEADER.pack(PROTOCOL_VERSION, msg_type, _uint("frame", "seq", seq, 16))
    body += spec.layout.pack(*spec.to_wire(msg))
    return DELIMITER + cobs_encode(body + crc32(body).to_bytes(CRC_LEN, "little")) + DELIMITER


class FrameDecoder:
    """Streaming decoder: feed it whatever the port returned, get the valid frames.

    Never raises on any input. Resynchronises at every delimiter. The work per byte does not
    depend on the bytes: one comparison per byte, and a decode only for a run whose length
    can be a frame (at most one per MIN_ENCODED_LEN + 1 bytes), so a flood of 0x00 or of
    short runs costs no more per byte than good frames do.
    """

    __slots__ = ("_pending", "_discarding", "_ok", "_crc", "_framing", "_version", "_unknown",
                 "_discarded", "_oversize")

    def __init__(self) -> None:
        self._pending = b""  # bytes of the unterminated run so far
        self._discarding = False  # the unterminated run is oversized: drop until delimiter
        self._ok = self._crc = self._framing = self._version = self._unknown = 0
        self._discarded = self._oversize = 0

    @property
    def counters(self) -> DecoderCounters:
        """A snapshot of the counters."""
        return DecoderCounters(
            frames_ok=self._ok, crc_errors=self._crc, framing_errors=self._framing,
            version_errors=self._version, unknown_types=self._unknown,
            bytes_discarded=self._discarded, oversize=self._oversize,
        )

    def feed(self, data: bytes | bytearray | memoryview) -> list[Decoded]:
        """Valid frames completed by data, in arrival order."""
        out: list[Decoded] = []
        data = bytes(data)
        start = 0  # where the current run begins in data
        short = short_bytes = 0  # runs too short to be a frame, counted here without a call
        for i, b in enumerate(data):
            if b:
                continue
            n = i - start
            if self._pending or self._discarding or n >= MIN_ENCODED_LEN:
                self._end_run(data[start:i], out)
            elif n:
                short += 1
                short_bytes += n
            start = i + 1
        self._framing += short
        self._discarded += short_bytes
        tail = data[start:]
        if tail:
            if self._discarding:
                self._discarded += len(tail)
            else:
                self._pending += tail
                if len(self._pending) > _MAX_ENCODED_LEN:
                    self._oversize += 1
                    self._discarded += len(self._pending)
                    self._pending = b""
                    self._discarding = True
        return out

    def _end_run(self, part: bytes, out: list[Decoded]) -> None:
        if self._discarding:
            self._discarded += len(part)
            self._discarding = False
            return
        run = self._pending + part if self._pending else part
        self._pending = b""
        if len(run) > _MAX_ENCODED_LEN:
            self._oversize += 1
            self._discarded += len(run)
            return
        if len(run) < MIN_ENCODED_LEN:
            self._framing += 1
            self._discarded += len(run)
            return
        decoded = self._check(run)
        if decoded is None:
            self._discarded += len(run)
        else:
            self._ok += 1
            out.append(decoded)

    def _check(self, run: bytes) -> Decoded | None:
        raw = _cobs_decode(run)
        if raw is None or len(raw) < HEADER_LEN + CRC_LEN:
            self._framing += 1
            return None
        if crc32(raw[:-CRC_LEN]) != int.from_bytes(raw[-CRC_LEN:], "little"):
            self._crc += 1
            return None
        version, msg_type, seq = _HEADER.unpack_from(raw)
        self._framing += 1  # taken back below if every check passes
        if version != PROTOCOL_VERSION:
            self._version += 1
            return None
        spec = _SPECS.get(msg_type)  # an int that may be no MsgType: None
        if spec is None:
            self._unknown += 1
            return None
        payload = raw[HEADER_LEN:-CRC_LEN]
        if len(payload) != spec.layout.size:
            return None
        msg = spec.from_wire(spec.layout.unpack(payload))
        if msg is None:
            return None
        self._framing -= 1
        return Decoded(seq, msg)


class SeqVerdict(IntEnum):
    """What a SequenceWindow says of one sequence number (values match ftsm_seq_verdict_t)."""

    NEW = 0  # newer than every number seen: take it
    DUPLICATE = 1  # seen before (the newest, or within the window)
    REORDERED = 2  # older than the newest by less than SEQ_WINDOW and not seen: arrived late
    REPLAYED = 3  # further back than SEQ_WINDOW (or half the u16 range): stale


class SequenceWindow:
    """Anti-replay window over u16 sequence numbers (the scheme of RFC 4303 sec. 3.4.3).

    A number 1 .. 32767 ahead of the newest is NEW (the skipped numbers are lost); one
    behind it by less than SEQ_WINDOW is DUPLICATE if seen (a bitmap remembers) or
    REORDERED; anything else is REPLAYED. Only NEW numbers should be acted on. reset()
    when the peer starts a new session (its HELLO with a new session id).
    """

    __slots__ = ("_last", "_seen", "_lost", "_counts")

    def __init__(self) -> None:
        self._last: int | None = None
        self._seen = 0  # bit k: the number `last - k` was seen
        self._lost = 0
        self._counts = [0, 0, 0, 0]

    @property
    def last(self) -> int | None:
        """The newest sequence number taken."""
        return self._last

    @property
    def lost(self) -> int:
        """Numbers skipped by NEW steps (a later REORDERED arrival does not give one back)."""
        return self._lost

    def count(self, verdict: SeqVerdict) -> int:
        return self._counts[verdict]

    def check(self, seq: int) -> tuple[SeqVerdict, int]:
        """Judge and record seq; returns the verdict and the numbers lost just before it."""
        last = self._last
        lost = 0
        if last is None:
            verdict = SeqVerdict.NEW
            self._last, self._seen = seq, 1
        else:
            step = (seq - last) % SEQ_MODULUS
            if 0 < step < SEQ_MODULUS // 2:
                verdict = SeqVerdict.NEW
                lost = step - 1
                self._lost += lost
                self._seen = ((self._seen << step) | 1) & ((1 << SEQ_WINDOW) - 1) if step < SEQ_WINDOW else 1
                self._last = seq
            else:
                back = (SEQ_MODULUS - step) % SEQ_MODULUS
                if back >= SEQ_WINDOW:
                    verdict = SeqVerdict.REPLAYED
                elif self._seen >> back & 1:
                    verdict = SeqVerdict.DUPLICATE
                else:
                    verdict = SeqVerdict.REORDERED
                    self._seen |= 1 << back
        self._counts[verdict] += 1
        return verdict, lost

    def reset(self) -> None:
        """Forget the numbers seen (counts are kept)."""
        self._last = None
        self._seen = 0
