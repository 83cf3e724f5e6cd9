"""The shipped PlotJuggler layout names series the crane really publishes, under PlotJuggler's naming."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from ftsm_crane_control.core.interface import (
    CART_JOINT,
    CONTROLLER_STATE,
    CONTROLLER_STATE_LAYOUT,
    JOINT_STATES,
    SWING_JOINT,
    VOLTAGE_CMD,
)
from ftsm_crane_control.tools.bag_writer import CRANE_TOPIC_TYPES

LAYOUT = Path(__file__).resolve().parents[1] / "plotjuggler" / "crane.xml"


def _series(signal: str) -> str:
    """PlotJuggler's series of a crane signal: JointState by joint name, arrays by index."""
    joints = {"x": CART_JOINT, "theta": SWING_JOINT}
    if signal in joints:
        return f"/{JOINT_STATES}/{joints[signal]}/position"
    return f"/{CONTROLLER_STATE}/data[{CONTROLLER_STATE_LAYOUT.index(signal)}]"


def _curves() -> dict[str, list[str]]:
    root = ET.parse(LAYOUT).getroot()
    return {area.get("name", ""): [c.get("name", "") for c in area.iter("curve")] for area in root.iter("DockArea")}


@pytest.mark.parametrize(("signals", "extra"), [
    (("x", "x_ref"), ()), (("theta",), ()), (("u",), (f"/{VOLTAGE_CMD}/data",)), (("S",), ()),
])
def test_each_plot_shows_its_signals(signals: tuple[str, ...], extra: tuple[str, ...]) -> None:
    area = next(name for name in _curves() if all(re.search(rf"\b{s}\b", name) for s in signals))
    assert sorted(_curves()[area]) == sorted([_series(s) for s in signals] + list(extra))


def test_every_curve_is_a_published_series_and_every_topic_is_subscribed() -> None:
    root = ET.parse(LAYOUT).getroot()
    curves = {c for names in _curves().values() for c in names}
    topics = {"/" + t for t in (JOINT_STATES, CONTROLLER_STATE, VOLTAGE_CMD)}
    assert {c.rsplit("/", 1)[0] if not c.startswith(f"/{JOINT_STATES}/") else f"/{JOINT_STATES}"
            for c in curves} == topics
    assert all(t.lstrip("/") in CRANE_TOPIC_TYPES for t in topics)
    indices = {int(m.group(1)) for c in curves if (m := re.search(r"data\[(\d+)\]$", c))}
    assert indices and max(indices) < len(CONTROLLER_STATE_LAYOUT)
    subscribed = root.find("Plugins/plugin[@ID='ROS2 Topic Subscriber']/selected_topics")
    assert subscribed is not None and set(subscribed.get("value", "").split(";")) == topics
