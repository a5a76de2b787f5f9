"""Reverse driving with a speed signal without a sign (most buses): the learned stiffness
survives a parking manoeuvre in reverse, nothing is flagged valid meanwhile, and nothing
absurd is published (`canest.core.direction`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario


def _reverse_manoeuvre(est, params, t0: float, seed: int) -> dict[str, float]:
    """Brake to a stop, 30 s of parking in reverse (the rear axle rolls without slip:
    v_y = l_r·r, r = −V·tan δ/L, a_y = v̇_y − V·r), a stop: what the estimator did."""
    v = params.vehicle
    wb = v.lf + v.lr
    h = params.dt
    rng = np.random.default_rng(seed)
    t = t0
    v_end = 25.0
    for k in range(round(8.0 / h)):  # brake to a stop, straight
        t += h
        est.step(
            t, rng.normal(0, 0.005), rng.normal(0, 0.05), max(0.0, v_end * (1 - k * h / 6)), 0.0
        )
    cf0, cr0 = est.cf, est.cr
    r_prev = 0.0
    max_vy = 0.0
    valid = rev = n = 0
    for k in range(round(30.0 / h)):
        t += h
        tt = k * h
        speed = 3.0 + math.sin(0.3 * tt)
        delta = 0.45 * math.sin(2.0 * math.pi * tt / 8.0)
        r = -speed * math.tan(delta) / wb
        ay = v.lr * (r - r_prev) / h - speed * r
        r_prev = r
        s = est.step(t, r + rng.normal(0, 0.005), ay + rng.normal(0, 0.05), speed, delta)
        max_vy = max(max_vy, abs(est.vy))
        valid += bool(s & st.VY_VALID)
        rev += bool(s & st.REVERSING)
        n += 1
    return {
        "dcf": est.cf / cf0 - 1.0,
        "dcr": est.cr / cr0 - 1.0,
        "max_vy": max_vy,
        "valid": valid / n,
        "reversing": rev / n,
        "t": t,
    }


@pytest.mark.parametrize("estimator", ["ekf", "paper"])
def test_a_reverse_manoeuvre_leaves_the_learned_stiffness_and_publishes_nothing_absurd(estimator):
    params = sim_params(0.01, "realistic", True, "exact")
    worst = {"dc": 0.0, "max_vy": 0.0, "valid": 0.0, "reversing": 1.0}
    for seed in range(3):
        est = make_estimator(estimator, params)
        tr = simulate(get_scenario("test2", params.vehicle), est, params, seed=seed)
        out = _reverse_manoeuvre(est, params, float(tr.t[-1]), seed)
        worst["dc"] = max(worst["dc"], abs(out["dcf"]), abs(out["dcr"]))
        worst["max_vy"] = max(worst["max_vy"], out["max_vy"])
        worst["valid"] = max(worst["valid"], out["valid"])
        worst["reversing"] = min(worst["reversing"], out["reversing"])
    # before canest.core.direction, the ekf left this manoeuvre with C_f −91 %, C_r −89 %
    # and published |v_y| = 5 m/s (its clamp)
    assert worst["reversing"] > 0.97, worst  # held within a fraction of a second
    assert worst["dc"] < 0.03, worst
    # the manoeuvre's own |v_y| = l_r·|r| reaches 1.27 m/s
    assert worst["max_vy"] < 1.5, worst
    # v_y is not called valid in reverse: held once read, and not valid before (the direction
    # unknown; stepped as forward there, it was off by up to 7.5σ)
    assert worst["valid"] == 0.0, worst
