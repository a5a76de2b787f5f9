"""canest.sim.metrics on synthetic arrays with known answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from canest.core.params import Params
from canest.sim.metrics import (
    REPORT_KEYS,
    SEGMENT_KEYS,
    error_pct,
    error_stats,
    last_half_mean,
    report,
    report_from_arrays,
    segment_rows,
    summary,
    time_to_band,
    window_mean,
)
from canest.sim.run import SimTrace
from canest.sim.scenarios import Scenario, Segment

DT = 0.01
T = np.arange(0.0, 10.0, DT)  # 1000 samples, 0 … 9.99 s


def test_error_pct_is_signed_est_minus_true_over_true() -> None:
    assert error_pct(90.0, 100.0) == pytest.approx(-10.0)
    assert error_pct(125.0, 100.0) == pytest.approx(25.0)
    assert error_pct(1.0, 0.0) is None
    assert error_pct(math.nan, 100.0) is None


def test_last_half_mean_averages_only_the_second_half() -> None:
    # GIVEN x = t over [0, 10) WHEN averaging the last half [5, 10) THEN mean(5.00 … 9.99)
    assert last_half_mean(T, T, 0.0, 10.0) == pytest.approx(7.495)
    # a step at 5 s: the first half does not count at all
    x = np.where(T < 5.0, 1000.0, 2.0)
    assert last_half_mean(T, x, 0.0, 10.0) == pytest.approx(2.0)
    assert window_mean(T, x, 20.0, 30.0) is None


def test_window_mean_of_a_constant_is_exact() -> None:
    assert window_mean(T, np.full(T.shape, 977.4), 0.0, 10.0) == 977.4


def test_t10_is_the_time_to_enter_and_stay_in_the_band() -> None:
    true = 100.0
    # enters at 2 s, leaves at 4 s, re-enters at 6 s and stays: t10 = 6 s (from t0 = 0)
    est = np.where(T < 2.0, 50.0, np.where(T < 4.0, 95.0, np.where(T < 6.0, 120.0, 105.0)))
    assert time_to_band(T, true, est, 0.0, 10.0) == pytest.approx(6.0)
    # measured from the segment start
    assert time_to_band(T, true, est, 5.0, 10.0) == pytest.approx(1.0)
    # the band is ±10 % inclusive
    assert time_to_band(T, true, np.full(T.shape, 110.0), 0.0, 10.0) == pytest.approx(0.0)


def test_t10_is_none_if_never_or_if_it_leaves_at_the_end() -> None:
    assert time_to_band(T, 100.0, np.full(T.shape, 80.0), 0.0, 10.0) is None
    leaves = np.where(T < 9.0, 100.0, 150.0)
    assert time_to_band(T, 100.0, leaves, 0.0, 10.0) is None
    assert time_to_band(T, 100.0, np.full(T.shape, math.nan), 0.0, 10.0) is None
    assert time_to_band(T, 100.0, np.full(T.shape, 100.0), 20.0, 30.0) is None


def test_error_stats_skip_the_start() -> None:
    est = np.where(T < 1.0, 5.0, 0.1)  # a 5 m/s start-up transient, then a 0.1 offset
    rms, peak = error_stats(T, 0.0, est, 1.0)
    assert rms == pytest.approx(0.1)
    assert peak == pytest.approx(0.1)
    assert error_stats(T, 0.0, np.full(T.shape, math.inf), 1.0) == (None, None)


def test_segment_rows_ident_error_uses_the_scale() -> None:
    segs = [Segment("snow", 0.0, 5.0, 500.0, 700.0), Segment("dry", 5.0, 10.0, 1400.0, 1750.0)]
    cf_true = np.where(T < 5.0, 500.0, 1400.0)
    cr_true = np.where(T < 5.0, 700.0, 1750.0)
    scale = 0.9
    rows = segment_rows(T, cf_true, scale * cf_true, cr_true, 1.05 * cr_true, segs, scale)
    assert [r["name"] for r in rows] == ["snow", "dry"]
    for r in rows:
        assert tuple(r) == SEGMENT_KEYS
        assert r["cf_err_pct"] == pytest.approx(-10.0)
        assert r["cf_err_ident_pct"] == pytest.approx(0.0, abs=1e-9)
        assert r["cr_err_pct"] == pytest.approx(5.0)
        assert r["cr_err_ident_pct"] == pytest.approx((1.05 / 0.9 - 1.0) * 100.0)
        assert r["cf_t10_s"] == pytest.approx(0.0)
    assert rows[1]["cf_true"] == 1400.0
    assert rows[1]["cf_est"] == pytest.approx(1260.0)


def test_segments_past_the_samples_are_dropped_and_the_last_one_is_cut() -> None:
    segs = [
        Segment("a", 0.0, 4.0, 1.0, 1.0),
        Segment("b", 4.0, 20.0, 1.0, 1.0),
        Segment("c", 20.0, 30.0, 1.0, 1.0),
    ]
    rows = segment_rows(T, 1.0, 1.0, 1.0, 1.0, segs)
    assert [r["name"] for r in rows] == ["a", "b"]
    assert rows[1]["t1"] == pytest.approx(10.0)  # last sample 9.99 + one interval


def test_frame_rate_rows_need_not_be_uniform() -> None:
    # Rows at an irregular frame rate (10–30 ms) give the same answers.
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.03, 600))
    t = t[t < 10.0]
    est = np.where(t < 3.0, 50.0, 100.0)
    assert time_to_band(t, 100.0, est, 0.0, 10.0) == pytest.approx(t[t >= 3.0][0])
    assert last_half_mean(t, est, 0.0, 10.0) == pytest.approx(100.0)


def _trace(params: Params) -> SimTrace:
    seg = Segment("wet", 0.0, 10.0, 977.4, 1222.0)
    scen = Scenario("synthetic", "", 10.0, lambda t: 10.0, lambda t: 0.0, 16.0, (seg,))
    n = T.size
    ident = params.nominal.m0 / params.vehicle.m
    zeros = np.zeros(n)
    return SimTrace(
        scenario=scen,
        dt=DT,
        t=T,
        vx=np.full(n, 10.0),
        delta=zeros,
        steer_meas=zeros,
        r_meas=zeros,
        ay_meas=zeros,
        vy_true=zeros,
        r_true=zeros,
        cf_true=np.full(n, 977.4),
        cr_true=np.full(n, 1222.0),
        vy_est=np.full(n, 0.02),
        r_est=np.full(n, -0.001),
        cf_est=np.full(n, ident * 977.4),
        cr_est=np.full(n, ident * 1222.0),
        status=np.zeros(n, dtype=np.int64),
        step_us=3.5,
    )


def test_report_has_the_keys_and_the_ident_error_uses_m0_over_m() -> None:
    params = Params()  # m0 = 1155 kg, m = 1270 kg
    rep = report(_trace(params), "fake", "none", "paper", params, bias=False, seed=3)
    assert tuple(rep)[: len(REPORT_KEYS)] == REPORT_KEYS
    assert set(rep) == {*REPORT_KEYS, "dt", "bias", "seed"}
    (seg,) = rep["segments"]
    assert seg["cf_err_pct"] == pytest.approx((1155.0 / 1270.0 - 1.0) * 100.0)  # −9.06 %
    assert seg["cf_err_ident_pct"] == pytest.approx(0.0, abs=1e-9)
    assert seg["cr_err_ident_pct"] == pytest.approx(0.0, abs=1e-9)
    assert rep["vy_rms"] == pytest.approx(0.02)
    assert rep["r_max"] == pytest.approx(0.001)
    assert rep["steps"] == T.size
    assert rep["step_us"] == 3.5
    # with the exact nominal the two errors are the same
    exact = Params().with_exact_nominal()
    seg = report(_trace(exact), "fake", "none", "exact", exact)["segments"][0]
    assert seg["cf_err_pct"] == pytest.approx(seg["cf_err_ident_pct"])


def test_report_from_arrays_reports_non_finite_as_none() -> None:
    seg = Segment("dry", 0.0, 10.0, 1400.0, 1745.0)
    nan = np.full(T.shape, math.nan)
    rep = report_from_arrays(
        scenario="s",
        estimator="e",
        noise="none",
        nominal="paper",
        segments=[seg],
        t=T,
        vy_true=0.0,
        vy_est=nan,
        r_true=0.0,
        r_est=0.0,
        cf_true=1400.0,
        cf_est=nan,
        cr_true=1745.0,
        cr_est=1745.0,
        ident_scale=1.0,
        step_us=None,
    )
    assert rep["vy_rms"] is None and rep["vy_max"] is None
    assert rep["r_rms"] == 0.0
    s = rep["segments"][0]
    assert s["cf_est"] is None and s["cf_err_pct"] is None and s["cf_t10_s"] is None
    assert s["cr_err_pct"] == 0.0
    assert rep["step_us"] is None


def test_summary_keeps_the_sign_of_the_worst_segment() -> None:
    rep: dict[str, Any] = {
        "segments": [
            {
                "cf_err_pct": 3.0,
                "cr_err_pct": -20.0,
                "cf_err_ident_pct": 1.0,
                "cr_err_ident_pct": 5.0,
                "cf_t10_s": 2.0,
                "cr_t10_s": 4.0,
            },
            {
                "cf_err_pct": -7.0,
                "cr_err_pct": 10.0,
                "cf_err_ident_pct": -2.0,
                "cr_err_ident_pct": -6.0,
                "cf_t10_s": 1.0,
                "cr_t10_s": 3.0,
            },
        ],
        "vy_rms": 0.01,
        "r_rms": 0.002,
        "step_us": 4.0,
    }
    s = summary(rep)
    assert s["cf_err_pct"] == -7.0
    assert s["cr_err_pct"] == -20.0
    assert s["cr_err_ident_pct"] == -6.0
    assert s["t10_max"] == 4.0
    rep["segments"][1]["cr_t10_s"] = None
    assert summary(rep)["t10_max"] is None
