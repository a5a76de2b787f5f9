"""The two plants behind one interface, and the choice between them (`PlantSpec`).

- `bicycle`: the paper's linear 2-DOF model with the road's stiffness (`canest.sim.plant`); the
  car of `canest.core.params.Vehicle`. No friction limit, no roll, no load transfer.
- `mb`: the multibody model of commonroad-vehicle-models (`canest.sim.mb`, the extra
  canest[sim]), one of its three cars, tire friction scaled by the road's μ.

In closed loop (the driver of `canest.sim.driver` steers and sets the acceleration) both follow
the protocol `ClosedLoopPlant`: `start`, then per integration step `prepare` (inputs, the
accelerations at this instant) and `advance`; `state` is the truth in canest's convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

from canest.core.model import derivatives, lateral_forces
from canest.core.params import DEG, Vehicle
from canest.sim.car import (
    SATURATED,
    SATURATED_UTIL,
    STEER_LIMIT,
    G,
    LinearCar,
    PlantState,
    limit_reason,
)
from canest.sim.plant import Plant
from canest.sim.roads import Road

PlantKind = Literal["bicycle", "mb"]
PLANT_KINDS: tuple[PlantKind, ...] = ("bicycle", "mb")
BICYCLE_DT = 0.001  # s, the bicycle plant's RK4 step (as `canest.sim.vehicle.PLANT_DT`)
BICYCLE_VX_MIN = 1.0  # m/s, below this the closed-loop bicycle run ends (the model divides)
BICYCLE_DELTA_MAX = 0.6  # rad, the steering robot's angle limit on the bicycle plant


class ClosedLoopPlant(Protocol):
    kind: str
    state: PlantState

    def linear_car(self, road: Road) -> LinearCar:
        """The plant's own linear bicycle model on `road` (the driver's feed-forward)."""

    def stiffness(self, road: Road) -> tuple[float, float]:
        """The stiffness truth (C_f, C_r) [N/deg per tire] on `road`."""

    def peak_mu(self, road: Road) -> float:
        """The tires' peak lateral friction coefficient on `road` (the limit is ≈ this·g)."""

    def start(self, v0: float, road: Road) -> None:
        """Straight ahead at v0 [m/s], at rest (t = 0)."""

    def prepare(
        self, h: float, delta_cmd: float, a_cmd: float, road: Road, bank: float = 0.0
    ) -> str | None:
        """Inputs of the step [t, t+h]: front-wheel angle to reach at t+h [rad], acceleration
        request [m/s²], the road's bank θ [rad] (+ left side higher, `canest.sim.roads.Bank`);
        fills the accelerations of `state` (`ay` the specific force, v̇_y + V_x·r + g·sin θ).
        The reason if it fails, or None."""

    def advance(self) -> str | None:
        """Integrate the prepared step; the reason the run must end there, or None."""


@dataclass(frozen=True)
class PlantSpec:
    """Which plant: `kind`, the MB car (1, 2, 3), the integration step (None: the plant's)."""

    kind: PlantKind = "bicycle"
    car: int = 1
    dt: float | None = None  # s
    steer_rate_max: float = 1.2  # rad/s, the steering robot's front-wheel rate limit

    def __post_init__(self) -> None:
        if self.kind not in PLANT_KINDS:
            raise ValueError(
                f"--plant: expected one of {', '.join(PLANT_KINDS)}, got {self.kind!r}"
            )
        if self.kind == "mb" and self.car not in (1, 2, 3):
            raise ValueError(f"--car: expected one of 1, 2, 3, got {self.car!r}")

    @property
    def step(self) -> float:
        """The integration step [s] (at most the sample interval: see `substeps`)."""
        if self.dt is not None:
            return self.dt
        if self.kind == "mb":
            from canest.sim.mb import PLANT_DT

            return PLANT_DT
        return BICYCLE_DT

    def substeps(self, sample_dt: float) -> int:
        """Integration steps per sample interval."""
        return max(1, round(sample_dt / self.step))

    def vehicle(self) -> Vehicle:
        """The vehicle parameters the estimator is given (its nominal car)."""
        if self.kind == "mb":
            from canest.sim.mb import MbCar

            return MbCar(self.car, self.steer_rate_max).vehicle()
        return Vehicle()

    def label(self) -> str:
        if self.kind == "mb":
            from canest.sim.mb import CARS

            return f"mb car {self.car} ({CARS[self.car]})"
        return "bicycle"

    def make(self, vehicle: Vehicle | None = None) -> ClosedLoopPlant:
        """A fresh closed-loop plant (the bicycle one of `vehicle`, default `Vehicle()`)."""
        if self.kind == "mb":
            from canest.sim.mb import MbCar, MbPlant

            return MbPlant(MbCar(self.car, self.steer_rate_max))
        return BicyclePlant(vehicle or Vehicle(), self.steer_rate_max)


class BicyclePlant:
    """The linear bicycle plant in closed loop: V_x integrated from the acceleration request,
    the front-wheel angle from a rate-limited steering robot, the pose on the ground."""

    kind = "bicycle"

    def __init__(self, vehicle: Vehicle, steer_rate_max: float = 1.2) -> None:
        self.vehicle = vehicle
        self.steer_rate_max = steer_rate_max  # rad/s, as the MB plant's steering robot
        self.plant = Plant(vehicle)
        self.state = PlantState()
        self._h = 0.0
        self._a = 0.0
        self._delta_next = 0.0
        self._road = Road("none", 0.0, 0.0, 1.0)
        self._bank = 0.0

    def linear_car(self, road: Road) -> LinearCar:
        v = self.vehicle
        return LinearCar(m=v.m, iz=v.iz, lf=v.lf, lr=v.lr, cf=road.cf, cr=road.cr)

    def stiffness(self, road: Road) -> tuple[float, float]:
        return road.cf, road.cr

    def peak_mu(self, road: Road) -> float:
        return road.mu  # no limit in the linear plant: the road's μ stands for it

    def start(self, v0: float, road: Road) -> None:
        self.plant = Plant(self.vehicle)
        self.state = PlantState(vx=v0, vx_wheels=v0)

    def prepare(
        self, h: float, delta_cmd: float, a_cmd: float, road: Road, bank: float = 0.0
    ) -> str | None:
        if not (math.isfinite(delta_cmd) and math.isfinite(a_cmd)):
            return f"the driver's command is not finite (δ {delta_cmd}, a {a_cmd})"
        st = self.state
        v = self.vehicle
        flags = 0
        target = max(-BICYCLE_DELTA_MAX, min(BICYCLE_DELTA_MAX, delta_cmd))
        step = target - st.delta
        most = self.steer_rate_max * h
        if abs(step) > most or target != delta_cmd:
            flags |= STEER_LIMIT
            step = max(-most, min(most, step))
        self._delta_next = st.delta + step
        self._h, self._a, self._road, self._bank = h, a_cmd, road, bank
        cf, cr = road.cf / DEG, road.cr / DEG
        vdot, rdot = derivatives(st.vy, st.r, st.vx, st.delta, cf, cr, v.m, v.iz, v.lf, v.lr)
        st.rdot = rdot
        # The specific force (F_yf + F_yr)/m: `derivatives` leaves the bank's −g·sin θ out.
        st.ay = vdot + st.vx * st.r
        fyf, fyr = lateral_forces(st.vy, st.r, st.vx, st.delta, cf, cr, v.lf, v.lr)
        wb = v.lf + v.lr
        st.util_f = abs(fyf) / (road.mu * v.m * G * v.lr / wb)
        st.util_r = abs(fyr) / (road.mu * v.m * G * v.lf / wb)
        if max(st.util_f, st.util_r) >= SATURATED_UTIL:
            flags |= SATURATED
        st.flags = flags
        return None

    def advance(self) -> str | None:
        st, h, road = self.state, self._h, self._road
        vx0, r0, vy0 = st.vx, st.r, st.vy
        vx1 = vx0 + self._a * h
        delta_mid = 0.5 * (st.delta + self._delta_next)
        p = self.plant
        p.vy, p.r = vy0, r0
        p.step(h, 0.5 * (vx0 + vx1), delta_mid, road.cf, road.cr, self._bank)
        st.vy, st.r, st.vx, st.delta = p.vy, p.r, vx1, self._delta_next
        # Pose by the midpoint rule
        psi_mid = st.psi + 0.5 * h * (r0 + st.r) * 0.5
        vxm, vym = 0.5 * (vx0 + vx1), 0.5 * (vy0 + st.vy)
        st.x += h * (vxm * math.cos(psi_mid) - vym * math.sin(psi_mid))
        st.y += h * (vxm * math.sin(psi_mid) + vym * math.cos(psi_mid))
        st.psi += 0.5 * h * (r0 + st.r)
        st.s += h * math.hypot(vxm, vym)
        st.t += h
        st.vx_wheels = st.vx
        st.roll = st.roll_rate = st.roll_acc = 0.0
        if not (math.isfinite(st.vy) and math.isfinite(st.r)):
            return "the bicycle plant's state is not finite"
        return limit_reason(st, BICYCLE_VX_MIN)
