"""The interface every estimator shares, the input guards, and the factory by name.

A step is fixed-size: `step(t, yaw_rate, ay, vx, delta)` takes the latest sample of each input
(zero-order hold, the caller holds them) and advances the estimate by `params.dt`. Outputs are
attributes read after the step; nothing is returned but the status word (a plain int).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar, NamedTuple

from canest.core import status as st
from canest.core.direction import REVERSE, UNKNOWN, DirectionTracker
from canest.core.params import Params


class Learned(NamedTuple):
    """What persists across restarts: stiffness per tire [N/deg] and its variance [(N/deg)²],
    the yaw inertia over the mass I_z/m [m²] with its variance [m⁴] as published (the
    model's share in it), and the steering sensor's zero offset [rad, front-wheel angle] with
    its variance [rad²]; None where it was not learned (`learn_inertia` off, the offset not
    yet known, or an estimator that learns neither)."""

    cf: float
    cr: float
    var_cf: float
    var_cr: float
    iz_m: float | None = None
    var_iz_m: float | None = None
    steer_offset: float | None = None
    var_steer_offset: float | None = None


class Estimator(ABC):
    """Estimates v_y [m/s], r [rad/s], C_f and C_r [N/deg per tire] from r, a_y, V_x, δ.

    Inputs of `step` (SI, the vehicle frame of `canest.core.params`):
      t         s       time of this step (monotonic), for bookkeeping only; dt is fixed
      yaw_rate  rad/s   measured yaw rate r_m
      ay        m/s²    measured lateral acceleration a_y,m
      vx        m/s     longitudinal speed V_x
      delta     rad     front-wheel angle δ_fw (the edge divides a steering-wheel angle
                        by the steering ratio)

    Outputs (attributes): `vy`, `r`, `cf`, `cr`, `var_cf`, `var_cr`, `status` (`Status` bits),
    plus `nis_ay`, the last a_y innovation test ratio y²/S (0 when not fused). The stiffness is
    for the configured mass m0: with the true mass m it is (m0/m)·C. What an estimator may
    also give (NaN where it gives none): `var_vy`, `var_r`, `mu`, `var_mu`, and the handling
    figures that hold whatever the mass, `k_us` [deg/g], `v_char` [m/s], `iz_m` [m²] with
    their variances (`canest.core.ekf`, (H1)–(H3)).
    """

    name: ClassVar[str] = "abstract"

    def __init__(self, params: Params) -> None:
        self.params = params
        self.dt = params.dt
        g = params.guards
        self._vx_min = g.vx_min
        self._vx_max = g.vx_max
        self._ay_max = g.ay_max
        self._r_in_max = g.r_in_max
        self._delta_max = g.delta_max
        self.direction = DirectionTracker(
            params.vehicle.lf + params.vehicle.lr,
            params.dt,
            g.reverse_v_max,
            g.reverse_r_evidence,
            g.reverse_confirm,
        )
        self.vy = 0.0
        self.r = 0.0
        self.cf = 0.0
        self.cr = 0.0
        self.var_cf = 0.0
        self.var_cr = 0.0
        # what an estimator that does not estimate them leaves: unknown (sent as such)
        self.var_vy = math.nan  # (m/s)²
        self.var_r = math.nan  # (rad/s)²
        self.mu = math.nan  # -, road friction
        self.var_mu = math.nan
        self.k_us = math.nan  # deg/g, understeer gradient (`canest.core.ekf`, (H1))
        self.var_k_us = math.nan
        self.v_char = math.nan  # m/s, characteristic (K_us > 0) or critical speed
        self.var_v_char = math.nan
        self.iz_m = math.nan  # m², yaw inertia over mass
        self.var_iz_m = math.nan
        self.nis_ay = 0.0
        self.status = 0
        self.t = 0.0
        self.frozen = False  # set by the service when an input is stale: learning stops

    def guard(self, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        """Hold bits for this sample (0 = step normally), once per step. Never raises.

        Non-finite values fail every comparison (NaN) or the bound (±inf), so one chained
        test per input catches NaN, infinity and implausible magnitudes alike. Reverse is
        V_x < 0, or, for a speed sent without a sign, what `canest.core.direction` reads from
        the yaw rate against the steering.
        """
        if not (
            -self._r_in_max <= yaw_rate <= self._r_in_max
            and -self._ay_max <= ay <= self._ay_max
            and -self._vx_max <= vx <= self._vx_max
            and -self._delta_max <= delta <= self._delta_max
        ):
            return st.INPUT_INVALID
        if vx < 0.0:
            return st.REVERSING | st.SPEED_LOW if vx > -self._vx_min else st.REVERSING
        if vx < self._vx_min:
            self.direction.stop()
            return st.SPEED_LOW
        d = self.direction
        if vx < d.v_max:
            if d.update(yaw_rate, vx, delta) == REVERSE:
                return st.REVERSING
        elif d.score != d.confirm:  # (`update` at speed, without the call on the hot path)
            d.forward()
        return 0

    @property
    def direction_known(self) -> bool:
        """Whether the driving direction is known (learning waits for it: `guard`)."""
        return self.direction.direction != UNKNOWN

    @abstractmethod
    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        """Advance one fixed step dt with the latest samples; return the status word."""

    def hold(self, t: float) -> int:
        """Hold every estimate this step at t (s), whatever the samples: no integration, no
        learning, and the next step starts afresh, as after unusable inputs (the service holds
        the estimator so while an input is stuck). Returns the status word: the stiffness
        keeps its validity, v_y and r are not valid.

        This default holds through the step's own guard (with samples no guard passes) and
        leaves out the INPUT_INVALID that sets; an estimator overrides it with its own hold."""
        nan = math.nan
        self.status = self.step(t, nan, nan, nan, nan) & ~st.INPUT_INVALID
        return self.status

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial state (states, gains, covariance)."""

    @abstractmethod
    def restore(self, learned: Learned) -> None:
        """Start from previously learned stiffness (persisted state), keeping the rest; an
        estimator that learns the yaw inertia takes its I_z/m too."""

    def learned(self) -> Learned:
        return Learned(self.cf, self.cr, self.var_cf, self.var_cr)


EstimatorFactory = Callable[[Params], Estimator]
_REGISTRY: dict[str, EstimatorFactory] = {}

DEFAULT_ESTIMATOR = "ekf"


def register(name: str, factory: EstimatorFactory) -> None:
    _REGISTRY[name] = factory


def estimator_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_estimator(name: str, params: Params) -> Estimator:
    """Build the estimator registered under `name` (`paper`, `paper-literal`, `ekf`)."""
    _load_builtin()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown estimator {name!r}: expected one of {', '.join(sorted(_REGISTRY))}"
        ) from None
    return factory(params)


def _load_builtin() -> None:
    # Imported here so that the modules register themselves without an import cycle.
    from canest.core import ekf, paper  # noqa: F401
