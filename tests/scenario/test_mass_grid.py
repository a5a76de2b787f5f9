"""The mass and the yaw inertia unknown (issue 13): the identifiable set on corners of the grid.

The estimator is given m0 = f_m·m and I_z0 = f_I·I_z with f_m, f_I at the grid's worst
corners (0.8, 1.2) and (1.2, 0.8), where I_z0/m0 is 1.5× and 0.67× the truth, and learns the
inertia (`learn_inertia: true`, what a car of uncertain mass runs). Realistic noise with bias,
dt 10 ms, three seeds, Test#1 and Test#2 on the bicycle plant (60 s each). The goals are those of
docs/results.md (`tools/mass_results.py`, the whole grid):
  (m0/m)·C within 3 %, K_us within 3 %, I_z/m within 5 % after 60 s, NEES in [0.5, 2].
Where a goal is not met, the test asserts the level reached (the full grid's figures beside)
and says so. With the inertia held (the default) the same corners are asserted worse: that
is what learning it buys.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from canest.core import status as st
from canest.core.ekf import EkfEstimator
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

SEEDS = range(3)
CORNERS = ((0.8, 1.2), (1.2, 0.8))
G = 9.80665
RECORD = ("var_cf", "var_cr", "k_us", "var_k_us", "iz_m", "var_iz_m")


def _run(scenario: str, fm: float, fi: float, seed: int, learn: bool) -> dict[str, Any]:
    p = sim_params(0.01, "realistic", True, "exact")
    v = p.vehicle
    p = replace(
        p,
        nominal=replace(p.nominal, m0=fm * v.m, iz0=fi * v.iz),
        ekf=replace(p.ekf, learn_inertia=learn),
    )
    est = EkfEstimator(p)
    sc = get_scenario(scenario, v)
    tr = simulate(sc, est, p, seed=seed, record=RECORD)
    ex = tr.extra
    wb = v.lf + v.lr
    c_err, k_err, nees_c, nees_k = [], [], [], []
    k_valid = k_out = 0  # rows flagged KUS_VALID, and of them those beyond 3σ
    for seg in sc.segments:
        sel = (tr.t >= 0.5 * (seg.t0 + seg.t1)) & (tr.t < seg.t1)
        for est_c, var, true in (
            (tr.cf_est, ex["var_cf"], seg.cf),
            (tr.cr_est, ex["var_cr"], seg.cr),
        ):
            e = float(np.mean(est_c[sel])) - fm * true  # against (m0/m)·C
            c_err.append(abs(e) / (fm * true))
            nees_c.append(e * e / float(np.mean(var[sel])))
        kt = v.m * G / (2.0 * wb) * (v.lr / seg.cf - v.lf / seg.cr)
        e = float(np.mean(ex["k_us"][sel])) - kt
        k_err.append(abs(e) / kt)
        nees_k.append(e * e / float(np.mean(ex["var_k_us"][sel])))
        on = (tr.t >= seg.t0) & (tr.t < seg.t1) & ((tr.status & st.KUS_VALID) != 0)
        k_valid += int(on.sum())
        k_out += int(np.sum((ex["k_us"][on] - kt) ** 2 > 9.0 * ex["var_k_us"][on]))
    tail = tr.t >= tr.t[-1] - 5.0
    izm_true = v.iz / v.m
    e = float(np.mean(ex["iz_m"][tail])) - izm_true
    var_i = float(np.mean(ex["var_iz_m"][tail]))
    return {
        "c": max(c_err),
        "k": max(k_err),
        "izm": abs(e) / izm_true,
        "nees_c": nees_c,
        "nees_k": nees_k,
        "nees_i": e * e / var_i if var_i > 0.0 else math.nan,
        "kus_valid": bool(est.status & st.KUS_VALID),
        "k_valid": k_valid,
        "k_out": k_out,
        "iz_valid": bool(est.status & st.IZ_M_VALID),
    }


@pytest.fixture(scope="module", params=["test1", "test2"])
def grid(request: pytest.FixtureRequest) -> dict[str, Any]:
    sc = request.param
    return {
        "scenario": sc,
        "learned": [_run(sc, fm, fi, s, True) for fm, fi in CORNERS for s in SEEDS],
        "held": [_run(sc, fm, fi, s, False) for fm, fi in CORNERS[:1] for s in SEEDS],
    }


def _pct(runs: list[dict[str, Any]], key: str, q: float) -> float:
    return float(np.percentile([r[key] for r in runs], q))


def test_the_stiffness_for_the_configured_mass(grid: dict[str, Any]) -> None:
    runs = grid["learned"]
    c50, c90 = _pct(runs, "c", 50), _pct(runs, "c", 90)
    # goal: (m0/m)·C within 3 % (the worst segment and axle). Not met on these corners:
    # measured median 5.9 % (Test#1) and 7.8 % (Test#2), p90 11-12 %, worst 14 %; the CRB
    # alone is 3.6 % on Test#1's dry segment and 1.5 % on Test#2 (docs/results.md)
    assert c50 < 0.10 and c90 < 0.16, (c50, c90)
    # what learning the inertia buys: with I_z0/m0 held 1.5× too high the error is larger
    held = _pct(grid["held"], "c", 50)
    mine = float(np.median([r["c"] for r in runs[: len(SEEDS)]]))  # the same corner
    assert mine < held, (mine, held)


def test_the_understeer_gradient_whatever_the_mass(grid: dict[str, Any]) -> None:
    runs = grid["learned"]
    assert _pct(runs, "k", 90) < 0.03, [r["k"] for r in runs]  # the goal, 3 %: met (≤ 2.2 %)
    assert all(r["kus_valid"] for r in runs)
    # flagged valid means within 3σ (≤ 1 % of the rows flagged KUS_VALID beyond it)
    assert sum(r["k_out"] for r in runs) <= 0.01 * sum(r["k_valid"] for r in runs)
    # without learning the inertia, near it (a steady-state figure; measured ≤ 3.9 %)
    assert _pct(grid["held"], "k", 90) < 0.05, [r["k"] for r in grid["held"]]


def test_the_yaw_inertia_over_the_mass_after_60_s(grid: dict[str, Any]) -> None:
    runs = grid["learned"]
    i90 = _pct(runs, "izm", 90)
    if grid["scenario"] == "test1":
        assert i90 < 0.05, i90  # the goal, 5 %: met (measured ≤ 3.2 %)
    else:
        # goal 5 %: not met on Test#2 (its yaw transients are few; CRB 2.9 %): measured
        # p90 12 % on these corners, 8.7 % over the whole grid
        assert i90 < 0.20, i90
    # the held inertia is I_z0/m0, 50 % off on this corner, and says it is not learned
    assert all(not r["iz_valid"] for r in grid["held"])


def test_the_sigmas_are_not_too_small(grid: dict[str, Any]) -> None:
    runs = grid["learned"]
    nees_c = float(np.mean([x for r in runs for x in r["nees_c"]]))
    nees_k = float(np.mean([x for r in runs for x in r["nees_k"]]))
    nees_i = float(np.mean([r["nees_i"] for r in runs]))
    # goal: NEES in [0.5, 2]. The upper side holds (σ not overconfident); the lower does
    # not: the σ of C and I_z/m carry the model's own share (c_model_std 8 %, iz_model_std
    # 12 %), which the bicycle plant does not have, and K_us's σ is that share propagated
    # (measured 0.08-0.09 for C, 0.01-0.02 for K_us)
    assert nees_c < 2.0 and nees_k < 2.0 and nees_i < 2.0, (nees_c, nees_k, nees_i)
