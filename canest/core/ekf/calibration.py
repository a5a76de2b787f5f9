"""The kinematic relation of the accelerometer: what a_y must read, whatever the tires do.

The body rolls in a turn, tilting the sensor, which then reads the true a_y plus g·sin φ; with
φ ≈ (dφ/da_y)·a_y that is a gain k_ay = 1 + g·dφ/da_y (1.03–1.15 on real cars). A road bank
and the sensor's offset add a bias b_ay. The body obeys

  a_m = k_ay·(v̇_y + V·r) + b_ay + n                                              (C1)

and v̇_y averages out: low-passed over τ_c (first order, the same filter on both sides),

  ā = k_ay·ḡ + b_ay + e,   ḡ = LP(V·(r_m − b_r)),  ā = LP(a_m − x_imu·ṙ_m)         (C2)

with e = k_ay·LP(v̇_y) the relation's error. In steady driving e ≈ 0; while ḡ moves it is of
the order of (dv_y/da_y)·dḡ/dt, so the relation's noise is taken as

  R_c = (σ_c² + (τ_v·dḡ/dt)²)·τ_c/h                                                 (C3)

(τ_c/h: the low-passed samples are correlated over τ_c), and it is used only in steady
driving (a ramp included): V·r_m within σ_steady of its local linear trend (C4). This part
only forms the relation; the learner fuses it as a measurement of k_ay and b_ay (no tire
model in it: the bias shows on straights, ḡ ≈ 0, the gain in steady turns).
"""

from __future__ import annotations

import math

from canest.core.params import EkfTuning


class KinematicRelation:
    """Owns the low-passed ā, ḡ and the relation's noise R_c, stepped every dt."""

    def __init__(self, tu: EkfTuning, h: float, imu_x: float) -> None:
        self.tu = tu
        self.h = h
        self.imu_x = imu_x
        self.alpha = 1.0 - math.exp(-h / tu.cal_tau)
        self.steady2 = tu.cal_steady * tu.cal_steady
        self.restart()

    def restart(self) -> None:
        """The next sample starts the low-passes afresh (after a hold)."""
        self.started = False
        self.a_lp = 0.0
        self.g_lp = 0.0
        self.r_prev = 0.0
        self.rate = 0.0
        self.dev = 0.0
        self.g_lp2 = 0.0
        self.n_settle = max(1, round(2.0 * self.tu.cal_tau / self.h))

    @property
    def ready(self) -> bool:
        """The low-passes have settled and the driving is steady (C4): the relation can be
        fused. While V·r swings, LP(v̇_y) is not small, and it is in phase with it (a sine
        steer would bias the gain); a ramp of V·r is fine (v_y follows it slowly). So the
        relation is used only while V·r_m stays within σ_steady of its local linear trend,
        the lag-free 2ḡ − LP(ḡ) of two cascaded low-passes: LP((V·r_m − 2ḡ + LP(ḡ))²) ≤
        σ_steady²."""
        return self.n_settle == 0 and self.dev <= self.steady2

    def step(self, r_m: float, a_m: float, v: float) -> None:
        """(C2) with the yaw rate r_m (its bias removed: on a straight V·b_r would read as a
        turn), the measured a_m and the tracked speed v."""
        if not self.started:
            self.started = True
            self.r_prev = r_m
            self.a_lp = a_m
            self.g_lp = v * r_m
            self.g_lp2 = self.g_lp
            return
        a = a_m - self.imu_x * (r_m - self.r_prev) / self.h
        self.r_prev = r_m
        al = self.alpha
        g_old = self.g_lp
        g = v * r_m
        self.g_lp = g_old + al * (g - g_old)
        self.a_lp += al * (a - self.a_lp)
        self.g_lp2 += al * (self.g_lp - self.g_lp2)
        e = g - 2.0 * self.g_lp + self.g_lp2
        self.dev += al * (e * e - self.dev)
        self.rate = (self.g_lp - g_old) / self.h
        if self.n_settle > 0:
            self.n_settle -= 1

    def noise(self, h_learner: float) -> float:
        """R_c (C3) for a measurement every `h_learner` s."""
        tu = self.tu
        d = self.rate * tu.cal_tau_v
        return (tu.cal_sigma * tu.cal_sigma + d * d) * max(1.0, tu.cal_tau / h_learner)
