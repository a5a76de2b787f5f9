"""What the plants, the driver and the truth recorder share: a plant's state, its linear model.

Conventions are canest's (`canest.core.params`): x forward, y left, z up, yaw positive
counter-clockwise seen from above, a positive front-wheel angle steers left. A plant that
integrates in another convention (the MB model is SAE: y right, z down) converts at its edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canest.core.params import DEG

G = 9.81  # m/s², gravity (the value the MB model uses)

# Limit flags of a sample (`PlantState.flags`, `TruthRun.flags`, `SimTrace.limit`)
SATURATED = 1 << 0  # an axle uses ≥ SATURATED_UTIL of its friction (|F_y| / (μ_peak·F_z))
WHEEL_SLIP = 1 << 1  # a wheel's longitudinal slip beyond 10 % (MB; traction control acting)
STEER_LIMIT = 1 << 2  # the steering actuator was at its rate or angle limit in this step
END = 1 << 3  # the last sample of a run that ended early (spin, left the valid range)
SATURATED_UTIL = 0.9
BETA_MAX = 15.0 * DEG  # rad, |side-slip angle| beyond this ends a run (a spin)
ROLL_MAX = 0.25  # rad, |roll| beyond this ends a run (far beyond a car's; the model's range ends)


@dataclass(frozen=True)
class LinearCar:
    """The linear bicycle model of a car: what the driver's feed-forward and the scenarios use.

    Two tires per axle; stiffness in N/deg per tire (canest's unit).
    """

    m: float  # kg
    iz: float  # kg·m²
    lf: float  # m, CG to front axle
    lr: float  # m, CG to rear axle
    cf: float  # N/deg per tire
    cr: float  # N/deg per tire

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    @property
    def understeer(self) -> float:
        """K [rad/(m/s²)]: δ_ss = L·κ + K·a_y (two tires per axle)."""
        cf, cr = 2.0 * self.cf / DEG, 2.0 * self.cr / DEG
        return self.m / self.wheelbase * (self.lr / cf - self.lf / cr)

    def steer_for(self, ay: float, v: float) -> float:
        """Steady-state front-wheel angle [rad] for lateral acceleration ay [m/s²] at speed v."""
        return (self.wheelbase / (v * v) + self.understeer) * ay


@dataclass
class PlantState:
    """A plant's truth at one instant, in canest's convention (updated in place by the plant).

    `ay`, `rdot` and `roll_acc` are those of the state under the inputs of the step that starts
    at this instant; `s`, `x`, `y`, `psi` are the distance travelled and the pose on the ground.
    """

    t: float = 0.0  # s
    s: float = 0.0  # m, distance travelled
    x: float = 0.0  # m, position on the ground (x along the initial heading)
    y: float = 0.0  # m, position on the ground, to the left of the initial heading
    psi: float = 0.0  # rad, yaw angle
    vx: float = 0.0  # m/s, longitudinal velocity at the CG
    vy: float = 0.0  # m/s, lateral velocity at the CG
    r: float = 0.0  # rad/s, yaw rate
    rdot: float = 0.0  # rad/s², yaw acceleration
    # m/s², the lateral specific force at the CG (the tire forces / m), v̇_y + V_x·r + g·sin θ
    # on a road banked by θ (+ left side higher), v̇_y + V_x·r on a flat one
    ay: float = 0.0
    delta: float = 0.0  # rad, front-wheel angle
    roll: float = 0.0  # rad, body roll, positive right side down (outward in a left turn)
    roll_rate: float = 0.0  # rad/s
    roll_acc: float = 0.0  # rad/s²
    vx_wheels: float = 0.0  # m/s, speed from the non-driven wheels' mean speed × radius
    util_f: float = 0.0  # -, front axle lateral force / (μ_peak·static axle load)
    util_r: float = 0.0  # -, rear axle
    flags: int = 0  # limit flags (SATURATED, WHEEL_SLIP, STEER_LIMIT)


def limit_reason(st: PlantState, v_min: float) -> str | None:
    """Why the state is outside the plant's valid range (a spin, a lifted wheel), or None."""
    if st.vx < v_min:
        return f"V_x {st.vx:.2f} m/s below the plant's valid range ({v_min:g} m/s)"
    beta = math.atan2(st.vy, st.vx)
    if abs(beta) > BETA_MAX:
        return f"spin: |side-slip| {abs(beta) / DEG:.1f}° beyond {BETA_MAX / DEG:g}°"
    if abs(st.roll) > ROLL_MAX:
        return f"roll {st.roll:.3f} rad beyond {ROLL_MAX:g} rad (a wheel lifts)"
    return None
