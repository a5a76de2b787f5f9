"""A steering sensor that is not zeroed (canest.core.ekf.steer), on the multibody plant.

A real car's steering-angle sensor reads a degree or more off the wheels' straight-ahead.
Unlearned, a ±2° offset of steering wheel makes the short track's v_y 0.10-0.31 m/s RMS
(0.06-0.14 m/s where |a_y| < 4 m/s²) against 0.054-0.061 (0.010-0.011) zeroed; learned, it is
0.043-0.086 (0.010-0.023), measured over seeds 0-2 (`learn_steer_offset` off / on). The
thresholds sit between the two.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from canest.baselines import trace_errors
from canest.core.estimator import make_estimator
from canest.core.status import Status
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

SPEC = PlantSpec("mb", 1)
SEEDS = range(3)


def _runs(offset_deg: float, learn: bool = True) -> list[tuple[float, float, float]]:
    """(v_y RMS all rows, v_y RMS |a_y| < 4, share of VY_VALID rows beyond 3σ) per seed."""
    base = sim_params(0.01, "realistic", True, "exact", plant=SPEC)
    params = replace(
        base,
        sensors=replace(base.sensors, steer_bias=offset_deg * math.pi / 180.0),
        ekf=replace(base.ekf, learn_steer_offset=learn),
    )
    scenario = get_scenario("track", params.vehicle, SPEC, short=True)
    out = []
    for seed in SEEDS:
        tr = simulate(
            scenario,
            make_estimator("ekf", params),
            params,
            seed=seed,
            plant=SPEC,
            record=("std_vy",),
        )
        e = trace_errors(tr, params)["estimator"]
        err = np.abs(np.asarray(tr.vy_est) - np.asarray(tr.vy_true))
        valid = (np.asarray(tr.status) & int(Status.VY_VALID)) != 0
        beyond = (
            float(np.mean(err[valid] > 3.0 * tr.extra["std_vy"][valid])) if valid.any() else 0.0
        )
        out.append((e["all"], e["low_ay"], beyond))
    return out


@pytest.fixture(scope="module")
def zeroed() -> list[tuple[float, float, float]]:
    return _runs(0.0)


@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_an_offset_steering_sensor_costs_little(zeroed, offset: float) -> None:
    runs = np.array(_runs(offset))
    ref = np.array(zeroed)
    assert runs[:, 0].max() < 1.5 * ref[:, 0].max(), (runs, ref)
    assert runs[:, 1].max() < 0.035, runs
    assert runs[:, 2].max() <= 0.01, runs  # VY_VALID means within 3σ


def test_unlearned_the_offset_costs_what_the_thresholds_exclude(zeroed) -> None:
    """The same checks fail with the tracker off: the test can fail."""
    runs = np.array(_runs(-2.0, learn=False))
    ref = np.array(zeroed)
    assert runs[:, 0].min() > 1.5 * ref[:, 0].max(), (runs, ref)
    assert runs[:, 1].min() > 0.035, runs


def test_zeroed_the_estimates_match_the_tracker_off(zeroed) -> None:
    off = np.array(_runs(0.0, learn=False))
    assert np.abs(np.array(zeroed)[:, 0] - off[:, 0]).max() < 0.01, (zeroed, off)
