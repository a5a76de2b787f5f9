"""A road bank in the bicycle plant: the kinematics it gives, its sign, and θ = 0 unchanged.

Sign (canest.sim.roads.Bank): θ > 0 when the road's left side is higher; the accelerometer
reads the specific force, a_y = v̇_y + V_x·r + g·sin θ.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from canest.core.params import Vehicle
from canest.sim.car import G
from canest.sim.limits import limit_bank, track_bank, track_profile
from canest.sim.plant import Plant
from canest.sim.roads import Bank
from canest.sim.scenarios import get_scenario, with_bank

DRY = (1400.0, 1745.0)


def _steady(bank: float, delta: float = 0.03, v: float = 20.0) -> Plant:
    plant = Plant(Vehicle())
    for _ in range(20000):  # 20 s at 1 ms: the corner is steady
        plant.step(0.001, v, delta, *DRY, bank)
    return plant


@pytest.mark.parametrize("deg", [-6.0, -3.0, 1.5, 4.0])
def test_a_steady_banked_corner_reads_gravity_beside_v_r(deg: float) -> None:
    theta = math.radians(deg)
    v = 20.0
    plant = _steady(theta, v=v)
    before = (plant.vy, plant.r)
    plant.step(0.001, v, 0.03, *DRY, theta)
    assert abs(plant.vy - before[0]) < 1e-9 and abs(plant.r - before[1]) < 1e-9  # steady
    ay = plant.accel(v, 0.03, *DRY, theta)
    # v̇_y = 0: a_y,meas − V·r = g·sin θ
    assert ay - v * plant.r == pytest.approx(G * math.sin(theta), abs=1e-6)


def test_a_corner_banked_inward_turns_tighter_and_reads_less_than_v_r() -> None:
    flat = _steady(0.0)
    inward = _steady(math.radians(-4.0))  # a left turn (δ > 0), left side lower
    assert inward.r > flat.r  # the same steering turns tighter
    a_in = inward.accel(20.0, 0.03, *DRY, math.radians(-4.0))
    assert a_in < 20.0 * inward.r  # the slope carries part of the centripetal force


def test_zero_bank_is_the_flat_plant_bit_for_bit() -> None:
    a, b = Plant(Vehicle()), Plant(Vehicle())
    for k in range(3000):
        d = 0.05 * math.sin(0.003 * k)
        a.step(0.001, 15.0, d, *DRY)
        b.step(0.001, 15.0, d, *DRY, 0.0)
    assert (a.vy, a.r, a.ay) == (b.vy, b.r, b.ay)
    slow_a, slow_b = Plant(Vehicle()), Plant(Vehicle())
    slow_a.step(0.001, 1.0, 0.1, *DRY)
    slow_b.step(0.001, 1.0, 0.1, *DRY, math.radians(2.0))
    assert slow_b.ay - slow_a.ay == pytest.approx(G * math.sin(math.radians(2.0)))


def test_the_track_is_banked_toward_the_inside_and_crowned_on_its_straights() -> None:
    bank = track_bank(6.0, 1.5)
    s, kappa, _ = track_profile()
    # every corner's constant-radius arc (not its transitions): left + (κ > 0), right −
    flat = np.r_[False, (kappa[1:-1] == kappa[:-2]) & (kappa[1:-1] == kappa[2:]), False]
    arc = flat & (kappa != 0.0)
    left = s[arc & (kappa > 0.0)]
    right = s[arc & (kappa < 0.0)]
    straight = s[kappa == 0.0]
    assert len(left) > 100 and len(right) > 100 and len(straight) > 100
    assert all(bank.theta(0.0, x) == pytest.approx(math.radians(-6.0)) for x in left[::50])
    assert all(bank.theta(0.0, x) == pytest.approx(math.radians(6.0)) for x in right[::50])
    assert all(bank.theta(0.0, x) == pytest.approx(math.radians(1.5)) for x in straight[::50])
    assert bank.theta(0.0, 1e6) == pytest.approx(math.radians(1.5))  # beyond the lap
    assert "6°" in bank.label and "1.5°" in bank.label


def test_a_scenario_is_flat_unless_banked() -> None:
    sc = get_scenario("test1")
    assert sc.bank is None and sc.bank_at(3.0, 30.0) == 0.0
    banked = with_bank(sc, Bank.constant(2.0))
    assert banked.bank_at(3.0, 30.0) == pytest.approx(math.radians(2.0))
    assert "bank" in banked.description and banked.segments == sc.segments
    assert limit_bank("iso3888-2", 0.0, 1.5).theta(1.0, 2.0) == pytest.approx(math.radians(1.5))
    with pytest.raises(ValueError, match="only the track"):
        limit_bank("iso3888-2", 3.0, 1.5)
