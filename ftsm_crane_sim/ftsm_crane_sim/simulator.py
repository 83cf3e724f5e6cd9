"""Closed-loop simulation in one process: sensors -> controller -> plant, one control period a step.

Sample k happens at t_k = k dt: the plant is measured, the controller computes u_k, and u_k is
held over [t_k, t_k + dt). The ROS nodes in lockstep mode follow exactly this order.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ftsm_crane_control.estimation import VelocityEstimator, VelocitySource
from ftsm_crane_control.law import ControllerConfig, Guard, SlidingModeController
from ftsm_crane_control.model import CraneParams
from ftsm_crane_control.reference import ReferenceKind, make_reference
from ftsm_crane_sim.config import check_initial, check_period, check_substeps
from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.plant import Plant, PlantOptions, PlantState
from ftsm_crane_sim.sensors import SensorOptions

__all__ = ["VelocitySource", "Scenario", "SimResult", "simulate", "CSV_COLUMNS"]

CSV_COLUMNS = ("t", "x", "theta", "x_dot", "theta_dot", "u", "x_ref", "s1", "s2", "S")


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


@dataclass
class SimResult:
    scenario: Scenario
    t: npt.NDArray[np.float64]
    x: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    x_dot: npt.NDArray[np.float64]
    theta_dot: npt.NDArray[np.float64]
    u: npt.NDArray[np.float64]
    x_ref: npt.NDArray[np.float64]
    s1: npt.NDArray[np.float64]
    s2: npt.NDArray[np.float64]
    S: npt.NDArray[np.float64]
    guards: dict[str, int] = field(default_factory=dict)  # samples per fired guard

    def columns(self) -> dict[str, npt.NDArray[np.float64]]:
        return {name: getattr(self, name) for name in CSV_COLUMNS}

    def to_csv(self, path: str | Path) -> None:
        cols = self.columns()
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for row in zip(*cols.values(), strict=False):
                w.writerow(f"{v:.9g}" for v in row)


def simulate(sc: Scenario) -> SimResult:
    """Run the scenario; deterministic for a given scenario (noise from `seed`)."""
    ctrl = SlidingModeController(sc.controller)
    plant = Plant(sc.plant_crane, sc.plant, dt=sc.dt, substeps=sc.substeps,
                  state=PlantState(x=sc.x0, theta=sc.theta0))
    ref = make_reference(sc.reference, sc.x0, sc.target, 0.0, t1=sc.trapezoid_t1, t2=sc.trapezoid_t2)
    n = sc.steps
    sens = sc.sensors
    if sens.enabled:
        noise = np.random.default_rng(sc.seed).normal(0.0, sens.noise_counts, size=(n + 1, 2)).tolist()
    est_x = VelocityEstimator(sc.dt, sc.velocity_cutoff_hz)
    est_th = VelocityEstimator(sc.dt, sc.velocity_cutoff_hz)
    estimate = sc.velocity is VelocitySource.ESTIMATED
    rows: list[tuple[float, ...]] = []
    guard_counts: dict[Guard, int] = {}
    dt = sc.dt
    for k in range(n + 1):
        t = k * dt
        st = plant.state
        if sens.enabled:
            xm, thm = sens.measure(st.x, st.theta, *noise[k])
        else:
            xm, thm = st.x, st.theta
        if estimate:
            xdm, thdm = est_x.update(xm), est_th.update(thm)
        else:
            xdm, thdm = st.x_dot, st.theta_dot
        xr, vr, ar = ref(t)
        out = ctrl.compute(xm, thm, xdm, thdm, xr, vr, ar)
        if out.guard:
            guard_counts[out.guard] = guard_counts.get(out.guard, 0) + 1
        rows.append((t, st.x, st.theta, st.x_dot, st.theta_dot, out.u, xr, out.s1, out.s2, out.S))
        if k < n:
            plant.step(out.u)
    data = np.array(rows, dtype=float)
    cols = {name: data[:, i].copy() for i, name in enumerate(CSV_COLUMNS)}
    return SimResult(scenario=sc, guards={g.describe(): c for g, c in guard_counts.items()}, **cols)
