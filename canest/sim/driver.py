"""A simple test driver, shared by both plants: a speed controller and one of three steerings.

What a manoeuvre asks (`Maneuver`): an initial speed, a speed reference v_ref(t, s) with its
rate (or coasting: the throttle released), and a steering task:
- `OpenLoop`: a steering robot's front-wheel angle program δ(t) (ramp steer, sine with dwell);
- `FollowCurvature`: follow a course's curvature κ(s) at the distance travelled s: yaw-rate
  tracking r_ref = κ·V_x with the steady-state steer as feed-forward (a track, a corner);
- `FollowPath`: follow a lateral path y_ref(x) on the ground (a lane change): the curvature
  task with an outer loop on the lateral and course-angle errors.

The driver sees the plant's true state (a test robot with its own perfect sensors), the car's
linear model for its feed-forward (`LinearCar`: the plant's own stiffness at the start road),
and commands the front-wheel angle to reach at the end of each integration step and an
acceleration request. Equations, per step of length h:

    speed      a = clip(v̇_ref + k_v·(v_ref − V_x), a_min, a_max)       (0 while coasting)
    feed-fwd   δ_ff = (L + K·V_x²)·κ_ff,   κ_ff = κ at the preview point (V_x·T_p ahead)
    yaw rate   e_r = V_x·κ − r;   δ = δ_ff + (L/V_x)·(k_p·e_r + I),  I += k_i·e_r·h
               (I held while the steering is at its limit, and bounded: anti-windup)
    path       κ += e_y/L_p² + 2·e_χ/L_p,  e_y = y_ref − y,  e_χ = ψ_ref − (ψ + β)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from canest.sim.car import STEER_LIMIT, LinearCar, PlantState

SpeedRef = Callable[[float, float], tuple[float, float]]  # (t s, s m) -> (v_ref m/s, v̇ m/s²)


@dataclass(frozen=True)
class OpenLoop:
    """A steering robot's front-wheel angle program δ(t) [rad]."""

    delta: Callable[[float], float]


@dataclass(frozen=True)
class FollowCurvature:
    """Follow the curvature κ(s) [1/m] of a course at the distance travelled s [m]."""

    kappa: Callable[[float], float]


@dataclass(frozen=True)
class FollowPath:
    """Follow the path x ↦ (y_ref [m], heading ψ_ref [rad], curvature κ [1/m]) on the ground."""

    path: Callable[[float], tuple[float, float, float]]


Steering = OpenLoop | FollowCurvature | FollowPath


def _never(t: float, s: float) -> bool:
    return False


@dataclass(frozen=True)
class Maneuver:
    """What the driver is asked to do."""

    v0: float  # m/s, speed at t = 0 (straight ahead)
    speed: SpeedRef
    steering: Steering
    coast: Callable[[float, float], bool] = field(default=_never)  # (t, s): throttle released


@dataclass(frozen=True)
class DriverGains:
    speed_p: float = 1.0  # 1/s, k_v
    accel_min: float = -8.0  # m/s², the strongest braking asked for
    accel_max: float = 3.0  # m/s², the strongest acceleration asked for
    yaw_p: float = 0.5  # -, k_p: share of a yaw-rate error corrected at once
    yaw_i: float = 4.0  # 1/s, k_i
    yaw_i_max: float = 3.0  # rad/s, |I| bound (I·L/V_x: 0.3 rad at 25 m/s)
    preview: float = 0.1  # s, T_p
    path_length: float = 12.0  # m, L_p of the path loop


class Driver:
    """Commands (front-wheel angle [rad], acceleration request [m/s²]) from the true state."""

    def __init__(
        self, maneuver: Maneuver, car: LinearCar, gains: DriverGains | None = None
    ) -> None:
        self.maneuver = maneuver
        self.car = car
        self.gains = gains or DriverGains()
        self._integral = 0.0

    def command(self, st: PlantState, h: float) -> tuple[float, float]:
        """The inputs for the step [t, t+h] of state `st` (its flags: the previous step's)."""
        g = self.gains
        man = self.maneuver
        v = max(st.vx, 1.0)
        if man.coast(st.t, st.s):
            accel = 0.0
        else:
            v_ref, v_dot = man.speed(st.t, st.s)
            accel = min(g.accel_max, max(g.accel_min, v_dot + g.speed_p * (v_ref - st.vx)))
        task = man.steering
        if isinstance(task, OpenLoop):
            return task.delta(st.t + h), accel
        ahead = v * g.preview
        if isinstance(task, FollowCurvature):
            kappa = task.kappa(st.s)
            kappa_ff = task.kappa(st.s + ahead)
        else:
            y_ref, psi_ref, kappa = task.path(st.x)
            kappa_ff = task.path(st.x + ahead)[2]
            course = st.psi + math.atan2(st.vy, v)
            lp = g.path_length
            fb = (y_ref - st.y) / (lp * lp) + 2.0 * (psi_ref - course) / lp
            kappa += fb
            kappa_ff += fb
        car = self.car
        wb = car.wheelbase
        e_r = v * kappa - st.r
        if not st.flags & STEER_LIMIT:
            self._integral = max(-g.yaw_i_max, min(g.yaw_i_max, self._integral + g.yaw_i * e_r * h))
        delta = (wb + car.understeer * v * v) * kappa_ff + wb / v * (g.yaw_p * e_r + self._integral)
        return delta, accel
