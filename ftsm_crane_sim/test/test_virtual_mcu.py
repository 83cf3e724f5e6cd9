"""The virtual MCU: its firmware behaviour tick by tick (no pty), then the program on a real pty."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from ftsm_crane_bridge.core.protocol import (
    PROTOCOL_VERSION,
    Command,
    Decoded,
    FrameDecoder,
    Hello,
    Sample,
    Status,
    StatusFlags,
    encode,
)
from ftsm_crane_bridge.core.watchdog import WatchdogMode
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core.plant import Plant, PlantOptions
from ftsm_crane_sim.core.sensors import SensorOptions
from ftsm_crane_sim.nodes import virtual_mcu
from ftsm_crane_sim.nodes.virtual_mcu import LOG_COLUMNS, McuOptions, RunOptions, VirtualMcu, load_setup
from ftsm_crane_sim.tools.cmd_calibrate import calibrate, read_readings

pytestmark = pytest.mark.timeout(60)

LSB = 20.0 / 4096  # 12-bit DAC over +-10 V [V]


def make_mcu(**options: object) -> VirtualMcu:
    return VirtualMcu(CraneParams(), PlantOptions(), SensorOptions(), McuOptions(**options))  # type: ignore[arg-type]


def decode(data: bytes) -> list[Decoded]:
    return FrameDecoder().feed(data)


def samples(frames: list[Decoded]) -> list[Sample]:
    return [f.msg for f in frames if isinstance(f.msg, Sample)]


# --- firmware behaviour ----------------------------------------------------------------------


def test_boot_streams_samples_and_says_hello_once() -> None:
    mcu = make_mcu()
    first = decode(mcu.tick())
    assert [type(f.msg) for f in first] == [Sample, Hello] and [f.seq for f in first] == [0, 1]
    hello = first[1].msg
    assert isinstance(hello, Hello) and (hello.protocol_version, hello.sample_period_us) == (PROTOCOL_VERSION, 1000)
    assert hello.voltage_limit == 10.0 and hello.session_id != 0, "its boot id, and u_sat as its own limit"
    s0 = first[0].msg
    assert s0 == Sample(0, 200, 2048, 0.0, StatusFlags.UNSYNCED), "at rest: offsets, 0 V, idle, no host yet"
    nxt = decode(mcu.tick())
    assert [(f.seq, f.msg.t_us) for f in nxt if isinstance(f.msg, Sample)] == [(2, 1000)]
    mcu.receive(encode(Hello(session_id=7, voltage_limit=4.0), 0))
    answer = decode(mcu.tick())
    assert Hello(PROTOCOL_VERSION, 1000, hello.session_id, 4.0) in [f.msg for f in answer], \
        "every HELLO is answered, with the same boot id and the limit now in force"
    assert samples(answer)[0].flags == StatusFlags.NONE, "synced"


def test_commands_not_newer_are_dropped_and_counted() -> None:
    mcu = make_mcu(status_period=5)
    mcu.receive(encode(Hello(session_id=1), 0) + encode(Command(1.0, True), 5))
    mcu.tick()
    for seq, volts in ((5, 9.0), (4, 9.0), (6, 2.0), ((6 - 64) % 65536, 9.0)):
        mcu.receive(encode(Command(volts, True), seq))
        mcu.tick()
    c = mcu.counters
    assert (c.commands, c.cmd_duplicates, c.cmd_reordered, c.cmd_replayed) == (2, 1, 1, 1)
    assert mcu.last is not None and mcu.last.applied_v == mcu.dac(2.0), "only the newer commands were applied"
    status = [f.msg for f in decode(b"".join(mcu.tick() for _ in range(5))) if isinstance(f.msg, Status)]
    assert status and status[-1].cmd_duplicates == 1 and status[-1].cmd_replayed == 1
    mcu.receive(encode(Hello(session_id=2), 0) + encode(Command(3.0, True), 1))
    mcu.tick()
    assert mcu.last.applied_v == mcu.dac(3.0), "a new host session numbers from 0 again"


def test_mcu_clamps_to_the_limit_the_host_asked_for() -> None:
    mcu = make_mcu()
    mcu.receive(encode(Hello(session_id=1, voltage_limit=3.0), 0) + encode(Command(8.0, True), 1))
    s = samples(decode(mcu.tick()))[0]
    assert mcu.voltage_limit == 3.0 and abs(s.applied_voltage) <= 3.0 + LSB
    assert s.flags & StatusFlags.CLAMPED
    mcu.receive(encode(Hello(session_id=1, voltage_limit=30.0), 2) + encode(Command(-30.0, True), 3))
    mcu.tick()
    assert mcu.voltage_limit == 10.0, "the host cannot raise the limit above the hardware's"
    assert mcu.last is not None and mcu.last.applied_v >= -10.0


def test_dac_quantises_and_saturates_like_a_12_bit_converter() -> None:
    mcu = make_mcu()
    assert mcu.dac(1.0) == 205 * LSB
    assert mcu.dac(12.0) == 2047 * LSB and mcu.dac(-12.0) == -10.0
    assert mcu.dac(LSB * 0.49) == 0.0
    mcu.receive(encode(Command(1.0, True), 0))
    s = samples(decode(mcu.tick()))[0]
    assert mcu.last is not None and mcu.last.applied_v == 205 * LSB
    assert s.applied_voltage == 1.001 and s.flags == StatusFlags.ENABLED | StatusFlags.UNSYNCED, \
        "applied 1.0009765625 V, sent in mV"


def test_plant_moves_as_its_twin_fed_the_dac_output() -> None:
    mcu = make_mcu()
    twin = Plant(CraneParams(), PlantOptions(), dt=1e-3)
    for k in range(800):
        mcu.receive(encode(Command(2.0, True), k))
        mcu.tick()
        twin.step(410 * LSB)  # dac(2.0)
    assert mcu.dac(2.0) == 410 * LSB
    assert mcu.plant.state.x == twin.state.x and mcu.plant.state.theta == twin.state.theta
    assert mcu.plant.state.x > 0.1 and mcu.plant.state.theta < 0.0, "positive voltage pushes the cart forward, " \
                                                                      "the payload lags behind"


def test_watchdog_zeroes_the_output_at_its_timeout_and_flags_it() -> None:
    mcu = make_mcu(watchdog_timeout_us=50_000)
    mcu.receive(encode(Command(3.0, True), 0))
    trace = [samples(decode(mcu.tick()))[0] for _ in range(60)]
    volts = [s.applied_voltage for s in trace]
    assert volts[:50] == [round(mcu.dac(3.0), 3)] * 50, "the last command holds for 50 ms"
    assert volts[50:] == [0.0] * 10 and all(s.flags == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.UNSYNCED
                                            for s in trace[50:])
    assert mcu.counters.watchdog_trips == 1 and mcu.watchdog_mode is WatchdogMode.TRIPPED
    mcu.receive(encode(Command(0.5, False), 1))  # enable=0 does not clear the trip
    assert samples(decode(mcu.tick()))[0].flags == StatusFlags.WATCHDOG_TRIPPED | StatusFlags.UNSYNCED
    mcu.receive(encode(Command(0.5, True), 2))
    s = samples(decode(mcu.tick()))[0]
    assert s.flags == StatusFlags.ENABLED | StatusFlags.UNSYNCED and s.applied_voltage == round(mcu.dac(0.5), 3)


def test_restart_resets_clock_sequence_and_watchdog_but_not_the_crane() -> None:
    mcu = make_mcu()
    for k in range(300):
        mcu.receive(encode(Command(4.0, True), k))
        mcu.tick()
    x_before = mcu.plant.state.x
    mcu.restart()
    frames = decode(mcu.tick())
    assert [(type(f.msg), f.seq) for f in frames] == [(Sample, 0), (Hello, 1)]
    s = frames[0].msg
    assert isinstance(s, Sample) and s.t_us == 0 and s.applied_voltage == 0.0 and s.flags == StatusFlags.UNSYNCED
    assert mcu.watchdog_mode is WatchdogMode.IDLE
    assert mcu.last is not None and mcu.last.x == x_before > 0.1, "the crane did not reboot"
    assert mcu.counters.restarts == 1


def test_a_bad_host_frame_raises_rx_error_for_one_sample() -> None:
    mcu = make_mcu()
    mcu.tick()
    mcu.receive(b"\x05\x01\x02\x00")
    assert samples(decode(mcu.tick()))[0].flags & StatusFlags.RX_ERROR
    assert not samples(decode(mcu.tick()))[0].flags & StatusFlags.RX_ERROR


@pytest.mark.parametrize("kind", ["corrupt", "drop"])
def test_fault_injection_hits_the_requested_fraction_and_never_forges_a_sample(kind: str) -> None:
    clean, faulty = make_mcu(), make_mcu(**{kind: 0.01, "seed": 7})
    host = FrameDecoder()
    truth: dict[int, Sample] = {}
    got: list[Decoded] = []
    for k in range(5000):
        cmd = encode(Command(1.0 + 0.001 * (k % 100), True), k)
        clean.receive(cmd)
        faulty.receive(cmd)
        for f in decode(clean.tick()):
            if isinstance(f.msg, Sample):
                truth[f.seq] = f.msg
        got += host.feed(faulty.tick())
    c = faulty.counters
    total = c.tx_bytes + c.bytes_dropped
    hit = c.bytes_corrupted if kind == "corrupt" else c.bytes_dropped
    n, p = total, 0.01
    assert abs(hit - n * p) < 5 * math.sqrt(n * p * (1 - p)), f"{hit} of {n} bytes"
    decoded = [f for f in got if isinstance(f.msg, Sample)]
    assert all(f.msg == truth[f.seq] for f in decoded), "whatever arrives is what was sent"
    lost = 5000 - len(decoded)
    assert 0.05 * 5000 < lost < 0.4 * 5000, "about one frame in five carries a hit byte"
    errors = host.counters.crc_errors + host.counters.framing_errors
    assert errors > 0.5 * lost


def test_on_time_share_counts_ticks_with_a_fresh_command() -> None:
    mcu = make_mcu()
    mcu.tick()
    for k in range(100):
        if k % 4:
            mcu.receive(encode(Command(0.0, True), k))
        mcu.tick()
    c = mcu.counters
    assert (c.ticks_controlled, c.ticks_fresh_command) == (99, 75)  # from the first command on


# --- configuration ---------------------------------------------------------------------------


def test_setup_takes_the_simulator_parameters_and_overrides() -> None:
    params = {"crane.l": 1.0, "plant.dac_bits": 0, "sensors.cart_gain": 1800.0, "dt": 0.002,
              "control_period": 0.0, "seed": 4, "mode": "lockstep"}  # node-only keys of crane_sim are ignored
    s = load_setup(params, [("l", 0.8), ("plant.friction", True), ("sensors.noise_counts", 2.0),
                            ("initial.x", 0.3), ("crane.mp", 1.2)])
    assert s.crane.l == 0.8 and s.crane.mp == 1.2 and s.plant.friction and s.sensors.noise_counts == 2.0
    assert s.x0 == 0.3 and s.options.period_us == 2000 and s.options.seed == 4
    assert s.options.dac_bits == 12, "the AD5726 unless the plant's own dac_bits says otherwise"
    assert load_setup({"plant.dac_bits": 16}).options.dac_bits == 16
    assert load_setup({}, period_us=500, watchdog_ms=20.0, dac_bits=10).options == McuOptions(500, 20_000, 10)
    mcu = s.build()
    assert mcu.plant.state.x == 0.3 and mcu.plant.options.dac_bits == 0, "the DAC is the MCU's, not the plant's"


@pytest.mark.parametrize(("over", "kwargs", "words"), [
    ([("lenght", 1.0)], {}, "unknown parameter 'lenght'"),
    ([("crane.l", -1.0)], {}, r"crane.l = -1.0 is outside its range \[0, 100\]"),
    ([("initial.theta", 2.0)], {}, "initial.theta"),
    ([("dt", 0.0012345), ("control_period", 0.0)], {}, "whole number of microseconds"),
    ([], {"watchdog_ms": 0.0}, "--watchdog-ms"),
    ([], {"dac_bits": 30}, "dac_bits"),
    ([], {"corrupt": 1.0}, "--corrupt"),
])
def test_bad_setup_is_refused_with_the_reason(over: list[tuple[str, object]], kwargs: dict[str, object],
                                              words: str) -> None:
    with pytest.raises(ValueError, match=words):
        load_setup({}, over, **kwargs)  # type: ignore[arg-type]


# --- the program on a pty --------------------------------------------------------------------


def start(*args: str, tmp: Path) -> subprocess.Popen[str]:
    err = open(tmp / "mcu.err", "w")
    return subprocess.Popen([sys.executable, "-m", "ftsm_crane_sim.nodes.virtual_mcu", *args], stdout=subprocess.PIPE,
                            stderr=err, text=True)


def read_frames(port: serial.Serial, dec: FrameDecoder, want: int, timeout: float = 10.0) -> list[Decoded]:
    out: list[Decoded] = []
    end = time.monotonic() + timeout
    while len(out) < want and time.monotonic() < end:
        out += dec.feed(port.read(port.in_waiting or 1))
    assert len(out) >= want, f"only {len(out)} frames from the virtual MCU"
    return out


def test_program_speaks_the_protocol_on_its_pty_and_logs(tmp_path: Path) -> None:
    link = tmp_path / "mcu"
    log, stats = tmp_path / "mcu.csv", tmp_path / "stats.json"
    proc = start("--link", str(link), "--duration", "30", "--log", str(log), "--stats", str(stats), tmp=tmp_path)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
        with serial.Serial(str(link), 921600, timeout=0.05) as port:
            port.reset_input_buffer()  # what the MCU sent before anyone listened
            port.write(b"\x00" + encode(Hello(), 0) + encode(Command(2.5, True), 1))
            dec = FrameDecoder()
            frames = read_frames(port, dec, 200)
            while sum(isinstance(f.msg, Sample) for f in frames) < 200:  # 200 SAMPLEs, beside HELLO and STATUS
                frames += read_frames(port, dec, 1)
        assert any(isinstance(f.msg, Hello) and f.msg.sample_period_us == 1000 for f in frames)
        got = [(f.seq, f.msg) for f in frames if isinstance(f.msg, Sample)]
        steps = [b.t_us - a.t_us for (_, a), (_, b) in zip(got, got[1:], strict=False)]
        assert steps == [1000] * len(steps), "one SAMPLE per millisecond of MCU time"
        assert any(s.applied_voltage == 2.5 and s.flags & StatusFlags.ENABLED for _, s in got)
        assert any(s.flags & StatusFlags.WATCHDOG_TRIPPED for _, s in got[60:]), "no COMMAND since: tripped"
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    rows = list(csv.DictReader(open(log)))
    assert tuple(rows[0]) == LOG_COLUMNS and len(rows) >= len(got) >= 200, "a row per tick, a SAMPLE per tick"
    assert [float(r["t"]) for r in rows[:3]] == [0.0, 0.001, 0.002]
    st = json.loads(stats.read_text())
    assert st["ticks"] == len(rows) and st["commands"] == 1 and st["hellos"] == 1 and st["watchdog_trips"] == 1
    assert not link.exists(), "the symlink goes with the pty"


def test_program_closes_and_reopens_its_port_at_the_same_path(tmp_path: Path) -> None:
    link = tmp_path / "mcu"
    proc = start("--link", str(link), "--reopen-gap", "0.3", "--quiet", tmp=tmp_path)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()
        with serial.Serial(str(link), 921600, timeout=0.05) as port:
            before = samples(read_frames(port, FrameDecoder(), 20))[-1].t_us
            proc.send_signal(signal.SIGUSR2)
            with pytest.raises(serial.SerialException):
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    port.read(port.in_waiting or 1)
        second = proc.stdout.readline().strip()
        assert second.startswith("/dev/pts/") and os.path.realpath(link) == second and link.exists()
        with serial.Serial(str(link), 921600, timeout=0.05) as port:
            port.reset_input_buffer()
            after = samples(read_frames(port, FrameDecoder(), 20))[-1].t_us
        assert after > before + 300_000, "the MCU kept running while its port was gone"
        assert first  # the first pty's path was printed too
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0


def test_pacing_keeps_wall_clock_time_and_counts_a_stall_as_overruns(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """run() on a fake clock: one 10.7-period stall; the ticks still due follow at once, none is skipped."""
    period_ns = 1_000_000
    clock = {"now": 5_000_000_000, "sleeps": 0}

    def sleep(seconds: float) -> None:
        clock["sleeps"] += 1
        clock["now"] += round(seconds * 1e9) + (10_700_000 if clock["sleeps"] == 20 else 0)

    monkeypatch.setattr(virtual_mcu.time, "monotonic_ns", lambda: clock["now"])
    monkeypatch.setattr(virtual_mcu.time, "sleep", sleep)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)}
    start_ns = clock["now"]
    try:
        st = virtual_mcu.run(make_mcu(), RunOptions(duration=0.1, stats=tmp_path / "stats.json"))
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert st == json.loads((tmp_path / "stats.json").read_text())
    assert st["ticks"] == 100 and st["plant_time_s"] == pytest.approx(0.1)
    assert clock["now"] - start_ns == 100 * period_ns, "the last tick at its own deadline: the stall moved nothing"
    # Late by 10.7, 9.7, ..., 1.7 periods: ten overruns; then 0.7 of a period: one late tick.
    assert (st["overruns"], st["late_ticks"], st["real_time_held"]) == (10, 1, False)
    assert st["max_late_us"] == pytest.approx(10_700.0)
    err = capsys.readouterr().err
    assert "late ticks 1, overruns 10" in err and "NOT real time" in err, "the summary says so"


def test_program_runs_without_ros() -> None:
    code = "import sys, ftsm_crane_sim.nodes.virtual_mcu; print(sorted(m for m in sys.modules if 'rclpy' in m))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(("args", "words"), [
    (["--set", "bogus=1"], "unknown parameter 'bogus'"),
    (["--corrupt", "1.5"], "a fraction of the bytes"),
    (["--params", "/nonexistent.yaml"], "cannot read parameter file"),
    (["--link", "/nonexistent_dir/mcu"], "does not exist"),
])
def test_program_refuses_bad_options(args: list[str], words: str) -> None:
    r = subprocess.run([sys.executable, "-m", "ftsm_crane_sim.nodes.virtual_mcu", *args, "--ros-args", "-p", "x:=1"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and words in r.stderr, r.stderr


def test_calibration_readings_calibrate_back_to_its_potentiometers(tmp_path: Path) -> None:
    out = tmp_path / "readings.csv"
    r = subprocess.run([sys.executable, "-m", "ftsm_crane_sim.nodes.virtual_mcu", "--set", "sensors.noise_counts=1.0",
                        "--set", "sensors.cart_gain=1750.0", "--calibration-readings", str(out)],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    fits = {f.joint: f.fit for f in calibrate(read_readings(out, adc_bits=12))}
    assert fits["cart"].gain == pytest.approx(1750.0, rel=2e-3) and fits["cart"].offset == pytest.approx(200, abs=2)
    assert fits["swing"].gain == pytest.approx(869.0, rel=3e-3) and fits["swing"].offset == pytest.approx(2048, abs=2)
