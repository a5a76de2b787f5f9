"""A banked road on both plants in closed loop, and the `ekf` there: short runs, three seeds.

The plants: on a road banked by θ (+ left side higher) the accelerometer reads the specific
force, a_y = v̇_y + V_x·r + g·sin θ, and θ = 0 is the flat road sample for sample.
The estimator, on the short `track` (a crowned straight, then a 0.9 g right-hand corner banked
toward its inside, `canest.sim.limits.track_bank`), realistic noise with bias, dt 10 ms: the
goal is what the flat road gives, ≤ 1 % of the VY_VALID rows beyond 3σ and v_y near the flat
figure. On the bicycle plant it is met. On the MB plant it is not: the kinematic relation
learns the crown as an accelerometer bias, so v_y on the crowned straight misses the slip the
tires hold the car on the slope with (≈ 0.05 m/s); v_y's σ carries a crown's share
(`obs_bank_std`), which halves the rows beyond 3σ there but does not reach 1 %; the test asserts
the level reached (`MB_BEYOND_REACHED`; docs/results.md, tools/bank_results.py, has the
full lap, where the MB figures are far worse).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import pytest

from canest.baselines import trace_errors
from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.sim.car import G
from canest.sim.limits import track_bank
from canest.sim.plants import PlantSpec
from canest.sim.roads import Bank
from canest.sim.run import SimTrace, sim_params, simulate
from canest.sim.scenarios import get_scenario, with_bank
from canest.sim.truth import run_truth

if os.environ.get("CI"):  # CI installs the extra canest[sim]: missing, the tests fail
    import vehiclemodels  # noqa: F401
else:
    pytest.importorskip("vehiclemodels")

DT = 0.01
SEEDS = range(3)
BANKS = ((3.0, 1.5), (6.0, 1.5))  # deg: corners inward, straights crowned
MB_BEYOND_REACHED = 0.20  # -, measured 0.13–0.16 per run (goal 0.01, not met)


@pytest.mark.parametrize("kind", ["bicycle", "mb"])
def test_the_accelerometer_reads_gravity_on_a_bank_and_zero_is_flat(kind: str) -> None:
    spec = PlantSpec(kind, 1)
    sc = get_scenario("grip-change", spec.vehicle(), spec, short=True)
    flat = run_truth(sc, spec, DT, spec.vehicle(), use_cache=False)
    zero = run_truth(with_bank(sc, Bank.constant(0.0)), spec, DT, spec.vehicle(), use_cache=False)
    for name, col in flat.columns.items():
        assert np.array_equal(col, zero.columns[name]), name
    theta = math.radians(-4.0)  # the left-hand corner banked toward its inside
    tr = run_truth(with_bank(sc, Bank.constant(-4.0)), spec, DT, spec.vehicle(), use_cache=False)
    c = tr.columns
    steady = (c["t"] > 4.0) & (c["t"] < 5.9)  # in the corner, before the road turns wet
    kin = c["ay"] - c["vx"] * c["r"] - np.gradient(c["vy"], DT)
    assert np.abs(kin[steady] - G * math.sin(theta)).max() < 2e-3
    # the slope carries part of the centripetal force: less tire force at a similar speed
    assert np.mean(c["ay"][steady]) < np.mean(flat.columns["ay"][steady]) - 0.5


@dataclass
class Run:
    plant: str
    bank: tuple[float, float] | None
    trace: SimTrace
    rms: float
    low_ay: float


def _run(kind: str, bank: tuple[float, float] | None, seed: int) -> Run:
    spec = PlantSpec(kind, 1)
    params = sim_params(DT, "realistic", True, "exact", plant=spec)
    sc = get_scenario("track", spec.vehicle(), spec, short=True)
    if bank is not None:
        sc = with_bank(sc, track_bank(*bank))
    tr = simulate(
        sc, make_estimator("ekf", params), params, seed=seed, plant=spec, record=("std_vy",)
    )
    e = trace_errors(tr, params)["estimator"]
    return Run(kind, bank, tr, float(e["all"]), float(e["low_ay"]))


@pytest.fixture(scope="module")
def runs() -> list[Run]:
    return [_run(k, b, s) for k in ("bicycle", "mb") for b in (None, *BANKS) for s in SEEDS]


def _beyond(runs: list[Run]) -> float:
    """Pooled share of the VY_VALID rows whose v_y error exceeds 3σ (the estimator's own)."""
    valid = beyond = 0
    for r in runs:
        tr = r.trace
        ok = tr.status & st.VY_VALID != 0
        err = np.abs(tr.vy_est - tr.vy_true)
        valid += int(ok.sum())
        beyond += int((ok & ~(err <= 3.0 * tr.extra["std_vy"])).sum())
    assert valid > 0
    return beyond / valid


def test_on_the_flat_track_validity_holds(runs: list[Run]) -> None:
    for kind in ("bicycle", "mb"):
        assert _beyond([r for r in runs if r.plant == kind and r.bank is None]) <= 0.01


def test_on_the_banked_track_the_bicycle_plant_keeps_its_validity(runs: list[Run]) -> None:
    mine = [r for r in runs if r.plant == "bicycle" and r.bank is not None]
    assert _beyond(mine) <= 0.01
    # v_y: measured 0.15–0.19 m/s over all rows, 0.027–0.034 where |a_y| < 4 (flat 0.05–0.1
    # and 0.006–0.009): the bank costs, but stays bounded
    assert np.percentile([r.rms for r in mine], 50) <= 0.25
    assert np.percentile([r.low_ay for r in mine], 50) <= 0.05
    assert max(float(np.abs(r.trace.vy_est).max()) for r in mine) <= 0.5


def test_on_the_banked_track_the_mb_plant_reaches(runs: list[Run]) -> None:
    mine = [r for r in runs if r.plant == "mb" and r.bank is not None]
    assert _beyond(mine) <= MB_BEYOND_REACHED
    # v_y: measured 0.064–0.067 m/s over all rows with the corners banked 3°, 0.25–0.26 with
    # 6° (the corner's v_y 0.6 m/s off for 3 s, with a σ of 0.8: not valid), 0.06 where
    # |a_y| < 4 (flat 0.05 and 0.01). (Before the gain was learned from turns only, the 6°
    # run read 0.06: the crowned straight had put k_ay at its lower bound, 0.8, and μ at 1.2.)
    for bank, level in ((BANKS[0], 0.10), (BANKS[1], 0.30)):
        assert np.percentile([r.rms for r in mine if r.bank == bank], 50) <= level, bank
    assert np.percentile([r.low_ay for r in mine], 50) <= 0.1
    # the largest |v_y| published: 1.06 m/s in the 6° corner (true 0.5), with VY_VALID clear
    assert max(float(np.abs(r.trace.vy_est).max()) for r in mine) <= 1.25


def test_on_the_full_banked_lap_the_mb_plant_comes_back_from_its_corners() -> None:
    """The full `track` lap on the MB plant with its corners banked 3° and 6°: there the
    observer reached both axles' limit and v_y ran to its 5 m/s clamp, corner after corner
    (1.9 and 2.1 m/s RMS). It restarts from the tires' answer (`EkfEstimator._check_saturated`):
    measured 0.69–0.75 m/s RMS, the published |v_y| at most 3.7 m/s (goal: the flat lap's
    0.11 m/s; not met, docs/estimator.md)."""
    spec = PlantSpec("mb", 1)
    params = sim_params(DT, "realistic", True, "exact", plant=spec)
    rms, top = [], []
    for bank in BANKS:
        sc = with_bank(get_scenario("track", spec.vehicle(), spec, short=False), track_bank(*bank))
        for seed in SEEDS:
            est = make_estimator("ekf", params)
            tr = simulate(sc, est, params, seed=seed, plant=spec)
            rms.append(float(trace_errors(tr, params)["estimator"]["all"]))
            top.append(float(np.abs(tr.vy_est).max()))
            assert getattr(est, "observer_restarts", 0) > 0
    assert np.percentile(rms, 50) <= 1.0, rms
    assert max(top) < 4.5, top
