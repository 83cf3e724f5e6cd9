"""`virtual_mcu`: the crane's microcontroller on a pseudo-terminal, for the hardware path without hardware.

No ROS: a plain program (`virtual_mcu`, `python -m ftsm_crane_sim.nodes.virtual_mcu`, or
`ros2 run ftsm_crane_sim virtual_mcu`). It creates a pty, prints the path of its serial end
on stdout (optionally a symlink, `--link PATH`), and behaves there like the firmware of
firmware/README.md, one tick per sampling period at absolute deadlines:

1. decode the bytes the host sent since the previous tick: a HELLO with a new session id
   restarts the sequence window, sets the voltage limit (at most u_sat) and asks for a HELLO
   back (with this boot's id); a COMMAND feeds the watchdog only if its sequence number is
   newer than any before (duplicates, late and replayed ones are dropped and counted);
2. the watchdog (default 50 ms) decides the voltage, within the limit; the DAC quantises it
   (12 bit over +-u_sat by default, the AD5726);
3. the potentiometers are read (eq. 41 and the ADC, noise optional) and a SAMPLE goes out with
   the MCU clock, the applied voltage and the flags (plus a HELLO when due, and a STATUS with
   the counters every `status_period` ticks);
With `--law firmware` the MCU is the compiled firmware, the C that would be flashed
(`firmware/ftsm_mcu.c` on ftsm_proto.c and ftsm_law.c, through `firmware.FirmwareMcu`): steps 1-3
and the MCU-control messages of docs/protocol.md sec. 11 (staged configuration, targets,
SET_CONTROL, ACKs; in MCU mode step 2 is the law from this tick's counts, cut to the voltage limit,
with a host-liveness watchdog, and an MCU_STATE follows every SAMPLE); only the plant, the
potentiometers' noise and the fault injection stay Python. `--law python` is the same MCU written
in Python here around the compiled law (`firmware.FirmwareLaw`): the reference the C is tested
against byte for byte. `--law none` (default) is the Python MCU without MCU control.

4. the plant (`ftsm_crane_sim.core.plant.Plant`, the simulator's options from crane_sim.yaml or
   `--params`, `--set NAME=VALUE`) advances one period with that voltage.

Fault injection for tests: corrupt or drop a fraction of the outgoing bytes, restart the MCU
(`--restart-at`, or SIGUSR1: clock and sequence numbers from 0, watchdog idle, HELLO), close the
pty and open a new one after a gap at the same `--link` path (`--reopen-at`, or SIGUSR2).
`--log CSV` writes one row per tick with the true plant state; `--stats JSON` the counters.

Ticks keep wall-clock time as crane_sim does (ftsm_crane_sim.core.realtime): tick k is due at
start + k period and never moves; a tick that wakes late runs at once and the ticks still due follow
back to back (a crane does not wait for a process that was not scheduled). A tick more than half a
period late is counted as late, one a whole period or more late as an overrun; the stats and the
summary line say so, and a run with overruns is not real time.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import enum
import json
import math
import os
import random
import signal
import sys
import time
import tty
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from types import FrameType
from typing import IO, TYPE_CHECKING, Any, Final

from ftsm_crane_bridge.core.mcu_control import ConfigStaging
from ftsm_crane_bridge.core.protocol import (
    PROTOCOL_VERSION,
    Ack,
    AckStatus,
    Command,
    ConfigApply,
    ConfigChunk,
    ControlMode,
    DecoderCounters,
    FrameDecoder,
    Heartbeat,
    Hello,
    McuState,
    Message,
    MsgType,
    RefKind,
    Sample,
    SequenceWindow,
    SeqVerdict,
    SetControl,
    SetTarget,
    Status,
    StatusFlags,
    encode,
    next_seq,
)
from ftsm_crane_bridge.core.watchdog import (
    DEFAULT_TIMEOUT_US,
    HW_VOLTAGE_LIMIT_MV,
    Watchdog,
    WatchdogConfig,
    WatchdogMode,
)
from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_control.core.resources import config_path
from ftsm_crane_control.core.schema import nearest
from ftsm_crane_control.errors import ControlError
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.core.config import CRANE_PREFIX, PLANT_OPTION_NAMES, PLANT_PREFIX, SIM_SCHEMA
from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState
from ftsm_crane_sim.core.realtime import DeadlineSchedule, RealtimeStats, run_realtime
from ftsm_crane_sim.core.sensors import SensorNoise, SensorOptions
from ftsm_crane_sim.tools.setup_run import parse_assignment

if TYPE_CHECKING:
    from ftsm_crane_bridge.core.firmware import FirmwareLaw, FirmwareMcu, FirmwareMcuSettings

__all__ = ["LawSource", "McuOptions", "TickRecord", "VirtualMcu", "McuSetup", "load_setup", "Pty", "run", "main",
           "LOG_COLUMNS"]

PROGRAM = "virtual_mcu"
DEFAULT_DAC_BITS: Final = 12  # AD5726
_CLOCK_MODULUS: Final = 1 << 32
_CRANE_NAMES: Final = tuple(f.name for f in fields(CraneParams))
LOG_COLUMNS: Final = ("t", "t_us", "x", "theta", "x_dot", "theta_dot", "cart_adc", "swing_adc", "applied_v",
                      "flags", "wd_mode", "commands", "port_open")


class LawSource(enum.Enum):
    """What the virtual MCU can run when the host hands it the loop (SET_CONTROL mode MCU)."""

    NONE = "none"  # the Python MCU, codec and watchdog only: control messages are ignored (counted)
    PYTHON = "python"  # the Python MCU (this file) around the compiled ftsm_law.c: the reference
    FIRMWARE = "firmware"  # the whole MCU compiled: firmware/ftsm_mcu.c through ctypes (firmware.FirmwareMcu)


_REF_KINDS: Final = {RefKind.STEP: ReferenceKind.STEP, RefKind.TRAPEZOID: ReferenceKind.TRAPEZOID}
_TS_INDEX: Final = 31  # firmware.CONFIG_FIELDS.index("ts"), checked by the tests
_U_MAX_INDEX: Final = 23  # firmware.CONFIG_FIELDS.index("u_max")
_ACKED_TYPE: Final[Mapping[type[Message], MsgType]] = {
    ConfigChunk: MsgType.CONFIG_CHUNK, ConfigApply: MsgType.CONFIG_APPLY, SetTarget: MsgType.SET_TARGET,
    SetControl: MsgType.SET_CONTROL}
_ACKS_KEPT: Final = 64  # answers remembered for re-sending on a DUPLICATE (SEQ_WINDOW)


@dataclass(frozen=True)
class McuOptions:
    """The MCU's own settings (the plant's come from the simulator parameters)."""

    period_us: int = 1000  # sampling period [µs]
    watchdog_timeout_us: int = DEFAULT_TIMEOUT_US  # [µs]
    dac_bits: int = DEFAULT_DAC_BITS  # DAC resolution over [-u_sat, u_sat]
    corrupt: float = 0.0  # fraction of outgoing bytes replaced by another value
    drop: float = 0.0  # fraction of outgoing bytes dropped
    seed: int = 0  # noise and fault-injection seed
    status_period: int = 100  # [ticks] a STATUS frame every this many SAMPLEs (10 Hz at 1 kHz)
    law: LawSource = LawSource.NONE  # which MCU runs (Python or the compiled firmware) and whether it has the law
    host_timeout_us: int = 250_000  # MCU mode: no NEW host frame for this long -> law off, 0 V, latched [µs]

    def __post_init__(self) -> None:
        if isinstance(self.period_us, bool) or not isinstance(self.period_us, int) or not 1 <= self.period_us < 2**31:
            raise BridgeError(f"sampling period must be an integer number of µs in 1..2147483647, got "
                             f"{self.period_us!r}")
        WatchdogConfig(self.watchdog_timeout_us)  # raises with the watchdog's own message
        h = self.host_timeout_us
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h < 2**31:
            raise BridgeError(f"--host-timeout-ms must give 1 µs .. 2147483647 µs, got {h!r} µs")
        if isinstance(self.dac_bits, bool) or not isinstance(self.dac_bits, int) or not 1 <= self.dac_bits <= 24:
            raise BridgeError(f"dac_bits must be an integer in 1..24, got {self.dac_bits!r}")
        for name in ("corrupt", "drop"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise BridgeError(f"--{name} is a fraction of the bytes in [0, 1), got {v!r}")


@dataclass(frozen=True, slots=True)
class TickRecord:
    """What happened at one tick (the log row)."""

    t: float  # plant time since power-on [s]
    t_us: int  # MCU clock [µs]
    x: float  # true plant state at the tick
    theta: float
    x_dot: float
    theta_dot: float
    cart_adc: int
    swing_adc: int
    applied_v: float  # DAC output held until the next tick [V]
    flags: int
    wd_mode: int
    commands: int  # COMMANDs received since power-on


@dataclass
class McuCounters:
    ticks: int = 0
    commands: int = 0  # COMMANDs applied (sequence number newer than any before)
    cmd_duplicates: int = 0  # dropped: sequence number seen already
    cmd_reordered: int = 0  # dropped: older than the newest, arrived late
    cmd_replayed: int = 0  # dropped: far older than the newest
    host_sessions: int = 0  # host HELLOs with a new session id
    hellos: int = 0
    heartbeats: int = 0
    restarts: int = 0
    watchdog_trips: int = 0
    ticks_controlled: int = 0  # ticks since the first COMMAND
    ticks_fresh_command: int = 0  # ... at which a new COMMAND had arrived since the previous tick
    tx_frames: int = 0
    tx_bytes: int = 0
    bytes_corrupted: int = 0
    bytes_dropped: int = 0
    control_ignored: int = 0  # MCU-control messages received without a law (--law none)
    acks: int = 0
    law_ticks: int = 0  # ticks whose voltage the MCU law computed
    host_silent_trips: int = 0  # MCU mode: no NEW host frame for the watchdog timeout
    acks_dropped: int = 0  # ACKs lost to a full queue (the C firmware's FTSM_MCU_ACK_QUEUE)


# Counted by the C firmware since its boot (--law firmware); the others are this file's.
_FW_COUNTERS: Final = ("commands", "cmd_duplicates", "cmd_reordered", "cmd_replayed", "host_sessions", "hellos",
                       "heartbeats", "watchdog_trips", "tx_frames", "acks", "acks_dropped", "law_ticks",
                       "host_silent_trips")


class _RxView:
    """`decoder` of a firmware MCU: the C receiver's counters as a DecoderCounters."""

    def __init__(self, fw: FirmwareMcu) -> None:
        self._fw = fw

    @property
    def counters(self) -> DecoderCounters:
        return DecoderCounters(**self._fw.rx_counters())


class VirtualMcu:
    """The firmware's behaviour, clocked by the caller: `receive(bytes)`, then `tick() -> bytes`."""

    def __init__(
        self,
        crane: CraneParams,
        plant: PlantOptions,
        sensors: SensorOptions,
        options: McuOptions,
        *,
        substeps: int = 1,
        state: PlantState | None = None,
    ) -> None:
        self.options = options
        self.sensors = sensors
        self._dt = options.period_us * 1e-6
        self._u_sat = plant.u_sat
        # The DAC is the MCU's: the plant sees its output (saturation and deadband stay in the plant).
        kernel.warm_up()  # load the compiled plant now, not inside the first tick
        self.plant = Plant(crane, plant.replace(dac_bits=0), dt=self._dt, substeps=substeps, state=state)
        self._dac_bits = float(options.dac_bits)
        # The simulator's noise stream: same seed, same readings as `simulate` and crane_sim.
        self._noise = SensorNoise(options.seed, sensors.noise_counts)
        self._faults = random.Random(options.seed + 1)
        self._counters = McuCounters()
        self.k = 0  # ticks since power-on
        self._boot_k = 0  # tick of the last (re)start: the MCU clock counts from here
        self._rx = bytearray()
        self._decoder = FrameDecoder()
        self._rx_errors_seen = 0
        self._clamped_seen = 0
        self._wd = Watchdog(WatchdogConfig(options.watchdog_timeout_us, self._hw_limit_mv(plant.u_sat)))
        self._window = SequenceWindow()  # COMMANDs and HEARTBEATs of the host session
        self._host_session: int | None = None
        self._synced = False  # a host HELLO was answered since boot
        self._rejected = False  # a COMMAND was dropped as not newer since the last SAMPLE
        self._boot_rng = random.Random(options.seed + 2)
        self._boot_id = self._new_boot_id()
        self._tx_seq = 0
        self._hello_due = True  # announce ourselves after boot
        self._tripped = False
        self.first_command_k: int | None = None
        self.last: TickRecord | None = None
        self.last_state: McuState | None = None  # what the law computed at the last tick, MCU mode
        self._init_control()
        self._boot_counts = (0, 0, 0)  # cmd_duplicates, cmd_reordered, cmd_replayed at the last (re)start
        self._fw: FirmwareMcu | None = None  # --law firmware: the compiled MCU does steps 1-3
        self._fw_base: dict[str, int] = dict.fromkeys(_FW_COUNTERS, 0)  # its counts before its last boot
        if options.law is LawSource.FIRMWARE:
            from ftsm_crane_bridge.core.firmware import FirmwareMcu  # builds the library once per content

            self._fw = FirmwareMcu(self._fw_settings())

    def _fw_settings(self) -> FirmwareMcuSettings:
        from ftsm_crane_bridge.core.firmware import FirmwareMcuSettings

        o = self.options
        # The C output stage's limit is the compile-time FTSM_HW_VOLTAGE_LIMIT_MV (10 V) at most.
        return FirmwareMcuSettings(
            period_us=o.period_us, watchdog_timeout_us=o.watchdog_timeout_us, host_timeout_us=o.host_timeout_us,
            status_period=o.status_period, boot_id=self._boot_id,
            hw_limit_mv=min(self._wd.config.hw_limit_mv, HW_VOLTAGE_LIMIT_MV), dac_bits=o.dac_bits,
            dac_full_scale=self._u_sat)

    @property
    def counters(self) -> McuCounters:
        """Since power-on (restarts included)."""
        c = self._counters
        if self._fw is not None:
            now = self._fw.counters()
            for name in _FW_COUNTERS:
                setattr(c, name, self._fw_base[name] + now[name])
        return c

    def _init_control(self) -> None:
        """MCU-control state as at boot: host mode, no configuration, law disabled."""
        self._law: FirmwareLaw | None = None
        if self.options.law is LawSource.PYTHON:
            from ftsm_crane_bridge.core.firmware import FirmwareLaw  # builds the library once per content

            self._law = FirmwareLaw()
        self._staging = ConfigStaging()
        self._mode = ControlMode.HOST
        self._law_enabled = False  # as last asked by SET_CONTROL
        self._configured = False
        self._config_version = 0
        self._config_crc = 0
        self._host_seen_us = 0  # MCU clock of the last NEW host frame
        self._host_tripped = False
        self._zero_ticks = 0  # ticks of 0 V still due (a mode switch passes through 0 V)
        self._acks: dict[int, Ack] = {}
        self._tx_acks: list[Ack] = []

    @property
    def mode(self) -> ControlMode:
        if self._fw is not None:
            return ControlMode(self._fw.control_mode)
        return self._mode

    @staticmethod
    def _hw_limit_mv(u_sat: float) -> int:
        return max(0, min(0x7FFF, round(u_sat * 1000.0)))

    def _new_boot_id(self) -> int:
        return self._boot_rng.getrandbits(32) or 1

    @property
    def voltage_limit(self) -> float:
        """[V] the limit in force (the smaller of u_sat and what the host's HELLO asked for)."""
        if self._fw is not None:
            return self._fw.voltage_limit_mv / 1000.0
        return self._wd.limit

    @property
    def decoder(self) -> FrameDecoder | _RxView:
        """What decodes the host's bytes (its `counters`)."""
        if self._fw is not None:
            return _RxView(self._fw)
        return self._decoder

    @property
    def watchdog_mode(self) -> WatchdogMode:
        if self._fw is not None:
            return WatchdogMode(self._fw.output().wd_mode)
        return self._wd.mode

    @property
    def t(self) -> float:
        """Plant time of the next tick [s]."""
        return self.k * self._dt

    def dac(self, volts: float) -> float:
        """The DAC's output for a set point: nearest code of `dac_bits` over [-u_sat, u_sat)."""
        return kernel.dac_quantise(float(volts), self._u_sat, self._dac_bits)

    def receive(self, data: bytes) -> None:
        """Bytes from the host; decoded at the next tick, as the firmware drains its RX ring."""
        self._rx += data

    def restart(self) -> None:
        """Reset the MCU (not the crane): clock and sequence numbers from 0, watchdog idle, HELLO."""
        self._boot_k = self.k
        self._tx_seq = 0
        self._rx.clear()
        self._decoder = FrameDecoder()
        self._rx_errors_seen = 0
        self._clamped_seen = 0  # the new watchdog counts from 0: no CLAMPED without a clamp
        self._wd = Watchdog(self._wd.config)
        self._window = SequenceWindow()
        self._host_session = None
        self._synced = False
        self._rejected = False
        self._boot_id = self._new_boot_id()
        self._hello_due = True
        self._tripped = False
        self._init_control()
        self._boot_counts = (self._counters.cmd_duplicates, self._counters.cmd_reordered, self._counters.cmd_replayed)
        if self._fw is not None:
            c = self.counters  # synced: the C counters start again from 0
            self._fw_base = {name: getattr(c, name) for name in _FW_COUNTERS}
            self._fw.boot(self._fw_settings())
        self._counters.restarts += 1

    def tick(self) -> bytes:
        """One sampling period: returns the bytes the MCU sends (after fault injection)."""
        if self._fw is not None:
            return self._fw_tick(self._fw)
        c = self._counters
        now_us = ((self.k - self._boot_k) * self.options.period_us) % _CLOCK_MODULUS
        fresh = False
        data = bytes(self._rx)
        self._rx.clear()
        for frame in self._decoder.feed(data):
            msg = frame.msg
            if isinstance(msg, Hello):
                c.hellos += 1
                if msg.session_id != self._host_session:  # a new host session numbers from 0
                    self._host_session = msg.session_id
                    self._window.reset()
                    c.host_sessions += 1
                self._window.check(frame.seq)
                self._wd.set_limit(msg.voltage_limit)
                self._synced = True
                self._hello_due = True
                continue
            verdict, _ = self._window.check(frame.seq)
            if isinstance(msg, (ConfigChunk, ConfigApply, SetTarget, SetControl)):
                self._control_message(frame.seq, msg, verdict, now_us)
                continue
            if verdict is SeqVerdict.NEW:
                self._host_seen_us = now_us
            else:
                if isinstance(msg, Command):
                    self._rejected = True
                    if verdict is SeqVerdict.DUPLICATE:
                        c.cmd_duplicates += 1
                    elif verdict is SeqVerdict.REORDERED:
                        c.cmd_reordered += 1
                    else:
                        c.cmd_replayed += 1
                continue
            if isinstance(msg, Command):
                self._wd.command(now_us, msg)
                c.commands += 1
                fresh = True
                if self.first_command_k is None:
                    self.first_command_k = self.k
            elif isinstance(msg, Heartbeat):
                c.heartbeats += 1
        if self.first_command_k is not None:
            c.ticks_controlled += 1
            c.ticks_fresh_command += fresh
        out = self._wd.update(now_us)
        if out.mode is WatchdogMode.TRIPPED and not self._tripped:
            c.watchdog_trips += 1
        self._tripped = out.mode is WatchdogMode.TRIPPED
        st = self.plant.state
        sens = self.sensors
        nx, nt = self._noise.next() if sens.noise_counts else (0.0, 0.0)
        cart = sens.cart.to_raw(st.x, nx)
        swing = sens.swing.to_raw(st.theta, nt)
        state: McuState | None = None
        if self._mode is ControlMode.MCU and self._law is not None:
            volts, flags, state = self._law_tick(self._law, now_us, cart, swing)
        else:
            volts = out.voltage
            if self._zero_ticks:  # a mode switch passes through 0 V for one period, to host mode too (sec. 11)
                volts = 0.0
                self._zero_ticks -= 1
            volts = self.dac(volts)
            flags = out.flags
        if not self._synced:
            flags |= StatusFlags.UNSYNCED
        if self._rejected:
            flags |= StatusFlags.CMD_REJECTED
            self._rejected = False
        if self._wd.clamped != self._clamped_seen:
            flags |= StatusFlags.CLAMPED
            self._clamped_seen = self._wd.clamped
        d = self._decoder.counters
        dropped = d.crc_errors + d.framing_errors + d.oversize
        if dropped != self._rx_errors_seen:
            flags |= StatusFlags.RX_ERROR
            self._rx_errors_seen = dropped
        out_bytes = encode(Sample(now_us, cart, swing, volts, flags), self._tx_seq)
        self._tx_seq = next_seq(self._tx_seq)
        c.tx_frames += 1
        self.last_state = state
        pending: list[Message] = [] if state is None else [state]
        pending += self._tx_acks
        self._tx_acks = []
        for m in pending:
            out_bytes += encode(m, self._tx_seq)
            self._tx_seq = next_seq(self._tx_seq)
            c.tx_frames += 1
        if self._hello_due:
            hello = Hello(PROTOCOL_VERSION, self.options.period_us, self._boot_id, self._wd.limit)
            out_bytes += encode(hello, self._tx_seq)
            self._tx_seq = next_seq(self._tx_seq)
            self._hello_due = False
            c.tx_frames += 1
        if (self.k - self._boot_k) % self.options.status_period == self.options.status_period - 1:
            out_bytes += encode(self.status(), self._tx_seq)
            self._tx_seq = next_seq(self._tx_seq)
            c.tx_frames += 1
        self.last = TickRecord(self.t, now_us, st.x, st.theta, st.x_dot, st.theta_dot, cart, swing, volts,
                               int(flags), int(out.mode), c.commands)
        self.plant.step(volts)
        self.k += 1
        c.ticks += 1
        return self._impair(out_bytes)

    def _control_message(self, seq: int, msg: ConfigChunk | ConfigApply | SetTarget | SetControl,
                         verdict: SeqVerdict, now_us: int) -> None:
        """Act on a NEW MCU-control message and queue its ACK; answer a DUPLICATE again, drop the rest."""
        law = self._law
        if law is None:
            self._counters.control_ignored += 1
            return
        if verdict is SeqVerdict.DUPLICATE:
            again = self._acks.get(seq)
            if again is not None:
                self._tx_acks.append(again)
            return
        if verdict is not SeqVerdict.NEW:
            return
        self._host_seen_us = now_us
        status = AckStatus.OK
        msg_type: type[Message] = type(msg)
        if isinstance(msg, ConfigChunk):
            self._staging.put(msg)
        elif isinstance(msg, ConfigApply):
            status = self._apply(law, msg)
        elif isinstance(msg, SetTarget):
            if not self._configured:
                status = AckStatus.TARGET_REFUSED
            else:
                try:
                    law.set_target(_REF_KINDS[msg.kind], msg.target)
                except BridgeError:
                    status = AckStatus.TARGET_REFUSED
        else:
            if msg.mode is not self._mode:
                self._zero_ticks = 1
            self._mode = msg.mode
            self._law_enabled = msg.enable
            if msg.enable:
                self._host_tripped = False
            law.enable(msg.enable and msg.mode is ControlMode.MCU and not self._host_tripped)
        ack = Ack(int(_ACKED_TYPE[msg_type]), seq, status, self._config_version, self._config_crc)
        self._acks[seq] = ack
        if len(self._acks) > _ACKS_KEPT:
            del self._acks[next(iter(self._acks))]
        self._tx_acks.append(ack)
        self._counters.acks += 1

    def _apply(self, law: FirmwareLaw, msg: ConfigApply) -> AckStatus:
        """The checks in docs/protocol.md sec. 11's order: CRC, unpacking, period, limit, the law's own."""
        if not self._staging.matches(msg.crc):
            return AckStatus.CRC_MISMATCH
        values = self._staging.values
        if not law.values_usable(values):
            return AckStatus.BAD_FIELD
        if values[_TS_INDEX] != self.options.period_us * 1e-6:
            return AckStatus.PERIOD_MISMATCH
        if values[_U_MAX_INDEX] > self._wd.limit:
            return AckStatus.LIMIT_ABOVE_HANDSHAKE
        status = law.apply_values(values, update=self._configured)
        if status is None:
            return AckStatus.BAD_FIELD
        if status != 0:
            return AckStatus(status)
        self._configured = True
        self._config_version, self._config_crc = msg.version, msg.crc
        return AckStatus.OK

    def _law_tick(self, law: FirmwareLaw, now_us: int, cart: int, swing: int) -> tuple[float, StatusFlags, McuState]:
        """MCU mode: host liveness, the compiled law from this tick's counts, the MCU's voltage limit."""
        flags = StatusFlags.NONE
        silent_us = (now_us - self._host_seen_us) % _CLOCK_MODULUS
        # Only while the law drives the motor: a silent host with the law disabled stops nothing (as IDLE).
        if self._law_enabled and not self._host_tripped and silent_us >= self.options.host_timeout_us:
            self._host_tripped = True
            law.enable(False)
            self._counters.host_silent_trips += 1
        t = (self.k - self._boot_k) * self._dt
        o = law.step_counts(t, cart, swing)
        self._counters.law_ticks += 1
        u = o.u
        limit = self._wd.limit
        if abs(u) > limit:
            u = math.copysign(limit, u)
            flags |= StatusFlags.CLAMPED
        if self._zero_ticks:
            u = 0.0
            self._zero_ticks -= 1
        if self._host_tripped:
            flags |= StatusFlags.WATCHDOG_TRIPPED
            u = 0.0
        elif self._law_enabled:
            flags |= StatusFlags.ENABLED
        state = McuState(now_us, o.x_dot, o.theta_dot, o.x_ref, o.s1, o.s2, o.S, o.guard & 0xFFFF,
                         self._config_version)
        return self.dac(u), flags, state

    def status(self) -> Status:
        """The STATUS frame's counters (since boot, u32)."""
        if self._fw is not None:
            return Status(*self._fw.status())
        d, c, m = self._decoder.counters, self._counters, 0xFFFF_FFFF
        dup, reo, rep = (now - then for now, then in zip((c.cmd_duplicates, c.cmd_reordered, c.cmd_replayed),
                                                         self._boot_counts, strict=True))
        return Status(d.frames_ok & m, d.crc_errors & m, (d.framing_errors + d.oversize) & m, dup & m, reo & m,
                      rep & m, self._wd.clamped & m, self._wd.trips & m)

    def _fw_tick(self, fw: FirmwareMcu) -> bytes:
        """`tick` with the compiled MCU: it gets this tick's bytes and counts, the plant gets its DAC output."""
        c = self._counters
        now_us = ((self.k - self._boot_k) * self.options.period_us) % _CLOCK_MODULUS
        before = fw.commands
        fw.receive(now_us, bytes(self._rx))
        self._rx.clear()
        fresh = fw.commands != before
        if fresh and self.first_command_k is None:
            self.first_command_k = self.k
        if self.first_command_k is not None:  # the on-time share: a virtual-MCU diagnostic, kept here
            c.ticks_controlled += 1
            c.ticks_fresh_command += fresh
        st = self.plant.state
        sens = self.sensors
        nx, nt = self._noise.next() if sens.noise_counts else (0.0, 0.0)
        cart = sens.cart.to_raw(st.x, nx)
        swing = sens.swing.to_raw(st.theta, nt)
        out_bytes = fw.tick(now_us, cart, swing)
        o = fw.output()
        law = o.law
        self.last_state = None if law is None else McuState(now_us, law.x_dot, law.theta_dot, law.x_ref, law.s1,
                                                            law.s2, law.S, law.guard & 0xFFFF, o.config_version)
        volts = o.applied_v
        self.last = TickRecord(self.t, now_us, st.x, st.theta, st.x_dot, st.theta_dot, cart, swing, volts,
                               o.flags, o.wd_mode, self._fw_base["commands"] + fw.commands)
        self.plant.step(volts)
        self.k += 1
        c.ticks += 1
        return self._impair(out_bytes)

    def _impair(self, data: bytes) -> bytes:
        o = self.options
        if not (o.corrupt or o.drop):
            self._counters.tx_bytes += len(data)
            return data
        rnd = self._faults.random
        out = bytearray()
        for b in data:
            if o.drop and rnd() < o.drop:
                self._counters.bytes_dropped += 1
                continue
            if o.corrupt and rnd() < o.corrupt:
                b ^= self._faults.randrange(1, 256)  # any other value, 0x00 included
                self._counters.bytes_corrupted += 1
            out.append(b)
        self._counters.tx_bytes += len(out)
        return bytes(out)


# --- configuration from the simulator's parameter file ---------------------------------------


@dataclass(frozen=True)
class McuSetup:
    crane: CraneParams
    plant: PlantOptions
    sensors: SensorOptions
    options: McuOptions
    substeps: int = 1
    x0: float = 0.0  # [m]
    theta0: float = 0.0  # [rad]

    def build(self) -> VirtualMcu:
        return VirtualMcu(self.crane, self.plant, self.sensors, self.options, substeps=self.substeps,
                          state=PlantState(x=self.x0, theta=self.theta0))


def _resolve(name: str, value: Any) -> tuple[str, Any]:
    """A --set name as a crane_sim parameter (crane constants and plant options also without their
    prefix), and its value read with that parameter's type."""
    if name in _CRANE_NAMES:
        name = CRANE_PREFIX + name
    elif name in PLANT_OPTION_NAMES:
        name = PLANT_PREFIX + name
    if name not in SIM_SCHEMA.names:
        raise BridgeError(f"unknown parameter {name!r} for --set: "
                          + _did_you_mean(name, SIM_SCHEMA.names + _CRANE_NAMES + PLANT_OPTION_NAMES))
    spec = SIM_SCHEMA.spec(name)
    return name, spec.parse_text(value) if isinstance(value, str) and not isinstance(spec.default, str) else value


def _did_you_mean(name: str, known: Sequence[str]) -> str:
    best = nearest(name, known)
    return f"did you mean {best!r}?" if best else "see crane_sim.yaml for the names"


def load_setup(
    params: Mapping[str, Any],
    overrides: Sequence[tuple[str, Any]] = (),
    *,
    period_us: int | None = None,
    watchdog_ms: float | None = None,
    dac_bits: int | None = None,
    corrupt: float = 0.0,
    drop: float = 0.0,
    law: LawSource = LawSource.NONE,
    host_timeout_ms: float = 250.0,
) -> McuSetup:
    """The MCU and its plant from flat simulator parameters (crane_sim.yaml) and --set overrides."""
    values = dict(params)
    for name, value in overrides:
        key, typed = _resolve(name, value)
        values[key] = typed
    cfg = SIM_SCHEMA.load(values, source="the simulator parameters")
    crane, plant, sensors, st = cfg.crane, cfg.plant, cfg.sensors, cfg.settings
    if period_us is None:
        period_us = round(st.dt * 1e6)
        if abs(period_us * 1e-6 - st.dt) > 1e-12:
            raise BridgeError(f"dt={st.dt} s is not a whole number of microseconds; use --period-us")
    if watchdog_ms is not None and not (math.isfinite(watchdog_ms) and watchdog_ms > 0.0):
        raise BridgeError(f"--watchdog-ms must be > 0, got {watchdog_ms}")
    bits = dac_bits if dac_bits is not None else (plant.dac_bits or DEFAULT_DAC_BITS)
    options = McuOptions(
        period_us=period_us,
        watchdog_timeout_us=DEFAULT_TIMEOUT_US if watchdog_ms is None else round(watchdog_ms * 1000.0),
        dac_bits=bits, corrupt=corrupt, drop=drop, seed=st.seed, law=law,
        host_timeout_us=round(host_timeout_ms * 1000.0))
    return McuSetup(crane, plant, sensors, options, st.substeps, st.initial_x, st.initial_theta)


# --- the pseudo-terminal ---------------------------------------------------------------------


class Pty:
    """A pseudo-terminal: the MCU holds the master end, the host opens the slave (`path`).

    The MCU keeps its own slave descriptor open, so the host may close and reopen the port
    without the master seeing a hang-up; bytes written while nobody reads are dropped once the
    tty's buffer is full, as on a UART with nothing attached.
    """

    def __init__(self, link: Path | None = None) -> None:
        self.link = link
        self.path: str | None = None
        self._master = -1
        self._slave = -1
        self.tx_overflow = 0  # bytes dropped because the tty buffer was full

    @property
    def is_open(self) -> bool:
        return self._master >= 0

    def open(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.path)
            os.replace(tmp, self.link)  # atomic: the path is either the old or the new pty
        return self.path

    def close(self) -> None:
        if self.link is not None and self.path is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link) == self.path:
                    self.link.unlink()
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        self.path = None

    def read(self) -> bytes:
        chunks = []
        while True:
            try:
                chunk = os.read(self._master, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: nothing at the other end
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            n = 0
        self.tx_overflow += len(data) - n


# --- the real-time loop ----------------------------------------------------------------------


@dataclass
class RunOptions:
    duration: float = 0.0  # [s] of ticks after the epoch; 0 = until stopped
    epoch_first_command: bool = False  # times count from the first COMMAND instead of power-on
    restart_at: tuple[float, ...] = ()  # [s] after the epoch
    reopen_at: tuple[float, ...] = ()  # [s] after the epoch
    reopen_gap: float = 0.5  # [s] the port is absent
    log: Path | None = None
    stats: Path | None = None
    link: Path | None = None
    quiet: bool = False
    events: list[str] = field(default_factory=list)


class _Flags:
    stop = False
    restart = False
    reopen = False


def _install_signals(flags: _Flags) -> None:
    def on_stop(signum: int, frame: FrameType | None) -> None:
        flags.stop = True

    def on_restart(signum: int, frame: FrameType | None) -> None:
        flags.restart = True

    def on_reopen(signum: int, frame: FrameType | None) -> None:
        flags.reopen = True

    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGUSR1, on_restart)
    signal.signal(signal.SIGUSR2, on_reopen)


@contextlib.contextmanager
def _log_writer(path: Path | None) -> Iterator[Any]:
    if path is None:
        yield None
        return
    fh: IO[str] = open(path, "w", newline="")
    try:
        w = csv.writer(fh)
        w.writerow(LOG_COLUMNS)
        yield w
    finally:
        fh.close()


def _say(opts: RunOptions, text: str) -> None:
    if not opts.quiet:
        print(f"{PROGRAM}: {text}", file=sys.stderr, flush=True)


def run(mcu: VirtualMcu, opts: RunOptions) -> dict[str, Any]:
    """Play the MCU on a pty in real time until stopped or `duration`; returns the counters."""
    flags = _Flags()
    _install_signals(flags)
    pty = Pty(opts.link)
    path = pty.open()
    print(path, flush=True)
    o = mcu.options
    _say(opts, f"serial port {path}{f' (link {opts.link})' if opts.link else ''}: {o.period_us} µs period, "
               f"watchdog {o.watchdog_timeout_us / 1000:g} ms, DAC {o.dac_bits} bit over +-{mcu.plant.options.u_sat} V")
    period_ns = o.period_us * 1000
    gap_ticks = max(1, round(opts.reopen_gap * 1e9 / period_ns))
    restart_ticks = sorted(round(t * 1e9 / period_ns) for t in opts.restart_at)
    reopen_ticks = sorted(round(t * 1e9 / period_ns) for t in opts.reopen_at)
    end_ticks = round(opts.duration * 1e9 / period_ns) if opts.duration > 0 else None
    reopen_k: int | None = None  # tick at which a closed pty comes back
    lost_port_down = 0
    reopens = 0
    done = False
    t_start = time.monotonic_ns()
    schedule = DeadlineSchedule(period_ns, t_start)
    rt = RealtimeStats(period_ns)

    def tick() -> None:
        nonlocal reopen_k, lost_port_down, reopens, path, done
        epoch = 0 if not opts.epoch_first_command else mcu.first_command_k
        run_k = None if epoch is None else mcu.k - epoch
        due = bool(restart_ticks) and run_k is not None and run_k >= restart_ticks[0]
        if flags.restart or due:
            if due:
                restart_ticks.pop(0)
            flags.restart = False
            mcu.restart()
            opts.events.append(f"restart at t={mcu.t:.3f} s")
            _say(opts, opts.events[-1])
        due = bool(reopen_ticks) and run_k is not None and run_k >= reopen_ticks[0]
        if pty.is_open and (flags.reopen or due):
            if due:
                reopen_ticks.pop(0)
            flags.reopen = False
            pty.close()
            reopen_k = mcu.k + gap_ticks
            opts.events.append(f"port closed at t={mcu.t:.3f} s for {opts.reopen_gap:g} s")
            _say(opts, opts.events[-1])
        elif not pty.is_open and reopen_k is not None and mcu.k >= reopen_k:
            path = pty.open()
            reopens += 1
            reopen_k = None
            print(path, flush=True)
            opts.events.append(f"port reopened as {path} at t={mcu.t:.3f} s")
            _say(opts, opts.events[-1])
        if pty.is_open:
            mcu.receive(pty.read())
        out = mcu.tick()
        if pty.is_open:
            pty.write(out)
        else:
            lost_port_down += len(out)
        if log is not None and mcu.last is not None:
            r = mcu.last
            log.writerow((f"{r.t:.6f}", r.t_us, f"{r.x:.9g}", f"{r.theta:.9g}", f"{r.x_dot:.9g}",
                          f"{r.theta_dot:.9g}", r.cart_adc, r.swing_adc, f"{r.applied_v:.12g}", r.flags,
                          r.wd_mode, r.commands, int(pty.is_open)))
        if end_ticks is not None and run_k is not None and run_k + 1 >= end_ticks:
            done = True

    with _log_writer(opts.log) as log:
        run_realtime(schedule, rt, now_ns=time.monotonic_ns, wait_ns=lambda ns: time.sleep(ns * 1e-9),
                     on_wake=lambda: None, on_deadline=tick, running=lambda: not (flags.stop or done))
    pty.close()
    c = mcu.counters
    d = mcu.decoder.counters
    stats: dict[str, Any] = {
        **asdict(c),
        "rx": asdict(d),
        "late_ticks": rt.late,
        "overruns": rt.overruns,  # ticks a whole period or more late: the crane ran them back to back
        "max_late_us": rt.max_late_ns / 1000.0,
        "real_time_held": rt.held,
        "wall_time_s": (time.monotonic_ns() - t_start) * 1e-9,
        "plant_time_s": mcu.t,
        "on_time_share": c.ticks_fresh_command / c.ticks_controlled if c.ticks_controlled else None,
        "tx_overflow_bytes": pty.tx_overflow,
        "tx_lost_port_down_bytes": lost_port_down,
        "reopens": reopens,
        "events": opts.events,
    }
    if opts.stats is not None:
        opts.stats.write_text(json.dumps(stats, indent=2) + "\n")
    _say(opts, f"stopped after {c.ticks} ticks ({mcu.t:.3f} s): {c.commands} commands, {c.hellos} hellos, "
               f"rx crc/framing errors {d.crc_errors}/{d.framing_errors}, late ticks {rt.late}, overruns "
               f"{rt.overruns} (max {rt.max_late_ns / 1e6:.1f} ms late)")
    if not rt.held:
        print(f"{PROGRAM}: NOT real time: {rt.overruns} ticks started a whole period or more after their deadline "
              f"(this process was not scheduled in time); the host saw them back to back", file=sys.stderr, flush=True)
    return stats


# --- calibration readings --------------------------------------------------------------------


def write_calibration_readings(path: Path, sensors: SensorOptions, seed: int, repeats: int = 5) -> int:
    """Raw readings at known positions and angles, as measured on a bench (`ftsm-crane calibrate` input)."""
    noise = SensorNoise(seed, sensors.noise_counts)
    rows = 0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("joint", "position", "raw"))
        for joint, pot, points in (("cart", sensors.cart, [0.1 * i for i in range(21)]),
                                   ("swing", sensors.swing, [-0.6 + 0.1 * i for i in range(13)])):
            for q in points:
                for _ in range(repeats):
                    n = noise.next()[0] if sensors.noise_counts else 0.0
                    w.writerow((joint, f"{q:.6g}", pot.to_raw(q, n)))
                    rows += 1
    return rows


# --- command line ----------------------------------------------------------------------------


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"a fraction of the bytes in [0, 1), got {text!r}")
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite time >= 0 s, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROGRAM, description="The crane's microcontroller on a pseudo-terminal: plant in real time, "
                                          "potentiometers, ADC, DAC and watchdog, speaking docs/protocol.md.")
    p.add_argument("--params", type=Path,
                   help="simulator parameter file (ROS 2 YAML as crane_sim.yaml; default: the shipped one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a simulator parameter: crane.l=0.8, plant.friction=true, "
                        "sensors.noise_counts=2, initial.x=0.2, ...; repeatable")
    p.add_argument("--link", type=Path, help="also make this symlink to the pty (kept across --reopen-at)")
    p.add_argument("--period-us", type=int, help="sampling period [µs] (default: dt of the parameter file, 1000)")
    p.add_argument("--watchdog-ms", type=float, help="command watchdog timeout [ms] (default 50)")
    p.add_argument("--dac-bits", type=int, help=f"DAC resolution (default plant.dac_bits, or {DEFAULT_DAC_BITS})")
    p.add_argument("--corrupt", type=_fraction, default=0.0, metavar="FRACTION",
                   help="replace this fraction of the outgoing bytes by other values (e.g. 0.01)")
    p.add_argument("--drop", type=_fraction, default=0.0, metavar="FRACTION",
                   help="drop this fraction of the outgoing bytes")
    p.add_argument("--restart-at", type=_seconds, action="append", default=[], metavar="S",
                   help="restart the MCU S seconds after the epoch (repeatable; SIGUSR1 restarts now)")
    p.add_argument("--reopen-at", type=_seconds, action="append", default=[], metavar="S",
                   help="close the pty S seconds after the epoch and open a new one after --reopen-gap "
                        "(repeatable; SIGUSR2 does it now)")
    p.add_argument("--reopen-gap", type=_seconds, default=0.5, metavar="S", help="how long the port is gone")
    p.add_argument("--duration", type=_seconds, default=0.0, metavar="S",
                   help="stop S seconds after the epoch (default: run until SIGINT/SIGTERM)")
    p.add_argument("--epoch", choices=("boot", "first-command"), default="boot",
                   help="origin of --duration, --restart-at, --reopen-at: power-on or the first COMMAND")
    p.add_argument("--log", type=Path, help=f"CSV, one row per tick: {','.join(LOG_COLUMNS)}")
    p.add_argument("--stats", type=Path, help="write the counters as JSON on exit")
    p.add_argument("--calibration-readings", type=Path, metavar="CSV",
                   help="write raw potentiometer readings at known positions (input of `ftsm-crane calibrate`) "
                        "and exit")
    p.add_argument("--law", choices=[s.value for s in LawSource], default=LawSource.NONE.value,
                   help="the MCU that runs and what it does when the host hands it the loop (SET_CONTROL mode MCU, "
                        "docs/protocol.md sec. 11): 'firmware' = the whole MCU is the compiled C firmware "
                        "(firmware/ftsm_mcu.c with its law); 'python' = this program's Python MCU around the "
                        "compiled law (the reference); 'none' (default) = the Python MCU, MCU-control messages "
                        "ignored")
    p.add_argument("--host-timeout-ms", type=float, default=250.0, metavar="MS",
                   help="MCU mode: no frame from the host for this long stops the law (0 V, latched until the host "
                        "enables it again; default 250)")
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    return p


def _strip_ros_args(argv: list[str]) -> list[str]:
    """`ros2 run` and launch files may append --ros-args ...; this program has no ROS arguments."""
    if "--ros-args" not in argv:
        return argv
    i = argv.index("--ros-args")
    rest = argv[i + 1:]
    return argv[:i] + (rest[rest.index("--") + 1:] if "--" in rest else [])


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(_strip_ros_args(list(sys.argv[1:] if argv is None else argv)))
    try:
        params = SIM_SCHEMA.read_file(args.params if args.params is not None
                                      else config_path("ftsm_crane_sim", "crane_sim.yaml"))
        setup = load_setup(params, [parse_assignment(a) for a in args.overrides], period_us=args.period_us,
                           watchdog_ms=args.watchdog_ms, dac_bits=args.dac_bits, corrupt=args.corrupt,
                           drop=args.drop, law=LawSource(args.law), host_timeout_ms=args.host_timeout_ms)
        if args.calibration_readings is not None:
            n = write_calibration_readings(args.calibration_readings, setup.sensors, setup.options.seed)
            print(f"{PROGRAM}: {n} readings written to {args.calibration_readings}", file=sys.stderr)
            return 0
        if args.link is not None and not args.link.parent.is_dir():
            raise BridgeError(f"--link {args.link}: directory {args.link.parent} does not exist")
        mcu = setup.build()
    except (ControlError, RuntimeError) as exc:  # RuntimeError: firmware.FirmwareError (no compiler)
        print(f"{PROGRAM}: error: {exc}", file=sys.stderr)
        return 2
    opts = RunOptions(duration=args.duration, epoch_first_command=args.epoch == "first-command",
                      restart_at=tuple(args.restart_at), reopen_at=tuple(args.reopen_at), reopen_gap=args.reopen_gap,
                      log=args.log, stats=args.stats, link=args.link, quiet=args.quiet)
    run(mcu, opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
