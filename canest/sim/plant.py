"""The true plant: the paper's bicycle model with the true m, I_z, C_f, C_r, integrated with RK4.

Below `v_dynamic` (and when reversing) the dynamic model, which divides by V_x, is replaced by
the kinematic one (no slip: r = V_x·tan δ / L, v_y = l_r·r), so that `crawl` can pass through
zero speed; the estimators hold their states there anyway.

On a banked road (θ, + left side higher: `canest.sim.roads.Bank`) gravity adds −g·sin θ to the
lateral dynamics, eq (1) becoming m·(v̇_y + V_x·r) = F_yf + F_yr − m·g·sin θ, while the
accelerometer still reads the specific force a_y = (F_yf + F_yr)/m (eq 8): the kinematics are
v̇_y = a_y − V_x·r − g·sin θ. θ = 0 gives the flat road's figures exactly.
"""

from __future__ import annotations

import math

from canest.core.model import derivatives, lateral_acceleration
from canest.core.params import DEG, Vehicle
from canest.sim.car import G


class Plant:
    """State x = [v_y, r] of the true vehicle; `step(dt, vx, delta, cf, cr)` with C in N/deg."""

    def __init__(self, vehicle: Vehicle, v_dynamic: float = 1.5) -> None:
        self.vehicle = vehicle
        self.v_dynamic = v_dynamic  # m/s, below this (or reversing) the kinematic model holds
        self.vy = 0.0  # m/s
        self.r = 0.0  # rad/s
        self.ay = 0.0  # m/s², what an ideal accelerometer at the CG reads (eq 8, ERRATA 1)

    def step(
        self, dt: float, vx: float, delta: float, cf_deg: float, cr_deg: float, bank: float = 0.0
    ) -> None:
        """Advance by dt [s] with V_x [m/s], front-wheel δ [rad], C [N/deg per tire] and the
        road's bank θ [rad] (+ left side higher) held."""
        v = self.vehicle
        cf = cf_deg / DEG
        cr = cr_deg / DEG
        if vx < self.v_dynamic:
            # Kinematic (no-slip) bicycle: the tires carry no slip at walking pace (and hold
            # the car on the slope: the accelerometer reads + g·sin θ besides V_x·r).
            r_new = vx * math.tan(delta) / (v.lf + v.lr)
            self.ay = vx * r_new + G * math.sin(bank)
            self.vy = v.lr * r_new
            self.r = r_new
            return
        vy, r = self.vy, self.r
        gy = G * math.sin(bank)  # m/s², gravity along −y: v̇_y = (F_yf + F_yr)/m − V_x·r − gy
        # Classic RK4 on eqs (1), (2): x_{k+1} = x_k + dt/6·(k1 + 2k2 + 2k3 + k4)
        k1y, k1r = derivatives(vy, r, vx, delta, cf, cr, v.m, v.iz, v.lf, v.lr)
        k1y -= gy
        k2y, k2r = derivatives(
            vy + 0.5 * dt * k1y, r + 0.5 * dt * k1r, vx, delta, cf, cr, v.m, v.iz, v.lf, v.lr
        )
        k2y -= gy
        k3y, k3r = derivatives(
            vy + 0.5 * dt * k2y, r + 0.5 * dt * k2r, vx, delta, cf, cr, v.m, v.iz, v.lf, v.lr
        )
        k3y -= gy
        k4y, k4r = derivatives(
            vy + dt * k3y, r + dt * k3r, vx, delta, cf, cr, v.m, v.iz, v.lf, v.lr
        )
        k4y -= gy
        self.vy = vy + dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        self.r = r + dt / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
        self.ay = lateral_acceleration(self.vy, self.r, vx, delta, cf, cr, v.m, v.lf, v.lr)

    def accel(
        self, vx: float, delta: float, cf_deg: float, cr_deg: float, bank: float = 0.0
    ) -> float:
        """a_y [m/s²] of the current state under the inputs applied at this instant: the
        specific force (F_yf + F_yr)/m, which on a bank θ is v̇_y + V_x·r + g·sin θ."""
        v = self.vehicle
        if vx < self.v_dynamic:
            return vx * self.r + G * math.sin(bank)
        return lateral_acceleration(
            self.vy, self.r, vx, delta, cf_deg / DEG, cr_deg / DEG, v.m, v.lf, v.lr
        )
