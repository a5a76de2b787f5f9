"""Unit behaviour of the `ekf` estimator (canest.core.ekf).

GIVEN / WHEN / THEN on hand-set states; one step is checked against an independent numpy/scipy
implementation of the same filter (matrix exponentials of augmented matrices by a numpy
scaling-and-squaring Taylor series, the updates in matrix form) to 1e-9.
"""

from __future__ import annotations

import math
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from canest.core import status as st
from canest.core.ekf import EkfEstimator
from canest.core.estimator import DEFAULT_ESTIMATOR, Learned, make_estimator
from canest.core.params import DEG, EkfTuning, Params
from canest.sim.scenarios import DRY, SNOW, WET, Scenario, Segment

# ----------------------------------------------------------------------------------------------
# An independent reference: the same step in matrix form.


def expm(a: np.ndarray) -> np.ndarray:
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


def _ref_step(est: EkfEstimator, params: Params, x: np.ndarray, th: np.ndarray, P: np.ndarray,
              W: np.ndarray, vf: float, axf: float, dprev: float,
              meas: tuple[float, float, float, float]) -> tuple[np.ndarray, ...]:
    """One learning step (no gate, no detector, no bounds active) with numpy / scipy."""
    tu = params.ekf
    h = params.dt
    v, nom = params.vehicle, params.nominal
    lf, lr = v.lf, v.lr
    gm, gi = 2.0 / (nom.m0 * DEG), 2.0 / (nom.iz0 * DEG)
    r_m, ay_m, vx_m, delta = meas
    # α-β speed tracker
    wv = 2.0 * math.pi * tu.vx_filter_hz
    ga = min(1.0, math.sqrt(2.0) * wv * h)
    vpred = vf + h * axf
    V = vpred + ga * (vx_m - vpred)
    # first-order-hold input, delayed
    in_d = min(0.5, tu.input_delay / h)
    in_w = 0.5 - in_d
    dsl = delta - dprev
    ua = dprev - in_d * dsl
    vm = vf + in_w * (V - vf)
    cf, cr = th[0], th[1]
    A = np.array([[-gm * (cf + cr) / vm, gm * (lr * cr - lf * cf) / vm - vm],
                  [gi * (lr * cr - lf * cf) / vm, -gi * (lf * lf * cf + lr * lr * cr) / vm]])
    B = np.array([gm * cf, gi * lf * cf])
    big = np.zeros((6, 6))
    big[0:2, 0:2] = A * h
    big[0:2, 2:4] = np.eye(2) * h
    big[2:4, 4:6] = np.eye(2) * h
    E = expm(big)
    Phi, Psi, Gam = E[0:2, 0:2], E[0:2, 2:4], E[0:2, 4:6]
    f = A @ x + B * ua
    x1 = x + Psi @ f + Gam @ B * (dsl / h)
    xm = 0.5 * (x + x1)
    dmid = ua + 0.5 * dsl
    afm = dmid - (xm[0] + lf * xm[1]) / vm
    arm = (lr * xm[1] - xm[0]) / vm
    dfdc = np.array([[gm * afm, gm * arm], [gi * lf * afm, -gi * lr * arm]])
    W1 = Phi @ W + Psi @ dfdc
    P1 = P.copy()
    P1[2, 2] += tu.q_br * h
    P1[3, 3] += tu.q_bay * h
    qcc, qcd = tu.q_c_common * h, tu.q_c_diff * h
    P1[0:2, 0:2] += qcc * np.outer([cf, cr], [cf, cr]) + qcd * np.diag([cf * cf, cr * cr])
    th1 = th.copy()

    def update(psi: np.ndarray, nu: float, R: float) -> None:
        nonlocal P1, th1, x1
        S = psi @ P1 @ psi + R
        K = P1 @ psi / S
        d = K * nu
        th1 = th1 + d
        x1 = x1 + W1 @ d[0:2]
        P1 = P1 - np.outer(P1 @ psi, P1 @ psi) / S

    R_r = tu.r_noise**2 * tu.ref_dt / h
    R_ay = tu.ay_noise**2 * tu.ref_dt / h
    update(np.array([W1[1, 0], W1[1, 1], 1.0, 0.0]), r_m - x1[1] - th1[2], R_r)
    cf, cr, ba = th1[0], th1[1], th1[3]
    af = delta - (x1[0] + lf * x1[1]) / V
    ar = (lr * x1[1] - x1[0]) / V
    hx = np.array([-gm * (cf + cr) / V, gm * (lr * cr - lf * cf) / V])
    psi = np.array([hx @ W1[:, 0] + gm * af, hx @ W1[:, 1] + gm * ar, 0.0, 1.0])
    update(psi, ay_m - gm * (cf * af + cr * ar) - ba, R_ay)
    return x1, th1, P1, W1


def _load(est: EkfEstimator, x: np.ndarray, th: np.ndarray, P: np.ndarray, W: np.ndarray,
          vf: float, axf: float, dprev: float) -> None:
    est.vys, est.rs = float(x[0]), float(x[1])  # the simulated states (the parameter path)
    est.vy, est.r = est.vys, est.rs
    est.theta[:] = [float(v) for v in th]
    iu = np.triu_indices(4)
    est.p[:] = [float(v) for v in P[iu]]
    est.w[:] = [float(W[0, 0]), float(W[0, 1]), float(W[1, 0]), float(W[1, 1])]
    est.vf, est.axf, est.delta_prev = vf, axf, dprev
    est.have_prev = True
    est.excited = True
    est.learned_once = True
    est.n_settle = 0
    est.n_anneal = 0
    est.fl00 = est.fl11 = 0.0


def _quiet_params(dt: float) -> Params:
    """Detector, gate, annealing and trust region out of the way: one step is the bare filter."""
    tu = replace(EkfTuning(), cd_threshold=1e30, gate=1e6, anneal_std=0.0, c_rate_max=1e9)
    return Params(dt=dt, ekf=tu).with_exact_nominal()


@pytest.mark.parametrize(("dt", "tol"), [(0.001, 1e-9), (0.01, 1e-7)])
def test_one_step_matches_an_independent_numpy_implementation(dt: float, tol: float) -> None:
    # (tol: at 10 ms the 5th-order series of e^{Ah} itself is good to ~1e-7, E3)
    # GIVEN a mid-manoeuvre state with a full covariance and sensitivities
    params = _quiet_params(dt)
    est = EkfEstimator(params)
    rng = np.random.default_rng(1)
    L = rng.standard_normal((4, 4)) * np.array([30.0, 40.0, 1e-3, 1e-2])[:, None]
    P = L @ L.T + np.diag([100.0, 200.0, 1e-6, 1e-4])
    x = np.array([0.031, 0.052])
    th = np.array([980.0, 1230.0, 0.001, 0.02])
    W = np.array([[2.1e-5, -0.8e-5], [1.3e-5, -0.6e-5]])
    meas = (0.0535, 0.61, 10.02, 0.0181)
    _load(est, x, th, P, W, 10.0, 0.05, 0.0179)
    # WHEN one step runs, and the reference does the same
    word = est.step(1.0, *meas)
    xr, thr, Pr, Wr = _ref_step(est, params, x, th, P, W, 10.0, 0.05, 0.0179, meas)
    # THEN states, parameters, covariance and sensitivities agree to 1e-9 (1 ms)
    assert word & st.LEARNING
    np.testing.assert_allclose([est.vys, est.rs], xr, rtol=tol, atol=1e-15)
    np.testing.assert_allclose(est.theta, thr, rtol=tol, atol=1e-15)
    np.testing.assert_allclose(est.w, Wr.ravel(), rtol=tol, atol=1e-18)
    P_est = np.zeros((4, 4))
    P_est[np.triu_indices(4)] = est.p
    P_est = P_est + np.triu(P_est, 1).T
    scale = np.sqrt(np.outer(np.diag(Pr), np.diag(Pr)))
    np.testing.assert_allclose(P_est / scale, Pr / scale, rtol=0, atol=tol)


@pytest.mark.parametrize(("dt", "vx"), [(0.01, 10.0), (0.01, 2.5), (0.01, 25.0), (0.001, 10.0)])
def test_discretization_is_the_exact_matrix_exponential(dt: float, vx: float) -> None:
    # GIVEN known stiffness and no information in the measurements (R huge), constant inputs
    params = _quiet_params(dt)
    est = EkfEstimator(params)
    est.r_var_r = est.r_var_ay = 1e30
    x = np.array([0.05, 0.1])
    th = np.array([1400.0, 1745.0, 0.0, 0.0])
    _load(est, x, th, np.diag([1.0, 1.0, 1e-9, 1e-9]), np.zeros((2, 2)), vx, 0.0, 0.02)
    # WHEN one step predicts with δ held (2.5 m/s at 10 ms needs the scaling and squaring)
    est.step(0.0, 0.0, 0.0, vx, 0.02)
    # THEN it is the exact solution x(h) = e^{Ah}x + ∫e^{As}ds·B·δ
    v = params.vehicle
    gm, gi = 2.0 / (v.m * DEG), 2.0 / (v.iz * DEG)
    cf, cr = th[0], th[1]
    A = np.array([[-gm * (cf + cr) / vx, gm * (v.lr * cr - v.lf * cf) / vx - vx],
                  [gi * (v.lr * cr - v.lf * cf) / vx, -gi * (v.lf**2 * cf + v.lr**2 * cr) / vx]])
    big = np.zeros((3, 3))
    big[0:2, 0:2] = A * dt
    big[0:2, 2] = np.array([gm * cf, gi * v.lf * cf]) * 0.02 * dt
    xe = expm(big)[0:2, :] @ np.array([x[0], x[1], 1.0])
    np.testing.assert_allclose([est.vys, est.rs], xe, rtol=1e-6)


def _steps(est: EkfEstimator, n: int, r: float = 0.0, ay: float = 0.0, vx: float = 15.0,
           delta: float = 0.0) -> int:
    word = 0
    for k in range(n):
        word = est.step(k * est.dt, r, ay, vx, delta)
    return word


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_holds_the_estimate_and_flags_it(bad: float) -> None:
    est = EkfEstimator(Params(dt=0.01))
    _steps(est, 100)
    before = (est.vy, est.r, est.cf, est.cr)
    for args in ((bad, 0.0, 15.0, 0.0), (0.0, bad, 15.0, 0.0), (0.0, 0.0, bad, 0.0),
                 (0.0, 0.0, 15.0, bad)):
        word = est.step(1.0, *args)
        assert word & st.INPUT_INVALID
        assert not word & (st.VY_VALID | st.R_VALID)
        assert (est.vy, est.r, est.cf, est.cr) == before
    _steps(est, 10)
    assert all(math.isfinite(v) for v in (est.vy, est.r, est.cf, est.cr, est.var_cf))


def test_low_speed_and_reversing_hold() -> None:
    est = EkfEstimator(Params(dt=0.01))
    assert _steps(est, 5, vx=1.0) & st.SPEED_LOW
    assert _steps(est, 5, vx=-5.0) & st.REVERSING
    assert _steps(est, 5, vx=-1.0) & (st.REVERSING | st.SPEED_LOW) == st.REVERSING | st.SPEED_LOW
    assert est.cf == EkfTuning().c0


def test_frozen_stops_learning() -> None:
    # GIVEN a sine manoeuvre that would teach it WHEN frozen THEN C does not move, FROZEN is set
    params = Params(dt=0.01).with_exact_nominal()
    est = EkfEstimator(params)
    est.frozen = True
    word = 0
    for k in range(500):
        t = k * 0.01
        d = 0.02 * math.sin(0.5 * math.pi * t)
        word = est.step(t, 0.3 * d * 10.0, 6.0 * d, 10.0, d)
        assert not word & st.LEARNING
    assert word & st.FROZEN
    assert (est.cf, est.cr) == (EkfTuning().c0, EkfTuning().c0)


def test_straight_driving_neither_learns_nor_winds_up() -> None:
    # GIVEN a restored, converged stiffness WHEN 60 s dead straight (noise on r and a_y)
    est = EkfEstimator(Params(dt=0.01).with_exact_nominal())
    est.restore(Learned(977.4, 1222.0, 15.0**2, 30.0**2))
    rng = np.random.default_rng(0)
    var0 = (est.var_cf, est.var_cr)
    for k in range(6000):
        word = est.step(k * 0.01, float(rng.normal(0, 0.0016)), float(rng.normal(0, 0.016)),
                        15.0, 0.0)
        assert not word & (st.EXCITED | st.LEARNING)
    # THEN the stiffness and its variance are exactly where they were
    assert (est.cf, est.cr) == (977.4, 1222.0)
    assert (est.var_cf, est.var_cr) == var0


def test_restore_and_reset() -> None:
    est = EkfEstimator(Params(dt=0.01))
    est.restore(Learned(900.0, 1100.0, 100.0, 400.0))
    assert (est.cf, est.cr) == (900.0, 1100.0)
    assert est.var_cf == pytest.approx(max(100.0, 2.5e-5 * 900.0**2))
    word = _steps(est, 3)
    assert word & st.CF_VALID and word & st.CR_VALID
    # insane values are ignored
    est.restore(Learned(math.nan, 1100.0, 1.0, 1.0))
    est.restore(Learned(1e6, 1100.0, 1.0, 1.0))
    est.restore(Learned(900.0, 1100.0, -1.0, 1.0))
    assert est.cf == pytest.approx(900.0, rel=1e-6)
    est.reset()
    assert (est.cf, est.cr, est.vy, est.r, est.status) == (1000.0, 1000.0, 0.0, 0.0, 0)
    assert not est.step(0.0, 0.0, 0.0, 15.0, 0.0) & (st.CF_VALID | st.CR_VALID)


def test_divergence_resets_to_last_good() -> None:
    est = EkfEstimator(Params(dt=0.01))
    est.restore(Learned(900.0, 1100.0, 100.0, 400.0))
    _steps(est, 3)
    est.p[0] = math.nan  # a corrupted covariance
    word = est.step(0.1, 0.0, 0.0, 15.0, 0.0)
    assert word & st.RESET
    assert (est.cf, est.cr) == (900.0, 1100.0)
    assert all(math.isfinite(v) for v in est.p)


def test_registered_as_the_default() -> None:
    assert DEFAULT_ESTIMATOR == "ekf"
    assert isinstance(make_estimator("ekf", Params()), EkfEstimator)


def test_a_step_allocates_nothing() -> None:
    est = EkfEstimator(Params(dt=0.001).with_exact_nominal())
    rows = [(k * 0.001, 0.05 * math.sin(k * 0.0016), 0.5 * math.sin(k * 0.0016), 10.0,
             0.018 * math.sin(k * 0.0016)) for k in range(16000)]
    tracemalloc.start()
    # warm-up past the first window re-fit (E23): every attribute has held a traced value
    for t, r, ay, vx, d in rows[:6000]:
        est.step(t, r, ay, vx, d)
    assert est.refits + est.jb_on > 0  # the re-fit path ran in the warm-up
    before = tracemalloc.get_traced_memory()[0]
    for t, r, ay, vx, d in rows[6000:]:
        est.step(t, r, ay, vx, d)
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert after - before < 512  # bytes: a few small ints at most, nothing per step


# ----------------------------------------------------------------------------------------------
# Change detection on the simulator (short runs at 10 ms).


def _sim(segments: tuple[Segment, ...], duration: float, seed: int = 0) -> EkfEstimator:
    from canest.sim.run import simulate
    from canest.sim.sensors import NOISE_LEVELS

    sc = Scenario("t", "test", duration, lambda t: 10.0,
                  lambda t: 16.5 * DEG * math.sin(0.5 * math.pi * t), 16.0, segments)
    params = Params(dt=0.01, sensors=NOISE_LEVELS["realistic"]).with_exact_nominal()
    est = EkfEstimator(params)
    simulate(sc, est, params, seed=seed)
    return est


def test_change_detector_fires_on_a_road_change() -> None:
    est = _sim((Segment("snow", 0.0, 8.0, *SNOW), Segment("dry", 8.0, 14.0, *DRY)), 14.0)
    assert est.changes >= 1
    assert est.cf == pytest.approx(DRY[0], rel=0.1)
    assert est.cr == pytest.approx(DRY[1], rel=0.1)
    # A detection inflates P_CC but does not re-arm the annealing floor (E18): its count runs
    # on from the reset (0.5 s settle, then 13.5 s of learning), not from the change at ~8 s.
    assert est.n_anneal == est.n_anneal0 - round(13.5 / 0.01)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])  # seed 1 ran away at start-up before E19 = 20 ms
def test_change_detector_stays_quiet_on_a_constant_road(seed: int) -> None:
    est = _sim((Segment("wet", 0.0, 20.0, *WET),), 20.0, seed)
    assert est.changes == 0


# ----------------------------------------------------------------------------------------------
# Output correction (E21): the outputs follow the measurements when the model is wrong.


def _frozen_wrong_run(tu: EkfTuning) -> tuple[float, float]:
    """Snow-road sine at 10 ms, the estimator frozen at the dry stiffness: r and v_y RMS errors."""
    from canest.sim.run import simulate
    from canest.sim.sensors import NOISE_LEVELS

    sc = Scenario("t", "test", 20.0, lambda t: 10.0,
                  lambda t: 16.5 * DEG * math.sin(0.5 * math.pi * t), 16.0,
                  (Segment("snow", 0.0, 20.0, *SNOW),))
    params = Params(dt=0.01, sensors=NOISE_LEVELS["realistic"], ekf=tu).with_exact_nominal()
    est = EkfEstimator(params)
    est.restore((DRY[0], DRY[1], 1.0, 1.0))
    est.frozen = True
    tr = simulate(sc, est, params, seed=0)
    late = tr.t > 2.0
    return (float(np.sqrt(np.mean((tr.r_est[late] - tr.r_true[late]) ** 2))),
            float(np.sqrt(np.mean((tr.vy_est[late] - tr.vy_true[late]) ** 2))))


def test_the_outputs_track_the_measurements_when_the_stiffness_is_wrong() -> None:
    # GIVEN the dry stiffness on a snowy road, frozen (the simulated states are wrong)
    off = replace(EkfTuning(), out_q_vy=0.0, out_q_r=0.0, out_tau=1e30, out_vy0_std=0.0,
                  out_r0_std=0.0, out_nis_tau=0.0)
    r_sim, vy_sim = _frozen_wrong_run(off)
    # WHEN the output correction runs THEN r̂ follows the measured yaw rate (error halved:
    # 5.4 → 2.5 mrad/s), and v̂_y is no worse (with a wrong C, a_y does not tell v_y either)
    r_cor, vy_cor = _frozen_wrong_run(EkfTuning())
    assert r_cor < 0.6 * r_sim
    assert vy_cor < 1.05 * vy_sim


# ----------------------------------------------------------------------------------------------
# Window re-fit (E23) and trust region (E24), on the simulator at 10 ms.


def _scenario_run(scenario: str, seed: int, **tuning: float) -> tuple[EkfEstimator, object]:
    from canest.sim.run import simulate
    from canest.sim.scenarios import get_scenario
    from canest.sim.sensors import NOISE_LEVELS

    params = Params(dt=0.01, sensors=NOISE_LEVELS["realistic"],
                    ekf=replace(EkfTuning(), **tuning)).with_exact_nominal()
    est = EkfEstimator(params)
    return est, simulate(get_scenario(scenario, params.vehicle), est, params, seed=seed)


def _mean_err_pct(tr: object, t0: float, t1: float) -> tuple[float, float]:
    t = tr.t  # type: ignore[attr-defined]
    m = (t >= t0) & (t < t1)
    cf = tr.cf_est[m].mean() / tr.cf_true[m].mean() - 1.0  # type: ignore[attr-defined]
    cr = tr.cr_est[m].mean() / tr.cr_true[m].mean() - 1.0  # type: ignore[attr-defined]
    return 100.0 * float(cf), 100.0 * float(cr)


def test_the_window_refit_ends_the_slow_creep_of_test2() -> None:
    # GIVEN Test#2 seed 3, where the recursive filter alone creeps up from 40 % below for 40 s
    _, off = _scenario_run("test2", 3, refit_window=0.0)
    est, on = _scenario_run("test2", 3)
    # THEN without the re-fit C_r is still > 5 % low over [30, 40) s, with it within 2 %
    assert _mean_err_pct(off, 30.0, 40.0)[1] < -5.0
    assert est.refits > 0
    cf, cr = _mean_err_pct(on, 30.0, 40.0)
    assert abs(cf) < 2.0 and abs(cr) < 2.0


def test_the_trust_region_stops_the_start_up_runaway_of_test1_fw() -> None:
    # GIVEN the 16.5° front-wheel sine from c0 = 1000 N/deg on snow, seed 0 (ran away at 10 ms)
    _, off = _scenario_run("test1-fw", 0, c_rate_max=1e9)
    _, on = _scenario_run("test1-fw", 0)
    # THEN without the trust region the snow segment ends far off, with it within 2 %
    assert min(_mean_err_pct(off, 10.0, 20.0)) < -20.0
    assert max(abs(e) for e in _mean_err_pct(on, 10.0, 20.0)) < 2.0


def test_a_straight_never_refits() -> None:
    est = EkfEstimator(Params(dt=0.01).with_exact_nominal())
    _steps(est, 3000)  # 30 s straight at 15 m/s: no excitation, no learning
    assert not est.learning
    assert est.refits == 0 and not est.jb_on and est.wr_run == 0


def test_a_road_change_ends_the_window() -> None:
    from canest.sim.run import simulate
    from canest.sim.sensors import NOISE_LEVELS

    sc = Scenario("t", "test", 14.0, lambda t: 10.0,
                  lambda t: 16.5 * DEG * math.sin(0.5 * math.pi * t), 16.0,
                  (Segment("snow", 0.0, 8.0, *SNOW), Segment("dry", 8.0, 14.0, *DRY)))
    params = Params(dt=0.01, sensors=NOISE_LEVELS["realistic"]).with_exact_nominal()
    est = EkfEstimator(params)
    runs_at_change: list[int] = []
    step = est.step

    def recording_step(t: float, *inputs: float) -> int:
        before = est.changes
        word = step(t, *inputs)
        if est.changes != before:
            runs_at_change.append(est.wr_run)
        return word

    est.step = recording_step  # type: ignore[method-assign,assignment]
    simulate(sc, est, params, seed=0)
    # THEN the detection emptied the window (no re-fit mixes the snow and the dry road)
    assert runs_at_change and all(n == 0 for n in runs_at_change)
    assert est.cf == pytest.approx(DRY[0], rel=0.1)
