"""The serial bridge without ROS: its settings, and MCU samples turned into joint states.

Positions come from the raw ADC counts through the potentiometer calibration of eq. 41,
`raw = zeta1 q + zeta2`, inverted (`ftsm_crane_control.core.calibration.Potentiometer`); velocities from the
positions by backward difference and a first-order low-pass (paper sec. 5.1,
`VelocityEstimator`), with the true sample spacing from the MCU clock. Stamps are the MCU's
sample times mapped onto the host clock (`link.ClockMapper`), made strictly increasing.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from ftsm_crane_bridge.core.protocol import StatusFlags
from ftsm_crane_bridge.core.session import LinkConfig, ReceivedSample
from ftsm_crane_bridge.core.watchdog import DEFAULT_TIMEOUT_US
from ftsm_crane_bridge.errors import BridgeError
from ftsm_crane_control.core.calibration import CART_POT, SWING_POT, Potentiometer
from ftsm_crane_control.core.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.core.interface import CART_JOINT, SWING_JOINT
from ftsm_crane_control.core.schema import check_joint_names

if TYPE_CHECKING:
    from ftsm_crane_control.core.config import ControllerNodeSettings

__all__ = ["BridgeSettings", "JointSample", "SampleConverter", "CALIBRATION_KEYS", "ControlOn", "mcu_configuration"]

_LINK = LinkConfig()
_MAX_GAP_PERIODS = 20  # a longer hole in the samples restarts the velocity estimate
_MIN_STAMP_STEP_NS = 1000  # stamps advance by at least 1 µs

CALIBRATION_KEYS = ("cart_gain", "cart_offset", "swing_gain", "swing_offset")  # written by ftsm-crane calibrate


class ControlOn(enum.Enum):
    """Where the loop closes (parameter control_on)."""

    HOST = "host"  # the controller node computes voltage_cmd, the bridge forwards it as COMMANDs
    MCU = "mcu"  # the MCU runs the firmware law; the bridge sends its configuration and targets and observes


def mcu_configuration(settings: BridgeSettings, controller_params: str, swing_limit: float
                      ) -> tuple[tuple[float, ...], ControllerNodeSettings]:
    """The numbers the MCU law is configured with (firmware.CONFIG_FIELDS) from a controller parameter
    file ("" = the controller's defaults) and the bridge's calibration and period; BridgeError / ControlError
    name what is wrong."""
    from ftsm_crane_bridge.core.firmware import FirmwareLawSettings, config_values  # mcu mode only: not at host start
    from ftsm_crane_control.core.config import CONTROLLER_SCHEMA

    values = CONTROLLER_SCHEMA.read_file(controller_params) if controller_params else {}
    cfg, node = CONTROLLER_SCHEMA.load(values, source=controller_params or "the controller defaults")
    law = FirmwareLawSettings(controller=cfg, track_min=node.track_min, track_max=node.track_max,
                              swing_limit=swing_limit, velocity=VelocitySource.ESTIMATED,
                              ts=settings.sample_period_us * 1e-6, velocity_cutoff_hz=node.velocity_cutoff_hz,
                              trapezoid_t1=node.trapezoid_t1, trapezoid_t2=node.trapezoid_t2)
    if cfg.u_max > settings.link_config.voltage_limit:
        raise BridgeError(f"u_max={cfg.u_max} V of {controller_params or 'the controller defaults'} is above the "
                          f"bridge's voltage limit {settings.link_config.voltage_limit} V (voltage_min/max): the MCU "
                          "would refuse it; lower u_max or raise the limit")
    return config_values(law, settings.cart, settings.swing), node


@dataclass(frozen=True)
class BridgeSettings:
    """Everything the bridge needs besides ROS plumbing; names are its parameter names."""

    port: str = _LINK.port
    baud: int = _LINK.baud
    sample_period_us: int = _LINK.sample_period_us
    # the shipped calibration, the simulator's too: the bridge's defaults match the virtual MCU
    cart_gain: float = CART_POT.gain  # zeta1 of the cart potentiometer [counts/m]
    cart_offset: float = CART_POT.offset  # zeta2 [counts]
    swing_gain: float = SWING_POT.gain  # zeta1 of the swing potentiometer [counts/rad]
    swing_offset: float = SWING_POT.offset  # zeta2 [counts]
    velocity_cutoff_hz: float = 50.0  # low-pass of the differentiated positions [Hz]
    cart_joint: str = CART_JOINT
    swing_joint: str = SWING_JOINT
    voltage_min: float = _LINK.voltage_min  # [V]
    voltage_max: float = _LINK.voltage_max  # [V]
    command_timeout: float = _LINK.command_timeout  # [s]
    late_threshold: float = _LINK.late_threshold  # [s]
    hello_interval: float = _LINK.hello_interval  # [s]
    handshake_timeout: float = _LINK.handshake_timeout  # [s]
    heartbeat_period: float = _LINK.heartbeat_period  # [s]
    sample_timeout: float = _LINK.sample_timeout  # [s]
    reconnect_min: float = _LINK.reconnect_min  # [s]
    reconnect_max: float = _LINK.reconnect_max  # [s]
    mcu_watchdog_timeout: float = DEFAULT_TIMEOUT_US / 1e6  # the MCU's command watchdog [s] (firmware: 50 ms)
    adc_bits: int = _LINK.adc_bits  # the MCU converter's resolution: larger counts are dropped as corrupt
    auto_rearm: bool = _LINK.auto_rearm  # resume commanding after a link loss without ~/rearm

    def __post_init__(self) -> None:
        for name, unit in (("cart_gain", "counts per metre"), ("swing_gain", "counts per radian")):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v != 0.0):
                raise BridgeError(f"{name} must be a finite, non-zero number of {unit} (zeta1 of eq. 41; "
                                 f"`ftsm-crane calibrate` fits it), got {v!r}")
        for name in ("cart_offset", "swing_offset"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise BridgeError(f"{name} must be a finite number of counts (zeta2 of eq. 41), got {v!r}")
        link = self.link_config  # validates the serial settings and timers
        wd = self.mcu_watchdog_timeout
        if not (isinstance(wd, (int, float)) and math.isfinite(wd) and wd > 0.0):
            raise BridgeError(f"mcu_watchdog_timeout must be the MCU's watchdog timeout in s (firmware: "
                              f"{DEFAULT_TIMEOUT_US * 1e-6:g}), got {wd!r}")
        if self.command_timeout >= wd:
            raise BridgeError(
                f"command_timeout={self.command_timeout} s must be below the MCU's command watchdog "
                f"({wd * 1e3:g} ms, mcu_watchdog_timeout), so the bridge sends 0 V before the MCU trips; "
                f"e.g. {0.8 * wd:g}")
        fc = self.velocity_cutoff_hz
        nyquist = 0.5e6 / link.sample_period_us
        if not (isinstance(fc, (int, float)) and math.isfinite(fc) and 0.0 < fc < nyquist):
            raise BridgeError(f"velocity_cutoff_hz must be in (0, {nyquist:g}) Hz, below the Nyquist frequency "
                             f"of the {link.sample_period_us} µs sampling, got {fc!r}")
        check_joint_names(self.cart_joint, self.swing_joint)

    @property
    def link_config(self) -> LinkConfig:
        names = {f.name for f in fields(LinkConfig)}
        return LinkConfig(**{f.name: getattr(self, f.name) for f in fields(self) if f.name in names})

    @property
    def cart(self) -> Potentiometer:
        return Potentiometer(float(self.cart_gain), float(self.cart_offset))

    @property
    def swing(self) -> Potentiometer:
        return Potentiometer(float(self.swing_gain), float(self.swing_offset))


@dataclass(frozen=True, slots=True)
class JointSample:
    """One MCU sample in SI units."""

    stamp_ns: int  # sample time on the host monotonic clock [ns], strictly increasing
    x: float  # cart position [m]
    theta: float  # swing [rad]
    x_dot: float  # estimated [m/s]
    theta_dot: float  # estimated [rad/s]
    applied_voltage: float  # what the MCU applied this period [V]
    flags: StatusFlags


class SampleConverter:
    """Counts -> positions -> estimated velocities, with monotonic stamps."""

    def __init__(self, settings: BridgeSettings) -> None:
        self._settings = settings
        self._cart = settings.cart
        self._swing = settings.swing
        self._est_x, self._est_th = self._estimators(settings)
        self._last_stamp: int | None = None
        self._last_mcu_ns: int | None = None
        self._last_rx_ns: int | None = None
        self.stamps_adjusted = 0  # stamps moved forward to stay increasing
        self.estimator_resets = 0  # velocity estimates restarted after a hole in the samples

    @staticmethod
    def _estimators(s: BridgeSettings) -> tuple[VelocityEstimator, VelocityEstimator]:
        ts = s.sample_period_us * 1e-6
        return VelocityEstimator(ts, s.velocity_cutoff_hz), VelocityEstimator(ts, s.velocity_cutoff_hz)

    def reconfigure(self, settings: BridgeSettings) -> None:
        """New calibration or filter from the next sample on."""
        old, self._settings = self._settings, settings
        self._cart, self._swing = settings.cart, settings.swing
        if (old.velocity_cutoff_hz, old.sample_period_us) != (settings.velocity_cutoff_hz, settings.sample_period_us):
            self._est_x, self._est_th = self._estimators(settings)

    def convert(self, rx: ReceivedSample) -> JointSample:
        s = rx.sample
        x = self._cart.from_raw(s.cart_adc)
        theta = self._swing.from_raw(s.swing_adc)
        # Sample spacing: the MCU clock within a session; across a restart only the receive times compare.
        if rx.new_session or self._last_mcu_ns is None:
            h_ns = None if self._last_rx_ns is None else rx.rx_ns - self._last_rx_ns
        else:
            h_ns = rx.mcu_ns - self._last_mcu_ns
        self._last_mcu_ns, self._last_rx_ns = rx.mcu_ns, rx.rx_ns
        period_ns = self._settings.sample_period_us * 1000
        if h_ns is None or not 0 < h_ns <= _MAX_GAP_PERIODS * period_ns:
            if h_ns is not None:
                self.estimator_resets += 1
            self._est_x.reset()
            self._est_th.reset()
            h = None
        else:
            h = h_ns * 1e-9
        x_dot = self._est_x.update(x, h)
        theta_dot = self._est_th.update(theta, h)
        stamp = rx.host_ns
        last = self._last_stamp
        if last is not None and stamp < last + _MIN_STAMP_STEP_NS:
            stamp = last + _MIN_STAMP_STEP_NS
            self.stamps_adjusted += 1
        self._last_stamp = stamp
        return JointSample(stamp, x, theta, x_dot, theta_dot, s.applied_voltage, s.flags)
