"""The multibody plant: `vehicle_dynamics_mb` of commonroad-vehicle-models, integrated with RK4.

The oracle no one here wrote (the optional extra `canest[sim]`, PyPI commonroad-vehicle-models,
module `vehiclemodels`, BSD-3): 29 states (sprung mass with roll and pitch, unsprung masses,
four wheel spins, compliant joints), load transfer, PAC2002 tires, three real cars' parameter
sets (1 Ford Escort, front-wheel drive; 2 BMW 320i, rear-wheel drive; 3 VW Vanagon, rear-wheel
drive). Nothing in `canest.core` imports it or reads its internals.

What this module adds around the package's own functions, and nothing else:
- the integration: classic RK4 with the inputs held over each step (a 2 ms step is as accurate
  as 1 ms at the limit, docs/plants.md); the steering input is the front-wheel angle rate, set
  so that the wheels reach the commanded angle at the end of the step (a steering robot), its
  rate limit widened from the package's 0.4 rad/s to `steer_rate_max`;
- the car's traction control and ABS: the acceleration request is cut while a driven (or, when
  braking, any) wheel slips more than 5 % and fully at 10 % (an open-differential car without
  them spins its inner driven wheel at the limit and the run ends);
- the road: the tires' friction coefficients p_dy1 and p_dx1 scaled by the road's μ on a copy
  of the parameters (the small-slip stiffness K_y = p_ky1·F_z is unchanged);
- the conversion from the model's SAE axes (y right, z down: δ, r, v_y, a_y change sign; roll
  keeps it, positive = right side down) to canest's;
- the road's bank θ (+ left side higher, `canest.sim.roads.Bank`): gravity's component along
  the road's plane, + g·sin θ in the model's SAE y (right, down the slope), added to the lateral
  velocity derivatives of the sprung mass (x[10]) and of the front and rear unsprung masses
  (x[15], x[20]). The model writes each body's rotations about its own centre of gravity, where
  a uniform gravity has no moment: the roll the bank causes comes through the suspension and
  tire forces, as it does in the car. The normal component stays g (cos 6° = 0.9945). The
  accelerometer's `ay` is the specific force (the forces / m), v̇_y + V_x·r + g·sin θ;
- the stiffness truth: the small-slip cornering stiffness of the tire at static load and zero
  camber, −dF_y/dα at α = 0 of the package's `formula_lateral`, by a central difference.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

from canest.core.params import DEG, Vehicle
from canest.errors import CanestError
from canest.sim.car import (
    SATURATED,
    SATURATED_UTIL,
    STEER_LIMIT,
    WHEEL_SLIP,
    LinearCar,
    PlantState,
    limit_reason,
)
from canest.sim.roads import Road

G = 9.81  # m/s², as vehicle_dynamics_mb and init_mb
CARS = {1: "Ford Escort", 2: "BMW 320i", 3: "VW Vanagon"}
DEFAULT_CAR = 1  # the compact front-wheel-drive car
PLANT_DT = 0.002  # s, the RK4 step (or the sample interval, if smaller)
STEER_RATE_MAX = 1.2  # rad/s, front-wheel angle rate limit (the package's 0.4 rad/s widened)
STEERING_RATIO = 16.0  # -, the steering-wheel angle the steering sensor reports = 16·δ
FD_STEP = 1e-5  # rad, the central-difference step of the stiffness truth (error ~1e-8)
SLIP_START = 0.05  # -, the traction control and ABS start cutting the request at this slip
SLIP_FULL = 0.10  # -, and cut it entirely at this one
VX_MIN = 4.0  # m/s, below this the 2 ms RK4 step is no longer stable (wheel spin dynamics)
EXTRA = "canest[sim]"


class PlantUnavailable(CanestError):
    """The MB plant's package (the optional extra canest[sim]) is not installed."""


def _vm() -> Any:
    """The `vehiclemodels` package, or PlantUnavailable naming the extra."""
    try:
        import vehiclemodels
        import vehiclemodels.init_mb
        import vehiclemodels.utils.tire_model
        import vehiclemodels.vehicle_dynamics_mb
    except ImportError as err:
        raise PlantUnavailable(
            f"--plant mb needs the optional extra {EXTRA} (PyPI commonroad-vehicle-models): "
            f"pip install '{EXTRA}' ({err})"
        ) from None
    return vehiclemodels


def package_version() -> str:
    """The installed commonroad-vehicle-models version (part of the plant cache key)."""
    from importlib.metadata import PackageNotFoundError, version

    _vm()
    try:
        return version("commonroad-vehicle-models")
    except PackageNotFoundError:  # pragma: no cover - installed without metadata
        return "unknown"


@cache
def _car_params(car: int) -> Any:
    if car not in CARS:
        raise ValueError(f"--car: expected one of {', '.join(map(str, CARS))}, got {car!r}")
    _vm()
    import importlib

    module = importlib.import_module(f"vehiclemodels.parameters_vehicle{car}")
    return getattr(module, f"parameters_vehicle{car}")()


@dataclass(frozen=True)
class MbCar:
    """One of the package's parameter sets, with the facts canest derives from it."""

    number: int
    steer_rate_max: float = STEER_RATE_MAX

    @property
    def name(self) -> str:
        return CARS[self.number]

    def params(self, mu: float = 1.0) -> Any:
        """The package's parameter object for road friction μ (a copy; the rate limit widened)."""
        return _road_params(self.number, self.steer_rate_max, mu)

    def vehicle(self) -> Vehicle:
        """The estimator's nominal vehicle: m = p.m, I_z = p.I_z, l_f = p.a, l_r = p.b.

        Only a bicycle approximation of the car: I_z is the sprung mass's, the unsprung
        masses, roll and load transfer are not in it.
        """
        p = _car_params(self.number)
        return Vehicle(
            m=float(p.m),
            iz=float(p.I_z),
            lf=float(p.a),
            lr=float(p.b),
            steering_ratio=STEERING_RATIO,
        )

    def static_loads(self) -> tuple[float, float]:
        """(front, rear) static vertical load per tire [N], as `init_mb` computes them."""
        p = _car_params(self.number)
        wb = p.a + p.b
        front = p.m_s * G * p.b / wb + p.m_uf * G  # per axle (init_mb's F0_z_f)
        rear = p.m_s * G * p.a / wb + p.m_ur * G
        return 0.5 * front, 0.5 * rear

    def stiffness(self, mu: float = 1.0) -> tuple[float, float]:
        """(C_f, C_r) [N/deg per tire]: −dF_y/dα at α = 0 of the tire at static load, γ = 0.

        A central difference of the package's `formula_lateral` (its slip angle is SAE, so
        −dF_y/dα is the positive stiffness): [F_y(−ε) − F_y(+ε)] / 2ε, in N/rad, times DEG.
        """
        formula_lateral = _vm().utils.tire_model.formula_lateral
        tire = self.params(mu).tire
        out = []
        for fz in self.static_loads():
            up = formula_lateral(FD_STEP, 0.0, fz, tire)[0]
            down = formula_lateral(-FD_STEP, 0.0, fz, tire)[0]
            out.append((down - up) / (2.0 * FD_STEP) * DEG)
        return out[0], out[1]

    def peak_mu(self, mu: float = 1.0) -> float:
        """The tire's lateral friction coefficient at zero camber on road μ (p_dy1·μ)."""
        return float(_car_params(self.number).tire.p_dy1) * mu

    def linear_car(self, mu: float = 1.0) -> LinearCar:
        v = self.vehicle()
        cf, cr = self.stiffness(mu)
        return LinearCar(m=v.m, iz=v.iz, lf=v.lf, lr=v.lr, cf=cf, cr=cr)

    def drive_split(self) -> float:
        """Share of the drive torque on the front axle (the package's T_se): 1 front, 0 rear."""
        return float(_car_params(self.number).T_se)


@cache
def _road_params(car: int, steer_rate_max: float, mu: float) -> Any:
    p = copy.deepcopy(_car_params(car))
    p.steering.v_max = steer_rate_max
    p.steering.v_min = -steer_rate_max
    p.tire.p_dy1 = p.tire.p_dy1 * mu
    p.tire.p_dx1 = p.tire.p_dx1 * mu
    # The package applies sign(γ) to the lateral shifts, S_Hy = sign(γ)·(p_hy1 + p_hy3·|γ|) and
    # likewise S_Vy: a force step at zero camber that PAC2002 does not have (there p_hy1,
    # p_vy1 are offsets at any camber, p_hy3, p_vy3 linear in γ). As the body rolls, the left
    # and right tires' camber take opposite signs and the step flips between them: the small-
    # slip secant stiffness of an axle came out about twice the tire's; without the step it
    # matches (1117/932 N/deg against the tire's 1119/932, car 2). Those four are zeroed: the
    # package's tire then has no lateral shift at all (its K_y = p_ky1·F_z and D_y = μ_y·F_z
    # are linear in the load).
    p.tire.p_hy1 = p.tire.p_hy3 = p.tire.p_vy1 = p.tire.p_vy3 = 0.0
    return p


class MbPlant:
    """The MB model in closed loop: `prepare` the step's inputs, then `advance` by h.

    `state` is the truth at the current instant in canest's convention; between `prepare` and
    `advance` it also holds the accelerations of the step's first RK4 stage.
    """

    kind = "mb"

    def __init__(self, car: MbCar) -> None:
        vm = _vm()
        self.car = car
        self._f = vm.vehicle_dynamics_mb.vehicle_dynamics_mb
        self._init = vm.init_mb.init_mb
        p = _car_params(car.number)
        self._rw = float(p.R_w)
        self._a = float(p.a)
        self._b = float(p.b)
        self._wb = self._a + self._b
        self._m = float(p.m)
        self._iz = float(p.I_z)
        self._delta_max = float(p.steering.max) - 1e-3
        self._half_track = (0.5 * float(p.T_f), 0.5 * float(p.T_r))
        self._kzt = float(p.K_zt)
        fzf, fzr = car.static_loads()
        self._fz_axle = (2.0 * fzf, 2.0 * fzr)
        split = car.drive_split()
        # Non-driven wheels give the speed (x[23..26]: LF, RF, LR, RR); all-wheel drive: all.
        self._speed_wheels = (25, 26) if split >= 0.5 else (23, 24) if split <= 0.0 else ()
        self._driven = tuple(
            i
            for i, on in ((23, split > 0), (24, split > 0), (25, split < 1), (26, split < 1))
            if on
        )
        self.state = PlantState()
        self._x: list[float] = []
        self._u = [0.0, 0.0]
        self._k1: list[float] = []
        self._p: Any = None
        self._h = 0.0
        self._mu_peak = 1.0
        self._gy = 0.0  # m/s², g·sin θ of the step's bank: gravity along the SAE y (right)

    @property
    def wheel_speeds(self) -> tuple[float, float, float, float]:
        """ω·R_w of the wheels [m/s]: left front, right front, left rear, right rear."""
        x, rw = self._x, self._rw
        return rw * x[23], rw * x[24], rw * x[25], rw * x[26]

    def linear_car(self, road: Road) -> LinearCar:
        return self.car.linear_car(road.mu)

    def stiffness(self, road: Road) -> tuple[float, float]:
        return self.car.stiffness(road.mu)

    def peak_mu(self, road: Road) -> float:
        return self.car.peak_mu(road.mu)

    def start(self, v0: float, road: Road) -> None:
        """Straight ahead at v0 [m/s], at rest on its springs (`init_mb`)."""
        p = self.car.params(road.mu)
        self._x = [float(v) for v in self._init([0.0, 0.0, 0.0, v0, 0.0, 0.0, 0.0], p)]
        self.state = PlantState(vx=v0, vx_wheels=v0)

    def prepare(
        self, h: float, delta_cmd: float, a_cmd: float, road: Road, bank: float = 0.0
    ) -> str | None:
        """Set the inputs of the step [t, t+h] (the road's bank θ [rad] held over it) and
        evaluate its first stage; the reason if the model fails there (None if fine)."""
        if not (math.isfinite(delta_cmd) and math.isfinite(a_cmd)):
            return f"the driver's command is not finite (δ {delta_cmd}, a {a_cmd})"
        x = self._x
        st = self.state
        flags = 0
        # Steering robot: reach the commanded front-wheel angle at t+h, within the rate limit.
        rate_max = self.car.steer_rate_max
        target = max(-self._delta_max, min(self._delta_max, delta_cmd))
        rate = (target - st.delta) / h
        if rate > rate_max or rate < -rate_max or target != delta_cmd:
            flags |= STEER_LIMIT
            rate = max(-rate_max, min(rate_max, rate))
        # Traction control (driven wheels) and ABS (all wheels): cut the request with the slip.
        vx = x[3]
        slip = 0.0
        wheels = self._driven if a_cmd > 0.0 else (23, 24, 25, 26)
        for i in wheels:
            s_i = self._rw * x[i] / vx - 1.0
            slip = max(slip, s_i if a_cmd > 0.0 else -s_i)
        if slip > SLIP_START:
            a_cmd *= max(0.0, 1.0 - (slip - SLIP_START) / (SLIP_FULL - SLIP_START))
            flags |= WHEEL_SLIP
        self._u = [-rate, a_cmd]  # SAE: a positive (left) canest angle is a negative MB one
        self._p = self.car.params(road.mu)
        self._h = h
        self._mu_peak = self.car.peak_mu(road.mu)
        self._gy = G * math.sin(bank)
        try:
            k1 = self._deriv(list(x))
        except (ArithmeticError, ValueError) as err:
            return f"the MB model failed ({type(err).__name__}: {err})"
        self._k1 = k1
        st.rdot = -k1[5]
        # The specific force, canest's y: −(v̇_y,SAE + r·V_x − g·sin θ) = v̇_y + V_x·r + g·sin θ
        st.ay = -(k1[10] + x[5] * x[3]) + self._gy
        st.roll_acc = k1[7]
        # Axle lateral forces from the whole car's balance (a bicycle reading of the MB car):
        # m·a_y = F_yf + F_yr, I_z·ṙ = a·F_yf − b·F_yr.
        fyf = (self._m * st.ay * self._b + self._iz * st.rdot) / self._wb
        fyr = (self._m * st.ay * self._a - self._iz * st.rdot) / self._wb
        st.util_f = abs(fyf) / (self._mu_peak * self._fz_axle[0])
        st.util_r = abs(fyr) / (self._mu_peak * self._fz_axle[1])
        if max(st.util_f, st.util_r) >= SATURATED_UTIL:
            flags |= SATURATED
        st.flags = flags
        return None

    def _deriv(self, x: list[float]) -> list[float]:
        """ẋ of the package's model under the prepared inputs, with the bank's gravity: + g·sin θ
        on the SAE lateral velocities of the sprung (10) and unsprung masses (15, 20)."""
        dx = self._f(x, self._u, self._p)
        gy = self._gy
        if gy:
            dx[10] += gy
            dx[15] += gy
            dx[20] += gy
        return dx

    def advance(self) -> str | None:
        """Complete the RK4 step prepared; the reason the run must end, or None."""
        f, h = self._deriv, self._h
        x, k1 = self._x, self._k1
        try:
            k2 = f([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)])
            k3 = f([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)])
            k4 = f([a + h * b for a, b in zip(x, k3, strict=True)])
        except (ArithmeticError, ValueError) as err:
            return f"the MB model failed ({type(err).__name__}: {err})"
        h6 = h / 6.0
        xn = [
            a + h6 * (b + 2.0 * c + 2.0 * d + e)
            for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
        ]
        self._x = xn
        st = self.state
        st.t += h
        st.s += (
            h
            / 6.0
            * (
                math.hypot(x[3], x[10])
                + 4.0 * math.hypot(0.5 * (x[3] + xn[3]), 0.5 * (x[10] + xn[10]))
                + math.hypot(xn[3], xn[10])
            )
        )
        if not all(math.isfinite(v) for v in xn):
            return "the MB model's state is not finite"
        st.x = xn[0]
        st.y = -xn[1]
        st.psi = -xn[4]
        st.delta = -xn[2]
        st.vx = xn[3]
        st.r = -xn[5]
        st.vy = -xn[10]
        st.roll = xn[6]
        st.roll_rate = xn[7]
        ws = self._speed_wheels or (23, 24, 25, 26)
        st.vx_wheels = self._rw * sum(xn[i] for i in ws) / len(ws)
        lifted = self._lifted_wheel(xn)
        if lifted is not None:
            return f"the {lifted} wheel lifts (the MB model has no lift-off: its load < 0)"
        return limit_reason(st, VX_MIN)

    def _lifted_wheel(self, x: list[float]) -> str | None:
        """The wheel whose vertical tire force is negative, or None. The model's own load
        (vehicle_dynamics_mb: F_z = (z_u + R_w·(cos φ_u − 1) ∓ T/2·sin φ_u)·K_zt per wheel,
        z_u and φ_u the unsprung mass's deflection and roll) has no lower bound at 0."""
        rw, kzt = self._rw, self._kzt
        for axle, (iz, iphi) in enumerate(((16, 13), (21, 18))):
            half = self._half_track[axle]
            base = x[iz] + rw * (math.cos(x[iphi]) - 1.0)
            side = half * math.sin(x[iphi])
            for name, fz in (("left", (base - side) * kzt), ("right", (base + side) * kzt)):
                if fz < 0.0:
                    return f"{name} {'front' if axle == 0 else 'rear'}"
        return None
