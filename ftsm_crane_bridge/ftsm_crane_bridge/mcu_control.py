"""The MCU-control messages' bookkeeping, both ends, without I/O (docs/protocol.md sec. 11).

A configuration travels as CONFIG_COUNT binary64 numbers (firmware.CONFIG_FIELDS: the fields of
`ftsm_law_config_t`, then the calibration) in CONFIG_CHUNKS chunks of three, staged by the MCU and
applied at once by CONFIG_APPLY, which names a version and the CRC-32 of the staged bytes. The
MCU's ACK echoes both, so "confirmed" means bit-equal, not only "received".
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Final

from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_bridge.protocol import CONFIG_CHUNKS, CONFIG_VALUES_PER_CHUNK, ConfigChunk, crc32

__all__ = ["CONFIG_COUNT", "config_bytes", "config_crc", "config_chunks", "ConfigStaging"]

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

