"""The compiled MCU (firmware/ftsm_mcu.c, `--law firmware`) against the Python MCU (`--law python`).

Both run side by side on the same plant and the same host bytes; at every tick they must send the same
bytes, drive the same voltage, log the same row and count the same. The traffic is a seeded random mix
of every host message (valid, stale, duplicated, replayed, corrupted, garbage, restarts) and the
supervisor's own session doing the paper's step.
"""

from __future__ import annotations

import itertools
import math
import random
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import pytest

from ftsm_crane_bridge.core import firmware
from ftsm_crane_bridge.core.bridge_core import BridgeSettings
from ftsm_crane_bridge.core.firmware import (
    FirmwareError,
    FirmwareLawSettings,
    FirmwareMcu,
    FirmwareMcuSettings,
    config_values,
)
from ftsm_crane_bridge.core.mcu_control import ConfigState, McuSupervisor, config_chunks, config_crc
from ftsm_crane_bridge.core.protocol import (
    Ack,
    AckStatus,
    Command,
    ConfigApply,
    ConfigChunk,
    ControlMode,
    FrameDecoder,
    Heartbeat,
    Hello,
    Message,
    RefKind,
    Sample,
    SetControl,
    SetTarget,
    StatusFlags,
    encode,
)
from ftsm_crane_bridge.core.session import LinkConfig, LinkState, SerialSession
from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.core.plant import PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes.virtual_mcu import LawSource, McuCounters, McuOptions, VirtualMcu

pytestmark = pytest.mark.timeout(300)

MS = 1_000_000  # [ns]
FIRMWARE = Path(__file__).resolve().parents[1] / "ftsm_crane_bridge" / "firmware"
BRIDGE = BridgeSettings()
SETTINGS = FirmwareLawSettings(velocity=VelocitySource.ESTIMATED)  # the MCU has no tachometers


def same(a: object, b: object) -> bool:
    """Equal, NaN equal to NaN (x_ref before a move), field by field for tuples."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def make_mcu(law: LawSource, **options: object) -> VirtualMcu:
    return VirtualMcu(CraneParams(), PlantOptions(dac_bits=12), SensorOptions(noise_counts=1.0),
                      McuOptions(law=law, **options))  # type: ignore[arg-type]


class Sink(Protocol):
    """What the random host talks to."""

    def receive(self, data: bytes) -> None: ...
    def restart(self) -> None: ...
    def tick(self) -> bytes: ...
    @property
    def counters(self) -> McuCounters: ...


class Twin:
    """Two MCUs, Python and C, on twin plants: every tick must come out the same."""

    def __init__(self, **options: object) -> None:
        self.py = make_mcu(LawSource.PYTHON, **options)
        self.fw = make_mcu(LawSource.FIRMWARE, **options)
        self.ticks = 0

    @property
    def counters(self) -> McuCounters:
        return self.fw.counters

    def receive(self, data: bytes) -> None:
        self.py.receive(data)
        self.fw.receive(data)

    def restart(self) -> None:
        self.py.restart()
        self.fw.restart()

    def tick(self) -> bytes:
        a, b = self.py.tick(), self.fw.tick()
        k = self.ticks
        assert a == b, (k, list(FrameDecoder().feed(a)), list(FrameDecoder().feed(b)))
        ra, rb = self.py.last, self.fw.last
        assert ra is not None and rb is not None
        assert same(tuple(asdict(ra).values()), tuple(asdict(rb).values())), (k, ra, rb)
        sa, sb = self.py.last_state, self.fw.last_state
        assert (sa is None) == (sb is None), k
        if sa is not None and sb is not None:
            assert same(tuple(asdict(sa).values()), tuple(asdict(sb).values())), (k, sa, sb)
        assert self.py.mode is self.fw.mode and self.py.watchdog_mode is self.fw.watchdog_mode, k
        assert self.py.voltage_limit == self.fw.voltage_limit, k
        assert asdict(self.py.counters) == asdict(self.fw.counters), k
        assert self.py.decoder.counters == self.fw.decoder.counters, k
        assert self.py.status() == self.fw.status(), k
        self.ticks += 1
        return b


def config(rng: random.Random) -> list[float]:
    """A configuration the law takes, now and then with one number it refuses or cannot unpack."""
    s = replace(SETTINGS, swing_limit=rng.choice((0.8, 1.0)), track_max=rng.choice((2.1, 1.9)))
    v = list(config_values(s, BRIDGE.cart, BRIDGE.swing))
    if rng.random() < 0.3:
        v[rng.randrange(len(v))] = rng.choice((math.nan, 0.5, -1.0, 12.0, 2e-3, 1e300))
    return v


def random_traffic(seed: int, ticks: int, sink: Callable[..., Sink] = Twin) -> set[AckStatus]:
    """Every host message in random order and timing, with the link's faults, into the MCU(s)."""
    rng = random.Random(seed)
    twin = sink(host_timeout_us=rng.choice((20_000, 250_000)), watchdog_timeout_us=rng.choice((5_000, 50_000)),
                status_period=rng.choice((7, 100)))
    seq = 0
    sent: list[bytes] = []  # for duplicates and replays
    staged: list[float] = config(rng)
    version = 0
    statuses: set[AckStatus] = set()
    for _ in range(ticks):
        data = b""
        staged_now = False
        for _ in range(rng.choice((0, 0, 1, 1, 2, 5))):
            r = rng.random()
            msg: Message
            if r < 0.04:
                msg = Hello(session_id=rng.choice((1, 2, 3)), voltage_limit=rng.choice((10.0, 5.0, 1.234, 0.0)))
            elif r < 0.35:
                msg = Command(round(rng.uniform(-14.0, 14.0), 3), rng.random() < 0.8)
            elif r < 0.45:
                msg = Heartbeat()
            elif r < 0.62:
                if rng.random() < 0.1:
                    staged = config(rng)
                msg = rng.choice(config_chunks(staged))
            elif r < 0.7:
                if not staged_now and rng.random() < 0.5:  # the whole configuration first, as the supervisor
                    staged_now = True  # stages it; once per period at most (<= 32 ACKs, FTSM_MCU_ACK_QUEUE)
                    for chunk in config_chunks(staged):
                        data += encode(chunk, seq)
                        seq = (seq + 1) & 0xFFFF
                version += 1
                crc = config_crc(staged) if rng.random() < 0.8 else rng.getrandbits(32)
                msg = ConfigApply(version & 0xFFFF, crc)
            elif r < 0.8:
                msg = SetTarget(rng.choice(list(RefKind)), rng.choice((0.5, 1.5, 3.0, -0.5, math.nan)),
                                rng.getrandbits(16))
            else:
                msg = SetControl(rng.choice(list(ControlMode)), rng.random() < 0.8)
            q = rng.random()
            if q < 0.05 and sent:
                frame = rng.choice(sent[-100:])  # duplicate, late or replayed: as it was sent
            else:
                if q < 0.08:
                    seq = (seq + rng.randrange(2, 200)) & 0xFFFF  # frames lost on the way
                frame = encode(msg, seq)
                seq = (seq + 1) & 0xFFFF
                sent.append(frame)
            if rng.random() < 0.03:
                b = bytearray(frame)
                b[rng.randrange(len(b))] ^= rng.randrange(1, 256)
                frame = bytes(b)
            data += frame
        if rng.random() < 0.01:
            data += bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 60)))  # line noise
        twin.receive(data)
        if rng.random() < 0.002:
            twin.restart()
        for d in FrameDecoder().feed(twin.tick()):
            if isinstance(d.msg, Ack):
                statuses.add(d.msg.status)
    c = twin.counters
    assert c.commands > 100 and c.law_ticks > 100 and c.acks > 50 and c.cmd_duplicates + c.cmd_replayed > 0, c
    return statuses


@pytest.mark.parametrize("seed", range(6))
def test_random_traffic_gives_the_same_bytes_every_tick(seed: int) -> None:
    statuses = random_traffic(seed, 4000)
    c = statuses  # the mix reaches every answer and both control paths
    assert {AckStatus.OK, AckStatus.CRC_MISMATCH, AckStatus.TARGET_REFUSED, AckStatus.LIMIT_ABOVE_HANDSHAKE} <= c
    assert AckStatus.BAD_FIELD in c and any(1 <= s <= 11 for s in c), "and refusals by the law's own checks"


class Recorder:
    """The Python MCU alone, its bytes in and out written as a trace for test/test_ftsm_mcu.c."""

    def __init__(self, **options: object) -> None:
        self.mcu = make_mcu(LawSource.PYTHON, **options)
        self.lines: list[str] = []
        self.rx = b""
        self._boot()

    def _boot(self) -> None:
        s = self.mcu._fw_settings()  # the C settings of this Python MCU (boot id included)
        self.lines.append(f"BOOT {s.period_us} {s.watchdog_timeout_us} {s.host_timeout_us} {s.status_period} "
                          f"{s.boot_id} {s.hw_limit_mv} {s.dac_bits} {s.dac_full_scale!r}")

    @property
    def counters(self) -> McuCounters:
        return self.mcu.counters

    def receive(self, data: bytes) -> None:
        self.mcu.receive(data)
        self.rx += data

    def restart(self) -> None:
        self.mcu.restart()
        self.rx = b""  # a restart loses what the RX ring held
        self._boot()

    def tick(self) -> bytes:
        out = self.mcu.tick()
        r = self.mcu.last
        assert r is not None
        self.lines.append(f"TICK {r.t_us} {r.cart_adc} {r.swing_adc} {self.rx.hex() or '-'} {out.hex() or '-'}")
        self.rx = b""
        return out


@pytest.fixture(scope="module")
def mcu_test(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """test/test_ftsm_mcu.c built as the firmware tests build theirs (-Wconversion on top)."""
    try:
        cc = firmware.find_compiler()
    except FirmwareError as exc:
        pytest.skip(str(exc))
    exe = tmp_path_factory.mktemp("mcutest") / "test_ftsm_mcu"
    cmd = [*cc, *firmware.CFLAGS, "-Wconversion", "-I", str(FIRMWARE),
           *(str(FIRMWARE / name) for name in firmware.FIRMWARE_SOURCES), str(FIRMWARE / "test" / "test_ftsm_mcu.c"),
           "-o", str(exe), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stderr}"
    assert result.stderr == "", f"compiler warnings:\n{result.stderr}"
    return exe


def record(tmp_path: Path, seed: int) -> Path:
    sinks: list[Recorder] = []

    def make(**options: object) -> Recorder:
        sinks.append(Recorder(**options))
        return sinks[-1]

    random_traffic(seed, 3000, make)
    path = tmp_path / f"trace_{seed}.txt"
    path.write_text("\n".join(sinks[0].lines) + "\n")
    return path


@pytest.mark.parametrize("seed", [10, 11])
def test_the_c_program_replays_a_python_trace_byte_for_byte(mcu_test: Path, tmp_path: Path, seed: int) -> None:
    path = record(tmp_path, seed)
    result = subprocess.run([str(mcu_test), str(path)], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "checks=3000 failures=0"


def test_the_c_program_sees_one_changed_byte(mcu_test: Path, tmp_path: Path) -> None:
    path = record(tmp_path, 10)
    lines = path.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("TICK") and len(line.split()[5]) > 200)
    head, tx = lines[k].rsplit(" ", 1)
    lines[k] = f"{head} {tx[:-8]}{int(tx[-8:-6], 16) ^ 1:02x}{tx[-6:]}"  # a bit of the last frame's CRC
    path.write_text("\n".join(lines) + "\n")
    result = subprocess.run([str(mcu_test), str(path)], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 1 and result.stdout.strip() == "checks=3000 failures=1", result.stdout
    assert f"trace line {k + 1}: C sent" in result.stderr


def test_the_papers_step_under_the_supervisor_is_the_same_on_both_mcus() -> None:
    """The bridge's session and supervisor drive the twin: configuration, enable, the 1.5 m step, 10 s."""
    twin = Twin()
    sup = McuSupervisor(list(config_values(SETTINGS, BRIDGE.cart, BRIDGE.swing)))
    s = SerialSession(LinkConfig(port="fake"), session_ids=itertools.count(0x5E55).__next__, mcu=sup)
    now = 0
    pending = s.opened(0)
    moved = False
    x = []
    for _ in range(10_050):
        twin.receive(pending)
        pending = b""
        out = twin.tick()
        now += MS
        _, reply = s.receive(out, now)
        pending += reply + s.poll(now)
        s.take_mcu_states()
        if not moved and sup.state is ConfigState.CONFIRMED and s.state is LinkState.CONNECTED:
            why, data = s.mcu_send(sup.enable(True) + sup.target(RefKind.STEP, 1.5), now)
            assert why is None
            pending += data
            moved = True
        assert twin.fw.last is not None
        x.append(twin.fw.last.x)
    assert moved and abs(x[-1] - 1.5) < 0.01, x[-1]
    assert twin.fw.counters.host_silent_trips == 0 and twin.fw.counters.law_ticks > 9_900


def test_the_dac_is_the_plants_quantiser() -> None:
    fw = FirmwareMcu(FirmwareMcuSettings(dac_bits=12, dac_full_scale=10.0))
    lsb = 20.0 / 4096
    rng = np.random.default_rng(3)
    volts = [*rng.uniform(-12.0, 12.0, 2000), *(k * lsb / 2 for k in range(-4100, 4100, 1)), -10.0, 10.0, 9.9976]
    for v in volts:
        applied, code = fw.dac(float(v))
        assert applied == kernel.dac_quantise(float(v), 10.0, 12.0), v
        assert code == round(applied / lsb) + 2048 and 0 <= code <= 4095


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"period_us": 0}, "period_us must be"),
        ({"watchdog_timeout_us": 2**31}, "watchdog_timeout_us must be"),
        ({"host_timeout_us": 0}, "host_timeout_us must be"),
        ({"status_period": 0}, "status_period must be"),
        ({"hw_limit_mv": 12_000}, "hw_limit_mv is above FTSM_HW_VOLTAGE_LIMIT_MV"),
        ({"dac_bits": 25}, "dac_bits must be"),
        ({"dac_full_scale": math.inf}, "dac_full_scale must be"),
    ],
)
def test_settings_the_firmware_refuses_say_which(change: dict[str, object], message: str) -> None:
    with pytest.raises(BridgeError, match=f"firmware MCU refused its settings: {message}"):
        FirmwareMcu(replace(FirmwareMcuSettings(), **change))  # type: ignore[arg-type]


def test_acks_beyond_the_queue_are_counted_and_the_rest_arrive() -> None:
    """32 ACKs wait at most; more control messages in one period lose theirs (the host resends)."""
    mcu = VirtualMcu(CraneParams(), PlantOptions(), SensorOptions(), McuOptions(law=LawSource.FIRMWARE))
    v = list(config_values(SETTINGS, BRIDGE.cart, BRIDGE.swing))
    chunks = config_chunks(v)
    mcu.receive(b"".join(encode(chunks[i % len(chunks)], i) for i in range(40)))
    acks = [d.msg for d in FrameDecoder().feed(mcu.tick()) if isinstance(d.msg, Ack)]
    assert len(acks) == 32 and [a.acked_seq for a in acks] == list(range(32))
    assert all(a.status is AckStatus.OK for a in acks)
    assert mcu.counters.acks == 40 and mcu.counters.acks_dropped == 8


def test_a_small_transmit_buffer_keeps_the_rest_for_the_next_tick() -> None:
    """On a UART budget (one SAMPLE and two ACKs per period) the queue drains over the next periods."""
    fw = FirmwareMcu(FirmwareMcuSettings())
    fw.receive(0, b"".join(encode(ConfigChunk(i, (0.0, 0.0, 0.0)), i) for i in range(5)))
    got: list[Message] = []
    dec = FrameDecoder()
    for k in range(4):
        got += [d.msg for d in dec.feed(fw.tick(k * 1000, 2000, 2048, tx_cap=23 + 2 * 21))]
    acks = [m.acked_seq for m in got if isinstance(m, Ack)]
    assert acks == [0, 1, 2, 3, 4] and sum(isinstance(m, Sample) for m in got) == 4
    assert any(isinstance(m, Hello) for m in got), "the boot HELLO went out once there was room"


# --- what the object file needs: the firmware's rules, checked on the symbols ----------------

ALLOWED_EXTERNALS = {"fabs", "memcpy", "memset"}  # ftsm_mcu.c itself; ftsm_law.c adds pow, sin, cos
OWN = {"ftsm_decoder_init", "ftsm_decoder_push", "ftsm_seq_init", "ftsm_seq_reset", "ftsm_seq_check", "ftsm_wd_init",
       "ftsm_wd_set_limit", "ftsm_wd_command", "ftsm_wd_update", "ftsm_encode", "ftsm_crc32", "ftsm_law_init",
       "ftsm_law_configure", "ftsm_law_update", "ftsm_law_config_from_values", "ftsm_law_enable",
       "ftsm_law_set_target", "ftsm_law_step_adc", "ftsm_volts_to_mv"}


def undefined_symbols(cc: list[str], flags: list[str], tmp_path: Path) -> set[str]:
    name = Path(cc[0]).name
    nm = shutil.which(name[: -len("gcc")] + "nm" if name.endswith("-gcc") else "nm")  # arm-none-eabi-nm
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    obj = tmp_path / "ftsm_mcu.o"
    subprocess.run([*cc, *flags, "-I", str(FIRMWARE), "-c", str(FIRMWARE / "ftsm_mcu.c"), "-o", str(obj)],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([nm, "-u", str(obj)], check=True, capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()} - OWN


def test_the_mcu_uses_no_malloc_and_from_libm_only_fabs(tmp_path: Path) -> None:
    try:
        cc = firmware.find_compiler()
    except FirmwareError as exc:
        pytest.skip(str(exc))
    # -O0 -fno-builtin: every call the source makes stays a call
    flags = [*firmware.CFLAGS, "-Wconversion", "-O0", "-fno-builtin", "-fno-stack-protector"]
    needed = undefined_symbols(cc, flags, tmp_path)
    assert needed <= ALLOWED_EXTERNALS, needed - ALLOWED_EXTERNALS
    assert "fabs" in needed  # the check sees the calls it is meant to see


def test_the_mcu_builds_for_a_cortex_m4f_without_other_externals(tmp_path: Path) -> None:
    cc = shutil.which("arm-none-eabi-gcc")
    if cc is None:
        pytest.skip("arm-none-eabi-gcc not installed (Debian: gcc-arm-none-eabi)")
    flags = [*firmware.CFLAGS, "-Wconversion", "-Os", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
             "-mfloat-abi=hard"]
    needed = undefined_symbols([cc], flags, tmp_path)
    assert {s for s in needed if not s.startswith("__aeabi_")} <= ALLOWED_EXTERNALS  # __aeabi_*: libgcc doubles


@pytest.mark.parametrize("bit", [StatusFlags.LIMIT_SWITCH, StatusFlags.FAULT])
def test_a_hardware_interlock_forces_0_v_and_is_reported(bit: StatusFlags) -> None:
    fw = FirmwareMcu(FirmwareMcuSettings())
    fw.receive(0, encode(Hello(session_id=9, voltage_limit=10.0), 0) + encode(Command(3.0, True), 1))
    dec = FrameDecoder()
    free = [d.msg for d in dec.feed(fw.tick(0, 2000, 2048))]
    held = [d.msg for d in dec.feed(fw.tick(1000, 2000, 2048, int(bit)))]
    s0, s1 = (next(m for m in ms if isinstance(m, Sample)) for ms in (free, held))
    assert s0.applied_voltage == pytest.approx(3.0, abs=5e-3) and not s0.flags & bit
    assert s1.applied_voltage == 0.0 and s1.flags & bit and fw.output().dac_code == 2048
