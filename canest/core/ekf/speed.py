"""The speed tracker: a lag-free α-β filter on the measured V_x.

The model divides by V_x and the kinematics multiply by it (a_y = v̇_y + V_x·r), so per-sample
speed noise biases the stiffness in proportion to its variance, and a plain low-pass lags a
speed ramp (50 ms of lag gave C_r +17 % in Test#2). A second-order tracking loop has neither:

  V⁻ = V + h·a,   e = V_m − V⁻,   V = V⁻ + g_α·e,   a ← a + g_β·e                    (S1)
  g_α = √2·ω·h (≤ 1),   g_β = ω²·h,   ω = 2π·f_V  (a critically damped 2nd-order loop, ζ = 1/√2)
"""

from __future__ import annotations

import math


class SpeedTracker:
    """Owns the tracked speed `v` [m/s], its previous value `v_prev` and acceleration `ax`."""

    def __init__(self, bandwidth_hz: float, h: float) -> None:
        w = 2.0 * math.pi * bandwidth_hz
        self.h = h
        self.g_a = min(1.0, math.sqrt(2.0) * w * h)
        self.g_b = w * w * h
        self.v = 0.0
        self.v_prev = 0.0
        self.ax = 0.0
        self.started = False

    def restart(self) -> None:
        """The next sample starts the track afresh (after a hold)."""
        self.started = False

    def update(self, vx: float) -> float:
        """(S1) with the measured speed; returns the tracked speed."""
        if not self.started:
            self.started = True
            self.v_prev = vx
            self.v = vx
            self.ax = 0.0
            return vx
        v = self.v
        self.v_prev = v
        pred = v + self.h * self.ax
        e = vx - pred
        v = pred + self.g_a * e
        self.ax += self.g_b * e
        self.v = v
        return v
