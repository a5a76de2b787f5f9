"""The `ekf` estimator's parts, each on its own (canest.core.ekf).

The tire's derivatives against finite differences, the model's step against the matrix
exponential, the one scalar update against the textbook update in numpy, the kinematic
relation, the friction inversion and the change detector on signals whose answer is known;
then the estimator as a whole: bounds, holds, restore as a prior, allocation-free steps.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from canest.core import status as st
from canest.core.ekf import EkfEstimator
from canest.core.ekf.calibration import KinematicRelation
from canest.core.ekf.detector import ChangeDetector
from canest.core.ekf.fusion import N_COV, N_PARAMS, fuse
from canest.core.ekf.model import BicycleModel
from canest.core.ekf.observer import Observer
from canest.core.ekf.tire import NO_LIMIT, brush, tanh_tire
from canest.core.estimator import DEFAULT_ESTIMATOR, Learned, make_estimator
from canest.core.params import DEG, EkfTuning, Params

ROOT = Path(__file__).resolve().parents[2]


# ---- tire --------------------------------------------------------------------------------------


@pytest.mark.parametrize("tire", [brush, tanh_tire])
@pytest.mark.parametrize("alpha", [-0.2, -0.03, -1e-3, 0.0, 2e-3, 0.02, 0.05, 0.3])
def test_tire_derivatives_match_finite_differences(tire, alpha: float) -> None:  # type: ignore[no-untyped-def]
    c, pmax = 900.0, 40.0  # N/deg per tire, N/deg·rad (μ·F_z·DEG/2 of ~4.6 kN at μ 1)
    phi, dphi_da, dphi_dc, dphi_dmax = tire(alpha, c, pmax)
    e = 1e-7
    assert dphi_da == pytest.approx(
        (tire(alpha + e, c, pmax)[0] - tire(alpha - e, c, pmax)[0]) / (2 * e), rel=1e-5, abs=1e-6
    )
    assert dphi_dc == pytest.approx(
        (tire(alpha, c + 1e-3, pmax)[0] - tire(alpha, c - 1e-3, pmax)[0]) / 2e-3, rel=1e-5, abs=1e-9
    )
    assert dphi_dmax == pytest.approx(
        (tire(alpha, c, pmax + 1e-5)[0] - tire(alpha, c, pmax - 1e-5)[0]) / 2e-5, rel=1e-4, abs=1e-6
    )
    assert abs(phi) <= pmax + 1e-12
    assert tire(-alpha, c, pmax)[0] == pytest.approx(-phi)  # odd


@pytest.mark.parametrize("tire", [brush, tanh_tire])
def test_tire_is_linear_at_small_slip_and_saturates_at_its_limit(tire) -> None:  # type: ignore[no-untyped-def]
    c, pmax = 1000.0, 50.0
    assert tire(1e-5, c, pmax)[0] == pytest.approx(c * 1e-5, rel=1e-4)
    assert tire(1.0, c, pmax)[0] == pytest.approx(pmax, rel=1e-6)
    assert tire(0.02, c, NO_LIMIT) == (c * 0.02, c, 0.02, 0.0)  # no friction limit: linear


def test_the_tanh_tire_follows_the_magic_formula_within_one_percent() -> None:
    # D·sin(C·atan(B·α)) with C = 1.35 (PAC2002 lateral shape, commonroad's p_cy1), E = 0, up
    # to its peak; the tanh tire with the same slope B·C·D and limit D
    b, shape, d = 10.0, 1.35, 1.0
    for x in np.linspace(0.05, 2.3, 30):  # B·α, the peak at ≈ 2.36
        mf = d * math.sin(shape * math.atan(x))
        th = tanh_tire(x / b, b * shape * d, d)[0]
        assert th == pytest.approx(mf, abs=0.01)


# ---- model -------------------------------------------------------------------------------------


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scale to ‖a‖ < 1/2, 24-term Taylor series, square back."""
    norm = float(np.max(np.sum(np.abs(a), axis=1)))
    k = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    m = a / 2.0**k
    term = np.eye(a.shape[0])
    out = term.copy()
    for n in range(1, 25):
        term = term @ m / n
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


@pytest.mark.parametrize(
    ("h", "vx", "tol"),
    [(0.01, 10.0, 1e-7), (0.01, 2.5, 1e-7), (0.04, 25.0, 1e-6), (0.001, 10.0, 1e-10)],
)
def test_model_step_is_the_exact_discretization_of_the_linear_bicycle(
    h: float, vx: float, tol: float
) -> None:
    m0, iz0, lf, lr = 1270.0, 1537.0, 1.015, 1.9
    model = BicycleModel(m0, iz0, lf, lr, "linear")
    cf, cr = 900.0, 1100.0
    gm, gi = 2.0 / (m0 * DEG), 2.0 / (iz0 * DEG)
    x = np.array([0.05, 0.1])
    dp, delta = 0.01, 0.012
    w = [0.0] * 6
    vy, r = model.step(float(x[0]), float(x[1]), w, cf, cr, dp, delta, vx, vx, h, 0.0, 0.5)
    a = np.array(
        [
            [-gm * (cf + cr) / vx, gm * (lr * cr - lf * cf) / vx - vx],
            [gi * (lr * cr - lf * cf) / vx, -gi * (lf * lf * cf + lr * lr * cr) / vx],
        ]
    )
    b = np.array([gm * cf, gi * lf * cf])
    # ẋ = A x + B u(s), u(s) = dp + (δ − dp)·s/h: augmented matrix with the input's ramp
    big = np.zeros((4, 4))
    big[0:2, 0:2] = a * h
    big[0:2, 2] = b * h
    big[2, 3] = 1.0
    e = _expm(big)
    x1 = e[0:2, 0:2] @ x + e[0:2, 2] * dp + e[0:2, 3] * (delta - dp)
    assert vy == pytest.approx(x1[0], abs=tol)
    assert r == pytest.approx(x1[1], abs=tol)


@pytest.mark.parametrize("tire", ["linear", "tanh"])
def test_model_sensitivity_matches_a_finite_difference(tire: str) -> None:
    model = BicycleModel(1270.0, 1537.0, 1.015, 1.9, tire)
    model.set_friction(0.8)
    h, vx = 0.01, 15.0
    args = (0.02, 0.02, vx, vx, h, 0.0, 0.5)  # a constant steering angle (a step at t = 0)
    state = (0.1, 0.15)
    cf, cr = 900.0, 1100.0

    # W after many steps from W = 0: the derivative of the simulated state wrt C_f, C_r, s_I
    def run(cf_: float, cr_: float, s_: float) -> tuple[float, float, list[float]]:
        model.set_inertia(s_)
        w = [0.0] * 6
        vy, r = state
        for _ in range(100):
            vy, r = model.step(vy, r, w, cf_, cr_, args[0], args[1], *args[2:])
        return vy, r, w

    _, _, w = run(cf, cr, 1.0)
    for col, (dcf, dcr, ds) in enumerate([(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1e-4)]):
        p = run(cf + dcf, cr + dcr, 1.0 + ds)
        m = run(cf - dcf, cr - dcr, 1.0 - ds)
        step = dcf + dcr + ds
        for row in (0, 1):
            fd = (p[row] - m[row]) / (2 * step)
            assert w[3 * row + col] == pytest.approx(fd, rel=2e-3, abs=1e-9)


# ---- the one scalar update ---------------------------------------------------------------------


def test_fusion_is_the_generators_output() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "gen_fusion.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize(
    "mask", [(1, 1, 1, 1, 1, 1), (1, 1, 0, 1, 1, 0), (0, 0, 0, 1, 1, 0), (1, 1, 1, 0, 0, 0)]
)
def test_fusion_is_the_schmidt_kalman_update(mask: tuple[int, ...]) -> None:
    rng = np.random.default_rng(7)
    lmat = rng.standard_normal((N_PARAMS, N_PARAMS))
    p = lmat @ lmat.T + np.eye(N_PARAMS)
    th = rng.standard_normal(N_PARAMS) + 5.0
    h = rng.standard_normal(N_PARAMS)
    nu, r = 0.3, 0.5
    iu = np.triu_indices(N_PARAMS)
    pl = [float(v) for v in p[iu]]
    tl = [float(v) for v in th]
    s = fuse(pl, tl, *map(float, h), nu, r, 1e30, *map(float, mask), 1e30)
    # textbook: K = E·P·h/S with E the learn mask; Joseph P' = (I − K hᵀ) P (I − K hᵀ)ᵀ + K R Kᵀ
    e = np.diag(mask).astype(float)
    u = p @ h
    s_ref = h @ u + r
    k = e @ u / s_ref
    joseph = (np.eye(N_PARAMS) - np.outer(k, h)) @ p @ (np.eye(N_PARAMS) - np.outer(k, h)).T
    joseph += np.outer(k, k) * r
    assert s == pytest.approx(s_ref, rel=1e-12)
    np.testing.assert_allclose(tl, th + k * nu, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(pl, joseph[iu], rtol=1e-10, atol=1e-12)
    assert len(pl) == N_COV


def test_fusion_gate_and_trust_region() -> None:
    p = [0.0] * N_COV
    p[0] = p[6] = 1.0
    th = [1.0, 1.0, 1.0, 0.0, 0.0, 1.0]
    before = list(th)
    fuse(p, th, 1.0, 1.0, 0, 0, 0, 0, 100.0, 1.0, 25.0, 1, 1, 1, 1, 1, 1, 1e30)
    assert th == before  # ν²/S = 10000/3 > 25: gated
    fuse(p, th, 1.0, 1.0, 0, 0, 0, 0, 1.0, 1.0, 1e30, 1, 1, 1, 1, 1, 1, 0.01)
    assert abs(th[0] - 1.0) <= 0.01 + 1e-12 and abs(th[1] - 1.0) <= 0.01 + 1e-12
    assert 0.0 < p[0] < 1.0  # the covariance of the cut step (κ(2 − κ))


# ---- the kinematic relation --------------------------------------------------------------------


def test_kinematic_relation_sees_the_gain_in_a_ramp_and_not_in_a_sine() -> None:
    tu = EkfTuning()
    h = 0.01
    ramp = KinematicRelation(tu, h, 0.0)
    sine = KinematicRelation(tu, h, 0.0)
    v = 25.0
    steady = []
    for k in range(2000):
        t = k * h
        r = 0.01 * t  # a slow ramp of the yaw rate: quasi-steady cornering
        ramp.step(r, 1.12 * v * r + 0.05, v)  # a_m = k·V·r + b, k = 1.12
        rs = 0.1 * math.sin(2.0 * math.pi * 0.5 * t)
        sine.step(rs, 1.12 * v * rs, v)
        steady.append(sine.ready)
    assert ramp.ready
    assert (ramp.a_lp - 0.05) / ramp.g_lp == pytest.approx(1.12, rel=0.01)
    assert not any(steady[500:])  # a 0.5 Hz sine is never steady


# ---- observer and friction --------------------------------------------------------------------


def _steady_turn(mu_true: float, usage: float, n: int = 400) -> Observer:
    """The observer on a steady turn of a bicycle with the tanh tire at friction mu_true, the
    axles at `usage` of their grip; the stiffness known."""
    tu = EkfTuning()
    m0, iz0, lf, lr = 1270.0, 1537.0, 1.015, 1.9
    model = BicycleModel(m0, iz0, lf, lr, "tanh")
    obs = Observer(tu, model, 0.01, 0.0)
    c = 1000.0
    obs.set_parameters(100.0, 0.0, 100.0, 1e-8)
    v = 20.0
    a = usage * mu_true * 9.80665
    wheelbase = lf + lr
    # yaw moment balance: l_f·Φ_f = l_r·Φ_r, and g_m·(Φ_f + Φ_r) = a_y
    phf = a * lr / (model.gm * wheelbase)
    phr = a * lf / (model.gm * wheelbase)
    af = (mu_true * model.fz_f / c) * math.atanh(phf / (mu_true * model.fz_f))
    ar = (mu_true * model.fz_r / c) * math.atanh(phr / (mu_true * model.fz_r))
    r = a / v
    vy = lr * r - v * ar
    delta = af + (vy + lf * r) / v
    obs.start(0.0, r)
    for _ in range(n):
        obs.step(r, a, v, delta, c, c, 0.0, 1.0, 0.0)
    obs.truth_vy = vy  # type: ignore[attr-defined]
    return obs


@pytest.mark.parametrize("mu_true", [0.3, 0.7, 1.0])
def test_friction_is_read_off_the_tire_near_its_limit(mu_true: float) -> None:
    obs = _steady_turn(mu_true, 0.85)
    assert obs.mu == pytest.approx(mu_true, abs=0.05)
    assert math.sqrt(obs.var_mu) < 0.1
    assert abs(obs.vy - obs.truth_vy) < 3.0 * math.sqrt(obs.var_vy)  # type: ignore[attr-defined]


def test_friction_learns_nothing_in_the_linear_range() -> None:
    obs = _steady_turn(0.5, 0.1)
    tu = EkfTuning()
    assert obs.mu == pytest.approx(tu.mu0, abs=0.02)
    assert math.sqrt(obs.var_mu) == pytest.approx(tu.mu0_std, rel=0.05)
    assert obs.vy == pytest.approx(obs.truth_vy, abs=0.01)  # type: ignore[attr-defined]


def test_friction_is_at_least_what_the_car_already_pulls() -> None:
    obs = _steady_turn(1.0, 0.8)  # 0.8 g measured
    assert obs.mu >= 0.8 - 0.01


def test_a_spike_moves_the_observer_by_a_bounded_step() -> None:
    obs = _steady_turn(1.0, 0.3, n=200)
    vy, r = obs.vy, obs.r
    word = obs.step(r + 1.0, 2.94, 20.0, 0.02, 1000.0, 1000.0, 0.0, 1.0, 0.0)
    assert word == 1  # beyond the gate, and clipped to it: the state moves by ≤ 5 σ of r
    assert abs(obs.r - r) < 0.1 and abs(obs.vy - vy) < 0.05


def test_v_y_sigma_carries_the_tire_model_s_persistent_error() -> None:
    obs = _steady_turn(1.0, 0.5)
    tu = EkfTuning()
    # σ_vy ≥ V·ε·|α_r| (O7): no amount of steady data makes the tire model exact
    assert math.sqrt(obs.var_vy) >= 20.0 * tu.obs_tire_bias * abs(obs.alpha_r)


# ---- change detector ---------------------------------------------------------------------------


def test_detector_fires_on_a_common_mode_jump_and_not_on_noise() -> None:
    tu = EkfTuning()
    rng = np.random.default_rng(3)
    quiet = ChangeDetector(tu, 0.01)
    fired = [
        quiet.update(rng.standard_normal(), 1.0, 1.0, rng.standard_normal(), 1.0, 1.0)
        for _ in range(60_000)
    ]  # 10 min of white innovations
    assert sum(1 for e in fired if e != 0.0) <= 1
    jump = ChangeDetector(tu, 0.01)
    # a +20 % stiffness jump with g = 5σ: each innovation is ε·g = 1σ plus noise
    hits = [
        jump.update(1.0 + rng.standard_normal(), 1.0, 5.0, 1.0 + rng.standard_normal(), 1.0, 5.0)
        for _ in range(100)
    ]
    assert any(e != 0.0 for e in hits)


# ---- the estimator -----------------------------------------------------------------------------


def test_registered_as_the_default() -> None:
    assert DEFAULT_ESTIMATOR == "ekf"
    assert isinstance(make_estimator("ekf", Params()), EkfEstimator)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_holds_the_estimate_and_flags_it(bad: float) -> None:
    est = EkfEstimator(Params(dt=0.01))
    for k in range(100):
        est.step(k * 0.01, 0.01, 0.1, 10.0, 0.001)
    held = (est.vy, est.r, est.cf, est.cr)
    word = est.step(1.0, bad, 0.1, 10.0, 0.0)
    assert word & st.INPUT_INVALID and not word & (st.VY_VALID | st.R_VALID)
    assert (est.vy, est.r, est.cf, est.cr) == held


def test_published_values_stay_inside_their_bounds_on_absurd_but_finite_input() -> None:
    params = Params(dt=0.01)
    est = EkfEstimator(params)
    rng = np.random.default_rng(5)
    g = params.guards
    for k in range(3000):
        est.step(
            k * 0.01,
            float(rng.uniform(-2.9, 2.9)),
            float(rng.uniform(-19.0, 19.0)),
            float(rng.uniform(2.5, 60.0)),
            float(rng.uniform(-0.6, 0.6)),
        )
        assert abs(est.vy) <= g.vy_max and abs(est.r) <= g.r_max
        assert params.ekf.c_lower <= est.cf <= params.ekf.c_upper
        assert params.ekf.c_lower <= est.cr <= params.ekf.c_upper
        assert params.ekf.mu_min <= est.mu <= params.ekf.mu_max
        for x in (est.std_vy, est.std_r, est.std_mu, est.var_cf, est.var_cr):
            assert math.isfinite(x) and x >= 0.0


def test_a_restored_prior_is_not_valid_before_the_data_confirm_it() -> None:
    est = EkfEstimator(Params(dt=0.01))
    est.restore(Learned(1200.0, 1300.0, 1.0, 1.0))
    # restored with a 1 N/deg std: taken as at least restore_std_min (10 %), and the model's
    # own share (c_model_std) on top, as for any stiffness published
    tu = EkfTuning()
    assert math.sqrt(est.var_cf) / est.cf == pytest.approx(
        math.hypot(tu.restore_std_min, tu.c_model_std)
    )
    word = est.step(0.0, 0.0, 0.0, 10.0, 0.0)
    assert not word & (st.VY_VALID | st.R_VALID | st.CF_VALID | st.CR_VALID)
    est.restore(Learned(1e9, 1300.0, 1.0, 1.0))  # out of bounds: ignored
    assert est.cf == pytest.approx(1200.0)


def test_a_restored_inertia_starts_where_it_was_learned_and_only_with_learn_inertia() -> None:
    """GIVEN a persisted I_z/m with its published σ, WHEN restored with `learn_inertia` on,
    THEN I_z/m and σ are what they were (the model's share comes off and on again), not valid
    before it learns again; a σ below restore_std_min is taken as that, an I_z/m outside
    the bounds of s_I is ignored. With `learn_inertia` off it is not used, and `learned`
    gives none."""
    on = Params(dt=0.01, ekf=replace(EkfTuning(), learn_inertia=True))
    izm0 = on.nominal.iz0 / on.nominal.m0
    est = EkfEstimator(on)
    assert est.learned().iz_m is None  # nothing learned yet
    est.restore(Learned(1000.0, 1100.0, 900.0, 1000.0, 0.9 * izm0, (0.13 * 0.9 * izm0) ** 2))
    assert est.iz_m == pytest.approx(0.9 * izm0, rel=1e-12)
    assert math.sqrt(est.var_iz_m) / est.iz_m == pytest.approx(0.13, rel=1e-9)
    word = est.step(0.0, 0.0, 0.0, 10.0, 0.0)
    assert not word & st.IZ_M_VALID
    assert est.learned().iz_m is None  # restored, not learned since: the service keeps it
    est.restore(Learned(1000.0, 1100.0, 900.0, 1000.0, 1.1 * izm0, 1e-12))
    assert est.iz_m == pytest.approx(1.1 * izm0, rel=1e-12)
    assert math.sqrt(est.var_iz_m) / est.iz_m >= EkfTuning().restore_std_min
    est.restore(Learned(1000.0, 1100.0, 900.0, 1000.0, 5.0 * izm0, 0.01))  # s_I beyond 2
    assert est.iz_m == pytest.approx(1.1 * izm0, rel=1e-12)
    off = EkfEstimator(Params(dt=0.01))
    off.restore(Learned(1000.0, 1100.0, 900.0, 1000.0, 0.9 * izm0, 0.01))
    assert off.cf == pytest.approx(1000.0)  # the stiffness is restored
    assert off.iz_m == pytest.approx(izm0, rel=1e-12) and math.isnan(off.var_iz_m)
    assert off.learned().iz_m is None and off.learned().var_iz_m is None


def test_tuning_the_tire_to_linear_turns_friction_off() -> None:
    params = Params(dt=0.01, ekf=replace(EkfTuning(), tire="linear"))
    est = EkfEstimator(params)
    for k in range(200):
        word = est.step(k * 0.01, 0.1, 1.0, 10.0, 0.01)
        assert not word & st.MU_VALID


# --- what the data identify with the mass and the yaw inertia unknown (issue 13) -------------


def test_plants_with_the_same_identifiable_set_give_the_same_outputs() -> None:
    """GIVEN two bicycles with the same C_f/m, C_r/m and m/I_z (every mass, inertia and
    stiffness 1.3× the other's), WHEN both are driven by the same speed and steering, THEN yaw
    rate and a_y agree to rounding: no sensor can tell them apart, so (m0/m)·C and I_z/m are
    all an estimator given m0 can learn."""
    from canest.core.params import Vehicle
    from canest.sim.plant import Plant

    k = 1.3
    a = Vehicle(m=1270.0, iz=1537.0)
    b = replace(a, m=k * a.m, iz=k * a.iz)
    pa, pb = Plant(a), Plant(b)
    dt, vx = 0.001, 20.0
    worst_r = worst_a = 0.0
    for i in range(5000):
        t = i * dt
        delta = 0.03 * math.sin(2.0 * math.pi * 0.7 * t) + 0.01 * (t > 2.5)
        pa.step(dt, vx, delta, 900.0, 1100.0)
        pb.step(dt, vx, delta, k * 900.0, k * 1100.0)
        worst_r = max(worst_r, abs(pa.r - pb.r))
        worst_a = max(worst_a, abs(pa.ay - pb.ay))
    assert abs(pa.r) > 0.05  # it did turn
    assert worst_r < 1e-12 and worst_a < 1e-10


def test_k_us_and_v_char_are_the_bicycle_formulas_of_the_published_stiffness() -> None:
    """K_us = m0·g/(2L)·(l_r/C_f − l_f/C_r) [deg/g], v_char = √(L/K_us) with K_us in
    rad/(m/s²), and σ_K by the delta method on the published covariance of C."""
    p = Params()
    est = EkfEstimator(p)
    v, m0 = p.vehicle, p.nominal.m0
    est.restore(Learned(900.0, 1300.0, 30.0**2, 40.0**2))
    assert (est.cf, est.cr) == (900.0, 1300.0)
    wb, g = v.lf + v.lr, 9.80665
    u, w = m0 * g / (2 * wb) * v.lr / 900.0, m0 * g / (2 * wb) * v.lf / 1300.0
    assert est.k_us == pytest.approx(u - w, rel=1e-12)
    assert est.v_char == pytest.approx(math.sqrt(wb / ((u - w) * math.pi / 180.0 / g)))
    j = np.array([-u / 900.0, w / 1300.0])
    cov = np.array([[est.var_cf, est.cov_c], [est.cov_c, est.var_cr]])
    assert est.var_k_us == pytest.approx(float(j @ cov @ j), rel=1e-12)
    assert math.isnan(est.var_iz_m)  # the inertia is not learned by default
    est.restore(Learned(900.0, 900.0 * v.lf / v.lr, 30.0**2, 30.0**2))  # neutral
    assert est.k_us == pytest.approx(0.0, abs=1e-9) and est.v_char > 1e3


def test_a_divergence_reset_keeps_the_learned_inertia() -> None:
    """GIVEN the yaw-inertia scale learned and valid, WHEN the learner diverges (a non-finite
    parameter) and the estimator resets itself (RESET), THEN s_I restarts from its last
    valid value, as the stiffness does, not from I_z0/m0."""
    from canest.core.params import Vehicle
    from canest.sim.plant import Plant

    params = Params(dt=0.01, ekf=replace(EkfTuning(), learn_inertia=True))
    est = EkfEstimator(params)
    plant = Plant(replace(Vehicle(), iz=1.25 * Vehicle().iz))
    valid = False
    for k in range(2000):
        t = k * 0.01
        d = 0.03 * math.sin(math.pi * t) + 0.02 * math.sin(2.6 * math.pi * t)
        plant.step(0.01, 20.0, d, 1400.0, 1745.0)
        valid = bool(est.step(t, plant.r, plant.ay, 20.0, d) & st.IZ_M_VALID)
    assert valid
    s_i = est.learner.theta[2]
    assert abs(s_i - 1.0) > 0.02  # learned away from the nominal
    est.learner.theta[0] = math.nan  # a diverged learner
    word = 0
    for k in range(2000, 2010):
        word |= est.step(k * 0.01, plant.r, plant.ay, 20.0, 0.0)
    assert word & st.RESET and est.resets == 1
    assert est.learner.theta[2] == pytest.approx(s_i, abs=0.01)


def _run_gain(gain_min: float, turn: bool) -> float:
    """k_ay after 60 s at 20 m/s: a steady turn whose accelerometer reads 1.15·V·r (a roll
    gain of 1.15), or a straight with slow corrections of r whose a_m moves in phase with
    V·r at 0.4 of it (the relation's own error near a straight: noise on ḡ, v̇_y)."""
    est = EkfEstimator(Params(dt=0.01, ekf=replace(EkfTuning(), cal_gain_min=gain_min)))
    v = 20.0
    wheelbase = 2.915
    for k in range(6000):
        t = k * 0.01
        if turn:
            r = 0.2 * min(1.0, t / 5.0)
            a = 1.15 * v * r
        else:
            r = 0.001 * math.sin(0.5 * t)
            a = 0.4 * v * r
        est.step(t, r, a, v, wheelbase / v * r + 0.002 * a)
    return est.k_ay


def test_the_accelerometer_gain_is_learned_in_turns_and_not_from_a_straight() -> None:
    """GIVEN the kinematic relation's error in phase with a V·r of a few hundredths of m/s²
    (a straight), WHEN the ekf runs a minute, THEN k_ay stays at its prior (without the
    cal_gain_min gate it ran to its lower bound); GIVEN a steady turn, THEN it learns the
    gain either way."""
    assert _run_gain(0.2, turn=False) == pytest.approx(EkfTuning().k_ay0, abs=1e-3)
    assert _run_gain(0.0, turn=False) < 0.9  # the defect the gate removes
    assert _run_gain(0.2, turn=True) == pytest.approx(1.15, abs=0.01)


def test_the_accelerometer_tilt_lags_the_body_as_its_roll() -> None:
    """GIVEN a body a_y step of 5 m/s² read by an accelerometer whose tilt lags it by 50 ms
    (roll gain 1.16: a_m = a + 0.16·LP(a)), WHEN the observer takes a_m, THEN its body
    acceleration ã follows the step within 0.02 m/s² at every step (O9), where the
    instantaneous model (roll_lag 0: ã = a_m/k) is 0.69 m/s² low at the step."""
    k = 1.16
    h = 0.005
    tau = 0.05
    out = {}
    for lag in (tau, 0.0):
        tu = replace(EkfTuning(), roll_lag=lag)
        obs = Observer(tu, BicycleModel(1270.0, 1537.0, 1.015, 1.9, "tanh"), h, 0.0)
        obs.set_parameters(100.0, 0.0, 100.0, 1e-8)
        tilt = 0.0
        worst = 0.0
        for i in range(200):
            a = 5.0 if i >= 40 else 0.0
            obs.step(0.0, a + (k - 1.0) * tilt, 20.0, 0.0, 1000.0, 1000.0, 0.0, k, 0.0)
            tilt += (1.0 - math.exp(-h / tau)) * (a - tilt)  # the body rolls after the sample
            worst = max(worst, abs(obs.a_now - a))
        out[lag] = worst
    assert out[tau] < 0.02, out
    assert out[0.0] > 0.5, out


def _stiffness_with_a_lagged_tilt(roll_lag: float) -> tuple[float, float]:
    """(C_f, C_r) relative errors after 40 s of a two-sine steer at 20 m/s on the linear
    bicycle (exact nominal), read by an accelerometer whose roll tilt lags a_y by 50 ms
    (gain 1.16, known to the estimator)."""
    from canest.core.params import Nominal, Vehicle
    from canest.sim.plant import Plant

    veh = Vehicle()
    params = Params(
        dt=0.01,
        vehicle=veh,
        nominal=replace(Nominal(), m0=veh.m, iz0=veh.iz),
        ekf=replace(EkfTuning(), roll_lag=roll_lag, k_ay0=1.16, k_ay0_std=0.005, tire="linear"),
    )
    est = EkfEstimator(params)
    plant = Plant(veh)
    tilt = 0.0
    b = 1.0 - math.exp(-0.01 / 0.05)
    for k in range(4000):
        t = k * 0.01
        d = 0.02 * math.sin(1.4 * math.pi * t) + 0.015 * math.sin(3.2 * math.pi * t)
        plant.step(0.01, 20.0, d, 1400.0, 1745.0)
        est.step(t, plant.r, plant.ay + 0.16 * tilt, 20.0, d)
        tilt += b * (plant.ay - tilt)
    return est.cf / 1400.0 - 1.0, est.cr / 1745.0 - 1.0


def test_the_learner_fits_the_tire_through_the_lagged_tilt() -> None:
    """GIVEN an accelerometer whose roll tilt lags the body's a_y by 50 ms, WHEN the ekf
    learns the stiffness on a steer of 0.7 and 1.6 Hz, THEN C_f and C_r are within 8 % with
    the lag modelled (O9 in L2); taken instantaneous, the tilt's phase error puts C_r 16 %
    low."""
    lagged = _stiffness_with_a_lagged_tilt(0.05)
    assert max(abs(e) for e in lagged) < 0.08, lagged
    instant = _stiffness_with_a_lagged_tilt(0.0)
    assert instant[1] < -0.12, instant


def test_an_observer_sliding_straight_restarts_and_nowhere_else() -> None:
    """GIVEN the observer driven deep into the tire's saturation with μ at its bound (where
    a_y no longer moves v_y: after a banked corner on the multibody plant it stayed so for
    the rest of the drive), WHEN the car goes straight, THEN within obs_slide_s (+ a step)
    it restarts from the no-slip state (RESET) and v_y is near zero again; driving straight
    from a sane state, it never restarts."""
    est = EkfEstimator(Params(dt=0.01))
    for k in range(300):
        est.step(k * 0.01, 0.0, 0.0, 25.0, 0.0)
    assert est.observer_restarts == 0 and abs(est.vy) < 0.05
    est.observer.vy = -4.0
    est.observer.mu = 0.1
    word = 0
    for k in range(300, 420):
        word |= est.step(k * 0.01, 0.0, 0.0, 25.0, 0.0)
    assert word & st.RESET and est.observer_restarts == 1
    assert abs(est.vy) < 0.05 and est.mu == pytest.approx(EkfTuning().mu0, abs=0.05)


def test_an_observer_with_both_axles_at_their_limit_restarts_from_the_tires() -> None:
    """GIVEN a steady corner at 7 m/s² (μ's prior 1: the axles use about 70 % of their grip),
    WHEN the observer is put where a banked corner drove it (v_y −4 m/s, μ at |a_y|/g: both
    axles at their limit, where neither a_y nor r tells v_y), THEN within obs_stuck_s (+ a
    step) it restarts (RESET) with v_y where the rear tire gives its share of the force at
    μ's prior: near the sane corner's v_y; the sane corner alone never restarts."""
    est = EkfEstimator(Params(dt=0.01))
    v, r = 20.0, 0.35
    for k in range(300):
        est.step(k * 0.01, r, v * r, v, 0.06)
    sane = est.vy
    assert est.observer_restarts == 0 and abs(sane) < 1.0
    est.observer.vy = -4.0
    est.observer.mu = v * r / 9.80665
    word = 0
    steps = round(EkfTuning().obs_stuck_s / 0.01) + 2
    for k in range(300, 300 + steps):
        word |= est.step(k * 0.01, r, v * r, v, 0.06)
    assert word & st.RESET and est.observer_restarts == 1
    assert est.vy == pytest.approx(sane, abs=0.3)
