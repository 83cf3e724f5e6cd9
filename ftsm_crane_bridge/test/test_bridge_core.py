"""The bridge without ROS: settings validation and MCU samples turned into joint states."""

from __future__ import annotations

import math
from typing import Any

import pytest

from ftsm_crane_bridge.core.bridge_core import BridgeSettings, SampleConverter
from ftsm_crane_bridge.core.protocol import Sample, StatusFlags
from ftsm_crane_bridge.nodes.link import ReceivedSample

MS = 1_000_000  # [ns]
EPOCH = 5_000 * MS  # host monotonic time of the first sample


def rx(k: int, cart: int, swing: int = 2048, *, mcu_k: int | None = None, host_ns: int | None = None,
       rx_ns: int | None = None, new_session: bool = False, volts: float = 0.0) -> ReceivedSample:
    """Sample k of a session taken every 1 ms and read 0.2 ms later."""
    m = k if mcu_k is None else mcu_k
    host = EPOCH + k * MS if host_ns is None else host_ns
    read = host + 200_000 if rx_ns is None else rx_ns
    return ReceivedSample(Sample(1000 * m, cart, swing, volts, StatusFlags.ENABLED), k, read, m * MS, host,
                          read - host, False, 0, new_session)


def test_counts_become_metres_and_radians_by_eq_41() -> None:
    s = BridgeSettings(cart_gain=2000.0, cart_offset=100.0, swing_gain=-800.0, swing_offset=2000.0)
    js = SampleConverter(s).convert(rx(0, cart=100 + 2000 * 3 // 4, swing=2000 - 80, volts=2.5, new_session=True))
    assert js.x == pytest.approx(0.75) and js.theta == pytest.approx(0.1)
    assert js.applied_voltage == 2.5 and js.flags == StatusFlags.ENABLED
    assert (js.x_dot, js.theta_dot) == (0.0, 0.0), "one sample has no velocity yet"
    assert js.stamp_ns == EPOCH


def test_velocity_of_a_steady_motion_is_exact_also_across_a_lost_sample() -> None:
    """1 m/s is one count per millisecond at 1000 counts/m; a lost sample doubles the step and the spacing."""
    conv = SampleConverter(BridgeSettings(cart_gain=1000.0, cart_offset=0.0, velocity_cutoff_hz=50.0))
    out = [conv.convert(rx(k, cart=k, new_session=k == 0)) for k in range(200) if k != 150]
    speeds = [js.x_dot for js in out]
    assert speeds[0] == 0.0 and 0.0 < speeds[1] < speeds[5] < 1.0, "the low-pass rises to the true speed"
    assert speeds[-60:] == pytest.approx([1.0] * 60, abs=1e-9), "exact once settled, also after the gap"
    assert conv.estimator_resets == 0


def test_velocity_follows_quantised_counts_on_average() -> None:
    """0.5 m/s at 1800 counts/m is 0.9 count per ms: the estimate jitters but its mean is right."""
    conv = SampleConverter(BridgeSettings())
    v, gain, off = 0.5, 1800.0, 200.0
    out = [conv.convert(rx(k, cart=round(off + gain * v * k * 1e-3), new_session=k == 0)) for k in range(1000)]
    tail = [js.x_dot for js in out[500:]]
    assert sum(tail) / len(tail) == pytest.approx(v, rel=0.01)
    assert max(tail) - min(tail) < 0.5, "the 50 Hz low-pass smooths the one-count steps"


def test_a_long_hole_restarts_the_estimate() -> None:
    conv = SampleConverter(BridgeSettings(cart_gain=1000.0, cart_offset=0.0))
    for k in range(100):
        conv.convert(rx(k, cart=k, new_session=k == 0))
    after = conv.convert(rx(500, cart=500))  # 400 ms without samples (port gone)
    assert after.x_dot == 0.0 and conv.estimator_resets == 1


def test_an_mcu_restart_keeps_the_estimate_going_on_host_receive_times() -> None:
    conv = SampleConverter(BridgeSettings(cart_gain=1000.0, cart_offset=0.0))
    out = [conv.convert(rx(k, cart=k, new_session=k == 0)) for k in range(300)]
    # Reboot: MCU time restarts at 0 and its mapping onto the host clock is new (slightly early here).
    js = conv.convert(rx(300, cart=300, mcu_k=0, host_ns=EPOCH + 299 * MS, rx_ns=EPOCH + 300 * MS + 200_000,
                         new_session=True))
    assert js.x_dot == pytest.approx(out[-1].x_dot, abs=1e-9), "spacing from the receive times: still 1 m/s"
    assert js.stamp_ns > out[-1].stamp_ns, "stamps never go back, whatever the new mapping says"
    assert conv.stamps_adjusted == 1 and conv.estimator_resets == 0


def test_stamps_strictly_increase() -> None:
    conv = SampleConverter(BridgeSettings())
    hosts = [EPOCH, EPOCH + MS, EPOCH + MS, EPOCH + MS - 300_000, EPOCH + 3 * MS]
    stamps = [conv.convert(rx(k, cart=200, host_ns=h, new_session=k == 0)).stamp_ns for k, h in enumerate(hosts)]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert stamps[-1] == EPOCH + 3 * MS and conv.stamps_adjusted == 2


def test_reconfigure_takes_a_new_calibration_from_the_next_sample() -> None:
    conv = SampleConverter(BridgeSettings(cart_gain=1000.0, cart_offset=0.0))
    assert conv.convert(rx(0, cart=500, new_session=True)).x == pytest.approx(0.5)
    conv.reconfigure(BridgeSettings(cart_gain=2000.0, cart_offset=100.0))
    assert conv.convert(rx(1, cart=500)).x == pytest.approx(0.2)


def test_link_settings_come_from_the_bridge_settings() -> None:
    s = BridgeSettings(port="/tmp/x", baud=115200, voltage_max=5.0, command_timeout=0.01)
    link = s.link_config
    assert (link.port, link.baud, link.voltage_max, link.command_timeout) == ("/tmp/x", 115200, 5.0, 0.01)


@pytest.mark.parametrize(("change", "words"), [
    ({"cart_gain": 0.0}, "cart_gain must be a finite, non-zero"),
    ({"swing_gain": math.inf}, "swing_gain"),
    ({"cart_offset": math.nan}, "cart_offset"),
    ({"velocity_cutoff_hz": 500.0}, "Nyquist"),
    ({"velocity_cutoff_hz": 0.0}, "velocity_cutoff_hz"),
    ({"cart_joint": "swing"}, "must differ"),
    ({"swing_joint": " "}, "swing_joint"),
    ({"voltage_min": -1.0, "voltage_max": -0.5}, "0 V must be reachable"),
    ({"port": ""}, "port"),
    ({"reconnect_min": 5.0}, "reconnect_min"),
])
def test_bad_settings_are_refused_with_the_parameter_name(change: dict[str, Any], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        BridgeSettings(**change)
