"""The simulated vehicle: scenario + true plant + sensors, sampled at a fixed interval.

One source of truth for "what the car's sensors say at sample k", shared by the offline
simulator (`canest.sim.run`) and the plant-emulator ECU (`canest.emulator`), so that a run
over the bus sees exactly the samples `canest simulate` feeds its estimator.

Two paths, one interface (`sample()`):
- the paper's scenarios on the bicycle plant: open loop, the plant integrated from one sample
  to the next as the samples are taken (the behaviour the paper's figures and tests rest on);
- everything else (the scenarios at the limit, any scenario on the MB plant, or a `mounting`
  given): the plant run in closed loop first (`canest.sim.truth.run_truth`, cached for the MB
  plant), then the sensors of `mounting` applied sample by sample. Such a run may end early
  (a spin, a wheel lifting): `n` is then the samples up to there and `ended` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canest.core.model import lateral_forces
from canest.core.params import DEG, Params
from canest.sim.car import SATURATED, SATURATED_UTIL, G
from canest.sim.plant import Plant
from canest.sim.plants import PlantSpec
from canest.sim.scenarios import Scenario
from canest.sim.sensors import (
    Mounting,
    SensorModel,
    default_mounting,
    mounted_sensors,
    sensor_site,
)
from canest.sim.truth import Progress, TruthRun, run_truth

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
    ay_true: float = math.nan  # m/s², specific force at the CG, v̇_y + V_x·r + g·sin θ (bank θ)
    roll: float = 0.0  # rad, body roll (positive right side down)
    mu: float = math.nan  # -, the road's friction
    util_f: float = math.nan  # -, front axle |F_y| / (μ_peak·static axle load)
    util_r: float = math.nan  # -, rear axle
    limit: int = 0  # `canest.sim.car` limit flags


class VehicleSim:
    """Samples k = 0, 1, ..., n−1 at t = k·dt.

    `plant` picks the plant (default: the bicycle of `params.vehicle`), `mounting` the sensors
    of a closed-loop run (default: `default_mounting(plant.kind)`); `progress` reports the
    closed-loop plant run, which happens here, before the first sample.
    """

    def __init__(
        self,
        scenario: Scenario,
        params: Params,
        dt: float,
        seed: int = 0,
        plant: PlantSpec | None = None,
        mounting: Mounting | None = None,
        progress: Progress | None = None,
    ) -> None:
        self.scenario = scenario
        self.dt = dt
        self.spec = plant or PlantSpec()
        self.n = round(scenario.duration / dt)
        self.k = 0
        self.truth: TruthRun | None = None
        self.ended: str | None = None
        if self.spec.kind == "bicycle" and scenario.maneuver is None and mounting is None:
            self.sensors = SensorModel(params.sensors, self.n, dt, seed)
            self.plant = Plant(params.vehicle)
            self._sub = max(1, round(dt / PLANT_DT))
            self._h = dt / self._sub
            self._s = 0.0  # m travelled (the bank's argument)
            return
        self.mounting = mounting or default_mounting(self.spec.kind)
        # The noise is drawn for the scenario's full length, so a seed means the same noise
        # whether or not the run ends early.
        self.sensors = SensorModel(mounted_sensors(params.sensors, self.mounting), self.n, dt, seed)
        self.truth = run_truth(scenario, self.spec, dt, params.vehicle, progress)
        self._delta = self.truth.columns["delta"]
        self.n = self.truth.n
        self.ended = self.truth.ended

    def sample(self) -> Sample:
        """The sample at t = k·dt (the plant's current state), then advance to k+1."""
        if self.truth is not None:
            return self._sample_truth()
        sc, k = self.scenario, self.k
        t = k * self.dt
        vx = sc.vx(t)
        steer = sc.steer(t)
        delta = steer / sc.steering_ratio
        seg = sc.segment_at(t)
        cf, cr = seg.cf, seg.cr
        plant = self.plant
        banked = sc.bank is not None
        ay = plant.accel(vx, delta, cf, cr, sc.bank_at(t, self._s) if banked else 0.0)
        r_m, ay_m, vx_m, steer_m = self.sensors.measure(min(k, self.n - 1), plant.r, ay, vx, steer)
        out = Sample(
            t, r_m, ay_m, vx_m, steer_m, vx, delta, plant.vy, plant.r, cf, cr, ay_true=ay, mu=seg.mu
        )
        if vx >= plant.v_dynamic:
            v = plant.vehicle
            fyf, fyr = lateral_forces(plant.vy, plant.r, vx, delta, cf / DEG, cr / DEG, v.lf, v.lr)
            wb = v.lf + v.lr
            out.util_f = abs(fyf) / (seg.mu * v.m * G * v.lr / wb)
            out.util_r = abs(fyr) / (seg.mu * v.m * G * v.lf / wb)
            out.limit = SATURATED if max(out.util_f, out.util_r) >= SATURATED_UTIL else 0
        h = self._h
        for j in range(self._sub):
            # Inputs at the middle of each plant step: holding them from the start of the step
            # would act like a 0.5 ms input delay, which biases a model-based estimate.
            tm = t + (j + 0.5) * h
            cfj, crj = sc.road(tm)
            vxj = sc.vx(tm)
            if banked:
                plant.step(
                    h, vxj, sc.steer(tm) / sc.steering_ratio, cfj, crj, sc.bank_at(tm, self._s)
                )
                self._s += h * abs(vxj)
            else:
                plant.step(h, vxj, sc.steer(tm) / sc.steering_ratio, cfj, crj)
        self.k = k + 1
        return out

    def _sample_truth(self) -> Sample:
        tr = self.truth
        assert tr is not None
        k = self.k
        m = self.mounting
        cols = tr.columns
        r = float(cols["r"][k])
        roll = float(cols["roll"][k])
        r_site, ay_site = sensor_site(
            m,
            float(cols["ay"][k]),
            r,
            float(cols["rdot"][k]),
            roll,
            float(cols["roll_rate"][k]),
            float(cols["roll_acc"][k]),
        )
        vx = float(cols["vx"][k])
        vx_site = float(cols["vx_wheels"][k]) if m.speed == "wheels" else vx
        delta = float(cols["delta"][k])
        ratio = self.scenario.steering_ratio
        steer_site = ratio * self._delta_at(k - m.steer_latency / self.dt)
        r_m, ay_m, vx_m, steer_m = self.sensors.measure(k, r_site, ay_site, vx_site, steer_site)
        self.k = k + 1
        return Sample(
            k * self.dt,
            r_m,
            ay_m,
            vx_m,
            steer_m,
            vx,
            delta,
            float(cols["vy"][k]),
            r,
            float(cols["cf"][k]),
            float(cols["cr"][k]),
            ay_true=float(cols["ay"][k]),
            roll=roll,
            mu=float(cols["mu"][k]),
            util_f=float(cols["util_f"][k]),
            util_r=float(cols["util_r"][k]),
            limit=int(tr.flags[k]),
        )

    def _delta_at(self, pos: float) -> float:
        """The true front-wheel angle at fractional sample index pos (held before the start)."""
        delta = self._delta
        if pos <= 0.0:
            return float(delta[0])
        i = int(pos)
        frac = pos - i
        if frac == 0.0 or i + 1 >= len(delta):
            return float(delta[min(i, len(delta) - 1)])
        return float(delta[i] + frac * (delta[i + 1] - delta[i]))
