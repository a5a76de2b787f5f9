"""The MB plant's wrapper: stiffness truth, static loads, sensor physics, the extra, the cache.

The stiffness truth must be the package's own tire at static load (a finite difference of
`formula_lateral` against the analytic K_y = |p_ky1|·F_z), the accelerometer must read the
roll-induced gravity with the physical sign, and a missing extra a one-line error.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import replace

import numpy as np
import pytest

from canest.cli import main
from canest.core.params import DEG
from canest.sim.car import G, LinearCar
from canest.sim.driver import Maneuver, OpenLoop
from canest.sim.mb import MbCar, MbPlant, PlantUnavailable
from canest.sim.plants import PlantSpec
from canest.sim.roads import ROADS
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import IDEAL_MOUNTING, Mounting, sensor_site
from canest.sim.truth import cache_dir, cache_key, run_truth

if os.environ.get("CI"):  # CI installs the extra canest[sim]: missing, the tests fail
    import vehiclemodels  # noqa: F401
else:
    pytest.importorskip("vehiclemodels")
from vehiclemodels.utils.tire_model import formula_lateral


@pytest.mark.parametrize("car", [1, 2, 3])
def test_stiffness_truth_is_the_tire_slope_at_static_load(car: int) -> None:
    mb = MbCar(car)
    p = mb.params()
    cf, cr = mb.stiffness()
    for c, fz in zip((cf, cr), mb.static_loads(), strict=True):
        # analytic: dF_y/dα at α = 0, γ = 0 is B·C·D = K_y = p_ky1·F_z (p_ky1 < 0: SAE)
        assert c == pytest.approx(abs(p.tire.p_ky1) * fz * DEG, rel=1e-7)
        # an independent finite difference of the same function, one-sided, tiny step
        eps = 1e-7
        slope = (
            -(formula_lateral(eps, 0.0, fz, p.tire)[0] - formula_lateral(0.0, 0.0, fz, p.tire)[0])
            / eps
        )
        assert c == pytest.approx(slope * DEG, rel=1e-5)
    # the road scales the friction, not the small-slip stiffness (up to the difference's
    # own error, which grows with the curve's sharpness B = K_y/(C·D), D ∝ μ)
    for road in ROADS.values():
        assert mb.stiffness(road.mu) == pytest.approx((cf, cr), rel=1e-6)
        assert mb.peak_mu(road.mu) == pytest.approx(p.tire.p_dy1 * road.mu)


@pytest.mark.parametrize("car", [1, 2, 3])
def test_static_loads_carry_the_car_and_the_nominal_vehicle_is_its_set(car: int) -> None:
    mb = MbCar(car)
    p = mb.params()
    front, rear = mb.static_loads()
    assert 2.0 * (front + rear) == pytest.approx(p.m * G, rel=1e-6)  # the sets' rounding
    v = mb.vehicle()
    assert (v.m, v.iz, v.lf, v.lr) == (p.m, p.I_z, p.a, p.b)
    assert p.steering.v_max == pytest.approx(1.2)  # widened from the package's 0.4 rad/s
    assert MbCar(car).params(0.3).tire.p_dy1 == pytest.approx(0.3 * p.tire.p_dy1)
    assert MbCar(car).params(0.3).tire.p_ky1 == p.tire.p_ky1


def _steady_left_turn(car: int = 1, delta: float = 0.02, t_end: float = 6.0) -> MbPlant:
    plant = MbPlant(MbCar(car))
    road = ROADS["dry"]
    plant.start(20.0, road)
    h = 0.002
    while plant.state.t < t_end:
        d = delta * min(1.0, plant.state.t / 2.0)
        a = 1.0 * (20.0 - plant.state.vx)
        assert plant.prepare(h, d, a, road) is None
        assert plant.advance() is None
    return plant


def test_a_left_turn_is_left_and_the_body_rolls_outward() -> None:
    plant = _steady_left_turn()
    st = plant.state
    assert st.delta > 0.0 and st.r > 0.0 and st.ay > 3.0  # canest: left is positive
    lf, rf, lr, rr = plant.wheel_speeds
    assert rf > lf and rr > lr  # the outer (right) wheels run on the larger circle: a left turn
    assert st.y > 0.0  # and the car moved to the left of its start heading
    assert st.roll > 0.0  # positive roll: right side down, outward in a left turn
    assert st.ay == pytest.approx(st.vx * st.r, rel=0.02)  # steady: v̇_y ≈ 0
    # the accelerometer on the rolled body reads more than v̇_y + V_x·r, by ≈ g·sin(roll)
    _, ay_s = sensor_site(
        Mounting(imu_x=0.0), st.ay, st.r, st.rdot, st.roll, st.roll_rate, st.roll_acc
    )
    assert ay_s > st.ay
    assert ay_s - st.ay == pytest.approx(G * math.sin(st.roll), rel=0.05)
    assert 0.01 < st.roll / st.ay < 0.025  # rad/(m/s²): the soft ≈ 9°/g of the parameter sets


def test_sensor_site_lever_arm_by_hand() -> None:
    m = Mounting(imu_x=0.3, imu_y=0.1, imu_z=0.2, roll_gravity=False)
    # a_y + ṙ·x − ṗ·z − (p² + r²)·y = 4 + 2·0.3 − 1·0.2 − (0.25 + 0.09)·0.1
    r_s, ay_s = sensor_site(m, 4.0, 0.3, 2.0, 0.0, 0.5, 1.0)
    assert ay_s == pytest.approx(4.0 + 0.6 - 0.2 - 0.034)
    assert r_s == 0.3
    r_s, ay_s = sensor_site(IDEAL_MOUNTING, 4.0, 0.3, 2.0, 0.1, 0.5, 1.0)
    assert (r_s, ay_s) == (pytest.approx(0.3 * math.cos(0.1)), 4.0)


def test_the_linear_car_steers_as_its_understeer_gradient_says() -> None:
    car = LinearCar(m=1270.0, iz=1537.0, lf=1.015, lr=1.9, cf=1400.0, cr=1745.0)
    k = car.understeer
    cf, cr = 2 * 1400.0 / DEG, 2 * 1745.0 / DEG
    assert k == pytest.approx(1270.0 / 2.915 * (1.9 / cf - 1.015 / cr))
    assert car.steer_for(5.0, 20.0) == pytest.approx(2.915 / 400.0 * 5.0 + k * 5.0)


def test_mb_runs_are_cached_by_everything_that_determines_them() -> None:
    spec = PlantSpec("mb", 1)
    sc = get_scenario("snow-limit", None, spec, short=True)
    key = cache_key(sc, spec, 0.01)
    assert key != cache_key(sc, PlantSpec("mb", 2), 0.01)
    assert key != cache_key(sc, spec, 0.005)
    assert key != cache_key(replace(sc, duration=5.0), spec, 0.01)
    folder = cache_dir()
    assert folder is not None and "plant-cache" in str(folder)  # the session's, not ~/.cache
    first = run_truth(sc, spec, 0.01)
    assert (folder / f"{key}.npz").exists()
    again = run_truth(sc, spec, 0.01)
    fresh = run_truth(sc, spec, 0.01, use_cache=False)
    for name, col in fresh.columns.items():
        assert np.array_equal(col, first.columns[name]), name
        assert np.array_equal(col, again.columns[name]), name
    assert again.ended == fresh.ended and again.plant == fresh.plant


def test_cache_off_and_a_broken_file(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setenv("CANEST_PLANT_CACHE", "off")
    assert cache_dir() is None
    monkeypatch.setenv("CANEST_PLANT_CACHE", str(tmp_path))
    spec = PlantSpec("mb", 1)
    sc = replace(get_scenario("snow-limit", None, spec, short=True), duration=1.0)
    (tmp_path / f"{cache_key(sc, spec, 0.01)}.npz").write_bytes(b"not a zip")
    run = run_truth(sc, spec, 0.01)  # recomputed, then written over the broken file
    assert run.n == 100
    assert run_truth(sc, spec, 0.01).n == 100


def test_without_the_extra_plant_mb_is_a_one_line_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "vehiclemodels", None)  # import raises ImportError
    with pytest.raises(PlantUnavailable, match=r"canest\[sim\]"):
        MbPlant(MbCar(1))
    assert main(["simulate", "test1", "--plant", "mb", "--dt", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "canest[sim]" in err[0] and "pip install" in err[0], err


def test_a_nan_input_ends_the_run_cleanly_on_both_plants() -> None:
    for kind in ("bicycle", "mb"):
        spec = PlantSpec(kind, 1)
        sc = get_scenario("sine-dwell", None, spec, short=True)
        man = sc.maneuver
        assert man is not None

        def steer(t: float) -> float:
            return math.nan if t > 1.0 else 0.0

        bad = replace(sc, maneuver=Maneuver(v0=man.v0, speed=man.speed, steering=OpenLoop(steer)))
        run = run_truth(bad, spec, 0.01, use_cache=False)
        assert run.ended is not None and "not finite" in run.ended, (kind, run.ended)
        assert 95 <= run.n <= 101 and np.all(np.isfinite(run.vy))
