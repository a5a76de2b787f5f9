"""Accuracy of the `ekf` estimator on the simulator (seeded, realistic noise, exact nominal).

Short runs at dt = 10 ms by default; the 1 ms runs are marked slow. The goals are 3 % and
t10 ≤ 3 s. Test#2 meets 3 % in every seed since the window re-fit (E23); Test#1 does not in
every seed (docs/estimator.md, 10-seed tables: worst C_r 5.0 %, seed 0 wet, a 2.6σ draw of the
data: its CRB per 10 s is 1.9 % there, and the filter without the re-fit ends there too; t10 up
to 6.3 s at 1 ms), so the Test#1 tests guard the level reached in all 20 seeds (6 %, t10 ≤ 6.5 s,
v_y RMS < 5 mm/s, r RMS < 0.6 mrad/s) against regressions.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from canest.core.ekf import EkfEstimator
from canest.core.params import Params
from canest.sim.metrics import report
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import BIAS, NOISE_LEVELS

TOL_PCT = 6.0  # goal: 3 % (Test#1: CRB-limited in some seeds, see above)
TEST2_PCT = 3.0  # the goal itself: seeds 0-9 within 2.9 % (bias), 10-19 within 3.9 %
T10_S = 6.5  # goal: 3 s


def _run(scenario: str, dt: float, seed: int = 0, bias: bool = False) -> dict:
    sensors = NOISE_LEVELS["realistic"]
    if bias:
        sensors = replace(sensors, **BIAS)
    params = Params(dt=dt, sensors=sensors).with_exact_nominal()
    est = EkfEstimator(params)
    tr = simulate(get_scenario(scenario, params.vehicle), est, params, seed=seed)
    rep = report(tr, "ekf", "realistic", "exact", params, bias=bias, seed=seed)
    rep["trace"] = tr
    return rep


def _check_test1(rep: dict, tol_pct: float) -> None:
    for seg in rep["segments"]:
        assert abs(seg["cf_err_pct"]) < tol_pct, seg
        assert abs(seg["cr_err_pct"]) < tol_pct, seg
        if seg["name"] != "snow":  # the road changes at 20 s and 40 s
            assert seg["cf_t10_s"] is not None and seg["cf_t10_s"] <= T10_S, seg
            assert seg["cr_t10_s"] is not None and seg["cr_t10_s"] <= T10_S, seg
    assert rep["vy_rms"] < 0.005  # goal 10 mm/s; worst of 10 seeds 2.6 mm/s
    assert rep["r_rms"] < 0.0006  # goal 1 mrad/s; worst of 10 seeds 0.38 mrad/s


def test_test1_10ms() -> None:
    _check_test1(_run("test1", 0.01), TOL_PCT)


@pytest.mark.slow
def test_test1_1ms() -> None:
    _check_test1(_run("test1", 0.001), TOL_PCT)


def test_test1_with_bias_10ms() -> None:
    rep = _run("test1", 0.01, bias=True)
    for seg in rep["segments"]:
        assert abs(seg["cf_err_pct"]) < TOL_PCT, seg  # goal 5 %; seed 0 wet: 5.0 % (above)
        assert abs(seg["cr_err_pct"]) < TOL_PCT, seg


def test_test2_10ms() -> None:
    rep = _run("test2", 0.01)
    seg = rep["segments"][0]
    assert abs(seg["cf_err_pct"]) < TEST2_PCT, seg
    assert abs(seg["cr_err_pct"]) < TEST2_PCT, seg
    assert rep["vy_rms"] < 0.010  # the goal; 10 seeds: mean 5.1, worst 7.7 mm/s


def test_test2_with_bias_10ms() -> None:
    rep = _run("test2", 0.01, bias=True)
    seg = rep["segments"][0]
    assert abs(seg["cf_err_pct"]) < TEST2_PCT, seg  # goal 5 %
    assert abs(seg["cr_err_pct"]) < TEST2_PCT, seg


@pytest.mark.slow
def test_test2_1ms() -> None:
    rep = _run("test2", 0.001)
    seg = rep["segments"][0]
    assert abs(seg["cf_err_pct"]) < TEST2_PCT, seg
    assert abs(seg["cr_err_pct"]) < TEST2_PCT, seg  # 10 seeds: worst 2.0 % (was 5.7 %)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["straight", "test2"])
@pytest.mark.parametrize("seed", [1, 4])
def test_no_start_up_runaway_at_1ms(scenario: str, seed: int) -> None:
    # These seeds ran away from c0 at 1 ms before the variance-decay limit (E19) was 20 ms:
    # the stiffness swung to its bounds and the change detector fired > 100 times.
    rep = _run(scenario, 0.001, seed=seed)
    for seg in rep["segments"]:
        assert abs(seg["cf_err_pct"]) < 7.0, seg
        assert abs(seg["cr_err_pct"]) < 7.0, seg
    assert rep["vy_rms"] < 0.020


def test_straight_does_not_move_the_stiffness() -> None:
    tr = _run("straight", 0.01)["trace"]
    i0 = int(np.searchsorted(tr.t, 22.0))
    assert abs(tr.cf_est[-1] / tr.cf_est[i0] - 1.0) < 0.01
    assert abs(tr.cr_est[-1] / tr.cr_est[i0] - 1.0) < 0.01
