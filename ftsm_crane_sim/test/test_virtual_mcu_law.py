"""The virtual MCU closing the loop with the compiled firmware law, tick by tick (no pty, no clock)."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from ftsm_crane_bridge.core.firmware import CONFIG_FIELDS, FirmwareLaw, FirmwareLawSettings, config_values
from ftsm_crane_bridge.core.mcu_control import config_chunks, config_crc
from ftsm_crane_bridge.core.protocol import (
    Ack,
    AckStatus,
    Command,
    ConfigApply,
    ControlMode,
    FrameDecoder,
    Heartbeat,
    Hello,
    McuState,
    Message,
    MsgType,
    RefKind,
    Sample,
    SetControl,
    SetTarget,
    Status,
    StatusFlags,
    encode,
    next_seq,
)
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig
from ftsm_crane_control.core.metrics import compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.paper import PAPER
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes.virtual_mcu import _TS_INDEX, _U_MAX_INDEX, LawSource, McuOptions, VirtualMcu

pytestmark = pytest.mark.timeout(120)

SENSORS = SensorOptions()
SETTINGS = FirmwareLawSettings(velocity=VelocitySource.ESTIMATED)  # the MCU has no tachometers


def f32(v: float) -> float:
    """v as MCU_STATE carries it (binary32, finite values beyond range clamped)."""
    if math.isfinite(v) and abs(v) > 3.4028234663852886e38:
        v = math.copysign(3.4028234663852886e38, v)
    return float(struct.unpack("<f", struct.pack("<f", v))[0])


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


class Host:
    """The host's side of docs/protocol.md sec. 11, by hand: frames out, decoded frames in."""

    def __init__(self, mcu: VirtualMcu) -> None:
        self.mcu = mcu
        self.seq = 0
        self.dec = FrameDecoder()
        self.samples: list[Sample] = []
        self.states: list[McuState] = []
        self.acks: list[Ack] = []
        self.version = 0

    def send(self, *msgs: Message) -> list[int]:
        seqs = []
        for m in msgs:
            self.mcu.receive(encode(m, self.seq))
            seqs.append(self.seq)
            self.seq = next_seq(self.seq)
        return seqs

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            for d in self.dec.feed(self.mcu.tick()):
                if isinstance(d.msg, Sample):
                    self.samples.append(d.msg)
                elif isinstance(d.msg, McuState):
                    self.states.append(d.msg)
                elif isinstance(d.msg, Ack):
                    self.acks.append(d.msg)

    def configure(self, settings: FirmwareLawSettings = SETTINGS, *, values: list[float] | None = None) -> Ack:
        v = list(config_values(settings, SENSORS.cart, SENSORS.swing)) if values is None else values
        self.version += 1
        self.send(*config_chunks(v))
        (seq,) = self.send(ConfigApply(self.version, config_crc(v)))
        self.tick()
        return next(a for a in self.acks if a.acked_seq == seq)


@pytest.fixture(params=[LawSource.FIRMWARE, LawSource.PYTHON], ids=lambda s: s.value)
def law(request: pytest.FixtureRequest) -> LawSource:
    """Every scenario on the compiled MCU (ftsm_mcu.c) and on the Python one it is checked against."""
    return request.param  # type: ignore[no-any-return]


def start(law: LawSource, **options: object) -> Host:
    mcu = VirtualMcu(CraneParams(), PlantOptions(dac_bits=12), SENSORS,
                     McuOptions(law=law, **options))  # type: ignore[arg-type]
    host = Host(mcu)
    host.send(Hello(session_id=5, voltage_limit=10.0))
    host.tick()
    return host


def test_layout_indices_used_by_the_mcu() -> None:
    assert CONFIG_FIELDS[_TS_INDEX] == "ts" and CONFIG_FIELDS[_U_MAX_INDEX] == "u_max"


def test_configuration_is_acked_with_version_and_crc_and_every_tick_names_it(law: LawSource) -> None:
    host = start(law)
    ack = host.configure()
    v = config_values(SETTINGS, SENSORS.cart, SENSORS.swing)
    assert ack == Ack(MsgType.CONFIG_APPLY, ack.acked_seq, AckStatus.OK, 1, config_crc(v))
    assert len([a for a in host.acks if a.acked_type == MsgType.CONFIG_CHUNK]) == 13
    host.send(SetControl(ControlMode.MCU, True))
    host.tick(3)
    assert host.mcu.mode is ControlMode.MCU
    assert len(host.states) == 3 and [s.t_us for s in host.states] == [s.t_us for s in host.samples[-3:]]
    assert all(s.config_version == 1 for s in host.states)
    assert host.samples[-1].flags & StatusFlags.ENABLED


def test_staged_chunks_without_apply_change_nothing_and_a_lost_chunk_is_refused(law: LawSource) -> None:
    host = start(law)
    host.configure()
    new = list(config_values(replace(SETTINGS, swing_limit=0.8), SENSORS.cart, SENSORS.swing))
    chunks = config_chunks(new)
    host.send(*chunks)  # staged only
    host.tick()
    host.send(*(c for c in chunks if c.index != 9))  # swing_limit's chunk lost... but staged above: send stale
    old = config_values(SETTINGS, SENSORS.cart, SENSORS.swing)
    host.send(*(c for c in config_chunks(old) if c.index == 9))
    (seq,) = host.send(ConfigApply(2, config_crc(new)))
    host.tick()
    ack = next(a for a in host.acks if a.acked_seq == seq)
    assert ack.status is AckStatus.CRC_MISMATCH and (ack.config_version, ack.config_crc) == (1, config_crc(old))


@pytest.mark.parametrize(
    ("field", "value", "status"),
    [
        ("u_max", 12.0, AckStatus.LIMIT_ABOVE_HANDSHAKE),  # the HELLO's limit is 10 V
        ("ts", 2e-3, AckStatus.PERIOD_MISMATCH),
        ("eta", math.nan, AckStatus.CFG_NONFINITE),
        ("q2", 2.0, AckStatus.CFG_EXPONENT),
        ("p1", 0.5, AckStatus.BAD_FIELD),
    ],
)
def test_a_refused_configuration_is_named_in_the_ack(field: str, value: float, status: AckStatus,
                                                     law: LawSource) -> None:
    host = start(law)
    host.configure()
    v = list(config_values(SETTINGS, SENSORS.cart, SENSORS.swing))
    v[CONFIG_FIELDS.index(field)] = value
    ack = host.configure(values=v)
    assert ack.status is status and ack.config_version == 1


def test_a_target_before_any_configuration_or_off_the_track_is_refused(law: LawSource) -> None:
    host = start(law)
    (a,) = host.send(SetTarget(RefKind.STEP, 1.0, 1))
    host.tick()
    host.configure()
    (b,) = host.send(SetTarget(RefKind.STEP, 5.0, 2))  # track_max 2.1 m
    host.tick()
    status = {k.acked_seq: k.status for k in host.acks}
    assert status[a] is AckStatus.TARGET_REFUSED and status[b] is AckStatus.TARGET_REFUSED


def test_a_duplicate_is_answered_again_but_not_acted_on(law: LawSource) -> None:
    host = start(law)
    host.configure()
    frame = encode(SetTarget(RefKind.STEP, 1.0, 1), host.seq)
    host.seq = next_seq(host.seq)
    host.mcu.receive(frame)
    host.tick()
    host.mcu.receive(frame)
    host.tick()
    acks = [k for k in host.acks if k.acked_type == MsgType.SET_TARGET]
    assert len(acks) == 2 and acks[0] == acks[1]
    assert host.mcu.counters.acks == 13 + 1 + 1  # chunks, apply, one target: the duplicate not counted


def test_a_silent_host_gets_0_v_latched_until_it_enables_again(law: LawSource) -> None:
    host = start(law, host_timeout_us=50_000)
    host.configure()
    host.send(SetControl(ControlMode.MCU, True), SetTarget(RefKind.STEP, 1.5, 1))
    host.tick(49)
    assert host.samples[-1].applied_voltage != 0.0 and not host.samples[-1].flags & StatusFlags.WATCHDOG_TRIPPED
    host.tick(2)  # 50 ms after the last host frame
    assert host.samples[-1].applied_voltage == 0.0 and host.samples[-1].flags & StatusFlags.WATCHDOG_TRIPPED
    host.send(Heartbeat())
    host.tick(5)
    assert host.samples[-1].applied_voltage == 0.0, "latched: a heartbeat does not re-enable"
    host.send(SetControl(ControlMode.MCU, True))
    host.tick(2)
    assert host.samples[-1].applied_voltage != 0.0 and host.mcu.counters.host_silent_trips == 1


def test_mcu_runs_the_compiled_law_on_its_counts_and_does_the_papers_step(law: LawSource) -> None:
    """10 s: the 1.5 m step with the MCU closing the loop; a twin FirmwareLaw fed the same counts agrees."""
    host = start(law)
    host.configure()
    host.send(SetControl(ControlMode.MCU, True), SetTarget(RefKind.STEP, 1.5, 1))
    twin = FirmwareLaw(SETTINGS)
    twin.enable(True)
    twin.set_target(ReferenceKind.STEP, 1.5)
    rows = []
    for k in range(10_000):
        if k % 20 == 0:
            host.send(Heartbeat())  # 50 Hz keeps the MCU's 50 ms host-liveness watchdog fed (sec. 11)
        n = len(host.samples)
        host.tick()
        s, st = host.samples[n], host.states[-1]
        o = twin.step_adc((host.mcu.k - 1) * 1e-3, s.cart_adc, s.swing_adc, SENSORS.cart, SENSORS.swing)
        assert same(f32(o.s1), st.s1) and same(f32(o.S), st.S) and o.guard == st.guard, k
        # the mode switch passes through 0 V for one tick; then the law's voltage (DAC, mV on the wire)
        assert abs(s.applied_voltage - (0.0 if k == 0 else host.mcu.dac(o.u))) < 1e-3, k
        r = host.mcu.last
        assert r is not None
        rows.append((r.t, r.x, r.theta, r.x_dot, r.applied_v, st.x_ref))
    t, x, theta, x_dot, u, x_ref = (np.array(c) for c in zip(*rows, strict=True))
    m = compute_metrics(t, x, theta, x_dot, u, np.nan_to_num(x_ref, nan=0.0), target=1.5, start=0.0)
    for name in ("settling_time", "peak_speed", "peak_swing", "peak_voltage"):
        assert PAPER[f"step.{name}"].agrees(getattr(m, name)), (name, getattr(m, name))
    assert host.mcu.counters.law_ticks == 10_000 and host.mcu.counters.host_silent_trips == 0
    assert ControllerConfig().u_max >= max(abs(u))


def test_a_silent_host_trips_nothing_while_the_law_is_disabled(law: LawSource) -> None:
    host = start(law, host_timeout_us=50_000)
    host.configure()
    host.send(SetControl(ControlMode.MCU, False))
    host.tick(200)
    assert host.mcu.counters.host_silent_trips == 0 and not host.samples[-1].flags & StatusFlags.WATCHDOG_TRIPPED
    host.send(SetControl(ControlMode.MCU, True), SetTarget(RefKind.STEP, 1.5, 1))
    host.tick(3)
    assert host.samples[-1].applied_voltage != 0.0, "enabled at once: nothing was latched"


def test_apply_checks_in_the_documents_order_unpacking_before_period_and_limit(law: LawSource) -> None:
    """docs/protocol.md sec. 11, 2.: unpack (BAD_FIELD), then ts (PERIOD_MISMATCH), then u_max (LIMIT)."""
    host = start(law)
    v = list(config_values(SETTINGS, SENSORS.cart, SENSORS.swing))
    v[CONFIG_FIELDS.index("p1")] = 0.5
    v[CONFIG_FIELDS.index("ts")] = 2e-3
    v[CONFIG_FIELDS.index("u_max")] = 12.0
    assert host.configure(values=v).status is AckStatus.BAD_FIELD
    v[CONFIG_FIELDS.index("p1")] = 5.0
    assert host.configure(values=v).status is AckStatus.PERIOD_MISMATCH
    v[CONFIG_FIELDS.index("ts")] = 1e-3
    assert host.configure(values=v).status is AckStatus.LIMIT_ABOVE_HANDSHAKE


def test_a_switch_back_to_host_mode_passes_through_0_v_for_one_period(law: LawSource) -> None:
    host = start(law)
    host.configure()
    host.send(Command(3.0, True))
    host.tick(2)
    assert host.samples[-1].applied_voltage == pytest.approx(3.0, abs=5e-3)
    host.send(SetControl(ControlMode.MCU, True), SetTarget(RefKind.STEP, 1.0, 1))
    host.tick(3)
    host.send(SetControl(ControlMode.HOST, False), Command(3.0, True))
    host.tick(2)
    assert host.mcu.mode is ControlMode.HOST
    assert [s.applied_voltage for s in host.samples[-2:]] == [0.0, pytest.approx(3.0, abs=5e-3)]


def test_after_a_restart_nothing_is_flagged_or_counted_that_happened_before(law: LawSource) -> None:
    """STATUS counts since boot (docs/protocol.md STATUS); CLAMPED only for a clamp since boot."""
    host = start(law)
    seq = host.seq
    host.send(Command(12.0, True))  # beyond the 10 V limit: clamped
    host.mcu.receive(encode(Command(1.0, True), seq))  # a duplicate
    host.tick(2)
    assert host.samples[-2].flags & StatusFlags.CLAMPED and host.mcu.status().cmd_duplicates == 1
    host.mcu.restart()
    host.tick()
    assert not host.samples[-1].flags & StatusFlags.CLAMPED
    assert host.mcu.status() == Status(0, 0, 0, 0, 0, 0, 0, 0)
    assert host.mcu.counters.cmd_duplicates == 1 and host.mcu.counters.restarts == 1  # the run's: since power-on
