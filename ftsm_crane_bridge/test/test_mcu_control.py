"""A law configuration travels in chunks, is applied only whole and bit-equal, and unpacks in C as in Python."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from ftsm_crane_bridge.core.firmware import CONFIG_FIELDS, FirmwareLaw, FirmwareLawSettings, config_values
from ftsm_crane_bridge.core.mcu_control import CONFIG_COUNT, ConfigStaging, config_bytes, config_chunks, config_crc
from ftsm_crane_bridge.core.protocol import AckStatus, FrameDecoder, encode
from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import Gains
from ftsm_crane_control.core.reference import ReferenceKind

CART = Potentiometer(gain=1500.0, offset=200.0)
SWING = Potentiometer(gain=800.0, offset=2048.0)
SETTINGS = FirmwareLawSettings(velocity=VelocitySource.ESTIMATED)


def same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Equal field by field, NaN equal to NaN (x_ref is NaN before the move starts)."""
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def values(settings: FirmwareLawSettings = SETTINGS) -> tuple[float, ...]:
    return config_values(settings, CART, SWING)


def test_the_travelling_layout_is_the_c_struct_then_the_calibration() -> None:
    assert len(CONFIG_FIELDS) == CONFIG_COUNT == 39
    assert CONFIG_FIELDS[:2] == ("law", "switching") and CONFIG_FIELDS[-4:] == (
        "cart_gain", "cart_offset", "swing_gain", "swing_offset")
    v = values()
    assert v[CONFIG_FIELDS.index("u_max")] == SETTINGS.controller.u_max
    assert v[CONFIG_FIELDS.index("cart_offset")] == 200.0
    assert len(config_bytes(v)) == 312


def test_chunks_through_the_codec_rebuild_the_bytes_and_the_crc() -> None:
    v = list(values())
    v[CONFIG_FIELDS.index("eta")] = math.nan  # a NaN travels bit for bit (the MCU refuses it at APPLY)
    staging = ConfigStaging()
    dec = FrameDecoder()
    for seq, chunk in enumerate(config_chunks(v)):
        (got,) = dec.feed(encode(chunk, seq))
        staging.put(got.msg)  # type: ignore[arg-type]
    assert staging.matches(config_crc(v))
    assert config_bytes(staging.values) == config_bytes(v)


def test_a_lost_or_stale_chunk_is_caught_by_the_crc() -> None:
    old, new = values(), values(replace(SETTINGS, swing_limit=0.8))
    staging = ConfigStaging()
    for chunk in config_chunks(old):
        staging.put(chunk)
    changed = [c for c, o in zip(config_chunks(new), config_chunks(old), strict=True) if c != o]
    assert changed  # swing_limit lives in one chunk
    assert not staging.matches(config_crc(new))  # that chunk lost: old bytes staged
    for c in changed:
        staging.put(c)
    assert staging.matches(config_crc(new))


def test_numbers_applied_in_c_run_exactly_as_the_settings() -> None:
    by_numbers, by_settings = FirmwareLaw(), FirmwareLaw(SETTINGS)
    assert by_numbers.apply_values(values(), update=False) == AckStatus.OK
    for law in (by_numbers, by_settings):
        law.enable(True)
        law.set_target(ReferenceKind.STEP, 1.5)
    rng = random.Random(3)
    for k in range(200):
        cart, swing = rng.randint(150, 2600), rng.randint(1900, 2200)
        a = by_numbers.step_counts(k * 1e-3, cart, swing)
        b = by_settings.step_adc(k * 1e-3, cart, swing, CART, SWING)
        assert same(a, b), k


@pytest.mark.parametrize(
    ("field", "value", "status"),
    [
        ("eta", math.nan, AckStatus.CFG_NONFINITE),
        ("k2", Gains().k1, AckStatus.CFG_K1_K2),
        ("u_max", 0.0, AckStatus.CFG_LIMITS),
        ("track_max", -1.0, AckStatus.CFG_TRACK),
        ("q1", 3.5, None),  # not an integer: ftsm_law_config_from_values refuses
        ("law", math.inf, None),
        ("cart_gain", 0.0, None),
        ("swing_offset", math.nan, None),
    ],
)
def test_a_refused_configuration_keeps_the_running_one(field: str, value: float, status: AckStatus | None) -> None:
    law = FirmwareLaw()
    assert law.apply_values(values(), update=False) == 0
    law.enable(True)
    law.set_target(ReferenceKind.STEP, 1.5)
    before = [law.step_counts(k * 1e-3, 200, 2048) for k in range(3)]
    bad = list(values())
    bad[CONFIG_FIELDS.index(field)] = value
    assert law.apply_values(bad, update=True) == status
    twin = FirmwareLaw()
    twin.apply_values(values(), update=False)
    twin.enable(True)
    twin.set_target(ReferenceKind.STEP, 1.5)
    assert all(same(twin.step_counts(k * 1e-3, 200, 2048), b) for k, b in enumerate(before))
    for k in range(3, 6):
        assert same(law.step_counts(k * 1e-3, 200, 2048), twin.step_counts(k * 1e-3, 200, 2048))

