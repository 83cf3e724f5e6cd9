"""Closed-loop simulation in one process: sensors -> control loop -> plant, one control period a step.

Sample k happens at t_k = k dt (stamped in whole ns, as the simulator node stamps it): the plant
is measured, the control loop (ftsm_crane_control.core.loop, the controller node's own step) computes
u_k, and u_k is held over [t_k, t_k + dt). The whole run is one call of the compiled
`ftsm_crane_sim.core.kernel.run_member`; `simulate_batch` runs the same function per member.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.core.estimation import VelocitySource
from ftsm_crane_control.core.law import ControllerConfig, Guard, pack_law
from ftsm_crane_control.core.loop import COUNTER_NAMES, LoopConfig, pack_loop, ref_code
from ftsm_crane_control.core.metrics import Metrics, compute_metrics
from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_control.core.reference import ReferenceKind
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.core.config import check_initial, check_period, check_substeps
from ftsm_crane_sim.core.plant import PlantOptions, pack_plant
from ftsm_crane_sim.core.sensors import SensorNoise, SensorOptions
from ftsm_crane_sim.errors import SimError

__all__ = ["VelocitySource", "Scenario", "SimResult", "simulate", "CSV_COLUMNS"]

CSV_COLUMNS = ("t", "x", "theta", "x_dot", "theta_dot", "u", "x_ref", "s1", "s2", "S")
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: controller, plant (may differ from the controller's model), reference."""

    controller: ControllerConfig = ControllerConfig()
    plant_crane: CraneParams = CraneParams()
    plant: PlantOptions = PlantOptions()
    sensors: SensorOptions = SensorOptions()
    reference: ReferenceKind = ReferenceKind.STEP
    target: float = 1.5  # [m]
    x0: float = 0.0  # initial cart position [m]
    theta0: float = 0.0  # initial swing [rad]
    duration: float = 10.0  # [s]
    dt: float = 1e-3  # control period [s]
    substeps: int = 1  # RK4 steps per control period
    seed: int = 0  # sensor-noise seed
    velocity: VelocitySource = VelocitySource.MEASURED
    velocity_cutoff_hz: float = 50.0  # low-pass cutoff of the velocity estimate [Hz]
    trapezoid_t1: float = 1.5  # [s] (Table 3)
    trapezoid_t2: float = 3.5  # [s] (Table 3)
    # the control loop's guards (ftsm_crane_control.core.loop.LoopConfig); the track is unlimited here
    track_min: float = -math.inf  # [m]
    track_max: float = math.inf  # [m]
    swing_limit: float = 1.0  # [rad]
    x_dot_limit: float = 5.0  # [m/s]
    theta_dot_limit: float = 10.0  # [rad/s]
    stamp_jump_limit: float = 10.0  # [s]

    def __post_init__(self) -> None:
        if not math.isfinite(self.target):
            raise SimError(f"target must be finite, got {self.target!r}")
        check_initial(self.x0, self.theta0)
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise SimError(f"duration must be > 0 s, got {self.duration!r}")
        check_period(self.dt)
        check_substeps(self.substeps)
        if not isinstance(self.reference, ReferenceKind):
            object.__setattr__(self, "reference", ReferenceKind(self.reference))
        if not isinstance(self.velocity, VelocitySource):
            object.__setattr__(self, "velocity", VelocitySource(self.velocity))

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def dt_ns(self) -> int:
        """The control period in whole nanoseconds, as samples are stamped."""
        return int(round(self.dt * 1e9))

    def loop_config(self) -> LoopConfig:
        """The control loop's settings for this run (raises ValueError when they are inconsistent)."""
        return LoopConfig(dt=self.dt, velocity=self.velocity, velocity_cutoff_hz=self.velocity_cutoff_hz,
                          track_min=self.track_min, track_max=self.track_max, swing_limit=self.swing_limit,
                          x_dot_limit=self.x_dot_limit, theta_dot_limit=self.theta_dot_limit,
                          stamp_jump_limit=self.stamp_jump_limit, trapezoid_t1=self.trapezoid_t1,
                          trapezoid_t2=self.trapezoid_t2)

    def packed(self) -> tuple[F64, F64, F64, F64, F64]:
        """(law, loop, plant, sensors, initial state and move) as the compiled kernel takes them."""
        init = np.array([self.x0, self.theta0, ref_code(self.reference), self.target])
        return (pack_law(self.controller), pack_loop(self.loop_config()),
                pack_plant(self.plant_crane, self.plant, self.dt, self.substeps), self.sensors.packed(), init)

    def noise(self) -> F64:
        """ADC noise per sample, (steps + 1, 2) [counts], or (0, 2) when there is none."""
        if self.sensors.enabled and self.sensors.noise_counts > 0.0:
            return SensorNoise.block(self.seed, self.sensors.noise_counts, self.steps + 1)
        return np.zeros((0, 2))


@dataclass
class SimResult:
    """One run: the signals sampled at t (each an array of steps + 1), its guards and counters."""

    scenario: Scenario
    t: F64  # sample times [s]
    x: F64  # [m]
    theta: F64  # [rad]
    x_dot: F64  # [m/s]
    theta_dot: F64  # [rad/s]
    u: F64  # commanded voltage [V]
    x_ref: F64  # [m]
    s1: F64
    s2: F64
    S: F64
    guards: dict[str, int] = field(default_factory=dict)  # samples per fired guard combination
    counters: dict[str, int] = field(default_factory=dict)  # the control loop's counters

    def columns(self) -> dict[str, F64]:
        return {name: getattr(self, name) for name in CSV_COLUMNS}

    @cached_property
    def metrics(self) -> Metrics:
        """Settling time, peaks, ISE, ITSE, ... of this run (ftsm_crane_control.core.metrics)."""
        sc = self.scenario
        return compute_metrics(self.t, self.x, self.theta, self.x_dot, self.u, self.x_ref, target=sc.target,
                               start=sc.x0)

    def to_csv(self, path: str | Path) -> None:
        cols = self.columns()
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for row in zip(*cols.values(), strict=False):
                w.writerow(f"{v:.9g}" for v in row)


def result_from(sc: Scenario, out: F64, counts: npt.NDArray[np.int64], guards: npt.NDArray[np.int64]) -> SimResult:
    """A SimResult from run_member's outputs (shared by simulate and BatchResult.member)."""
    cols = {name: out[:, i].copy() for i, name in enumerate(CSV_COLUMNS)}
    fired = {Guard(int(g)).describe(): int(guards[g]) for g in np.flatnonzero(guards)}
    return SimResult(scenario=sc, guards=fired, counters=dict(zip(COUNTER_NAMES, map(int, counts), strict=True)),
                     **cols)


def simulate(sc: Scenario) -> SimResult:
    """Run the scenario; deterministic for a given scenario (noise from `seed`)."""
    L, C, P, Q, init = sc.packed()
    n = sc.steps
    out = np.empty((n + 1, kernel.OUT_COLUMNS))
    counts = kernel.counter_array()
    guards = np.zeros(kernel.GUARD_COMBINATIONS, dtype=np.int64)
    kernel.run_member(L, C, P, Q, init, n, sc.dt_ns, sc.noise(), True, out, np.zeros(kernel.SUMMARY_SIZE),
                      counts, guards)
    return result_from(sc, out, counts, guards)
