"""The steering-offset tracker (canest.core.ekf.steer): the steady-state relation (D1) with a
planted offset and understeer, what it leaves alone, its bound."""

from __future__ import annotations

import math
import random

from canest.core.ekf.steer import SteerOffset
from canest.core.params import EkfTuning

H = 0.02
L = 2.9
DEG = math.pi / 180.0


def _drive(
    tracker: SteerOffset, offset: float, k: float, seconds: float, seed: int, v: float = 20.0
) -> None:
    """Steady stretches of 4 s each: straights and turns both ways, |a_y| ≤ 2.5 m/s²."""
    rnd = random.Random(seed)
    n = round(seconds / H)
    per = round(4.0 / H)
    ay = 0.0
    for i in range(n):
        if i % per == 0:
            ay = rnd.choice((0.0, 0.0, -2.5, -1.0, 1.0, 2.5))
        r = ay / v
        delta = L * r / v + k * ay + offset
        tracker.update(delta + rnd.gauss(0.0, 1e-4), r + rnd.gauss(0.0, 1e-3), v, 0.0)


def test_a_planted_offset_is_found_within_its_sigma() -> None:
    tu = EkfTuning()
    for seed in range(5):
        tr = SteerOffset(tu, H, L)
        offset = (2.0 - seed) * DEG / 16.0  # 2° … −2° of steering wheel at 16:1
        _drive(tr, offset, 0.0005, 60.0, seed)
        err = tr.offset - offset
        sd = math.sqrt(tr.p_dd)
        assert abs(err) < 3.0 * sd, (seed, err, sd)
        assert abs(err) < 0.1 * DEG / 16.0, (seed, err)  # 0.1° of steering wheel
        assert sd < 0.3 * tu.steer_offset0_std


def test_nothing_is_learned_below_the_speed_or_in_a_transient() -> None:
    tu = EkfTuning()
    tr = SteerOffset(tu, H, L)
    _drive(tr, 0.003, 0.0, 20.0, 0, v=0.5 * tu.steer_v_min)
    assert tr.offset == 0.0
    assert tr.p_dd >= tu.steer_offset0_std**2
    # a steering sine of 2 s period: never steady
    tr = SteerOffset(tu, H, L)
    for i in range(1000):
        t = i * H
        delta = 0.02 * math.sin(math.pi * t) + 0.003
        tr.update(delta, 0.1 * math.sin(math.pi * t - 0.3), 20.0, 0.0)
    assert tr.offset == 0.0


def test_the_offset_is_bounded_and_a_reset_forgets_it() -> None:
    tu = EkfTuning()
    tr = SteerOffset(tu, H, L)
    _drive(tr, 0.2, 0.0, 30.0, 1)  # 0.2 rad: a steering angle mapped to the wrong signal
    assert tr.offset == tu.steer_offset_max
    tr.reset()
    assert tr.offset == 0.0
    assert tr.p_dd == tu.steer_offset0_std**2


def _straight_at_changing_speed():
    """(params, scenario): 2° of steering-wheel offset and the gyro's bias on the bicycle
    plant, a straight at 7-23 m/s."""
    from dataclasses import replace

    from canest.sim.run import sim_params
    from canest.sim.scenarios import DRY_TEST2, Scenario, Segment

    base = sim_params(0.01, "realistic", True, "exact")
    params = replace(base, sensors=replace(base.sensors, steer_bias=2.0 * DEG))
    drive = Scenario(
        "straight-speeds",
        "a straight at 7-23 m/s",
        80.0,
        lambda t: 15.0 + 8.0 * math.sin(2.0 * math.pi * t / 40.0),
        lambda t: 0.0,
        16.0,
        (Segment("dry", 0.0, 80.0, *DRY_TEST2),),
    )
    return params, drive


def test_nothing_is_learned_while_the_inputs_are_frozen() -> None:
    """GIVEN the service has frozen learning (an input stale or stuck), THEN the offset stays."""
    from canest.core.ekf import EkfEstimator
    from canest.sim.run import simulate

    params, drive = _straight_at_changing_speed()
    est = EkfEstimator(params)
    est.frozen = True
    simulate(drive, est, params, seed=1)
    assert est.steer.offset == 0.0 and not est.steer.known


def test_the_estimator_keeps_a_known_offset_across_a_restart() -> None:
    """GIVEN 2° of steering-wheel offset and the gyro's bias on the bicycle plant, on a straight
    at a speed between 7 and 23 m/s (what separates the offset from the bias), WHEN the ekf has
    run, THEN its learned state carries the offset within its σ, and a new estimator restored
    from it corrects by it from the start (known: no straights needed again)."""
    from canest.core.ekf import EkfEstimator
    from canest.sim.run import simulate

    params, drive = _straight_at_changing_speed()
    est = EkfEstimator(params)
    simulate(drive, est, params, seed=1)
    saved = est.learned()
    truth = 2.0 * DEG / 16.0
    assert saved.steer_offset is not None and saved.var_steer_offset is not None
    assert abs(saved.steer_offset - truth) < 3.0 * math.sqrt(saved.var_steer_offset)
    assert saved.var_steer_offset < EkfTuning().steer_known_std ** 2  # (measured: 0.0026 rad)
    fresh = EkfEstimator(params)
    assert fresh.learned().steer_offset is None
    fresh.restore(saved)
    assert fresh.steer.known and fresh.steer.correction == saved.steer_offset
    assert fresh.learned().steer_offset == saved.steer_offset
