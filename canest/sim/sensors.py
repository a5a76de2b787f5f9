"""Sensor model: white noise per sensor, constant bias, quantization; seeded and pre-drawn.

Noise figures are RMS per sample at the reference rate `noise_ref_dt` (1 kHz, as the issue and
ERRATA state them). Sampled at another interval the RMS scales with sqrt(noise_ref_dt / dt), i.e.
a constant noise density over the sensor's band (an IMU that reports at 100 Hz filters first).
"""

from __future__ import annotations

import math

import numpy as np

from canest.core.params import Sensors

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

    def measure(self, k: int, r: float, ay: float, vx: float, steer: float
                ) -> tuple[float, float, float, float]:
        s = self.s
        return (
            _quantize(r + s.r_bias + self._r[k], s.r_lsb),
            _quantize(ay + s.ay_bias + self._ay[k], s.ay_lsb),
            _quantize(vx + self._vx[k], s.vx_lsb),
            _quantize(steer + self._steer[k], s.steer_lsb),
        )
