"""The paper's estimator, one step at a time, against hand computations.

GIVEN a start state set by hand, WHEN one step runs, THEN every updated quantity equals the
equations of docs/paper.md evaluated here, line by line, with the numbers of the case.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from canest.core import status as st
from canest.core.estimator import Learned, estimator_names, make_estimator
from canest.core.paper import PaperEstimator
from canest.core.params import (
    DEG,
    Guards,
    Nominal,
    PaperTuning,
    Params,
    Vehicle,
    paper_literal_tuning,
)

# Round numbers: l_f = 1, l_r = 2, m0 = 1000, I_z0 = 2000, ŵ read as N/rad (fix_units off) so
# that the model's M, N are those of tests/unit/test_model.py.
HAND_TUNING = PaperTuning(
    k0=5.0,
    rho=10.0,
    k_max=11.0,
    eps1=0.01,
    eps2=0.01,
    sigma=0.0,
    q=1e-3,
    r_s=0.01,
    p0=1e4,
    w0=1000.0,
    w_lower=8.0,
    w_upper=2600.0,
    eps3=0.0,
    fix_units=False,
)


def hand_params(**tuning: object) -> Params:
    return Params(
        dt=0.001,
        vehicle=Vehicle(lf=1.0, lr=2.0),
        nominal=Nominal(m0=1000.0, iz0=2000.0),
        paper=replace(HAND_TUNING, **tuning),  # type: ignore[arg-type]
    )


def set_state(
    est: PaperEstimator,
    *,
    vys: float = 0.1,
    vy: float = 0.09,
    r: float = 0.19,
    k1: float = 5.0,
    k2: float = 5.0,
    cf: float = 1000.0,
    cr: float = 2000.0,
    p11: float = 100.0,
    p22: float = 200.0,
    p12: float = 10.0,
    ay_lp: float = 0.5,
    f_prev: float = -1.8,
    r_prev: float = 0.2,
) -> None:
    est.vy_strapdown, est.vy, est.r, est.k1, est.k2 = vys, vy, r, k1, k2
    est.cf, est.cr, est.var_cf, est.var_cr, est.p12 = cf, cr, p11, p22, p12
    est.ay_lp = ay_lp
    est._f_prev, est._r_prev, est._have_prev = f_prev, r_prev, True


R_M, AY, VX, DELTA = 0.21, 0.2, 10.0, 0.05  # inputs of the hand step


def test_one_step_by_hand() -> None:
    est = PaperEstimator(hand_params())
    set_state(est)
    word = est.step(1.0, R_M, AY, VX, DELTA)
    dt = 0.001

    # Strap-down, eqs (8)–(10), trapezoid: f = a_y − V_x·ψ̇ = 0.2 − 2.1 = −1.9
    f = AY - VX * R_M
    assert f == pytest.approx(-1.9)
    vys = 0.1 + dt * (-1.8 + f) / 2.0  # = 0.09815
    assert vys == pytest.approx(0.09815)
    assert est.vy_strapdown == pytest.approx(vys, rel=1e-12)

    # ASMO, eqs (27), (28) with M, N of the hand model (test_model.py) and ŵ_{k−1}
    m11, m12, m21, m22, n1, n2 = -0.6, -9.4, 0.3, -0.9, 2.0, 1.0
    e1 = vys - 0.09  # 0.00815 < ε1: no adaptation of K̂1
    e2 = R_M - 0.19  # 0.02 > ε2: K̂2 grows by dt·ρ·|e2|
    dvy = m11 * 0.09 + m12 * 0.19 + n1 * DELTA + 5.0 * e1 / (abs(e1) + 0.01)
    dr = m21 * 0.09 + m22 * 0.19 + n2 * DELTA + 5.0 * e2 / (abs(e2) + 0.01)
    assert dvy == pytest.approx(0.505179, abs=1e-6)
    assert dr == pytest.approx(3.239333, abs=1e-6)
    assert est.vy == pytest.approx(0.09 + dt * dvy, rel=1e-12)
    assert est.r == pytest.approx(0.19 + dt * dr, rel=1e-12)
    assert est.k1 == 5.0
    assert est.k2 == pytest.approx(5.0 + dt * 10.0 * 0.02, rel=1e-12)

    # Excitation low-pass: ay_lp += dt/(τ + dt)·(|a_y| − ay_lp)
    alpha = dt / (0.5 + dt)
    assert est.ay_lp == pytest.approx(0.5 + alpha * (0.2 - 0.5), rel=1e-12)

    # KF, eq (24) with the strap-down v_y and the measured r (h_states "sensor")
    h1 = 2.0 / 1000.0 * (DELTA - (vys + 1.0 * R_M) / VX)
    h2 = -2.0 / 1000.0 * (vys - 2.0 * R_M) / VX
    assert h1 == pytest.approx(3.837e-5, rel=1e-9)
    assert h2 == pytest.approx(6.437e-5, rel=1e-9)
    p11, p12, p22 = 100.0 + 1e-3, 10.0, 200.0 + 1e-3  # P⁻ = P + Q
    e3 = AY - (h1 * 1000.0 + h2 * 2000.0)
    assert e3 == pytest.approx(0.03289, rel=1e-9)
    s = h1 * (p11 * h1 + p12 * h2) + h2 * (p12 * h1 + p22 * h2) + 1e-4  # R = r_s² = 1e-4
    k1 = (p11 * h1 + p12 * h2) / s
    k2 = (p12 * h1 + p22 * h2) / s
    assert est.cf == pytest.approx(1000.0 + k1 * e3, rel=1e-12)
    assert est.cr == pytest.approx(2000.0 + k2 * e3, rel=1e-12)
    assert est.var_cf == pytest.approx(p11 - k1 * (p11 * h1 + p12 * h2), rel=1e-12)
    assert est.var_cr == pytest.approx(p22 - k2 * (p12 * h1 + p22 * h2), rel=1e-12)
    assert est.p12 == pytest.approx(p12 - k1 * (p12 * h1 + p22 * h2), rel=1e-12)
    assert est.e3 == pytest.approx(e3, rel=1e-12)
    assert est.nis_ay == pytest.approx(e3 * e3 / s, rel=1e-12)

    assert word == est.status
    assert word & (st.VY_VALID | st.R_VALID | st.EXCITED | st.LEARNING) == (
        st.VY_VALID | st.R_VALID | st.EXCITED | st.LEARNING
    )
    assert not word & (st.CLAMPED | st.CF_VALID | st.CR_VALID | st.HOLD_MASK | st.FROZEN)


def test_kf_update_matches_matrix_form() -> None:
    """The hand-written 2×2 update equals K = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹, ŵ⁺ = ŵ⁻ + K·e3, (I − KH)P⁻."""
    est = PaperEstimator(hand_params())
    set_state(est, p11=300.0, p22=50.0, p12=-40.0)
    w = np.array([1000.0, 2000.0])
    p = np.array([[300.0, -40.0], [-40.0, 50.0]]) + 1e-3 * np.eye(2)
    est.step(1.0, R_M, AY, VX, DELTA)
    vys = est.vy_strapdown
    hm = 2.0 / 1000.0 * np.array([DELTA - (vys + R_M) / VX, -(vys - 2.0 * R_M) / VX])
    s = hm @ p @ hm + 1e-4
    k = p @ hm / s
    w_post = w + k * (AY - hm @ w)
    p_post = (np.eye(2) - np.outer(k, hm)) @ p
    assert [est.cf, est.cr] == pytest.approx(w_post.tolist(), rel=1e-12)
    assert [est.var_cf, est.p12, est.p12, est.var_cr] == pytest.approx(
        p_post.ravel().tolist(), rel=1e-9
    )


def test_units_fix_scales_h_by_180_over_pi() -> None:
    """ERRATA 5: with ŵ in N/deg, H carries 1/DEG (and the model C = ŵ/DEG N/rad)."""
    rad = PaperEstimator(hand_params(fix_units=False))
    deg = PaperEstimator(hand_params(fix_units=True))
    # the same physical stiffness: 1000 N/rad = 1000·DEG N/deg
    set_state(rad)
    set_state(
        deg,
        cf=1000.0 * DEG,
        cr=2000.0 * DEG,
        p11=100.0 * DEG**2,
        p22=200.0 * DEG**2,
        p12=10.0 * DEG**2,
    )
    rad.step(1.0, R_M, AY, VX, DELTA)
    deg.step(1.0, R_M, AY, VX, DELTA)
    assert deg.vy == pytest.approx(rad.vy, rel=1e-12)  # same model
    assert deg.r == pytest.approx(rad.r, rel=1e-12)
    assert deg.e3 == pytest.approx(rad.e3, rel=1e-9)  # same prediction of a_y
    # (Q is per unit of ŵ, so the updates differ by the Q scaling only: compare with q = 0)
    rad0 = PaperEstimator(hand_params(fix_units=False, q=0.0))
    deg0 = PaperEstimator(hand_params(fix_units=True, q=0.0))
    set_state(rad0)
    set_state(
        deg0,
        cf=1000.0 * DEG,
        cr=2000.0 * DEG,
        p11=100.0 * DEG**2,
        p22=200.0 * DEG**2,
        p12=10.0 * DEG**2,
    )
    rad0.step(1.0, R_M, AY, VX, DELTA)
    deg0.step(1.0, R_M, AY, VX, DELTA)
    assert deg0.cf == pytest.approx(rad0.cf * DEG, rel=1e-9)
    assert deg0.cr == pytest.approx(rad0.cr * DEG, rel=1e-9)


def test_termination_bounds_clip_and_flag() -> None:
    est = PaperEstimator(hand_params(p0=1e12))
    set_state(est, cf=2590.0, cr=2590.0, p11=1e9, p22=1e9, p12=0.0)
    word = est.step(1.0, R_M, 15.0, VX, DELTA)  # a_y far above H·ŵ: ŵ pushed up
    assert est.cf == 2600.0
    assert est.cr == 2600.0
    assert word & st.CLAMPED
    assert not word & (st.CF_VALID | st.CR_VALID)
    est = PaperEstimator(hand_params(p0=1e12))
    set_state(est, cf=10.0, cr=10.0, p11=1e9, p22=1e9, p12=0.0)
    word = est.step(1.0, R_M, -15.0, VX, DELTA)
    assert est.cf == 8.0
    assert est.cr == 8.0
    assert word & st.CLAMPED


def test_eps3_switch_skips_update_but_predicts() -> None:
    # |e3| = 0.03289 ≤ ε3 = 0.05: no update, ŵ constant, P⁻ = P + Q still runs (ERRATA 6)
    est = PaperEstimator(hand_params(eps3=0.05))
    set_state(est)
    word = est.step(1.0, R_M, AY, VX, DELTA)
    assert (est.cf, est.cr) == (1000.0, 2000.0)
    assert est.var_cf == pytest.approx(100.0 + 1e-3, rel=1e-12)
    assert est.var_cr == pytest.approx(200.0 + 1e-3, rel=1e-12)
    assert est.p12 == 10.0
    assert est.nis_ay == 0.0
    assert not word & st.LEARNING
    assert word & st.EXCITED
    # ε3 just below |e3|: the update runs
    est = PaperEstimator(hand_params(eps3=0.03))
    set_state(est)
    word = est.step(1.0, R_M, AY, VX, DELTA)
    assert est.cf != 1000.0
    assert word & st.LEARNING


def test_printed_e3_bounds_switch_the_kf_off_entirely() -> None:
    # fix_bounds off: 8 < |e3| < 2600 would be needed; |e3| = 0.03 → KF off, P frozen too
    est = PaperEstimator(hand_params(fix_bounds=False))
    set_state(est)
    word = est.step(1.0, R_M, AY, VX, DELTA)
    assert (est.cf, est.cr, est.var_cf, est.var_cr) == (1000.0, 2000.0, 100.0, 200.0)
    assert not word & st.LEARNING


@pytest.mark.parametrize("per, keep", [("step", 1.0 - 0.0015), ("second", 1.0 - 0.0015e-3)])
def test_sigma_per_step_or_per_second(per: str, keep: float) -> None:
    # f = a_y − V_x·r = 0: the strap-down only leaks, ẏ_k = ẏ_{k−1}·(1 − σ_step)
    est = PaperEstimator(hand_params(sigma=0.0015, sigma_per=per))
    set_state(est, vys=0.1, f_prev=0.0)
    n = 1000
    for k in range(n):
        est.step(1.0 + k * 0.001, 0.02, VX * 0.02, VX, 0.0)
    assert est.vy_strapdown == pytest.approx(0.1 * keep**n, rel=1e-9)


def test_sigma_per_step_scales_with_the_paper_step_at_10ms() -> None:
    # "per step" means per paper step Δk = ref_dt = 1 ms: at dt = 10 ms, 1 − 10·σ per step
    p = replace(hand_params(sigma=0.0015, sigma_per="step"), dt=0.01)
    est = PaperEstimator(p)
    set_state(est, vys=0.1, f_prev=0.0)
    est.step(1.0, 0.02, VX * 0.02, VX, 0.0)
    assert est.vy_strapdown == pytest.approx(0.1 * (1.0 - 0.015), rel=1e-12)


def test_euler_strapdown_rule() -> None:
    est = PaperEstimator(hand_params(strapdown_rule="euler"))
    set_state(est)
    est.step(1.0, R_M, AY, VX, DELTA)
    assert est.vy_strapdown == pytest.approx(0.1 + 0.001 * -1.8, rel=1e-12)


def test_printed_ay_model_integrates_yaw_acceleration() -> None:
    # ERRATA 1 off: f = a_y − V_x·(ψ̇_k − ψ̇_{k−1})/dt = 0.2 − 10·(0.21 − 0.2)/0.001 = −99.8
    est = PaperEstimator(hand_params(fix_ay_model=False))
    set_state(est)
    est.step(1.0, R_M, AY, VX, DELTA)
    assert est.vy_strapdown == pytest.approx(0.1 + 0.001 * (-1.8 - 99.8) / 2.0, rel=1e-9)


def test_printed_observer_sign_negates_m() -> None:
    est = PaperEstimator(hand_params(fix_observer_sign=False))
    set_state(est)
    est.step(1.0, R_M, AY, VX, DELTA)
    vys = est.vy_strapdown
    e1 = vys - 0.09
    dvy = 0.6 * 0.09 + 9.4 * 0.19 + 2.0 * DELTA + 5.0 * e1 / (abs(e1) + 0.01)
    assert est.vy == pytest.approx(0.09 + 0.001 * dvy, rel=1e-12)


def test_printed_h_uses_lf() -> None:
    est = PaperEstimator(hand_params(fix_h_lr=False, q=0.0))
    set_state(est)
    est.step(1.0, R_M, AY, VX, DELTA)
    vys = est.vy_strapdown
    h1 = 2e-3 * (DELTA - (vys + R_M) / VX)
    h2 = -2e-3 * (vys - 1.0 * R_M) / VX  # l_f = 1 where l_r = 2 belongs
    assert est.e3 == pytest.approx(AY - (h1 * 1000.0 + h2 * 2000.0), rel=1e-12)


def test_printed_gain_law_is_proportional() -> None:
    # ERRATA 4 off: K̂_i = ρ·|e_i| if |e_i| > ε_i else 0 → K̂1 = 0 (|e1| < ε1), K̂2 = 10·0.02
    est = PaperEstimator(hand_params(fix_gain_rate=False))
    set_state(est)
    est.step(1.0, R_M, AY, VX, DELTA)
    assert est.k1 == 0.0
    assert est.k2 == pytest.approx(0.2, rel=1e-12)
    dr = 0.3 * 0.09 - 0.9 * 0.19 + 1.0 * DELTA + 0.2 * 0.02 / 0.03
    assert est.r == pytest.approx(0.19 + 0.001 * dr, rel=1e-12)


def test_gain_bound_k_max_and_euler_limit() -> None:
    est = PaperEstimator(hand_params(k_max=5.0001))
    set_state(est, r=0.0)  # |e2| = 0.21: K̂2 would reach 5 + 0.0021
    est.step(1.0, R_M, AY, VX, DELTA)
    assert est.k2 == 5.0001
    # at dt = 10 ms without sub-steps: K̂ ≤ 0.95·2·ε/h = 0.95·2·0.01/0.01 = 1.9
    p = replace(hand_params(asmo_dt_max=0.01), dt=0.01)
    est = PaperEstimator(p)
    assert est.k1 == pytest.approx(1.9)
    assert est.k2 == pytest.approx(1.9)
    # with the default sub-steps (h = 1 ms) the paper's K̂(0) = 5 stands
    assert PaperEstimator(replace(hand_params(), dt=0.01)).k1 == 5.0


def test_ten_ms_step_equals_ten_held_one_ms_substeps() -> None:
    """At dt = 10 ms the ASMO runs 10 sub-steps of 1 ms with the inputs held."""
    p10 = replace(hand_params(q=0.0, r_s=1e9, strapdown_rule="euler"), dt=0.01)
    est = PaperEstimator(p10)
    set_state(est, r=0.2, f_prev=-1.9)
    est.step(1.0, R_M, AY, VX, DELTA)
    # reference: by hand, 10 Euler sub-steps, strap-down extrapolated h·f per sub-step
    f = AY - VX * R_M
    vsd, vy, r, k1, k2 = 0.1 + 0.01 * -1.9, 0.09, 0.2, 5.0, 5.0
    for _ in range(10):
        e1, e2 = vsd - vy, R_M - r
        dvy = -0.6 * vy - 9.4 * r + 2.0 * DELTA + k1 * e1 / (abs(e1) + 0.01)
        dr = 0.3 * vy - 0.9 * r + 1.0 * DELTA + k2 * e2 / (abs(e2) + 0.01)
        if abs(e1) > 0.01:
            k1 += 0.001 * 10.0 * abs(e1)
        if abs(e2) > 0.01:
            k2 += 0.001 * 10.0 * abs(e2)
        vy, r, vsd = vy + 0.001 * dvy, r + 0.001 * dr, vsd + 0.001 * f
    assert (est.vy, est.r, est.k1, est.k2) == pytest.approx((vy, r, k1, k2), rel=1e-12)


def test_no_excitation_no_learning_and_no_covariance_growth() -> None:
    est = PaperEstimator(hand_params())
    set_state(est, ay_lp=0.0)
    word = est.step(1.0, R_M, 0.05, VX, DELTA)  # ay_lp → 1e-4 < 0.1
    assert (est.cf, est.cr, est.var_cf, est.var_cr, est.p12) == (1000.0, 2000.0, 100.0, 200.0, 10.0)
    assert not word & (st.LEARNING | st.EXCITED)
    assert word & st.VY_VALID


def test_frozen_stops_learning() -> None:
    est = PaperEstimator(hand_params())
    set_state(est)
    est.frozen = True
    word = est.step(1.0, R_M, AY, VX, DELTA)
    assert (est.cf, est.cr, est.var_cf) == (1000.0, 2000.0, 100.0)
    assert word & st.FROZEN
    assert word & st.EXCITED
    assert not word & st.LEARNING


@pytest.mark.parametrize(
    "inputs, bits",
    [
        ((math.nan, AY, VX, DELTA), st.INPUT_INVALID),
        ((R_M, math.inf, VX, DELTA), st.INPUT_INVALID),
        ((R_M, AY, 1.0, DELTA), st.SPEED_LOW),
        ((R_M, AY, -1.0, DELTA), st.SPEED_LOW | st.REVERSING),
        ((R_M, AY, -5.0, DELTA), st.REVERSING),
    ],
)
def test_hold_keeps_every_state(inputs: tuple[float, float, float, float], bits: int) -> None:
    est = PaperEstimator(hand_params())
    set_state(est)
    before = dict(vars(est))
    word = est.step(1.0, *inputs)
    assert word & st.HOLD_MASK == bits
    assert not word & (st.VY_VALID | st.R_VALID | st.LEARNING)
    for key in (
        "vy",
        "r",
        "vy_strapdown",
        "k1",
        "k2",
        "cf",
        "cr",
        "var_cf",
        "var_cr",
        "p12",
        "ay_lp",
    ):
        assert getattr(est, key) == before[key], key
    # the first step after a hold integrates nothing over the unknown gap
    est.step(1.1, R_M, AY, VX, DELTA)
    assert est.vy_strapdown == 0.1


def test_validity_after_learning_time() -> None:
    est = PaperEstimator(hand_params(valid_time=0.0025, valid_std=20.0))
    set_state(est)
    words = [est.step(1.0 + k * 1e-3, R_M, AY, VX, DELTA) for k in range(3)]
    assert not words[0] & st.CF_VALID  # 1 ms of learning
    assert not words[1] & st.CF_VALID  # 2 ms
    assert words[2] & st.CF_VALID and words[2] & st.CR_VALID  # 3 ms ≥ 2.5 ms, √P < 20
    # a hold keeps the stiffness validity, not the states'
    word = est.step(1.003, R_M, AY, 0.0, DELTA)
    assert word & st.CF_VALID and not word & st.VY_VALID


def test_reset_and_restore() -> None:
    est = PaperEstimator(Params())
    est.restore(Learned(900.0, 5000.0, 25.0, math.nan))
    assert (est.cf, est.cr) == (900.0, 2600.0)  # bounded
    assert est.var_cf == 110000.0  # a non-finite variance is ignored (both kept)
    est.restore(Learned(900.0, 1100.0, 25.0, 36.0))
    assert (est.cf, est.cr, est.var_cf, est.var_cr) == (900.0, 1100.0, 25.0, 36.0)
    assert est.learned() == Learned(900.0, 1100.0, 25.0, 36.0)
    est.reset()
    assert (est.cf, est.cr, est.var_cf, est.k1, est.vy) == (175.0, 175.0, 110000.0, 7.5, 0.0)


def test_registry_paper_and_literal() -> None:
    assert {"paper", "paper-literal"} <= set(estimator_names())
    est = make_estimator("paper", Params())
    lit = make_estimator("paper-literal", Params())
    assert isinstance(est, PaperEstimator) and type(lit) is PaperEstimator
    assert est.params.paper == PaperTuning()
    assert lit.params.paper == paper_literal_tuning()
    printed = paper_literal_tuning()
    assert not any(getattr(printed, name) for name in vars(printed) if name.startswith("fix_"))
    assert printed.sigma == 0.0015 and printed.sigma_per == "step" and printed.q == 10e-6


@pytest.mark.parametrize(
    "field, value",
    [
        ("eps1", 0.0),
        ("w_lower", 3000.0),
        ("r_s", 0.0),
        ("sigma_per", "minute"),
        ("h_states", "truth"),
        ("k_euler_safety", 1.5),
        ("strapdown_rule", "simpson"),
    ],
)
def test_invalid_tuning_is_refused_at_construction(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        tuning = replace(PaperTuning(), **{field: value})  # type: ignore[arg-type]
        PaperEstimator(replace(Params(), paper=tuning))


def test_guards_bound_states_under_unstable_literal_scheme() -> None:
    g = Guards()
    est = make_estimator("paper-literal", Params())
    for k in range(5000):
        t = k * 1e-3
        est.step(
            t,
            0.3 * math.sin(3.0 * t),
            3.0 * math.sin(3.0 * t - 0.2),
            10.0,
            0.05 * math.sin(3.0 * t),
        )
        assert abs(est.vy) <= g.vy_max and abs(est.r) <= g.r_max
        assert math.isfinite(est.cf) and math.isfinite(est.cr)
