"""The simulated vehicle: scenario + true plant + sensors, sampled at a fixed interval.

One source of truth for "what the car's sensors say at sample k", shared by the offline
simulator (`canest.sim.run`) and the plant-emulator ECU (`canest.emulator`), so that a run
over the bus sees exactly the samples `canest simulate` feeds its estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

from canest.core.params import Params
from canest.sim.plant import Plant
from canest.sim.scenarios import Scenario
from canest.sim.sensors import SensorModel

PLANT_DT = 0.001  # s, the plant's RK4 step (or the sample interval, if smaller)


@dataclass
class Sample:
    """One sample instant: what the sensors report and what is true."""

    t: float  # s
    r_meas: float  # rad/s
    ay_meas: float  # m/s²
    vx_meas: float  # m/s
    steer_meas: float  # rad, as the steering sensor reports it (see Scenario.steering_ratio)
    vx: float  # m/s, true
    delta: float  # rad, true front-wheel angle
    vy_true: float  # m/s
    r_true: float  # rad/s
    cf_true: float  # N/deg per tire
    cr_true: float  # N/deg per tire


class VehicleSim:
    """Samples k = 0, 1, ... at t = k·dt; the plant integrates from one sample to the next."""

    def __init__(self, scenario: Scenario, params: Params, dt: float, seed: int = 0) -> None:
        self.scenario = scenario
        self.dt = dt
        self.n = round(scenario.duration / dt)
        self.sensors = SensorModel(params.sensors, self.n, dt, seed)
        self.plant = Plant(params.vehicle)
        self._sub = max(1, round(dt / PLANT_DT))
        self._h = dt / self._sub
        self.k = 0

    def sample(self) -> Sample:
        """The sample at t = k·dt (the plant's current state), then advance the plant to k+1."""
        sc, k = self.scenario, self.k
        t = k * self.dt
        vx = sc.vx(t)
        steer = sc.steer(t)
        delta = steer / sc.steering_ratio
        cf, cr = sc.road(t)
        plant = self.plant
        r_m, ay_m, vx_m, steer_m = self.sensors.measure(
            min(k, self.n - 1), plant.r, plant.accel(vx, delta, cf, cr), vx, steer)
        out = Sample(t, r_m, ay_m, vx_m, steer_m, vx, delta, plant.vy, plant.r, cf, cr)
        h = self._h
        for j in range(self._sub):
            # Inputs at the middle of each plant step: holding them from the start of the step
            # would act like a 0.5 ms input delay, which biases a model-based estimate.
            tm = t + (j + 0.5) * h
            cfj, crj = sc.road(tm)
            plant.step(h, sc.vx(tm), sc.steer(tm) / sc.steering_ratio, cfj, crj)
        self.k = k + 1
        return out
