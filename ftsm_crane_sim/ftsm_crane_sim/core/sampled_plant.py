"""The simulated crane as a sampled system, the way the simulator node plays it.

Sample k is taken at t_k = k dt (stamped in whole nanoseconds, so stamps never drift): positions
through the sensor model when it is enabled, true velocities. The command u_k that answers sample
k is then held over [t_k, t_k + dt) by `step`. This is the order of `simulator.simulate`, so a
lockstep run over ROS reproduces it sample for sample (same noise stream for the same seed).
"""

from __future__ import annotations

from dataclasses import dataclass

from ftsm_crane_control.core.model import CraneParams
from ftsm_crane_sim.core import kernel
from ftsm_crane_sim.core.plant import Plant, PlantOptions, PlantState
from ftsm_crane_sim.core.sensors import SensorNoise, SensorOptions
from ftsm_crane_sim.errors import SimError

__all__ = ["Sample", "SampledPlant"]

@dataclass(frozen=True)
class Sample:
    k: int
    stamp_ns: int  # k * dt [ns]
    x: float  # measured cart position [m]
    theta: float  # measured swing [rad]
    x_dot: float  # true cart velocity [m/s]
    theta_dot: float  # true swing rate [rad/s]


class SampledPlant:
    def __init__(
        self,
        crane: CraneParams,
        options: PlantOptions,
        sensors: SensorOptions,
        *,
        dt: float,
        substeps: int = 1,
        x0: float = 0.0,
        theta0: float = 0.0,
        seed: int = 0,
    ) -> None:
        dt_ns = round(dt * 1e9)
        if dt_ns < 1000 or abs(dt * 1e9 - dt_ns) > 1e-3:
            raise SimError(f"dt must be a whole number of nanoseconds and at least 1 us, got {dt!r} s")
        self.dt = dt
        self.dt_ns = dt_ns
        self.x0 = x0
        self.theta0 = theta0
        self.seed = seed
        kernel.warm_up()  # load the compiled plant now, not inside the first sample period
        self.sensors = sensors
        self._packed_sensors = sensors.packed()
        self.plant = Plant(crane, options, dt=dt, substeps=substeps, state=PlantState(x=x0, theta=theta0))
        self.k = 0
        self._noise = SensorNoise(seed, sensors.noise_counts)

    @property
    def t(self) -> float:
        """Sim time of the current sample [s]."""
        return self.k * self.dt

    @property
    def state(self) -> PlantState:
        return self.plant.state

    def sample(self) -> Sample:
        """Measure sample k (draws its sensor noise: call once per k)."""
        X = self.plant.raw_state
        x, theta = float(X[kernel.X_X]), float(X[kernel.X_TH])
        sens = self.sensors
        if sens.enabled:
            nx, nt = self._noise.next() if sens.noise_counts > 0.0 else (0.0, 0.0)
            x, theta = kernel.measure(self._packed_sensors, x, theta, nx, nt)
        return Sample(self.k, self.k * self.dt_ns, x, theta, float(X[kernel.X_XD]), float(X[kernel.X_THD]))

    def step(self, u: float) -> None:
        """Hold u [V] over [t_k, t_k + dt); the next sample is k + 1."""
        self.plant.step(u)
        self.k += 1

    def reset(self) -> None:
        """Back to the initial state at k = 0, with the noise stream restarted from the seed."""
        self.plant.reset(PlantState(x=self.x0, theta=self.theta0))
        self.k = 0
        self._noise.reset()

    def reconfigure(self, crane: CraneParams, options: PlantOptions, sensors: SensorOptions) -> None:
        """New plant constants and options from the current state and time on."""
        old = self.plant
        self.plant = Plant(crane, options, dt=self.dt, substeps=old.substeps, state=old.state)
        self.plant.t = old.t
        self.sensors = sensors
        self._packed_sensors = sensors.packed()
        if sensors.noise_counts != self._noise.sigma:
            self._noise.sigma = sensors.noise_counts
