"""Sensor model: white noise per sensor, constant bias, quantization; seeded and pre-drawn.

Noise figures are RMS per sample at the reference rate `noise_ref_dt` (1 kHz, as the issue and
ERRATA state them). Sampled at another interval the RMS scales with sqrt(noise_ref_dt / dt), i.e.
a constant noise density over the sensor's band (an IMU that reports at 100 Hz filters first).

`Mounting` says where and how the sensors sit on the car in a closed-loop run
(`canest.sim.vehicle`): the IMU off the CG and rolling with the body, a steering sensor that
lags the IMU, the speed from the wheels, the DBC's quantization. `sensor_site` turns the truth
at one sample into what those sensors see before noise, bias and quantization.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cache
from typing import Any, Literal

import numpy as np

from canest.core.params import DEG, Sensors
from canest.sim.car import G

NOISE_REF_DT = 0.001  # s, the rate the noise RMS figures are given at

NOISE_LEVELS: dict[str, Sensors] = {
    "none": Sensors(),
    # The paper's r_s = 0.0005 m/s² on a_y; the yaw rate at a tenth of its scale (ERRATA).
    "paper": Sensors(r_noise=5e-5, ay_noise=5e-4),
    # A realistic automotive IMU (issue 2): r 0.005 rad/s, a_y 0.05 m/s² RMS at 1 kHz.
    "realistic": Sensors(r_noise=0.005, ay_noise=0.05, vx_noise=0.02, steer_noise=0.0),
}

BIAS = {"r_bias": 0.002, "ay_bias": 0.05}  # rad/s, m/s²: `--bias`


def _quantize(x: float, lsb: float) -> float:
    return x if lsb <= 0.0 else round(x / lsb) * lsb


class SensorModel:
    """Measured r, a_y, V_x, steering angle from the true ones, for sample index k < n."""

    def __init__(self, sensors: Sensors, n: int, dt: float, seed: int) -> None:
        self.s = sensors
        rng = np.random.default_rng(seed)
        scale = math.sqrt(NOISE_REF_DT / dt)
        # One pre-drawn column per sensor: order fixed so that a seed means the same noise.
        self._r = (rng.standard_normal(n) * (sensors.r_noise * scale)).tolist()
        self._ay = (rng.standard_normal(n) * (sensors.ay_noise * scale)).tolist()
        self._vx = (rng.standard_normal(n) * (sensors.vx_noise * scale)).tolist()
        self._steer = (rng.standard_normal(n) * (sensors.steer_noise * scale)).tolist()
        self.n = n

    def measure(
        self, k: int, r: float, ay: float, vx: float, steer: float
    ) -> tuple[float, float, float, float]:
        s = self.s
        return (
            _quantize(r + s.r_bias + self._r[k], s.r_lsb),
            _quantize(ay + s.ay_bias + self._ay[k], s.ay_lsb),
            _quantize(vx + self._vx[k], s.vx_lsb),
            _quantize(steer + s.steer_bias + self._steer[k], s.steer_lsb),
        )


@dataclass(frozen=True)
class Mounting:
    """Where the sensors sit and what they see (a closed-loop run; defaults: a real car).

    The accelerometer at (imu_x, imu_y, imu_z) from the CG, on the body (it rolls with it):
        a_y,s = (a_y + ṙ·x − ṗ·z − (p² + r²)·y)·cos φ + g·sin φ
    with p, ṗ the roll rate and acceleration, φ the roll angle (positive right side down, the
    body's outward roll in a left turn: the accelerometer then reads more than v̇_y + V_x·r).
    The yaw-rate gyro, on the body too: r·cos φ. The steering sensor's sample is
    `steer_latency` older than the IMU's (linear interpolation between samples). The speed:
    the non-driven wheels' mean speed × radius ("wheels"; the MB plant; the bicycle's is V_x)
    or the true V_x ("truth").
    """

    imu_x: float = 0.3  # m, IMU ahead of the CG
    imu_y: float = 0.0  # m, IMU left of the CG
    imu_z: float = 0.0  # m, IMU above the CG
    roll_gravity: bool = True  # the accelerometer rolls with the body: + g·sin φ
    steer_latency: float = 0.0  # s, the steering sample is this much older than the IMU's
    speed: Literal["wheels", "truth"] = "wheels"
    dbc_quantization: bool = True  # r, a_y, V_x, steering angle to the DBC's LSBs


IDEAL_MOUNTING = Mounting(imu_x=0.0, roll_gravity=False, speed="truth", dbc_quantization=False)
"""The bicycle plant's default: an IMU at the CG, no quantization (as the paper's scenarios)."""


def default_mounting(plant_kind: str) -> Mounting:
    """`Mounting()` (a real car) for the MB plant, `IDEAL_MOUNTING` for the bicycle."""
    return Mounting() if plant_kind == "mb" else IDEAL_MOUNTING


@cache
def dbc_lsbs() -> dict[str, float]:
    """The input signals' quantization steps in canest's DBC, SI: r_lsb [rad/s], ay_lsb [m/s²],
    vx_lsb [m/s], steer_lsb [rad of steering-wheel angle]."""
    import cantools

    from canest.frames import default_dbc_path

    db: Any = cantools.database.load_file(str(default_dbc_path()))

    def scale(msg: str, sig: str) -> float:
        return float(db.get_message_by_name(msg).get_signal_by_name(sig).scale)

    return {
        "r_lsb": scale("IMU_YAW_RATE", "YAW_RATE") * DEG,
        "ay_lsb": scale("IMU_ACCEL_Y", "ACCEL_Y"),
        "vx_lsb": scale("VEHICLE_SPEED", "SPEED"),
        "steer_lsb": scale("STEERING_ANGLE", "STEER_WHEEL_ANGLE") * DEG,
    }


def mounted_sensors(sensors: Sensors, mounting: Mounting) -> Sensors:
    """`sensors` with the DBC's quantization steps if the mounting asks for them."""
    return replace(sensors, **dbc_lsbs()) if mounting.dbc_quantization else sensors


def sensor_site(
    m: Mounting, ay: float, r: float, rdot: float, roll: float, roll_rate: float, roll_acc: float
) -> tuple[float, float]:
    """(r, a_y) the gyro and the accelerometer see (before noise, bias, quantization)."""
    a = ay + rdot * m.imu_x - roll_acc * m.imu_z - (roll_rate * roll_rate + r * r) * m.imu_y
    c = math.cos(roll)
    a_s = a * c + G * math.sin(roll) if m.roll_gravity else a
    return r * c, a_s
