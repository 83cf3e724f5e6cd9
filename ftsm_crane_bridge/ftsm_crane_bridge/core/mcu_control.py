"""The MCU-control messages' bookkeeping, both ends, without I/O (docs/protocol.md sec. 11).

A configuration travels as CONFIG_COUNT binary64 numbers (firmware.CONFIG_FIELDS: the fields of
`ftsm_law_config_t`, then the calibration) in CONFIG_CHUNKS chunks of three, staged by the MCU and
applied at once by CONFIG_APPLY, which names a version and the CRC-32 of the staged bytes. The
MCU's ACK echoes both, so "confirmed" means bit-equal, not only "received".
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from ftsm_crane_bridge.core.protocol import (
    CONFIG_CHUNKS,
    CONFIG_VALUES_PER_CHUNK,
    Ack,
    AckStatus,
    ConfigApply,
    ConfigChunk,
    ControlMode,
    Message,
    MsgType,
    RefKind,
    SetControl,
    SetTarget,
    crc32,
)
from ftsm_crane_bridge.errors import BridgeError

__all__ = ["CONFIG_COUNT", "MCU_HEARTBEAT_PERIOD", "config_bytes", "config_crc", "config_chunks", "ConfigStaging",
           "ConfigState", "McuEvent", "McuSupervisor"]

CONFIG_COUNT: Final = CONFIG_CHUNKS * CONFIG_VALUES_PER_CHUNK  # 39 (ftsm_law.h FTSM_LAW_CONFIG_VALUES)
_LAYOUT: Final = struct.Struct(f"<{CONFIG_COUNT}d")


def _check(values: Sequence[float]) -> None:
    if len(values) != CONFIG_COUNT:
        raise BridgeError(f"a configuration is {CONFIG_COUNT} numbers (firmware.CONFIG_FIELDS), got {len(values)}")


def config_bytes(values: Sequence[float]) -> bytes:
    """The canonical encoding: the numbers as little-endian binary64, in order (312 bytes)."""
    _check(values)
    return _LAYOUT.pack(*values)


def config_crc(values: Sequence[float]) -> int:
    """CRC-32 of config_bytes(values): what CONFIG_APPLY names and ACK confirms."""
    return crc32(config_bytes(values))


def config_chunks(values: Sequence[float]) -> list[ConfigChunk]:
    """The CONFIG_CHUNK messages that stage values."""
    _check(values)
    n = CONFIG_VALUES_PER_CHUNK
    return [ConfigChunk(i, (values[n * i], values[n * i + 1], values[n * i + 2])) for i in range(CONFIG_CHUNKS)]


class ConfigStaging:
    """The MCU's staging copy: chunks fill it, nothing runs from it until an APPLY whose CRC matches."""

    __slots__ = ("_raw",)

    def __init__(self) -> None:
        self._raw = bytearray(_LAYOUT.size)  # all +0.0 until chunks arrive

    def put(self, chunk: ConfigChunk) -> None:
        """Store one chunk's numbers (bit for bit: a NaN stays the NaN sent)."""
        off = chunk.index * CONFIG_VALUES_PER_CHUNK * 8
        self._raw[off : off + 24] = struct.pack("<3d", *chunk.values)

    @property
    def crc(self) -> int:
        return crc32(bytes(self._raw))

    @property
    def values(self) -> tuple[float, ...]:
        return tuple(_LAYOUT.unpack(bytes(self._raw)))

    def matches(self, crc: int) -> bool:
        """The staged bytes are the ones whose CRC the host named."""
        return self.crc == crc



# --- the host's side ---------------------------------------------------------------------------

_NS: Final = 1_000_000_000
MCU_HEARTBEAT_PERIOD: Final = 0.02  # [s] MCU mode: no COMMANDs flow; 12 chances per 250 ms host timeout


class ConfigState(enum.Enum):
    """Where the host's configuration stands with the MCU."""

    NONE = "none"  # nothing sent yet (not connected)
    PENDING = "pending"  # APPLY sent, no ACK yet
    CONFIRMED = "confirmed"  # ACK OK with this version and CRC
    REFUSED = "refused"  # ACK with a refusal: the previous configuration runs
    FAILED = "failed"  # no ACK after the retries


@dataclass(frozen=True, slots=True)
class McuEvent:
    """Something the supervisor learned, for the node to log or to answer a parameter change with."""

    kind: MsgType  # the message type answered (CONFIG_APPLY, SET_TARGET, SET_CONTROL)
    ok: bool
    text: str  # one line: what was confirmed or why it was refused
    version: int = 0


@dataclass
class _Pending:
    msg: ConfigApply | SetTarget | SetControl
    sent_ns: int
    tries: int = 1


class McuSupervisor:
    """The host's bookkeeping for `control_on: mcu`: what was asked, what the MCU confirmed, retries.

    Sans-I/O like the session: methods return the messages to send; the session numbers and encodes
    them and tells `sent` which sequence number each got, and hands every NEW ACK to `on_ack`.
    Every host message sets state, so a lost one is simply sent again (`retry_interval`, `retries`).
    """

    def __init__(self, values: Sequence[float], *, retry_interval: float = 0.1, retries: int = 5) -> None:
        _check(values)
        self._values = tuple(values)
        self._retry_ns = round(retry_interval * _NS)
        self._retries = retries
        self._version = 0
        self._pending: dict[int, _Pending] = {}  # by sequence number
        self._next_tries: dict[int, int] = {}  # id of a message being sent again -> its try number
        self._want_enabled = False
        self._move_id = 0
        self.state = ConfigState.NONE
        self.confirmed_version = 0
        self.confirmed_crc = 0
        self.events: list[McuEvent] = []  # drained by the node

    @property
    def values(self) -> tuple[float, ...]:
        return self._values

    @property
    def enabled(self) -> bool:
        return self._want_enabled

    def connected(self) -> list[Message]:
        """After every handshake: the MCU takes the loop disabled, then the whole configuration."""
        self._pending.clear()
        self.state = ConfigState.NONE
        return [SetControl(ControlMode.MCU, False), *self._apply_messages()]

    def configure(self, values: Sequence[float]) -> list[Message]:
        """A change at run time (a new version); confirmed by an ACK, refused keeps the old one running."""
        _check(values)
        self._values = tuple(values)
        return self._apply_messages()

    def _apply_messages(self) -> list[Message]:
        self._version = self._version % 0xFFFF + 1
        self.state = ConfigState.PENDING
        return [*config_chunks(self._values), ConfigApply(self._version, config_crc(self._values))]

    def enable(self, enabled: bool) -> list[Message]:
        self._want_enabled = enabled
        return [SetControl(ControlMode.MCU, enabled)]

    def target(self, kind: RefKind, target: float) -> list[Message]:
        self._move_id = (self._move_id + 1) & 0xFFFF
        return [SetTarget(kind, target, self._move_id)]

    def sent(self, msg: Message, seq: int, now: int) -> None:
        """The session sent msg as seq: its ACK is awaited (chunks are covered by the APPLY's CRC)."""
        if isinstance(msg, (ConfigApply, SetTarget, SetControl)):
            self._pending[seq] = _Pending(msg, now, self._next_tries.pop(id(msg), 1))

    def _again(self, p: _Pending) -> list[Message]:
        self._next_tries[id(p.msg)] = p.tries + 1
        return [*config_chunks(self._values), p.msg] if isinstance(p.msg, ConfigApply) else [p.msg]

    def on_ack(self, ack: Ack) -> list[Message]:
        """A NEW ACK from the MCU; returns what to send again (a whole configuration after CRC_MISMATCH)."""
        p = self._pending.pop(ack.acked_seq, None)
        if p is None:
            return []  # a chunk's ACK, or an answer to a message sent again since
        msg, ok = p.msg, ack.status is AckStatus.OK
        if isinstance(msg, ConfigApply):
            if msg.version != self._version:
                return []  # superseded by a newer configuration
            if ok and (ack.config_version, ack.config_crc) == (msg.version, msg.crc):
                self.state, self.confirmed_version, self.confirmed_crc = ConfigState.CONFIRMED, msg.version, msg.crc
                self.events.append(McuEvent(MsgType.CONFIG_APPLY, True, f"MCU runs configuration v{msg.version} "
                                            f"(CRC {msg.crc:#010x})", msg.version))
            elif ack.status is AckStatus.CRC_MISMATCH and p.tries <= self._retries:
                return self._again(p)  # a chunk was lost on the way: stage it all again
            else:
                self.state = ConfigState.REFUSED
                self.events.append(McuEvent(MsgType.CONFIG_APPLY, False, f"MCU refused configuration v{msg.version}: "
                                            f"{ack.status.name}; it keeps v{ack.config_version}", msg.version))
        elif isinstance(msg, SetTarget):
            self.events.append(McuEvent(MsgType.SET_TARGET, ok, f"move {msg.move_id} to {msg.target} m "
                                        + ("started" if ok else f"refused: {ack.status.name}")))
        else:
            self.events.append(McuEvent(MsgType.SET_CONTROL, ok, f"law {'enabled' if msg.enable else 'disabled'}"))
        return []

    def poll(self, now: int) -> list[Message]:
        """Messages whose ACK is overdue, again; after `retries` tries a failure event instead."""
        if not self._pending:  # the common case, on every poll of the session
            return []
        out: list[Message] = []
        for seq, p in list(self._pending.items()):
            if now - p.sent_ns < self._retry_ns:
                continue
            del self._pending[seq]
            if isinstance(p.msg, ConfigApply) and p.msg.version != self._version:
                continue
            if p.tries > self._retries:
                if isinstance(p.msg, ConfigApply):
                    self.state = ConfigState.FAILED
                self.events.append(McuEvent(_ACKED[type(p.msg)], False, f"no ACK from the MCU for "
                                            f"{type(p.msg).__name__} after {p.tries} tries"))
                continue
            out += self._again(p)
        return out


_ACKED: Final[dict[type, MsgType]] = {ConfigApply: MsgType.CONFIG_APPLY, SetTarget: MsgType.SET_TARGET,
                                      SetControl: MsgType.SET_CONTROL}
