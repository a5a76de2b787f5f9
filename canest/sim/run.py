"""Run a scenario through the plant, the sensor model and an estimator, recording everything.

The simulator feeds the estimator exactly as the service does: one sample of each input per
fixed step dt (the sensors are sampled at the estimator's rate); the plant integrates with RK4
between samples (`canest.sim.vehicle`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from canest.core.estimator import Estimator
from canest.core.params import Params
from canest.sim.scenarios import Scenario
from canest.sim.sensors import BIAS, NOISE_LEVELS
from canest.sim.vehicle import VehicleSim

Progress = Callable[[int, int], None]  # (steps done, steps total)


@dataclass
class SimTrace:
    """Every signal of a run, one row per estimator step (numpy arrays of length `steps`)."""

    scenario: Scenario
    dt: float
    t: np.ndarray  # s
    vx: np.ndarray  # m/s, true
    delta: np.ndarray  # rad, true front-wheel angle
    steer_meas: np.ndarray  # rad, steering angle as the sensor reports it
    r_meas: np.ndarray  # rad/s
    ay_meas: np.ndarray  # m/s²
    vy_true: np.ndarray  # m/s
    r_true: np.ndarray  # rad/s
    cf_true: np.ndarray  # N/deg per tire
    cr_true: np.ndarray
    vy_est: np.ndarray
    r_est: np.ndarray
    cf_est: np.ndarray
    cr_est: np.ndarray
    status: np.ndarray  # int, Status bits
    step_us: float  # µs, mean wall time of one estimator step

    @property
    def steps(self) -> int:
        return len(self.t)


def sim_params(dt: float, noise: str, bias: bool, nominal: str) -> Params:
    """The parameters of a simulator run: `noise` (a `NOISE_LEVELS` name), `bias` (`BIAS`),
    `nominal` "paper" (m0, Iz0 as printed) or "exact" (the plant's m, Iz)."""
    sensors = NOISE_LEVELS[noise]
    if bias:
        sensors = replace(sensors, **BIAS)
    params = Params(dt=dt, sensors=sensors)
    return params.with_exact_nominal() if nominal == "exact" else params


def simulate(scenario: Scenario, estimator: Estimator, params: Params, seed: int = 0,
             progress: Progress | None = None, steering_ratio: float | None = None) -> SimTrace:
    """Run `scenario` for its duration at the estimator's dt (params.dt).

    `steering_ratio` is the ratio the estimator's input mapping assumes (default: the
    scenario's own, i.e. a correctly configured car).
    """
    dt = params.dt
    car = VehicleSim(scenario, params, dt, seed)
    n = car.n
    est_ratio = scenario.steering_ratio if steering_ratio is None else steering_ratio
    names = ("t", "vx", "delta", "steer_meas", "r_meas", "ay_meas", "vy_true", "r_true",
             "cf_true", "cr_true", "vy_est", "r_est", "cf_est", "cr_est")
    cols = {name: np.zeros(n) for name in names}
    status = np.zeros(n, dtype=np.int64)
    spent = 0.0
    every = max(1, n // 200)
    clock = time.perf_counter
    for k in range(n):
        s = car.sample()
        t0 = clock()
        word = estimator.step(s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / est_ratio)
        spent += clock() - t0
        for name, value in (
            ("t", s.t), ("vx", s.vx), ("delta", s.delta), ("steer_meas", s.steer_meas),
            ("r_meas", s.r_meas), ("ay_meas", s.ay_meas), ("vy_true", s.vy_true),
            ("r_true", s.r_true), ("cf_true", s.cf_true), ("cr_true", s.cr_true),
            ("vy_est", estimator.vy), ("r_est", estimator.r), ("cf_est", estimator.cf),
            ("cr_est", estimator.cr),
        ):
            cols[name][k] = value
        status[k] = word
        if progress is not None and (k % every == 0 or k == n - 1):
            progress(k + 1, n)
    return SimTrace(scenario=scenario, dt=dt, status=status, step_us=spent / max(n, 1) * 1e6,
                    **cols)
