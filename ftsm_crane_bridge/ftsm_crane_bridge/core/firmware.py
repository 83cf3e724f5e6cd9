"""The C firmware (codec, watchdog, control law) built into one shared library and driven from Python.

The sources in `firmware/` are the code that is flashed; `build_library` compiles them with the
system C compiler (`$CC`, else cc, gcc or clang) under the flags the tests require, into a cache
directory keyed by a hash of the sources, the compiler and the flags, so a read-only install
builds once per user. `FirmwareLaw` wraps `ftsm_law.h` and `FirmwareMcu` the whole MCU application
(`ftsm_mcu.h`: codec, watchdog, MCU-control dispatch, law) with ctypes for software-in-the-loop runs:
the virtual MCU and the tests run the compiled firmware, not a Python copy of it.

Cache: `$FTSM_CRANE_CACHE`, else `$XDG_CACHE_HOME/ftsm_crane`, else `~/.cache/ftsm_crane`; when
that cannot be written, a per-user directory under the system temporary directory.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final, NamedTuple

from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_control.core.calibration import Potentiometer
from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, ControlOutput, Guard, Law, Switching
from ftsm_crane_control.core.reference import ReferenceKind

__all__ = [
    "FirmwareError", "FIRMWARE_SOURCES", "FIRMWARE_HEADERS", "CFLAGS", "firmware_dir", "find_compiler",
    "cache_dir", "build_library", "load_library", "FirmwareLawSettings", "FirmwareOutput", "FirmwareLaw",
    "FirmwareEstimator", "reference_eval", "volts_to_mv", "GUARD_SWING_LIMIT", "GUARD_UNCONFIGURED",
    "CONFIG_FIELDS", "config_values", "FirmwareMcuSettings", "FirmwareMcuOutput", "FirmwareMcu", "MCU_TX_CAP",
]

FIRMWARE_SOURCES: Final = ("ftsm_proto.c", "ftsm_law.c", "ftsm_mcu.c")
FIRMWARE_HEADERS: Final = ("ftsm_proto.h", "ftsm_law.h", "ftsm_mcu.h")
# The tests' strictness, plus no fused multiply-add so that the host build rounds like the Python.
CFLAGS: Final = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-ffp-contract=off")
ABI_VERSION: Final = 2  # FTSM_LAW_ABI_VERSION in ftsm_law.h
MCU_ABI_VERSION: Final = 1  # FTSM_MCU_ABI_VERSION in ftsm_mcu.h
MCU_TX_CAP: Final = (4 + 32) * 43  # FTSM_MCU_TX_CAP: everything one tick can send [bytes]

# Guard bits the MCU adds to the controller node's (interface.py GUARD_*, law.py Guard).
GUARD_SWING_LIMIT: Final = 0x100  # |theta| beyond swing_limit: 0 V
GUARD_UNCONFIGURED: Final = 0x200  # no valid configuration yet: 0 V

_LAW_CODES: Final = {Law.FTSM: 0, Law.TSM: 1, Law.SMC: 2}
_SWITCH_CODES: Final = {Switching.SGN: 0, Switching.SAT: 1}
_REF_CODES: Final = {ReferenceKind.STEP: 0, ReferenceKind.TRAPEZOID: 1}


class FirmwareError(RuntimeError):
    """The firmware library cannot be found, built or loaded."""


def firmware_dir() -> Path:
    """The firmware sources: the source checkout's `firmware/`, else `share/ftsm_crane_bridge/firmware`."""
    candidates = [Path(__file__).resolve().parents[2] / "firmware"]
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            candidates.append(Path(get_package_share_directory("ftsm_crane_bridge")) / "firmware")
        except (PackageNotFoundError, OSError):  # OSError: no AMENT_PREFIX_PATH (plain venv)
            pass
    except ImportError:
        pass
    candidates.append(Path(sys.prefix) / "share" / "ftsm_crane_bridge" / "firmware")
    for c in candidates:
        if all((c / name).is_file() for name in (*FIRMWARE_SOURCES, *FIRMWARE_HEADERS)):
            return c
    raise FirmwareError(
        f"firmware sources {', '.join(FIRMWARE_SOURCES)} not found in any of "
        f"{', '.join(str(c) for c in candidates)}; reinstall ftsm_crane_bridge (they ship as share files)")


def find_compiler() -> list[str]:
    """`$CC` (split like a shell word list), else the first of cc, gcc, clang on PATH."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        argv = shlex.split(cc)
        if shutil.which(argv[0]) is None:
            raise FirmwareError(f"CC={cc!r} names no program on PATH; install a C compiler or unset CC")
        return argv
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path is not None:
            return [path]
    raise FirmwareError(
        "no C compiler found (cc, gcc or clang on PATH, or $CC) to build the firmware library; "
        "install one, e.g. `sudo apt-get install gcc`")


def cache_dir() -> Path:
    """Where built libraries go (see the module docstring)."""
    if os.environ.get("FTSM_CRANE_CACHE"):
        return Path(os.environ["FTSM_CRANE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ftsm_crane"


def _writable_dir(preferred: Path) -> Path:
    for d in (preferred, Path(tempfile.gettempdir()) / f"ftsm_crane-{os.getuid() if hasattr(os, 'getuid') else 0}"):
        try:
            d.mkdir(parents=True, exist_ok=True)
            probe = d / f".probe-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
            return d
        except OSError:
            continue
    raise FirmwareError(f"cannot write the firmware cache {preferred} nor a temporary directory; "
                        f"set FTSM_CRANE_CACHE to a writable directory")


def build_library(*, source_dir: Path | None = None, cache: Path | None = None,
                  compiler: Sequence[str] | None = None) -> Path:
    """Compile codec, watchdog and law into one shared library (once per content); return its path."""
    src = source_dir if source_dir is not None else firmware_dir()
    cc = list(compiler) if compiler is not None else find_compiler()
    try:
        version = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=60,
                                 check=False).stdout
    except OSError as exc:
        raise FirmwareError(f"C compiler {cc[0]!r} cannot run: {exc}") from exc
    key = hashlib.sha256()
    for part in (*cc, version, *CFLAGS, platform.machine(), sys.platform):
        key.update(part.encode() + b"\0")
    for name in (*FIRMWARE_HEADERS, *FIRMWARE_SOURCES):
        try:
            key.update(name.encode() + b"\0" + (src / name).read_bytes())
        except OSError as exc:
            raise FirmwareError(f"cannot read firmware source {src / name}: {exc}") from exc
    out_dir = _writable_dir(cache if cache is not None else cache_dir())
    lib = out_dir / f"libftsm_firmware-{key.hexdigest()[:20]}.so"
    if lib.is_file():
        return lib
    # Build beside the target and rename: concurrent builders never see a half-written library.
    tmp = out_dir / f".{lib.name}.{os.getpid()}.tmp"
    cmd = [*cc, *CFLAGS, "-fPIC", "-shared", "-I", str(src), *(str(src / s) for s in FIRMWARE_SOURCES),
           "-o", str(tmp), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    if result.returncode != 0:  # -Werror: every compiler warning is an error already
        tmp.unlink(missing_ok=True)
        raise FirmwareError(f"building the firmware library failed:\n{shlex.join(cmd)}\n{result.stderr.strip()}")
    os.replace(tmp, lib)
    return lib


class _Config(ctypes.Structure):
    _fields_ = [
        ("law", ctypes.c_int32), ("switching", ctypes.c_int32),
        ("alpha1", ctypes.c_double), ("alpha2", ctypes.c_double),
        ("beta1", ctypes.c_double), ("beta2", ctypes.c_double),
        ("q1", ctypes.c_int32), ("p1", ctypes.c_int32), ("q2", ctypes.c_int32), ("p2", ctypes.c_int32),
        ("k1", ctypes.c_double), ("k2", ctypes.c_double), ("eta", ctypes.c_double),
        ("K", ctypes.c_double), ("phi", ctypes.c_double),
        ("mp", ctypes.c_double), ("mc", ctypes.c_double), ("l", ctypes.c_double), ("g", ctypes.c_double),
        ("kT", ctypes.c_double), ("kb", ctypes.c_double), ("Ra", ctypes.c_double), ("r", ctypes.c_double),
        ("u_max", ctypes.c_double), ("theta_max", ctypes.c_double),
        ("singularity_margin", ctypes.c_double), ("e_floor", ctypes.c_double),
        ("track_min", ctypes.c_double), ("track_max", ctypes.c_double), ("swing_limit", ctypes.c_double),
        ("estimate_velocity", ctypes.c_int32), ("ts", ctypes.c_double), ("cutoff_hz", ctypes.c_double),
        ("trapezoid_t1", ctypes.c_double), ("trapezoid_t2", ctypes.c_double),
    ]


class _Input(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("t", "x", "theta", "x_dot", "theta_dot")]


class _Output(ctypes.Structure):
    _fields_ = [("u", ctypes.c_double), ("voltage_mv", ctypes.c_int16),
                *((n, ctypes.c_double) for n in ("s1", "s2", "S", "x_ref", "x_ref_dot", "x_dot", "theta_dot")),
                ("guard", ctypes.c_uint32)]


class _Calibration(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("cart_gain", "cart_offset", "swing_gain", "swing_offset")]


class _Ref(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int32), *((n, ctypes.c_double) for n in ("start", "target", "t0", "t1", "t2"))]


class _Estimator(ctypes.Structure):
    _fields_ = [("ts", ctypes.c_double), ("tau", ctypes.c_double), ("last", ctypes.c_double),
                ("rate", ctypes.c_double), ("primed", ctypes.c_int32)]


_SIZEOF_CHECKS: Final = ((0, _Config), (2, _Input), (3, _Output), (4, _Ref), (5, _Estimator), (6, _Calibration))


class _McuConfig(ctypes.Structure):
    _fields_ = [*((n, ctypes.c_uint32) for n in ("period_us", "watchdog_timeout_us", "host_timeout_us",
                                                 "status_period", "boot_id")),
                ("hw_limit_mv", ctypes.c_uint16), ("dac_bits", ctypes.c_uint16), ("dac_full_scale", ctypes.c_double)]


MCU_COUNTER_NAMES: Final = ("ticks", "commands", "cmd_duplicates", "cmd_reordered", "cmd_replayed", "host_sessions",
                            "hellos", "heartbeats", "watchdog_trips", "tx_frames", "acks", "acks_dropped",
                            "law_ticks", "host_silent_trips")


class _McuCounters(ctypes.Structure):
    _fields_ = [(n, ctypes.c_uint32) for n in MCU_COUNTER_NAMES]


class _McuOutput(ctypes.Structure):
    _fields_ = [("applied_v", ctypes.c_double), ("law", _Output), ("applied_mv", ctypes.c_int16),
                ("flags", ctypes.c_uint16), ("wd_mode", ctypes.c_uint8), ("control_mode", ctypes.c_uint8),
                ("has_state", ctypes.c_uint8), ("configured", ctypes.c_uint8), ("dac_code", ctypes.c_uint32),
                ("config_version", ctypes.c_uint16), ("voltage_limit_mv", ctypes.c_uint16)]


_RX_COUNTER_NAMES: Final = ("frames_ok", "crc_errors", "framing_errors", "version_errors", "unknown_types",
                             "bytes_discarded", "oversize")


class _DecoderCounters(ctypes.Structure):  # ftsm_counters_t
    _fields_ = [(n, ctypes.c_uint32) for n in _RX_COUNTER_NAMES]


_MCU_SIZEOF_CHECKS: Final = ((1, _McuConfig), (2, _McuCounters), (3, _McuOutput), (4, _DecoderCounters))
_P = ctypes.POINTER
_D = ctypes.c_double


def _declare(lib: ctypes.CDLL) -> None:
    """Argument and result types of every function called from here (ctypes defaults to int)."""
    sigs: dict[str, tuple[object, list[object]]] = {
        "ftsm_law_sizeof": (ctypes.c_size_t, [ctypes.c_int]),
        "ftsm_law_init": (None, [ctypes.c_void_p]),
        "ftsm_law_default_config": (None, [_P(_Config)]),
        "ftsm_law_configure": (ctypes.c_int, [ctypes.c_void_p, _P(_Config)]),
        "ftsm_law_update": (ctypes.c_int, [ctypes.c_void_p, _P(_Config)]),
        "ftsm_law_config_error": (ctypes.c_char_p, [ctypes.c_int]),
        "ftsm_law_enable": (None, [ctypes.c_void_p, ctypes.c_bool]),
        "ftsm_law_set_target": (ctypes.c_bool, [ctypes.c_void_p, ctypes.c_int, _D]),
        "ftsm_law_reset": (None, [ctypes.c_void_p]),
        "ftsm_law_step": (None, [ctypes.c_void_p, _P(_Input), _P(_Output)]),
        "ftsm_law_step_adc": (None, [ctypes.c_void_p, _P(_Calibration), _D, ctypes.c_uint16, ctypes.c_uint16,
                                     _P(_Output)]),
        "ftsm_counts_to_position": (_D, [_D, _D, _D]),
        "ftsm_volts_to_mv": (ctypes.c_int16, [_D]),
        "ftsm_law_compute": (None, [ctypes.c_void_p, _D, _D, _D, _D, _D, _D, _D, _P(_Output)]),
        "ftsm_law_terms": (None, [ctypes.c_void_p, _D, _D, _D, _P(_D)]),
        "ftsm_est_init": (None, [_P(_Estimator), _D, _D]),
        "ftsm_est_reset": (None, [_P(_Estimator)]),
        "ftsm_est_update": (_D, [_P(_Estimator), _D, _D]),
        "ftsm_ref_eval": (None, [_P(_Ref), _D, _P(_D)]),
        "ftsm_crc32": (ctypes.c_uint32, [ctypes.c_char_p, ctypes.c_size_t]),
        "ftsm_law_config_from_values": (ctypes.c_bool, [_P(_D), _P(_Config), _P(_Calibration)]),
        "ftsm_mcu_sizeof": (ctypes.c_size_t, [ctypes.c_int]),
        "ftsm_mcu_init": (ctypes.c_char_p, [ctypes.c_void_p, _P(_McuConfig)]),
        "ftsm_mcu_receive": (None, [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t]),
        "ftsm_mcu_tick": (ctypes.c_size_t, [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint16, ctypes.c_uint16,
                                            ctypes.c_uint16, ctypes.c_void_p, ctypes.c_size_t, _P(_McuOutput)]),
        "ftsm_mcu_dac": (_D, [_D, _D, ctypes.c_uint16, _P(ctypes.c_uint32)]),
        "ftsm_mcu_counters": (_P(_McuCounters), [ctypes.c_void_p]),
        "ftsm_mcu_rx_counters": (_P(_DecoderCounters), [ctypes.c_void_p]),
        "ftsm_mcu_status": (None, [ctypes.c_void_p, _P(ctypes.c_uint32 * 8)]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes


@functools.cache
def load_library(path: Path | None = None) -> ctypes.CDLL:
    """Build (if needed) and load the firmware library; checks the ctypes mirrors against the C structs."""
    lib_path = path if path is not None else build_library()
    try:
        lib = ctypes.CDLL(str(lib_path))
        _declare(lib)
    except (OSError, AttributeError) as exc:
        raise FirmwareError(f"cannot load the firmware library {lib_path}: {exc}") from exc
    for which, mirror in _SIZEOF_CHECKS:
        if lib.ftsm_law_sizeof(which) != ctypes.sizeof(mirror):
            raise FirmwareError(f"{lib_path}: struct {mirror.__name__} is {lib.ftsm_law_sizeof(which)} bytes in C "
                                f"but {ctypes.sizeof(mirror)} in firmware.py; update the mirror "
                                f"(ABI version {ABI_VERSION})")
    if lib.ftsm_mcu_sizeof(5) != MCU_TX_CAP:
        raise FirmwareError(f"{lib_path}: FTSM_MCU_TX_CAP is {lib.ftsm_mcu_sizeof(5)} in C but {MCU_TX_CAP} in "
                            f"firmware.py; update MCU_TX_CAP")
    for which, mcu_mirror in _MCU_SIZEOF_CHECKS:
        if lib.ftsm_mcu_sizeof(which) != ctypes.sizeof(mcu_mirror):
            raise FirmwareError(f"{lib_path}: struct {mcu_mirror.__name__} is {lib.ftsm_mcu_sizeof(which)} bytes in "
                                f"C but {ctypes.sizeof(mcu_mirror)} in firmware.py; update the mirror "
                                f"(MCU ABI version {MCU_ABI_VERSION})")
    return lib


@dataclass(frozen=True)
class FirmwareLawSettings:
    """What the MCU law is configured with. Checked by the firmware itself (ftsm_law_configure),
    so the host and the MCU refuse exactly the same configurations."""

    controller: ControllerConfig = ControllerConfig()
    track_min: float = -0.1  # soft track limits: outside them 0 V [m] (controller node defaults)
    track_max: float = 2.1
    swing_limit: float = 1.0  # |theta| beyond which the MCU applies 0 V [rad]
    velocity: VelocitySource = VelocitySource.MEASURED
    ts: float = 1e-3  # sampling period [s]
    velocity_cutoff_hz: float = 50.0  # [Hz]
    trapezoid_t1: float = 1.5  # [s] (Table 3)
    trapezoid_t2: float = 3.5  # [s] (Table 3)


def _to_c(s: FirmwareLawSettings) -> _Config:
    g, m, c = s.controller.gains, s.controller.model, s.controller
    return _Config(
        law=_LAW_CODES[g.law], switching=_SWITCH_CODES[g.switching],
        alpha1=g.alpha1, alpha2=g.alpha2, beta1=g.beta1, beta2=g.beta2,
        q1=int(g.q1), p1=int(g.p1), q2=int(g.q2), p2=int(g.p2),
        k1=g.k1, k2=g.k2, eta=g.eta, K=g.K, phi=g.phi,
        mp=m.mp, mc=m.mc, l=m.l, g=m.g, kT=m.kT, kb=m.kb, Ra=m.Ra, r=m.r,
        u_max=c.u_max, theta_max=c.theta_max, singularity_margin=c.singularity_margin, e_floor=c.e_floor,
        track_min=s.track_min, track_max=s.track_max, swing_limit=s.swing_limit,
        estimate_velocity=int(s.velocity is VelocitySource.ESTIMATED),
        ts=s.ts, cutoff_hz=s.velocity_cutoff_hz, trapezoid_t1=s.trapezoid_t1, trapezoid_t2=s.trapezoid_t2,
    )


# The numbers of a configuration as they travel (ftsm_law.h FTSM_LAW_CONFIG_VALUES, protocol CONFIG_CHUNK).
_CONFIG_NAMES: Final[tuple[str, ...]] = tuple(f[0] for f in _Config._fields_)
_CALIBRATION_NAMES: Final[tuple[str, ...]] = tuple(f[0] for f in _Calibration._fields_)
CONFIG_FIELDS: Final = (*_CONFIG_NAMES, *_CALIBRATION_NAMES)


def config_values(settings: FirmwareLawSettings, cart: Potentiometer, swing: Potentiometer) -> tuple[float, ...]:
    """settings and the calibration as the 39 binary64 numbers the MCU unpacks (integers exactly)."""
    c = _to_c(settings)
    cal = _Calibration(cart.gain, cart.offset, swing.gain, swing.offset)
    return (*(float(getattr(c, name)) for name in _CONFIG_NAMES),
            *(float(getattr(cal, name)) for name in _CALIBRATION_NAMES))


class FirmwareOutput(NamedTuple):
    """One period of the MCU law (ftsm_law_output_t)."""

    u: float  # voltage to apply [V]
    s1: float
    s2: float
    S: float
    guard: int  # law.py Guard bits | interface.py GUARD_* | GUARD_SWING_LIMIT | GUARD_UNCONFIGURED
    x_ref: float  # [m]
    x_ref_dot: float  # [m/s]
    x_dot: float  # velocities the law used [m/s]
    theta_dot: float  # [rad/s]
    voltage_mv: int  # u in the protocol's unit [mV] (nearest, ties to even, clamped to int16)


class FirmwareLaw:
    """The compiled `ftsm_law_t`: configure, enable, set a target, then `step` once per period."""

    def __init__(self, settings: FirmwareLawSettings | None = None, *, library: ctypes.CDLL | None = None) -> None:
        self._lib = library if library is not None else load_library()
        words = (self._lib.ftsm_law_sizeof(1) + 7) // 8
        self._law = (ctypes.c_double * words)()  # ftsm_law_t, 8-byte aligned, owned here
        self._in = _Input()
        self._out = _Output()
        self._terms = (ctypes.c_double * 4)()
        self._lib.ftsm_law_init(self._law)
        self._cal = _Calibration(1.0, 0.0, 1.0, 0.0)
        self.track_limits: tuple[float, float] | None = None
        self.settings: FirmwareLawSettings | None = None
        if settings is not None:
            self.configure(settings)

    def configure(self, settings: FirmwareLawSettings) -> None:
        """Apply settings (estimators reset, the next position held); ValueError keeps the old ones."""
        self._apply(self._lib.ftsm_law_configure, settings)

    def _apply(self, fn: Callable[..., int], settings: FirmwareLawSettings) -> None:
        status = fn(self._law, ctypes.byref(_to_c(settings)))
        if status != 0:
            message = self._lib.ftsm_law_config_error(status).decode()
            raise BridgeError(f"firmware law configuration refused: {message}")
        self.settings = settings

    def update(self, settings: FirmwareLawSettings) -> None:
        """A change at run time: the move, the enable state and (unless their settings change) the
        estimators are kept, as the controller node's parameter callback does; ValueError keeps the old."""
        self._apply(self._lib.ftsm_law_update, settings)

    def apply_values(self, values: Sequence[float], *, update: bool) -> int | None:
        """Configure from the numbers of CONFIG_FIELDS as the MCU does: `ftsm_law_config_from_values`, then
        `ftsm_law_update` (update) or `ftsm_law_configure`. None: an integer field is not one or the
        calibration is unusable; else the ftsm_cfg_status_t (0 ok: the calibration is taken too, for
        `step_counts`; anything else kept the old configuration and calibration)."""
        if len(values) != len(CONFIG_FIELDS):
            raise BridgeError(f"{len(values)} configuration numbers; the firmware takes {len(CONFIG_FIELDS)}")
        arr = (ctypes.c_double * len(values))(*values)
        cfg, cal = _Config(), _Calibration()
        if not self._lib.ftsm_law_config_from_values(arr, ctypes.byref(cfg), ctypes.byref(cal)):
            return None
        fn = self._lib.ftsm_law_update if update else self._lib.ftsm_law_configure
        status = int(fn(self._law, ctypes.byref(cfg)))
        if status == 0:
            self._cal = cal
            self.settings = None  # configured from numbers, not from a FirmwareLawSettings
            self.track_limits = (cfg.track_min, cfg.track_max)
        return status

    def values_usable(self, values: Sequence[float]) -> bool:
        """`ftsm_law_config_from_values` accepts them (integer fields integers, a usable calibration)."""
        arr = (ctypes.c_double * len(CONFIG_FIELDS))(*values)
        return bool(self._lib.ftsm_law_config_from_values(arr, ctypes.byref(_Config()), ctypes.byref(_Calibration())))

    def step_counts(self, t: float, cart_adc: int, swing_adc: int) -> FirmwareOutput:
        """`ftsm_law_step_adc` with the calibration of the last `apply_values` (the MCU's tick)."""
        self._lib.ftsm_law_step_adc(self._law, ctypes.byref(self._cal), t, cart_adc, swing_adc,
                                    ctypes.byref(self._out))
        return self._output()

    def enable(self, enabled: bool) -> None:
        self._lib.ftsm_law_enable(self._law, enabled)

    def set_target(self, kind: ReferenceKind, target: float) -> None:
        """Move to target [m] from the next finite position; ValueError if outside the track limits."""
        if not self._lib.ftsm_law_set_target(self._law, _REF_CODES[kind], target):
            limits = "" if self.settings is None else f" [{self.settings.track_min}, {self.settings.track_max}] m"
            raise BridgeError(f"target {target} m refused: it must be finite and within the track limits{limits}")

    def reset(self) -> None:
        """Hold the next position and forget the estimators' history."""
        self._lib.ftsm_law_reset(self._law)

    def step(self, t: float, x: float, theta: float, x_dot: float = math.nan,
             theta_dot: float = math.nan) -> FirmwareOutput:
        """One period at time t [s] with the calibrated positions (velocities unless estimated)."""
        i = self._in
        i.t, i.x, i.theta, i.x_dot, i.theta_dot = t, x, theta, x_dot, theta_dot
        self._lib.ftsm_law_step(self._law, ctypes.byref(i), ctypes.byref(self._out))
        return self._output()

    def step_adc(self, t: float, cart_adc: int, swing_adc: int, cart: Potentiometer,
                 swing: Potentiometer) -> FirmwareOutput:
        """One period from raw ADC counts, as the MCU runs it: calibration (eq. 41) in C, then `step`
        (configure with velocity ESTIMATED: the counts carry no velocities)."""
        cal = _Calibration(cart.gain, cart.offset, swing.gain, swing.offset)
        self._lib.ftsm_law_step_adc(self._law, ctypes.byref(cal), t, cart_adc, swing_adc, ctypes.byref(self._out))
        return self._output()

    def _output(self) -> FirmwareOutput:
        o = self._out
        return FirmwareOutput(o.u, o.s1, o.s2, o.S, o.guard, o.x_ref, o.x_ref_dot, o.x_dot, o.theta_dot,
                              o.voltage_mv)

    def compute(self, x: float, theta: float, x_dot: float, theta_dot: float, x_ref: float,
                x_ref_dot: float = 0.0, x_ref_ddot: float = 0.0) -> ControlOutput:
        """The bare law, as `SlidingModeController.compute` (configure first)."""
        o = self._out
        self._lib.ftsm_law_compute(self._law, x, theta, x_dot, theta_dot, x_ref, x_ref_dot, x_ref_ddot,
                                   ctypes.byref(o))
        return ControlOutput(o.u, o.s1, o.s2, o.S, Guard(o.guard))

    def terms(self, theta: float, x_dot: float, theta_dot: float) -> tuple[float, float, float, float]:
        """(f1, f2, b1, b2) of the configured model, as `model.crane_terms`."""
        self._lib.ftsm_law_terms(self._law, theta, x_dot, theta_dot, self._terms)
        f1, f2, b1, b2 = self._terms
        return f1, f2, b1, b2


class FirmwareEstimator:
    """The compiled `ftsm_estimator_t`, as `estimation.VelocityEstimator`."""

    def __init__(self, ts: float, cutoff_hz: float, *, library: ctypes.CDLL | None = None) -> None:
        self._lib = library if library is not None else load_library()
        self._est = _Estimator()
        self._lib.ftsm_est_init(ctypes.byref(self._est), ts, cutoff_hz)

    def reset(self) -> None:
        self._lib.ftsm_est_reset(ctypes.byref(self._est))

    def update(self, q: float, dt: float | None = None) -> float:
        return float(self._lib.ftsm_est_update(ctypes.byref(self._est), q, 0.0 if dt is None else dt))


def volts_to_mv(volts: float, *, library: ctypes.CDLL | None = None) -> int:
    """The firmware's conversion to the protocol's millivolts (`ftsm_volts_to_mv`)."""
    lib = library if library is not None else load_library()
    return int(lib.ftsm_volts_to_mv(volts))


def reference_eval(kind: ReferenceKind, start: float, target: float, t0: float, t1: float, t2: float, t: float,
                   *, library: ctypes.CDLL | None = None) -> tuple[float, float, float]:
    """(x_d, x_d', x_d'') of the compiled reference at time t [s], as `reference.make_reference(...)(t)`."""
    lib = library if library is not None else load_library()
    ref = _Ref(kind=_REF_CODES[kind], start=start, target=target, t0=t0, t1=t1, t2=t2)
    out = (ctypes.c_double * 3)()
    lib.ftsm_ref_eval(ctypes.byref(ref), t, out)
    return out[0], out[1], out[2]


# --- the whole MCU (ftsm_mcu.h) ----------------------------------------------------------------

_HW_LIMIT_MV: Final = 10_000  # FTSM_HW_VOLTAGE_LIMIT_MV as this library is built


@dataclass(frozen=True)
class FirmwareMcuSettings:
    """`ftsm_mcu_config_t`: the MCU's own settings (checked by `ftsm_mcu_init` itself)."""

    period_us: int = 1000  # [µs] sampling period
    watchdog_timeout_us: int = 50_000  # [µs] COMMAND watchdog
    host_timeout_us: int = 250_000  # [µs] MCU mode: host-liveness timeout
    status_period: int = 100  # [periods] between STATUS frames
    boot_id: int = 1  # new at every boot
    hw_limit_mv: int = _HW_LIMIT_MV  # [mV] the output stage's limit, at most FTSM_HW_VOLTAGE_LIMIT_MV
    dac_bits: int = 12  # DAC resolution over [-dac_full_scale, dac_full_scale)
    dac_full_scale: float = 10.0  # [V]


class FirmwareMcuOutput(NamedTuple):
    """What one period did (`ftsm_mcu_output_t`)."""

    applied_v: float  # [V] the DAC's output
    applied_mv: int  # [mV] as in the SAMPLE
    flags: int  # the SAMPLE's StatusFlags bits
    wd_mode: int  # ftsm_wd_mode_t
    control_mode: int  # 0 host, 1 MCU
    dac_code: int  # offset binary
    config_version: int  # the configuration in force
    law: FirmwareOutput | None  # MCU mode: what the law computed (an MCU_STATE was sent)


class FirmwareMcu:
    """The compiled `ftsm_mcu_t`: `receive(now_us, bytes)` then `tick(now_us, cart, swing) -> bytes`."""

    def __init__(self, settings: FirmwareMcuSettings, *, library: ctypes.CDLL | None = None) -> None:
        self._lib = library if library is not None else load_library()
        words = (self._lib.ftsm_mcu_sizeof(0) + 7) // 8
        self._mcu = (ctypes.c_double * words)()  # ftsm_mcu_t, 8-byte aligned, owned here
        self._tx = ctypes.create_string_buffer(MCU_TX_CAP)
        self._out = _McuOutput()
        self._status = (ctypes.c_uint32 * 8)()
        self.boot(settings)

    def boot(self, settings: FirmwareMcuSettings) -> None:
        """(Re)start the MCU: `ftsm_mcu_init`; BridgeError with the firmware's message if it refuses."""
        s = settings
        cfg = _McuConfig(s.period_us, s.watchdog_timeout_us, s.host_timeout_us, s.status_period, s.boot_id,
                         s.hw_limit_mv, s.dac_bits, s.dac_full_scale)
        why = self._lib.ftsm_mcu_init(self._mcu, ctypes.byref(cfg))
        if why is not None:
            raise BridgeError(f"firmware MCU refused its settings: {why.decode()}")
        self.settings = settings
        self._counters = self._lib.ftsm_mcu_counters(self._mcu).contents
        self._rx = self._lib.ftsm_mcu_rx_counters(self._mcu).contents

    def receive(self, now_us: int, data: bytes) -> None:
        """Bytes from the host, received at MCU time now_us [µs]."""
        if data:
            self._lib.ftsm_mcu_receive(self._mcu, now_us, data, len(data))

    def tick(self, now_us: int, cart_adc: int, swing_adc: int, interlock: int = 0, *,
             tx_cap: int = MCU_TX_CAP) -> bytes:
        """One period; returns the frames sent (at most tx_cap bytes). `output()` says what was driven."""
        if not 0 <= tx_cap <= MCU_TX_CAP:
            raise BridgeError(f"tx_cap={tx_cap} must be in 0..{MCU_TX_CAP} bytes")
        n = self._lib.ftsm_mcu_tick(self._mcu, now_us, cart_adc, swing_adc, interlock, self._tx, tx_cap,
                                    ctypes.byref(self._out))
        return self._tx.raw[:n]

    @property
    def applied_v(self) -> float:
        """[V] the DAC output of the last tick."""
        return float(self._out.applied_v)

    def output(self) -> FirmwareMcuOutput:
        o = self._out
        law = None
        if o.has_state:
            w = o.law
            law = FirmwareOutput(w.u, w.s1, w.s2, w.S, w.guard, w.x_ref, w.x_ref_dot, w.x_dot, w.theta_dot,
                                 w.voltage_mv)
        return FirmwareMcuOutput(o.applied_v, o.applied_mv, o.flags, o.wd_mode, o.control_mode, o.dac_code,
                                 o.config_version, law)

    @property
    def commands(self) -> int:
        """COMMANDs applied since boot."""
        return int(self._counters.commands)

    @property
    def control_mode(self) -> int:
        return int(self._out.control_mode)

    @property
    def voltage_limit_mv(self) -> int:
        """[mV] the limit in force (after the last tick)."""
        return int(self._out.voltage_limit_mv)

    def counters(self) -> dict[str, int]:
        """`ftsm_mcu_counters_t` since boot."""
        c = self._counters
        return {name: int(getattr(c, name)) for name in MCU_COUNTER_NAMES}

    def rx_counters(self) -> dict[str, int]:
        """The receiver's `ftsm_counters_t` since boot (protocol.DecoderCounters' fields)."""
        r = self._rx
        return {name: int(getattr(r, name)) for name in _RX_COUNTER_NAMES}

    def status(self) -> tuple[int, ...]:
        """The eight counters a STATUS frame would carry now."""
        self._lib.ftsm_mcu_status(self._mcu, ctypes.byref(self._status))
        return tuple(self._status)

    def dac(self, volts: float) -> tuple[float, int]:
        """`ftsm_mcu_dac` with this MCU's DAC: (voltage of the nearest code [V], offset-binary code)."""
        code = ctypes.c_uint32()
        v = self._lib.ftsm_mcu_dac(volts, self.settings.dac_full_scale, self.settings.dac_bits, ctypes.byref(code))
        return float(v), int(code.value)
