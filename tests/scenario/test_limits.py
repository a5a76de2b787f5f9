"""The scenarios at the limit, each on both plants: short, seeded runs asserting what defines it.

Each short variant runs once per plant (the MB runs through the session's plant cache), at the
estimator rate of a car's frames (10 ms). The MB plant is the oracle: its ramp must reach its
own tires' limit (≈ μ_peak·g), on a dry road and on snow; a spin must end a run cleanly.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from canest.cli import main
from canest.core.estimator import make_estimator
from canest.sim.car import END, G
from canest.sim.limits import LC_SHIFT, LIMIT_SCENARIOS, SINE_LENGTH, SINE_SHORT
from canest.sim.mb import MbCar
from canest.sim.plants import PlantSpec
from canest.sim.roads import ROADS, WET
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import Scenario, get_scenario
from canest.sim.truth import TruthRun, run_truth

if os.environ.get("CI"):  # CI installs the extra canest[sim]: missing, the tests fail
    import vehiclemodels  # noqa: F401
else:
    pytest.importorskip("vehiclemodels")

DT = 0.01
PLANTS = ("bicycle", "mb")
MU_PEAK_DRY = MbCar(1).peak_mu(1.0)


@cache
def _run(name: str, kind: str) -> tuple[Scenario, TruthRun]:
    spec = PlantSpec(kind, 1)
    sc = get_scenario(name, None, spec, short=True)
    return sc, run_truth(sc, spec, DT)


def _window(tr: TruthRun, t0: float, t1: float) -> np.ndarray:
    return (tr.t >= t0) & (tr.t < t1)


def test_every_limit_scenario_is_listed_and_has_a_short_variant() -> None:
    from canest.sim.scenarios import scenario_names

    names = scenario_names()
    assert names[:7] == [
        "test1",
        "test1-fw",
        "test2",
        "straight",
        "lane-change",
        "step-steer",
        "crawl",
    ]
    assert tuple(names[7:]) == LIMIT_SCENARIOS
    for name in LIMIT_SCENARIOS:
        full, short = get_scenario(name), get_scenario(name, short=True)
        assert short.duration < full.duration <= 120.0, name
        assert full.maneuver is not None and full.steering_ratio == 16.0
    with pytest.raises(ValueError, match="no short variant"):
        get_scenario("test1", short=True)


@pytest.mark.parametrize("kind", PLANTS)
def test_iso4138_ramp_reaches_the_limit(kind: str) -> None:
    _sc, tr = _run("iso4138-ramp", kind)
    ay = np.abs(tr.ay)
    # constant speed (the ISO 4138 constant-speed method)
    assert np.all(np.abs(tr.vx - 100 / 3.6) < 1.5)
    if kind == "bicycle":  # the linear world has no limit: a_y follows the steer to 1.6·μg
        assert tr.ended is None
        assert ay.max() > 1.4 * G
    else:  # the oracle's own tires: ≈ μ_peak·g, not beyond (its inner rear wheel may lift)
        assert tr.ended is None or "lifts" in tr.ended, tr.ended
        assert 0.85 * MU_PEAK_DRY * G < ay.max() < 1.02 * MU_PEAK_DRY * G
        assert max(tr.util_f.max(), tr.util_r.max()) > 0.9
        # saturation: the last quarter of the steer ramp adds far less a_y than the first
        k = np.flatnonzero(tr.delta > 0)
        q = len(k) // 4
        gain_first = (ay[k[q]] - ay[k[0]]) / (tr.delta[k[q]] - tr.delta[k[0]])
        gain_last = (ay[k[-1]] - ay[k[-q]]) / (tr.delta[k[-1]] - tr.delta[k[-q]])
        assert gain_last < 0.5 * gain_first


def test_the_mb_ramp_on_snow_saturates_at_the_snow_limit() -> None:
    spec = PlantSpec("mb", 1)
    sc = get_scenario("iso4138-ramp", None, spec, short=True)
    snow = replace(sc, segments=tuple(replace(s, mu=ROADS["snow"].mu) for s in sc.segments))
    tr = run_truth(snow, spec, DT)
    limit = ROADS["snow"].mu * MU_PEAK_DRY * G
    assert 0.85 * limit < np.abs(tr.ay).max() < 1.02 * limit


@pytest.mark.parametrize("kind", PLANTS)
def test_sine_with_dwell_reaches_its_amplitude_and_dwells(kind: str) -> None:
    sc, tr = _run("sine-dwell", kind)
    assert sc.maneuver is not None
    fac = get_scenario("sine-dwell", None, PlantSpec(kind, 1), short=True).description
    assert f"{SINE_SHORT[0]:g} × A" in fac
    # the dwell at the second peak: −amp held for 500 ms (10 ms samples)
    dwell = _window(tr, 2.0 + 0.75 / 0.7 + 0.02, 2.0 + 0.75 / 0.7 + 0.48)
    amp = -float(tr.delta[dwell][0])
    assert np.count_nonzero(dwell) >= 45 and np.all(tr.delta[dwell] == -amp)
    assert np.max(tr.delta) == pytest.approx(amp, rel=1e-3)  # the first peak, sampled
    car = (
        MbCar(1).linear_car()
        if kind == "mb"
        else replace(
            MbCar(1).linear_car(), m=1270.0, iz=1537.0, lf=1.015, lr=1.9, cf=1400.0, cr=1745.0
        )
    )
    a_ref = car.steer_for(0.3 * G, 80 / 3.6)
    assert amp == pytest.approx(SINE_SHORT[0] * a_ref, rel=0.01)  # 0.7 Hz sine sampled at 10 ms
    assert np.all(tr.delta[_window(tr, 2.0 + SINE_LENGTH + 0.01, sc.duration)] == 0.0)
    # coasting through the manoeuvre: the MB car slows (tire drag), the bicycle keeps V_x
    during = _window(tr, 2.0, 2.0 + SINE_LENGTH)
    if kind == "mb":
        assert tr.vx[during][-1] < tr.vx[during][0] - 0.3
        assert np.abs(tr.ay).max() > 0.6 * MU_PEAK_DRY * G
    else:
        assert np.ptp(tr.vx[during]) < 1e-9


@pytest.mark.parametrize("kind", PLANTS)
def test_iso3888_double_lane_change_moves_over_and_back(kind: str) -> None:
    _sc, tr = _run("iso3888-2", kind)
    assert tr.ended is None
    assert tr.y.max() > 0.85 * LC_SHIFT  # into the side lane
    assert abs(tr.y[-1]) < 0.5 and abs(tr.psi[-1]) < 0.05  # and back, straight
    assert np.abs(tr.ay).max() > 0.75 * G  # at the limit
    assert tr.vx.min() < tr.vx[0] - (0.3 if kind == "mb" else -1.0)  # MB coasts: slows


@pytest.mark.parametrize("kind", PLANTS)
def test_track_has_sustained_corners_and_speed_changes(kind: str) -> None:
    _sc, tr = _run("track", kind)
    assert tr.ended is None
    hard = np.abs(tr.ay) > 0.6 * G
    assert np.count_nonzero(hard) * DT > 2.0  # more than 2 s above 0.6 g in 20 s
    assert np.abs(tr.ay).max() < (1.0 if kind == "mb" else 0.95) * G
    assert tr.vx.max() > 34.0 and tr.vx.min() < 26.0


@pytest.mark.parametrize("kind", PLANTS)
def test_grip_change_turns_the_road_wet_mid_corner(kind: str) -> None:
    sc, tr = _run("grip-change", kind)
    t_change = sc.segments[1].t0
    assert tr.ended is None
    before, after = tr.t < t_change, tr.t >= t_change
    assert np.all(tr.mu[before] == 1.0) and np.all(tr.mu[after] == 0.7)
    corner = _window(tr, t_change - 2.0, t_change)
    assert np.all(np.abs(tr.ay[corner]) > 0.7 * G)  # a steady corner near the limit
    if kind == "bicycle":
        assert np.all(tr.cf[after] == WET[0]) and np.all(tr.cr[after] == WET[1])
    else:  # beyond the wet road's limit at the change, still at it a second later
        k = int(np.searchsorted(tr.t, t_change))
        assert max(tr.util_f[k], tr.util_r[k]) > 1.05
        late = _window(tr, t_change + 1.0, sc.duration)
        assert np.max(np.maximum(tr.util_f[late], tr.util_r[late])) > 0.9
    assert tr.vx[-1] < tr.vx[0] - 1.0  # the driver slows


@pytest.mark.parametrize("kind", PLANTS)
def test_snow_limit_runs_at_the_snow_limit(kind: str) -> None:
    _sc, tr = _run("snow-limit", kind)
    assert tr.ended is None and np.all(tr.mu == 0.3)
    mu_peak = ROADS["snow"].mu * (MU_PEAK_DRY if kind == "mb" else 1.0)
    ay = np.abs(tr.ay)
    if kind == "mb":
        assert 0.8 * mu_peak * G < ay.max() < 1.02 * mu_peak * G
        assert max(tr.util_f.max(), tr.util_r.max()) > 0.85
    else:  # the demand, unlimited: 1.3 × μ g at the end
        assert ay.max() > 1.1 * mu_peak * G


def test_a_spin_at_the_limit_ends_the_run_cleanly_with_a_flag() -> None:
    spec = PlantSpec("mb", 2)  # rear-wheel drive, a sine with dwell on snow
    sc = get_scenario("sine-dwell", None, spec, short=True)
    snow = replace(sc, segments=tuple(replace(s, mu=ROADS["snow"].mu) for s in sc.segments))
    params = sim_params(DT, "realistic", True, "exact", plant=spec)
    tr = simulate(snow, make_estimator("ekf", params), params, seed=1, plant=spec)
    assert tr.ended is not None and tr.ended.startswith("spin"), tr.ended
    assert tr.steps < round(snow.duration / DT)
    assert tr.limit[-1] & END and not np.any(tr.limit[:-1] & END)
    beta = np.arctan2(tr.vy_true, tr.vx)
    assert abs(beta[-1]) > math.radians(12.0)
    assert np.all(np.isfinite(tr.vy_true)) and np.all(np.isfinite(tr.ay_meas))


def test_simulate_records_the_truth_and_the_estimators_attributes() -> None:
    spec = PlantSpec("mb", 1)
    sc = get_scenario("snow-limit", None, spec, short=True)
    params = sim_params(DT, "realistic", True, "exact", plant=spec)
    tr = simulate(
        sc, make_estimator("ekf", params), params, seed=0, plant=spec, record=("var_cf", "std_vy")
    )
    assert tr.plant == "mb car 1 (Ford Escort)" and tr.ended is None
    assert tr.steps == 1200 and np.all(tr.mu == 0.3)
    assert np.all(tr.extra["var_cf"] > 0.0) and np.all(tr.extra["std_vy"] > 0.0)
    assert np.all(tr.cf_true == MbCar(1).stiffness(0.3)[0])
    # the sensors are a real car's: the a_y read differs from the CG's by roll and lever arm
    assert np.max(np.abs(tr.ay_meas - tr.ay_true)) > 0.1


def test_steering_latency_delays_the_steering_sample() -> None:
    from canest.sim.sensors import IDEAL_MOUNTING
    from canest.sim.vehicle import VehicleSim

    spec = PlantSpec("bicycle")
    sc = get_scenario("sine-dwell", None, spec, short=True)
    params = sim_params(DT, "none", False, "exact")
    lag = VehicleSim(
        sc, params, DT, plant=spec, mounting=replace(IDEAL_MOUNTING, steer_latency=0.02)
    )
    now = VehicleSim(sc, params, DT, plant=spec, mounting=IDEAL_MOUNTING)
    a = [lag.sample().steer_meas for _ in range(lag.n)]
    b = [now.sample().steer_meas for _ in range(now.n)]
    assert a[2:] == b[:-2] and a[:2] == [b[0], b[0]]


def test_the_cli_runs_a_limit_scenario_on_the_mb_plant(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "simulate",
                "iso3888-2",
                "--plant",
                "mb",
                "--short",
                "--dt",
                "0.01",
                "--steer-latency",
                "10",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "mb car 1" in out and "v_y RMS    estimator" in out and "linear_kf" in out
    assert (
        main(
            [
                "demo",
                "--scenario",
                "snow-limit",
                "--plant",
                "mb",
                "--short",
                "--duration",
                "3",
                "--no-plot",
            ]
        )
        == 0
    )
    assert "decoded from the bus" in capsys.readouterr().out
