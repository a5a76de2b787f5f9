"""Run a scenario through the plant, the sensor model and an estimator, recording everything.

The simulator feeds the estimator exactly as the service does: one sample of each input per
fixed step dt (the sensors are sampled at the estimator's rate); the plant integrates with RK4
between samples (`canest.sim.vehicle`). `plant` picks the bicycle or the MB plant
(`canest.sim.plants.PlantSpec`), `mounting` the sensors of a closed-loop run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from canest.core.estimator import Estimator
from canest.core.params import Nominal, Params, Vehicle
from canest.sim.plants import PlantSpec
from canest.sim.scenarios import Scenario
from canest.sim.sensors import BIAS, NOISE_LEVELS, Mounting, default_mounting
from canest.sim.vehicle import Sample, VehicleSim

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
    # The truth beyond v_y, r, C (NaN where a plant does not compute it) and the rest
    vx_meas: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m/s, as reported
    ay_true: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m/s², at the CG
    roll: np.ndarray = field(default_factory=lambda: np.zeros(0))  # rad, + right side down
    mu: np.ndarray = field(default_factory=lambda: np.zeros(0))  # -, the road's friction
    util_f: np.ndarray = field(default_factory=lambda: np.zeros(0))  # -, |F_yf|/(μ_peak·F_zf)
    util_r: np.ndarray = field(default_factory=lambda: np.zeros(0))  # -, rear
    limit: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # flags
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # `record`ed attributes
    plant: str = "bicycle"  # the plant's label
    ended: str | None = None  # why the run ended before the scenario's end (None: it did not)

    @property
    def steps(self) -> int:
        return len(self.t)


PAPER_NOMINAL_RATIO = (Nominal().m0 / Vehicle().m, Nominal().iz0 / Vehicle().iz)
"""The paper's nominal m0/m and Iz0/Iz (1155/1270, 1550/1537): `nominal paper` on another car."""


def sim_params(
    dt: float, noise: str, bias: bool, nominal: str, plant: PlantSpec | None = None
) -> Params:
    """The parameters of a simulator run: `noise` (a `NOISE_LEVELS` name), `bias` (`BIAS`),
    `nominal` "paper" (m0, Iz0 as printed) or "exact" (the plant's m, Iz).

    On the MB plant the vehicle is the car's (`PlantSpec.vehicle`: m, I_z, l_f, l_r of its
    parameter set), `nominal paper` scales its m and I_z by the paper's ratios, and the
    estimator is told where the IMU sits (`nominal.imu_x` of the plant's default mounting), as
    a user configures it. The bicycle plant's tire is linear (no friction limit): there the
    `ekf` runs with `ekf.tire: linear`, as `nominal exact` gives it the plant's mass.
    """
    sensors = NOISE_LEVELS[noise]
    if bias:
        sensors = replace(sensors, **BIAS)
    params = Params(dt=dt, sensors=sensors)
    if plant is not None and plant.kind != "bicycle":
        v = plant.vehicle()
        params = replace(
            params,
            vehicle=v,
            nominal=Nominal(
                m0=v.m * PAPER_NOMINAL_RATIO[0],
                iz0=v.iz * PAPER_NOMINAL_RATIO[1],
                imu_x=default_mounting(plant.kind).imu_x,
            ),
        )
    else:
        params = replace(params, ekf=replace(params.ekf, tire="linear"))
    return params.with_exact_nominal() if nominal == "exact" else params


def simulate(
    scenario: Scenario,
    estimator: Estimator,
    params: Params,
    seed: int = 0,
    progress: Progress | None = None,
    steering_ratio: float | None = None,
    plant: PlantSpec | None = None,
    mounting: Mounting | None = None,
    record: Sequence[str] = (),
    plant_progress: Progress | None = None,
    car: VehicleSim | None = None,
) -> SimTrace:
    """Run `scenario` for its duration at the estimator's dt (params.dt).

    `steering_ratio` is the ratio the estimator's input mapping assumes (default: the
    scenario's own, i.e. a correctly configured car). `plant`, `mounting`: see
    `canest.sim.vehicle.VehicleSim` (`plant_progress` reports its closed-loop plant run).
    `record` names estimator attributes to record per step into `SimTrace.extra` (NaN where
    the estimator has none), e.g. ("var_cf", "var_cr", "std_vy"). `car`: the `VehicleSim`
    to sample, built already (then `seed`, `plant`, `mounting` are its own).
    """
    dt = params.dt
    if car is None:
        car = VehicleSim(
            scenario, params, dt, seed, plant=plant, mounting=mounting, progress=plant_progress
        )
    n = car.n
    est_ratio = scenario.steering_ratio if steering_ratio is None else steering_ratio
    rec = _Recorder(n, record)
    spent = 0.0
    every = max(1, n // 200)
    clock = time.perf_counter
    for k in range(n):
        s = car.sample()
        t0 = clock()
        word = estimator.step(s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / est_ratio)
        spent += clock() - t0
        rec.put(k, s, estimator, word)
        if progress is not None and (k % every == 0 or k == n - 1):
            progress(k + 1, n)
    return SimTrace(
        scenario=scenario,
        dt=dt,
        status=rec.status,
        step_us=spent / max(n, 1) * 1e6,
        limit=rec.limit,
        extra=rec.extra,
        plant=car.spec.label(),
        ended=car.ended,
        **rec.cols,
        **rec.truth,
    )


class _Recorder:
    """The columns of a `SimTrace`, filled one step at a time."""

    NAMES = (
        "t",
        "vx",
        "delta",
        "steer_meas",
        "r_meas",
        "ay_meas",
        "vy_true",
        "r_true",
        "cf_true",
        "cr_true",
        "vy_est",
        "r_est",
        "cf_est",
        "cr_est",
    )
    TRUTH_NAMES = ("vx_meas", "ay_true", "roll", "mu", "util_f", "util_r")

    def __init__(self, n: int, record: Sequence[str]) -> None:
        self.cols = {name: np.zeros(n) for name in self.NAMES}
        self.truth = {name: np.zeros(n) for name in self.TRUTH_NAMES}
        self.limit = np.zeros(n, dtype=np.int64)
        self.extra = {name: np.full(n, math.nan) for name in record}
        self.status = np.zeros(n, dtype=np.int64)

    def put(self, k: int, s: Sample, estimator: Estimator, word: int) -> None:
        """Step k: the car's sample `s`, the estimator after its step, its status word."""
        cols, truth = self.cols, self.truth
        for name, value in (
            ("t", s.t),
            ("vx", s.vx),
            ("delta", s.delta),
            ("steer_meas", s.steer_meas),
            ("r_meas", s.r_meas),
            ("ay_meas", s.ay_meas),
            ("vy_true", s.vy_true),
            ("r_true", s.r_true),
            ("cf_true", s.cf_true),
            ("cr_true", s.cr_true),
            ("vy_est", estimator.vy),
            ("r_est", estimator.r),
            ("cf_est", estimator.cf),
            ("cr_est", estimator.cr),
        ):
            cols[name][k] = value
        for name, value in (
            ("vx_meas", s.vx_meas),
            ("ay_true", s.ay_true),
            ("roll", s.roll),
            ("mu", s.mu),
            ("util_f", s.util_f),
            ("util_r", s.util_r),
        ):
            truth[name][k] = value
        self.limit[k] = s.limit
        for name, arr in self.extra.items():
            arr[k] = getattr(estimator, name, math.nan)
        self.status[k] = word
