"""Driving scenarios: speed, steering and road (true C_f, C_r, μ) over time, named segments.

`steer(t)` is the steering angle the car's sensor reports [rad]; `steering_ratio` maps it to the
front-wheel angle the plant sees (δ_fw = steer / ratio): 16 for a steering-wheel angle, 1 when
the scenario gives the front-wheel angle directly (`test1-fw`, the paper's printed reading).

The paper's seven scenarios are open loop (`vx`, `steer` given over time; `maneuver` None). The
scenarios at the limit (`canest.sim.limits`) are closed loop: their `maneuver` is what the
driver (`canest.sim.driver`) is asked to do, and `vx`, `steer` are only its references.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from canest.core.params import DEG, Vehicle
from canest.sim.roads import DRY, DRY_TEST2, ROADS, SNOW, WET, Bank, Road

if TYPE_CHECKING:
    from canest.sim.driver import Maneuver
    from canest.sim.plants import PlantSpec

__all__ = [
    "DRY",
    "DRY_TEST2",
    "ROADS",
    "SNOW",
    "WET",
    "Bank",
    "Road",
    "Scenario",
    "Segment",
    "get_scenario",
    "scenario_names",
    "with_bank",
]


@dataclass(frozen=True)
class Segment:
    name: str
    t0: float  # s
    t1: float  # s
    cf: float  # N/deg per tire, true (the bicycle plant's)
    cr: float  # N/deg per tire, true
    mu: float = 1.0  # -, the road's friction (the MB plant's tire friction scale)

    @property
    def road(self) -> Road:
        return Road(self.name, self.cf, self.cr, self.mu)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float  # s
    vx: Callable[[float], float]  # m/s
    steer: Callable[[float], float]  # rad, as the sensor reports it (see steering_ratio)
    steering_ratio: float  # -, steer / front-wheel angle
    segments: tuple[Segment, ...]
    maneuver: Maneuver | None = None  # closed loop: what the driver does (None: open loop)
    bank: Bank | None = None  # the road's bank θ(t, s) (None: flat, θ = 0)

    def road(self, t: float) -> tuple[float, float]:
        """True (C_f, C_r) in N/deg per tire at time t."""
        for seg in self.segments:
            if t < seg.t1:
                return seg.cf, seg.cr
        last = self.segments[-1]
        return last.cf, last.cr

    def bank_at(self, t: float, s: float) -> float:
        """The road's bank θ [rad] at time t, s m travelled (+ left side higher; 0 if flat)."""
        return 0.0 if self.bank is None else self.bank.theta(t, s)

    def segment_at(self, t: float) -> Segment:
        """The road segment at time t (the last one after the end)."""
        for seg in self.segments:
            if t < seg.t1:
                return seg
        return self.segments[-1]


def with_bank(scenario: Scenario, bank: Bank) -> Scenario:
    """`scenario` on a road banked by `bank` (its description says so)."""
    return replace(scenario, bank=bank, description=f"{scenario.description}; bank {bank.label}")


def _understeer_gradient(v: Vehicle, cf_deg: float, cr_deg: float) -> float:
    """K [rad/(m/s²)]: δ_ss = L/R + K·a_y for the linear model (two tires per axle)."""
    cf, cr = 2.0 * cf_deg / DEG, 2.0 * cr_deg / DEG
    return v.m / (v.lf + v.lr) * (v.lr / cf - v.lf / cr)


def _three_roads(duration: float = 60.0) -> tuple[Segment, ...]:
    third = duration / 3.0
    return (
        Segment("snow", 0.0, third, *SNOW, mu=ROADS["snow"].mu),
        Segment("wet", third, 2 * third, *WET, mu=ROADS["wet"].mu),
        Segment("dry", 2 * third, duration, *DRY, mu=ROADS["dry"].mu),
    )


def _test1(front_wheel: bool) -> Scenario:
    # δ_d = 16.5·sin(0.5·π·t) deg (§4.1), at 36 km/h, snow → wet → dry every 20 s
    ratio = 1.0 if front_wheel else 16.0
    return Scenario(
        name="test1-fw" if front_wheel else "test1",
        description=(
            "paper Test#1, 16.5° sine read as a "
            + ("front-wheel" if front_wheel else "steering-wheel (ratio 16)")
            + " angle"
        ),
        duration=60.0,
        vx=lambda t: 10.0,
        steer=lambda t: 16.5 * DEG * math.sin(0.5 * math.pi * t),
        steering_ratio=ratio,
        segments=_three_roads(),
    )


def _test2(vehicle: Vehicle) -> Scenario:
    # ERRATA 9: V_x = 16.5 − 8.5·cos(2πt/30) m/s; a 150 m circle (ramped in over 3 s) plus a 5°
    # steering-wheel sine at 0.2 Hz, on a dry road.
    radius = 150.0
    ratio = 16.0
    k_us = _understeer_gradient(vehicle, *DRY_TEST2)
    wheelbase = vehicle.lf + vehicle.lr

    def vx(t: float) -> float:
        return 16.5 - 8.5 * math.cos(2.0 * math.pi * t / 30.0)

    def steer(t: float) -> float:
        v = vx(t)
        circle = wheelbase / radius + k_us * v * v / radius  # front-wheel, rad
        ramp = min(t / 3.0, 1.0)
        return ratio * circle * ramp + 5.0 * DEG * math.sin(2.0 * math.pi * 0.2 * t)

    return Scenario(
        "test2",
        "paper Test#2 (ERRATA 9): 150 m circle at 8–25 m/s, dry",
        60.0,
        vx,
        steer,
        ratio,
        (Segment("dry", 0.0, 60.0, *DRY_TEST2),),
    )


def _straight() -> Scenario:
    # 20 s of the Test#1 sine on a wet road to converge, then 60 s dead straight.
    def steer(t: float) -> float:
        return 16.5 * DEG * math.sin(0.5 * math.pi * t) if t < 20.0 else 0.0

    wet = ROADS["wet"].mu
    return Scenario(
        "straight",
        "20 s sine steering (wet), then 60 s straight",
        80.0,
        lambda t: 15.0,
        steer,
        16.0,
        (Segment("turn", 0.0, 20.0, *WET, mu=wet), Segment("straight", 20.0, 80.0, *WET, mu=wet)),
    )


def _lane_change() -> Scenario:
    # ISO 3888-1-like double lane change at 80 km/h, every 8 s: a full steering sine to the
    # left lane (2.5 s), 1 s straight, the mirror back (2.5 s); steering-wheel amplitude 35°.
    period, t_lc, hold, amp = 8.0, 2.5, 1.0, 35.0 * DEG

    def steer(t: float) -> float:
        tau = (t % period) - 1.0
        if 0.0 <= tau < t_lc:
            return amp * math.sin(2.0 * math.pi * tau / t_lc)
        tau -= t_lc + hold
        if 0.0 <= tau < t_lc:
            return -amp * math.sin(2.0 * math.pi * tau / t_lc)
        return 0.0

    return Scenario(
        "lane-change",
        "ISO 3888-1-like double lane changes at 80 km/h, dry",
        40.0,
        lambda t: 80.0 / 3.6,
        steer,
        16.0,
        (Segment("dry", 0.0, 40.0, *DRY),),
    )


def _step_steer() -> Scenario:
    # ISO 7401-like step steer at 72 km/h: 40° steering-wheel steps (0.1 s ramp), alternating
    # left and right, 5 s held, 5 s straight; wet road.
    amp, ramp = 40.0 * DEG, 0.1

    def steer(t: float) -> float:
        k, tau = divmod(t, 10.0)
        sign = 1.0 if int(k) % 2 == 0 else -1.0
        if tau < 1.0 or tau >= 6.0 + ramp:
            return 0.0
        if tau < 1.0 + ramp:
            return sign * amp * (tau - 1.0) / ramp
        if tau < 6.0:
            return sign * amp
        return sign * amp * (1.0 - (tau - 6.0) / ramp)

    return Scenario(
        "step-steer",
        "ISO 7401-like ±40° step steers at 72 km/h, wet",
        40.0,
        lambda t: 20.0,
        steer,
        16.0,
        (Segment("wet", 0.0, 40.0, *WET, mu=ROADS["wet"].mu),),
    )


def _crawl() -> Scenario:
    # Speed falls from 10 m/s through zero to −2 m/s (reversing) and back up, with a slow sine.
    def vx(t: float) -> float:
        return 4.0 + 6.0 * math.cos(2.0 * math.pi * t / 40.0)

    return Scenario(
        "crawl",
        "speed 10 → −2 → 10 m/s through zero, sine steering, dry",
        40.0,
        vx,
        lambda t: 30.0 * DEG * math.sin(0.5 * math.pi * t),
        16.0,
        (Segment("dry", 0.0, 40.0, *DRY),),
    )


PAPER_SCENARIOS = ("test1", "test1-fw", "test2", "straight", "lane-change", "step-steer", "crawl")


def scenario_names() -> list[str]:
    """Every scenario: the paper's seven, then the ones at the limit (`canest.sim.limits`)."""
    from canest.sim.limits import LIMIT_SCENARIOS

    return [*PAPER_SCENARIOS, *LIMIT_SCENARIOS]


def get_scenario(
    name: str, vehicle: Vehicle | None = None, plant: PlantSpec | None = None, short: bool = False
) -> Scenario:
    """The scenario called `name`; ValueError naming the choices otherwise.

    A scenario at the limit is built for the plant it runs on (`plant`, default the bicycle
    of `vehicle`): its steering amplitudes and speeds follow that plant's own linear model
    and friction. `short` picks its short variant (the tests'); the paper's seven have none.
    """
    from canest.sim.limits import LIMIT_SCENARIOS, limit_scenario

    if name in LIMIT_SCENARIOS:
        return limit_scenario(name, vehicle or Vehicle(), plant, short)
    if short:
        raise ValueError(
            f"scenario {name!r} has no short variant: only {', '.join(LIMIT_SCENARIOS)} have one"
        )
    v = vehicle or Vehicle()
    builders: dict[str, Callable[[], Scenario]] = {
        "test1": lambda: _test1(False),
        "test1-fw": lambda: _test1(True),
        "test2": lambda: _test2(v),
        "straight": _straight,
        "lane-change": _lane_change,
        "step-steer": _step_steer,
        "crawl": _crawl,
    }
    try:
        return builders[name]()
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}: expected one of {', '.join(scenario_names())}"
        ) from None
