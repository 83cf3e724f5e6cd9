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
    "ControlMode",
    "RefKind",
    "AckStatus",
    "CONFIG_VALUES_PER_CHUNK",
    "CONFIG_CHUNKS",
    "ConfigChunk",
    "ConfigApply",
    "SetTarget",
    "SetControl",
    "Ack",
    "McuState",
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
    # MCU control (docs/protocol.md sec. 11): host -> MCU 0x10-0x3F, MCU -> host 0x40-0x6F
    CONFIG_CHUNK = 0x10  # host -> MCU: three numbers of the staged law configuration
    CONFIG_APPLY = 0x11  # host -> MCU: apply the staged configuration (version, CRC)
    SET_TARGET = 0x12  # host -> MCU: start a move
    SET_CONTROL = 0x13  # host -> MCU: who closes the loop, law enabled or not
    ACK = 0x40  # MCU -> host: answer to every 0x10-0x3F message
    MCU_STATE = 0x41  # MCU -> host: what the MCU law computed this tick (beside its SAMPLE)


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


CONFIG_VALUES_PER_CHUNK: Final = 3
CONFIG_CHUNKS: Final = 13  # 39 binary64 numbers: ftsm_law_config_t's 35 fields, then 4 of calibration
_FLT_MAX: Final = 3.4028234663852886e38


class ControlMode(IntEnum):
    """Who closes the loop (SET_CONTROL.mode)."""

    HOST = 0  # COMMANDs drive the motor through the watchdog
    MCU = 1  # the MCU's law drives the motor; host frames only keep it alive


class RefKind(IntEnum):
    """SET_TARGET.kind (ftsm_ref_kind_t)."""

    STEP = 0
    TRAPEZOID = 1


class AckStatus(IntEnum):
    """ACK.status: 0 ok, 1-11 ftsm_cfg_status_t of ftsm_law.h, 0x80.. refusals of the MCU loop."""

    OK = 0
    CFG_LAW = 1
    CFG_NONFINITE = 2
    CFG_GAIN = 3
    CFG_EXPONENT = 4
    CFG_K1_K2 = 5
    CFG_MODEL = 6
    CFG_LIMITS = 7
    CFG_CONDITION_14 = 8
    CFG_TRACK = 9
    CFG_ESTIMATOR = 10
    CFG_TRAPEZOID = 11
    CRC_MISMATCH = 0x80  # the staged chunks do not have the CRC APPLY names (a chunk lost or stale)
    TARGET_REFUSED = 0x81  # not finite, outside the track limits, or no configuration yet
    LIMIT_ABOVE_HANDSHAKE = 0x82  # u_max above the voltage limit in force
    PERIOD_MISMATCH = 0x83  # ts differs from the MCU's sampling period
    BAD_FIELD = 0x84  # an integer field (law, switching, q, p, estimate_velocity) is not one, or a
    # calibration number is not finite or a gain is 0 (ftsm_law_config_from_values)


@dataclass(frozen=True, slots=True)
class ConfigChunk:
    """Host -> MCU: numbers index*3 .. index*3+2 of the staged configuration (mcu_control.py)."""

    index: int  # u8, 0..CONFIG_CHUNKS-1
    values: tuple[float, float, float]  # IEEE-754 binary64 each; NaN travels and is refused at APPLY


@dataclass(frozen=True, slots=True)
class ConfigApply:
    """Host -> MCU: configure the law with the staged numbers if their CRC-32 is `crc`."""

    version: int  # u16, chosen by the host, echoed in ACK and every MCU_STATE
    crc: int  # u32, CRC-32 of the 312 staged bytes (mcu_control.config_crc)


@dataclass(frozen=True, slots=True)
class SetTarget:
    """Host -> MCU: move to target from the next position (ftsm_law_set_target)."""

    kind: RefKind
    target: float  # [m] binary64
    move_id: int  # u16, host's count of moves


@dataclass(frozen=True, slots=True)
class SetControl:
    """Host -> MCU: control mode and law enable."""

    mode: ControlMode
    enable: bool


@dataclass(frozen=True, slots=True)
class Ack:
    """MCU -> host: answer to a host message of 0x10-0x3F."""

    acked_type: int  # u8, the MsgType answered
    acked_seq: int  # u16, its sequence number
    status: AckStatus
    config_version: int  # u16 in force after it
    config_crc: int  # u32 of the configuration in force (0: none yet)


@dataclass(frozen=True, slots=True)
class McuState:
    """MCU -> host, every tick in mcu mode, after that tick's SAMPLE (same t_us).

    Positions and the applied voltage are in the SAMPLE; this carries what only the law knows.
    Floats are binary32 (for observing, not for computing); finite values beyond its range are
    clamped to +-FLT_MAX, NaN travels (x_ref is NaN before the first move).
    """

    t_us: int  # u32 [µs], the t_us of the SAMPLE of the same tick
    x_dot: float  # [m/s] velocity the law used
    theta_dot: float  # [rad/s]
    x_ref: float  # [m]
    s1: float
    s2: float
    S: float
    guard: int  # u16, FTSM_GUARD_* bits
    config_version: int  # u16, the configuration that computed this tick


Message: TypeAlias = (Hello | Heartbeat | Command | Sample | Status | ConfigChunk | ConfigApply | SetTarget
                      | SetControl | Ack | McuState)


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


def _f32(value: float) -> float:
    """value as binary32 can carry it: finite values beyond its range clamped, NaN and inf kept."""
    if math.isfinite(value) and abs(value) > _FLT_MAX:
        return math.copysign(_FLT_MAX, value)
    return value


def _mcu_state_to_wire(m: McuState) -> tuple[Any, ...]:
    return (_uint("McuState", "t_us", m.t_us, 32), *(_f32(v) for v in (m.x_dot, m.theta_dot, m.x_ref, m.s1, m.s2, m.S)),
            _uint("McuState", "guard", m.guard, 16), _uint("McuState", "config_version", m.config_version, 16))


def _chunk_to_wire(m: ConfigChunk) -> tuple[Any, ...]:
    if not 0 <= m.index < CONFIG_CHUNKS or len(m.values) != CONFIG_VALUES_PER_CHUNK:
        raise BridgeError(f"ConfigChunk(index={m.index!r}, {len(m.values)} values): the index must be "
                          f"0..{CONFIG_CHUNKS - 1} and there must be {CONFIG_VALUES_PER_CHUNK} values")
    return (m.index, *m.values)


def _chunk_from_wire(w: tuple[Any, ...]) -> ConfigChunk | None:
    return None if w[0] >= CONFIG_CHUNKS else ConfigChunk(w[0], (w[1], w[2], w[3]))


def _ack_from_wire(w: tuple[Any, ...]) -> Ack | None:
    acked_type, acked_seq, status, version, crc = w
    try:
        return Ack(acked_type, acked_seq, AckStatus(status), version, crc)
    except ValueError:
        return None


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
    MsgType.CONFIG_CHUNK: MessageSpec(
        ConfigChunk, struct.Struct("<B3d"),
        _chunk_to_wire, _chunk_from_wire),
    MsgType.CONFIG_APPLY: MessageSpec(
        ConfigApply, struct.Struct("<HI"),
        lambda m: (_uint("ConfigApply", "version", m.version, 16), _uint("ConfigApply", "crc", m.crc, 32)),
        lambda w: ConfigApply(*w)),
    MsgType.SET_TARGET: MessageSpec(
        SetTarget, struct.Struct("<BdH"),
        lambda m: (int(RefKind(m.kind)), m.target, _uint("SetTarget", "move_id", m.move_id, 16)),
        lambda w: SetTarget(RefKind(w[0]), w[1], w[2]) if w[0] <= 1 else None),
    MsgType.SET_CONTROL: MessageSpec(
        SetControl, struct.Struct("<BB"),
        lambda m: (int(ControlMode(m.mode)), 1 if m.enable else 0),
        lambda w: SetControl(ControlMode(w[0]), w[1] == 1) if w[0] <= 1 and w[1] <= 1 else None),
    MsgType.ACK: MessageSpec(
        Ack, struct.Struct("<BHBHI"),
        lambda m: (_uint("Ack", "acked_type", m.acked_type, 8), _uint("Ack", "acked_seq", m.acked_seq, 16),
                   int(AckStatus(m.status)), _uint("Ack", "config_version", m.config_version, 16),
                   _uint("Ack", "config_crc", m.config_crc, 32)),
        _ack_from_wire),
    MsgType.MCU_STATE: MessageSpec(McuState, struct.Struct("<I6fHH"), _mcu_state_to_wire, lambda w: McuState(*w)),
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
