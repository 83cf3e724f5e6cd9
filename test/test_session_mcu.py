"""control_on: mcu on a fake clock: the session and the supervisor against the virtual MCU's firmware law.

Lockstep, no threads, no real time: every millisecond the MCU gets what the host sent and ticks, the
host session gets what the MCU sent, with an optional relay that drops chosen frames.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from ftsm_crane_bridge.core.bridge_core import BridgeSettings
from ftsm_crane_bridge.core.firmware import CONFIG_FIELDS, FirmwareLawSettings, config_values
from ftsm_crane_bridge.core.mcu_control import ConfigState, McuSupervisor
from ftsm_crane_bridge.core.protocol import (
    ConfigChunk,
    FrameDecoder,
    Message,
    RefKind,
    StatusFlags,
    encode,
)
from ftsm_crane_bridge.core.session import LinkConfig, LinkState, SerialSession
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes.virtual_mcu import LawSource, McuOptions, VirtualMcu

pytestmark = pytest.mark.timeout(120)
MS = 1_000_000  # [ns]
BRIDGE = BridgeSettings()
SETTINGS = FirmwareLawSettings(velocity=VelocitySource.ESTIMATED)


def values(settings: FirmwareLawSettings = SETTINGS) -> list[float]:
    return list(config_values(settings, BRIDGE.cart, BRIDGE.swing))


@pytest.fixture(params=[LawSource.FIRMWARE, LawSource.PYTHON], ids=lambda s: s.value)
def law(request: pytest.FixtureRequest) -> LawSource:
    """Every scenario on the compiled MCU (ftsm_mcu.c) and on the Python one it is checked against."""
    return request.param  # type: ignore[no-any-return]


class Loop:
    """Host session + virtual MCU, one millisecond per step."""

    def __init__(self, *, law: LawSource = LawSource.FIRMWARE, v: list[float] | None = None,
                 drop_host: Callable[[Message], bool] | None = None) -> None:
        self.mcu = VirtualMcu(CraneParams(), PlantOptions(dac_bits=12), SensorOptions(), McuOptions(law=law))
        self.sup = McuSupervisor(values() if v is None else v)
        self.s = SerialSession(LinkConfig(port="fake"), session_ids=itertools.count(0x5E55).__next__, mcu=self.sup)
        self.now = 0
        self.pending = self.s.opened(0)
        self.drop_host = drop_host
        self.cut = False  # the cable is out: nothing passes either way
        self.states: list[tuple[float, float, float, float, float, float]] = []  # t, x, theta, x_dot, u, x_ref
        self.host_msgs: list[Message] = []

    def _relay(self, data: bytes) -> bytes:
        if self.drop_host is None:
            return data
        out = b""
        dec = FrameDecoder()
        for d in dec.feed(data):
            if not self.drop_host(d.msg):
                out += encode(d.msg, d.seq)
        return out

    def send(self, msgs: list[Message]) -> str | None:
        why, data = self.s.mcu_send(msgs, self.now)
        self.pending += data
        return why

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            if not self.cut:
                self.mcu.receive(self._relay(self.pending))
            self.pending = b""
            out = self.mcu.tick()
            self.now += MS
            if not self.cut:
                _, reply = self.s.receive(out, self.now)
                self.pending += reply
            self.pending += self.s.poll(self.now)
            for rx, st in self.s.take_mcu_states():
                r = self.mcu.last
                assert r is not None and r.t_us == rx.sample.t_us
                self.states.append((r.t, r.x, r.theta, r.x_dot, rx.sample.applied_voltage, st.x_ref))

    def events(self) -> list[str]:
        out = [e.text for e in self.sup.events]
        self.sup.events.clear()
        return out


def test_after_the_handshake_the_mcu_runs_the_confirmed_configuration(law: LawSource) -> None:
    loop = Loop(law=law)
    loop.step(20)
    assert loop.s.state is LinkState.CONNECTED and loop.sup.state is ConfigState.CONFIRMED
    assert loop.sup.confirmed_version == 1 and loop.events() == [  # SET_CONTROL first: the MCU takes the loop
        "law disabled", f"MCU runs configuration v1 (CRC {loop.sup.confirmed_crc:#010x})"]
    assert loop.mcu.mode.name == "MCU" and loop.mcu.last_state is not None


def test_the_papers_step_with_the_host_only_observing(law: LawSource) -> None:
    loop = Loop(law=law)
    loop.step(20)
    loop.send(loop.sup.enable(True) + loop.sup.target(RefKind.STEP, 1.5))
    loop.step(10_000)
    assert loop.s.counters.commands_sent == 0, "no COMMAND: the MCU closes the loop"
    assert loop.mcu.counters.host_silent_trips == 0, "the 20 ms heartbeats keep the MCU's liveness watchdog fed"
    assert loop.s.counters.mcu_states >= 9_990
    t, x, theta, x_dot, u, x_ref = (np.array(c) for c in zip(*loop.states, strict=True))
    moving = ~np.isnan(x_ref)
    m = compute_metrics(t[moving] - t[moving][0], x[moving], theta[moving], x_dot[moving], u[moving],
                        x_ref[moving], target=1.5, start=0.0)
    for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
        assert PAPER[f"step.{name}"].agrees(getattr(m, name)), (name, getattr(m, name))


def test_a_run_time_change_is_confirmed_and_names_every_later_tick(law: LawSource) -> None:
    loop = Loop(law=law)
    loop.step(20)
    loop.events()
    new = values(replace(SETTINGS, swing_limit=0.8))
    loop.send(loop.sup.configure(new))
    loop.step(10)
    assert loop.events() == [f"MCU runs configuration v2 (CRC {loop.sup.confirmed_crc:#010x})"]
    assert loop.mcu.last_state is not None and loop.mcu.last_state.config_version == 2


def test_a_lost_chunk_is_staged_again_and_then_confirmed(law: LawSource) -> None:
    dropped: list[int] = []

    def drop_first_chunk_5(m: Message) -> bool:
        if isinstance(m, ConfigChunk) and m.index == 5 and not dropped:
            dropped.append(1)
            return True
        return False

    loop = Loop(law=law, drop_host=drop_first_chunk_5)
    loop.step(30)
    assert dropped and loop.sup.state is ConfigState.CONFIRMED and loop.sup.confirmed_version == 1


def test_a_refused_configuration_keeps_the_old_one_and_says_why(law: LawSource) -> None:
    loop = Loop(law=law)
    loop.step(20)
    loop.events()
    bad = values()
    bad[CONFIG_FIELDS.index("u_max")] = 12.0  # above the handshake's 10 V
    loop.send(loop.sup.configure(bad))
    loop.step(10)
    assert loop.sup.state is ConfigState.REFUSED and loop.sup.confirmed_version == 1
    assert loop.events() == ["MCU refused configuration v2: LIMIT_ABOVE_HANDSHAKE; it keeps v1"]


def test_an_mcu_without_the_law_never_confirms() -> None:
    loop = Loop(law=LawSource.NONE)
    loop.step(1000)
    assert loop.sup.state is ConfigState.FAILED
    assert any("no ACK from the MCU for ConfigApply after 6 tries" in e for e in loop.events())


def test_a_link_loss_during_a_move_stops_the_law_and_latches_the_host(law: LawSource) -> None:
    loop = Loop(law=law)
    loop.step(20)
    loop.send(loop.sup.enable(True) + loop.sup.target(RefKind.STEP, 1.5))
    loop.step(500)
    assert loop.mcu.last is not None and loop.mcu.last.flags & StatusFlags.ENABLED
    loop.cut = True
    loop.step(260)  # the MCU hears nothing for its host timeout (250 ms): its law is off, 0 V
    assert loop.mcu.last.applied_v == 0.0 and loop.mcu.last.flags & StatusFlags.WATCHDOG_TRIPPED
    loop.step(100)  # the host: no SAMPLE for sample_timeout (250 ms), handshake again
    assert loop.s.latched
    loop.cut = False
    loop.step(150)  # the host's HELLO repeats every 100 ms
    assert loop.s.state is LinkState.CONNECTED and loop.sup.state is ConfigState.CONFIRMED
    assert loop.mcu.last.applied_v == 0.0, "latched: the host did not enable the law again"
    why = loop.send(loop.sup.enable(True))
    assert why is not None and "rearm" in why
    loop.step(5)
    assert loop.mcu.last.applied_v == 0.0
    assert loop.s.rearm() is None
    assert loop.send(loop.sup.enable(True)) is None
    loop.step(5)
    assert loop.mcu.last.applied_v != 0.0 and not math.isnan(loop.mcu.last.applied_v)
