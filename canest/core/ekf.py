"""canest's own estimator (`ekf`): a recursive output-error EKF, pure Python floats.

Design and measurements: docs/estimator.md. In short:

* The lateral states are the bicycle model *simulated* with the current parameter estimate
  θ̂ = [C_f, C_r, b_r, b_ay]; an extended Kalman filter on θ alone takes the raw yaw rate and
  lateral acceleration as measurements, with the exact total derivative of the predicted
  outputs as its regressor (the state sensitivity W = ∂x̂/∂C is propagated with the model). This
  is a recursive prediction-error (Gauss–Newton) estimator of the output-error criterion,
  which is the one the Cramér–Rao bound of ERRATA is computed for. It has none of the
  noise-induced stiffness bias of a joint state+parameter EKF (Ljung 1979), whose state gain
  depends on the parameters (measured: docs/estimator.md).
* The model is discretized exactly (2×2 matrix exponential by Cayley–Hamilton, scaling and
  squaring), so 10 ms steps do not bias the stiffness; V_x is smoothed by a lag-free α-β
  tracker (its per-sample noise would otherwise bias the stiffness).
* A window re-fit (E23) re-linearizes: the learning samples of the last 20 s (as 20 ms block
  means) are re-simulated at the current estimate in the background, a few blocks per step,
  and one Gauss–Newton step of the output-error criterion over them (taken in the compliance
  1/C, in which the steady-state response is linear) replaces the recursive estimate when
  that lies outside the window's confidence region. The recursive filter alone linearizes
  each sample once, at the estimate of its time, and so keeps what it learned at far-off
  points: from a start 40 % off it crept towards the truth for 30 s, even noise-free.
* Road changes are found by a GLR test on the innovations in the direction of a common-mode
  stiffness jump; a detection inflates the stiffness covariance. In steady state the stiffness
  random walk is small, so the memory is long.
* Learning is gated by excitation: without it (straights), or when `frozen`, the stiffness is
  a Schmidt ("consider") parameter: neither corrected nor random-walked, so it cannot drift
  and its variance cannot wind up. The biases keep learning (a straight shows them best).
* The outputs v_y, r are the simulated states plus a correction (E21): a random-walk
  disturbance on [v_y, r], estimated by a 2-state linear Kalman filter from the measured r and
  a_y (less the bias estimates), whose process noise grows with the stiffness uncertainty and
  with its own innovations. So they follow the car when the stiffness is wrong; nothing of it
  feeds back into θ̂, whose output-error path stays unbiased.
* A step is a fixed sequence of float operations on locals and preallocated lists: it
  allocates nothing, never raises, bounds every state and variance. It is split into a few
  functions (`_predict`, `_phi_series`, `_step`, `_finish`, `_correct`, the re-fit's
  `_window`, `_job_run`, `_job_solve`, `_job_finish`) so that no frame holds
  more float temporaries than CPython's float free list (100), see docs/estimator.md "Cost".

Units: v_y m/s, r rad/s, C N/deg per tire (the paper's unit), b_r rad/s, b_ay m/s², t s.
Parameter index: 0 C_f, 1 C_r, 2 b_r, 3 b_ay. P (4×4, symmetric) is stored as its upper
triangle, row-major, in a list of 10 floats: P00 P01 P02 P03 P11 P12 P13 P22 P23 P33.

Model (paper eqs (1)–(8) with ERRATA 1; (E1)… are this module's equations):

  α_f = δ − (v_y + l_f·r)/V_x,  α_r = (l_r·r − v_y)/V_x                    (3), (4)
  v̇_y = g_m·(C_f·α_f + C_r·α_r) − V_x·r,   g_m = 2/(m0·DEG)               (1), (5)
  ṙ   = g_i·(l_f·C_f·α_f − l_r·C_r·α_r),    g_i = 2/(I_z0·DEG)              (2), (5)
  r_m = r + b_r + n_r,  a_y,m = g_m·(C_f·α_f + C_r·α_r) + b_ay + n_ay       (8), (E1)
  (DEG = π/180: C in N/deg per tire, two tires per axle, hence the 2.)
"""

from __future__ import annotations

import math
from array import array

from canest.core import status as st
from canest.core.estimator import Estimator, Learned, register
from canest.core.params import DEG, Params

# Squaring threshold of the series for exp(A·h) (E3): with |tr(A·h)| ≤ 0.5 and |det(A·h)| ≤
# 1/16 the spectral radius is ≤ ~0.5 and the 5th-order series is accurate to ~1e-6.
_TR_MAX = 0.5
_DET_MAX = 0.0625
_MAX_HALVINGS = 12
_VAR_FLOOR = 1e-30  # smallest variance kept on the diagonal of P


def _phi_series(tau: float, dlt: float, hs: float, k: int
                ) -> tuple[float, float, float, float, float, float]:
    """Ψ, Γ, Φ of (E3)–(E4) in the {I, M} algebra: (s0, s1) of Ψ, (t0, t1) of Γ, (e0, e1) of Φ.

    A function of its own so that its float temporaries are released before the caller goes
    on (the float free list holds 100: "Cost" in docs/estimator.md).
    """
    a2 = -dlt
    b2 = tau
    a3 = -dlt * b2
    b3 = a2 + tau * b2
    a4 = -dlt * b3
    b4 = a3 + tau * b3
    a5 = -dlt * b4
    b5 = a4 + tau * b4
    s0 = 1.0 + a2 * (1.0 / 6.0) + a3 * (1.0 / 24.0) + a4 * (1.0 / 120.0) \
        + a5 * (1.0 / 720.0)
    s1 = 0.5 + b2 * (1.0 / 6.0) + b3 * (1.0 / 24.0) + b4 * (1.0 / 120.0) \
        + b5 * (1.0 / 720.0)
    t0 = 0.5 + a2 * (1.0 / 24.0) + a3 * (1.0 / 120.0) + a4 * (1.0 / 720.0) \
        + a5 * (1.0 / 5040.0)
    t1 = 1.0 / 6.0 + b2 * (1.0 / 24.0) + b3 * (1.0 / 120.0) + b4 * (1.0 / 720.0) \
        + b5 * (1.0 / 5040.0)
    e0 = 1.0 - s1 * dlt
    e1 = s0 + s1 * tau
    s0 *= hs
    s1 *= hs
    hh = hs * hs
    t0 *= hh
    t1 *= hh
    hc = hs
    while k > 0:
        # (u0 I + u1 M)(v0 I + v1 M) = (u0 v0 − u1 v1 Δ)·I + (u0 v1 + u1 v0 + u1 v1 τ)·M
        u0 = 1.0 + e0
        nt0 = u0 * t0 - e1 * t1 * dlt + hc * s0
        t1 = u0 * t1 + e1 * t0 + e1 * t1 * tau + hc * s1
        t0 = nt0
        ns0 = u0 * s0 - e1 * s1 * dlt
        s1 = u0 * s1 + e1 * s0 + e1 * s1 * tau
        s0 = ns0
        ne0 = e0 * e0 - e1 * e1 * dlt
        e1 = 2.0 * e0 * e1 + e1 * e1 * tau
        e0 = ne0
        hc *= 2.0
        k -= 1
    return s0, s1, t0, t1, e0, e1


class EkfEstimator(Estimator):
    """Recursive output-error EKF on θ = [C_f, C_r, b_r, b_ay] (see the module docstring)."""

    name = "ekf"

    def __init__(self, params: Params) -> None:
        super().__init__(params)
        tu = params.ekf
        g = params.guards
        v = params.vehicle
        nom = params.nominal
        h = params.dt
        self._tu = tu
        self.lf = v.lf
        self.lr = v.lr
        self.gm = 2.0 / (nom.m0 * DEG)  # m/s² per (N/deg·rad), eq (1)
        self.gi = 2.0 / (nom.iz0 * DEG)  # rad/s² per (N/deg·m·rad), eq (2)
        # Measurement noise per sample at this step (constant density): R = σ²·ref_dt/h.
        self.r_var_r = tu.r_noise * tu.r_noise * tu.ref_dt / h
        self.r_var_ay = tu.ay_noise * tu.ay_noise * tu.ref_dt / h
        # Parameter random walk per step, Q = q·h (E9).
        self.q_cc = tu.q_c_common * h
        self.q_cd = tu.q_c_diff * h
        self.q_br = tu.q_br * h
        self.q_bay = tu.q_bay * h
        self.gate2 = tu.gate * tu.gate
        self.n_reject = max(1, round(tu.reject_time / h))
        self.c_lo = tu.c_lower
        self.c_hi = tu.c_upper
        self.vy_max = g.vy_max
        self.r_max = g.r_max
        self.br_max = tu.br_max
        self.bay_max = tu.bay_max
        self.c_std_max2 = tu.c_std_max * tu.c_std_max
        self.ex_a = 1.0 - math.exp(-h / tu.excite_tau)
        self.ex_on = tu.excite_on
        self.ex_off = tu.excite_off
        self.cd_lam = math.exp(-h / tu.cd_tau)
        self.cd_lam2 = self.cd_lam * self.cd_lam
        self.cd_thr = tu.cd_threshold
        self.cd_min = tu.cd_min_jump
        self.cd_clip2 = tu.cd_clip * tu.cd_clip
        self.cd_inf = tu.cd_inflate
        self.cd_inf_min = tu.cd_inflate_min * tu.cd_inflate_min
        self.cd_inf_d = tu.cd_inflate_diff
        self.vy_valid2 = tu.vy_std_valid * tu.vy_std_valid
        self.r_valid2 = tu.r_std_valid * tu.r_std_valid
        self.c_valid2 = tu.c_std_valid * tu.c_std_valid
        self.n_settle0 = round(tu.settle_time / h)
        self.n_settle = 0
        self.fl_decay = math.exp(-h / tu.var_decay_time)
        self.c_step = tu.c_rate_max * h  # largest |ΔC|/C of one scalar update (E24)
        self.n_free0 = round(tu.c_rate_free / h)
        self.n_clip0 = max(1, round(tu.cd_tau / h))
        self.n_clip = 0  # steps left in which the detector is off (the trust region clipped)
        self.n_free = 0  # steps left without the trust region (after a road change)
        self.fl00 = 0.0
        self.fl11 = 0.0
        self.in_w = min(1.0, max(0.0, 0.5 - tu.input_delay / h))
        self.in_d = min(0.5, max(0.0, tu.input_delay / h))
        self.n_anneal0 = max(1, round(tu.anneal_time / h))
        self.anneal_inv = 1.0 / self.n_anneal0
        self.anneal_f0 = tu.anneal_std
        self.n_anneal = self.n_anneal0
        # α-β speed tracker gains of a 2nd-order loop: g_α = 2ζω·h, g_β = ω²·h, ζ = 1/√2 (E0)
        wv = 2.0 * math.pi * tu.vx_filter_hz
        self.vab_a = min(1.0, math.sqrt(2.0) * wv * h)
        self.vab_b = wv * wv * h
        # Output correction (E21): random-walk disturbance on the simulated [v_y, r]
        self.qe_v = tu.out_q_vy * h
        self.qe_r = tu.out_q_r * h
        self.pe_vv0 = tu.out_vy0_std * tu.out_vy0_std
        self.pe_rr0 = tu.out_r0_std * tu.out_r0_std
        self.qe_tau = h / tu.out_tau
        self.pe_max = 1.0
        self.ne_a = 1.0 - math.exp(-h / tu.out_nis_tau) if tu.out_nis_tau > 0.0 else 0.0
        self.ne_cap = 1e4  # cap of either correction variance (bounded P_e)
        # Preallocated buffers: parameters θ, their covariance (upper triangle), sensitivity W.
        self.theta = [0.0] * 4
        self.p = [0.0] * 10
        self.w = [0.0] * 4  # ∂v_y/∂C_f, ∂v_y/∂C_r [m/s per N/deg], ∂r/∂C_f, ∂r/∂C_r
        self.ran = False  # the last step ran the filter (not held)
        self.iv = 0.0  # 1/V_x of the last step
        self.changes = 0  # road changes detected since reset (diagnostic)
        self.resets = 0  # divergence resets since reset (diagnostic)
        self.nis_r = 0.0  # last yaw-rate innovation test ratio y²/S
        self.var_vy = 0.0  # (m/s)², v_y variance implied by the stiffness one, W·P_CC·Wᵀ
        self.var_r = 0.0  # (rad/s)²
        # Window re-fit (E23): ring buffers of block means of the learning samples, a job.
        m = max(1, round(tu.refit_block / h))
        hb = m * h  # s, block length (the job's step)
        n_w = round(tu.refit_window / hb) if tu.refit_window > 0.0 else 0
        self.wr_on = n_w > 0
        self.wr_m = m
        self.wr_h = hb
        self.wr_in_w = min(1.0, max(0.0, 0.5 - tu.input_delay / hb))
        self.wr_in_d = min(0.5, max(0.0, tu.input_delay / hb))
        self.wr_wt = (m + 1) / (2.0 * m)  # block mean ≈ (1 − w)·y(start) + w·y(end)
        self.wr_n = n_w + 2  # ring capacity: the window, its initial block, one slack
        self.wr_max = n_w + 1  # most blocks a window holds (its initial one included)
        zeros = array("d", [0.0]) * self.wr_n
        self.wb_d = array("d", zeros)  # rad, δ at each block's end
        self.wb_v = array("d", zeros)  # m/s, tracked V_x there
        self.wb_r = array("d", zeros)  # rad/s, block mean of the measured yaw rate
        self.wb_a = array("d", zeros)  # m/s², block mean of the measured a_y
        self.wb_xv = array("d", zeros)  # m/s, the filter's simulated v_y (a job's initial state)
        self.wb_xr = array("d", zeros)  # rad/s, its r
        self.wr_min = max(2, round(tu.refit_min / hb))
        self.wr_burn = round(tu.refit_burn / hb)
        self.wr_fast = tu.refit_rate / m  # blocks re-simulated per step while converging
        self.wr_slow = 2.0 / m  # and while consistent (2 s of window per s: it catches up)
        self.wr_fastn = round(tu.refit_fast / hb)  # blocks: a shorter window is not yet settled
        self.wr_ir = m / self.r_var_r  # 1/R of a block mean
        self.wr_ia = m / self.r_var_ay
        mx = min(tu.refit_max_step, 0.99)
        self.wr_up = mx / (1.0 + mx)  # largest Δ_C/C of a re-fit upwards: C_new ≤ (1 + m)·C
        self.wr_down = mx / (1.0 - mx)  # and downwards: C_new ≥ (1 − m)·C
        self.wr_prior = 1.0 / (tu.refit_prior_std * tu.refit_prior_std)
        self.wr_gate = tu.refit_gate
        self.jb_th = [0.0] * 4  # θ the job simulates with
        self.jb_j = [0.0] * 10  # its normal matrix Σψψᵀ/R (upper triangle, like P)
        self.jb_g = [0.0] * 4  # and gradient Σψν/R
        self.jb_p = [0.0] * 10  # the window's covariance J⁻¹
        self.jb_y = [0.0] * 6  # outputs at the previous block end: r̂, ψ_r (2), â_y, ψ_a (2)
        self.refits = 0  # window re-fits applied since reset (diagnostic)
        self.reset()

    # ----------------------------------------------------------------------------------------
    def _init_cov(self, cf: float, cr: float, var_cf: float, var_cr: float, cov_c: float) -> None:
        """P0 = blockdiag(P_CC, σ_br², σ_bay²) (E8); θ's stiffness = (cf, cr)."""
        tu = self._tu
        p = self.p
        for i in range(10):
            p[i] = 0.0
        p[0] = var_cf
        p[1] = cov_c
        p[4] = var_cr
        p[7] = tu.br0_std * tu.br0_std
        p[9] = tu.bay0_std * tu.bay0_std
        th = self.theta
        th[0] = cf
        th[1] = cr
        self.cf = cf
        self.cr = cr
        self.var_cf = var_cf
        self.var_cr = var_cr
        self.fl00 = var_cf
        self.fl11 = var_cr

    def _init_states(self) -> None:
        self.vys = 0.0  # simulated states (the parameter path's model output)
        self.rs = 0.0
        self.vy = 0.0  # outputs: simulated + correction (E21)
        self.r = 0.0
        self._init_correction()
        w = self.w
        for i in range(4):
            w[i] = 0.0
        self.have_prev = False

    def _init_correction(self) -> None:
        """Output correction e = [e_v, e_r] = 0 with its covariance P_e = P_e0 (E21)."""
        self.e_v = 0.0
        self.e_r = 0.0
        self.ne_m = 1.0
        self.pe_vv = self.pe_vv0
        self.pe_vr = 0.0
        self.pe_rr = self.pe_rr0

    def reset(self) -> None:
        """Back to the initial state: v_y = r = 0, C = c0, biases 0, P = P0."""
        tu = self._tu
        c0 = tu.c0
        vc = tu.c0_std_common * tu.c0_std_common * c0 * c0
        vd = tu.c0_std_diff * tu.c0_std_diff * c0 * c0
        th = self.theta
        th[2] = 0.0
        th[3] = 0.0
        self._init_cov(c0, c0, vc + vd, vc + vd, vc)
        self._init_states()
        self.good_cf = c0
        self.good_cr = c0
        self.good_var_cf = vc + vd
        self.good_var_cr = vc + vd
        self.delta_prev = 0.0
        self.vf = 0.0
        self.axf = 0.0
        self.excite = 0.0
        self.excited = False
        self.learned_once = False
        self.cd_z = 0.0
        self.cd_j = 0.0
        self.cd_j2 = 0.0
        self.n_rej = 0
        self.n_clamp = 0
        self.n_settle = 0
        self.n_anneal = self.n_anneal0
        self.nis_ay = 0.0
        self.nis_r = 0.0
        self.var_vy = 0.0
        self.var_r = 0.0
        self.changes = 0
        self.resets = 0
        self.status = 0
        self.learning = False  # the last step learned the stiffness
        self.n_free = 0
        self.n_clip = 0
        self.wr_head = 0  # next ring index written
        self.wr_run = 0  # consecutive learning blocks stored (≤ wr_max)
        self.ws_n = 0  # samples in the block being summed
        self.ws_r = 0.0
        self.ws_a = 0.0
        self.jb_credit = 0.0
        self.wr_seen = 0  # changes + resets when the run started (a new one ends it)
        self.jb_on = False
        self.jb_fast = True
        self.jb_i = 0
        self.jb_n = 0
        self.jb_vy = self.jb_r = 0.0
        self.jb_wvf = self.jb_wvr = self.jb_wrf = self.jb_wrr = 0.0
        self.refits = 0

    def restore(self, learned: Learned) -> None:
        """Start from persisted stiffness; ignored (kept as is) if it is not sane."""
        cf, cr, vf, vr = learned
        lo, hi = self.c_lo, self.c_hi
        if not (lo <= cf <= hi and lo <= cr <= hi and 0.0 < vf < 1e12 and 0.0 < vr < 1e12):
            return
        # The variance is floored at (0.5 %·C)² and capped at (c_std_max·C)².
        vf = min(max(vf, 2.5e-5 * cf * cf), self.c_std_max2 * cf * cf)
        vr = min(max(vr, 2.5e-5 * cr * cr), self.c_std_max2 * cr * cr)
        self._init_cov(cf, cr, vf, vr, 0.0)
        self.good_cf = cf
        self.good_cr = cr
        self.good_var_cf = vf
        self.good_var_cr = vr
        self.learned_once = True
        self.n_anneal = 0
        self.wr_run = 0
        self.jb_on = False

    def _diverged(self) -> None:
        """Back to the last good learned stiffness, biases 0, states 0 (RESET)."""
        th = self.theta
        th[2] = 0.0
        th[3] = 0.0
        self._init_cov(self.good_cf, self.good_cr, 4.0 * self.good_var_cf,
                       4.0 * self.good_var_cr, 0.0)
        self._init_states()
        self.cd_z = 0.0
        self.cd_j = 0.0
        self.cd_j2 = 0.0
        self.n_rej = 0
        self.n_clamp = 0
        self.n_anneal = self.n_anneal0
        self.resets += 1

    def _predict(self, vy: float, r: float, wvf: float, wvr: float, wrf: float, wrr: float,
                 cf: float, cr: float, dp: float, delta: float, vprev: float, vx: float,
                 h: float, in_d: float, in_w: float
                 ) -> tuple[float, float, float, float, float, float]:
        """One model step of the simulated state and its sensitivity (E2)–(E6).

        A method of its own so that its ~60 float temporaries are released (to the float
        free list) before the updates run: a step then stays within the free list and
        makes no traced allocation (docs/estimator.md, "Cost").
        """
        lf = self.lf
        lr = self.lr
        gm = self.gm
        gi = self.gi
        # ---- Prediction: the model over one step -----------------------------------
        # ẋ = A·x + B·δ, x = [v_y, r], with δ̄ and V̄ the mid-step input and speed:
        #   f = ẋ(x_k, δ̄)                                        eqs (1)–(5)
        #   A = [[−g_m(C_f+C_r)/V,  g_m(l_r C_r − l_f C_f)/V − V],
        #        [ g_i(l_r C_r − l_f C_f)/V, −g_i(l_f² C_f + l_r² C_r)/V]]   eq (6)
        # Input over the step: δ interpolated linearly between the samples and delayed by
        # τ_δ (the actuation/plant hold behind the sample), u(s) = u_a + (δ_k − δ_{k−1})·s/h
        # with u_a = δ_{k−1} − (τ_δ/h)(δ_k − δ_{k−1}) (first-order hold). V_x is slow: its
        # mean over the step, V̄ = V_{k−1} + w·(V_k − V_{k−1}), w = 1/2 − τ_δ/h.
        dsl = delta - dp
        ua = dp - in_d * dsl
        dmid = ua + 0.5 * dsl
        vm = vprev + in_w * (vx - vprev)
        ivm = 1.0 / vm
        af = ua - (vy + lf * r) * ivm
        ar = (lr * r - vy) * ivm
        fyf = cf * af
        fyr = cr * ar
        f0 = gm * (fyf + fyr) - vm * r
        f1 = gi * (lf * fyf - lr * fyr)
        mom = (lr * cr - lf * cf) * ivm
        a00 = -gm * (cf + cr) * ivm
        a01 = gm * mom - vm
        a10 = gi * mom
        a11 = -gi * (lf * lf * cf + lr * lr * cr) * ivm
        # Exact discretization (E2)–(E5). M = A·h_s (h_s = h/2^k), τ = tr M, Δ = det M.
        # Cayley–Hamilton: M² = τ·M − Δ·I, so M^n = α_n·I + β_n·M with
        #   α_{n+1} = −Δ·β_n,  β_{n+1} = α_n + τ·β_n,  (α_0, β_0) = (1, 0)        (E2)
        # φ_j(M) = Σ_{n≥0} M^n/(n+j)! in the {I, M} algebra (to n = 5):
        #   Ψ = ∫_0^h e^{A(h−s)}ds = h_s·φ1(M),  Γ = ∫_0^h e^{A(h−s)}·s ds = h_s²·φ2(M),
        #   Φ = e^M = I + M·φ1(M) = (1 − s1·Δ)·I + (s0 + s1·τ)·M                (E3)
        # and k doublings of the sub-step h_c (products in the {I, M} algebra):
        #   Γ ← (I + Φ)·Γ + h_c·Ψ,  Ψ ← (I + Φ)·Ψ,  Φ ← Φ²                         (E4)
        # Then exactly, for the first-order-hold input:
        #   x_{k+1} = x_k + Ψ·f(x_k, u_a) + Γ·B·(δ_k − δ_{k−1})/h,  B = [g_m C_f, g_i l_f C_f]
        #   Φ = I + Ψ·A                                                              (E5)
        hs = h
        tau = (a00 + a11) * hs
        dlt = (a00 * a11 - a01 * a10) * hs * hs
        k = 0
        while (tau > _TR_MAX or tau < -_TR_MAX or dlt > _DET_MAX or dlt < -_DET_MAX) \
                and k < _MAX_HALVINGS:
            hs *= 0.5
            tau *= 0.5
            dlt *= 0.25
            k += 1
        s0, s1, t0, t1, e0, e1 = _phi_series(tau, dlt, hs, k)
        # Ψ = s0·I + ψ1·A, Γ = t0·I + γ1·A, Φ = e0·I + φ1·A  (M = A·h_s)
        psi1 = hs * s1
        gam1 = hs * t1
        phi1 = hs * e1
        q00 = s0 + psi1 * a00
        q01 = psi1 * a01
        q10 = psi1 * a10
        q11 = s0 + psi1 * a11
        f00 = e0 + phi1 * a00
        f01 = phi1 * a01
        f10 = phi1 * a10
        f11 = e0 + phi1 * a11
        bs = cf * dsl / h
        bs0 = gm * bs
        bs1 = gi * lf * bs
        dvy = q00 * f0 + q01 * f1 + t0 * bs0 + gam1 * (a00 * bs0 + a01 * bs1)
        dr = q10 * f0 + q11 * f1 + t0 * bs1 + gam1 * (a10 * bs0 + a11 * bs1)
        # Sensitivity of the step to C, G = ∂x_{k+1}/∂C = Ψ·∂f/∂C at the mid-step slips
        # (second order in h):  ∂f/∂C_f = α_f·[g_m, g_i·l_f],  ∂f/∂C_r = α_r·[g_m, −g_i·l_r]
        # and of the simulated state:  W_{k+1} = Φ·W_k + G                          (E6)
        vym = vy + 0.5 * dvy
        rmd = r + 0.5 * dr
        afm = dmid - (vym + lf * rmd) * ivm
        arm = (lr * rmd - vym) * ivm
        gil = gi * lf
        gir = gi * lr
        nwvf = f00 * wvf + f01 * wrf + afm * (q00 * gm + q01 * gil)
        nwrf = f10 * wvf + f11 * wrf + afm * (q10 * gm + q11 * gil)
        nwvr = f00 * wvr + f01 * wrr + arm * (q00 * gm - q01 * gir)
        nwrr = f10 * wvr + f11 * wrr + arm * (q10 * gm - q11 * gir)
        wvf = nwvf
        wrf = nwrf
        wvr = nwvr
        wrr = nwrr
        vy += dvy
        r += dr
        return vy, r, wvf, wvr, wrf, wrr

    def _trust(self, dcf: float, dcr: float, cf: float, cr: float) -> float:
        """Trust region (E24): the factor κ ≤ 1 that keeps |ΔC|/C ≤ c_step on both axles."""
        if self.n_free > 0:
            return 1.0
        lim = self.c_step
        af = dcf if dcf >= 0.0 else -dcf
        ar = dcr if dcr >= 0.0 else -dcr
        k = 1.0
        if af > lim * cf:
            k = lim * cf / af
        if ar > lim * cr:
            kr = lim * cr / ar
            if kr < k:
                k = kr
        return k

    # ---- Window re-fit (E23) ------------------------------------------------------------
    # The recursive filter linearizes each sample once, at the estimate of its time: far from
    # the truth (a start, a road change) that information is taken at the wrong point, and the
    # filter then creeps towards the truth at the pace of its random walk (Test#2, noise-free:
    # still −5 % after 15 s; docs/estimator.md). So the learning samples of the last
    # refit_window seconds are kept, and a job re-simulates them at the current estimate θ_j,
    # refit_rate samples per step, from the filter's state at the window start (its first
    # refit_burn s only simulated, while that state's error decays), accumulating the normal
    # equations of the output-error criterion over both measurements:
    #   J = Σ ψψᵀ/R + Λ,  g = Σ ψ·ν/R    (ψ_r = [W_rf, W_rr, 1, 0], ψ_a = [c0, c1, 0, 1]:
    #   the filter's regressors (E10), on the re-simulated trajectory and sensitivities)
    # with a weak prior Λ around θ_j (relative std refit_prior_std; the bias priors of P0).
    # When the job has caught up with the newest sample, one Gauss–Newton step
    #   Δ = J⁻¹·g  (its stiffness part bounded to refit_max_step),  θ ← θ_j + Δ,
    #   x̂ ← x_j + W_j·Δ_C,  W ← W_j,  P ← J⁻¹
    # replaces the recursive estimate: the window's maximum-likelihood estimate after a few
    # jobs (each starts at the last result), with the window's information as covariance.
    # A window is a run of learning steps: no excitation, a hold, a reset or a detected road
    # change ends it (and the job), so a straight never re-fits and a window never spans two
    # roads.
    def _window(self, r_m: float, a_m: float, delta: float) -> None:
        seen = self.changes + self.resets
        if not self.learning or seen != self.wr_seen:
            self.wr_seen = seen
            self.wr_run = 0
            self.ws_n = 0
            self.ws_r = self.ws_a = 0.0
            self.jb_on = False
            self.jb_fast = True
            return
        # Block means of the measurements (the noise averages; the job steps block to block)
        self.ws_r += r_m
        self.ws_a += a_m
        self.ws_n += 1
        stored = self.ws_n == self.wr_m
        if stored:
            m = self.wr_m
            i = self.wr_head
            self.wb_d[i] = delta
            self.wb_v[i] = self.vf
            self.wb_r[i] = self.ws_r / m
            self.wb_a[i] = self.ws_a / m
            self.wb_xv[i] = self.vys
            self.wb_xr[i] = self.rs
            self.ws_n = 0
            self.ws_r = self.ws_a = 0.0
            i += 1
            if i == self.wr_n:
                i = 0
            self.wr_head = i
            if self.wr_run < self.wr_max:
                self.wr_run += 1
        if not self.jb_on:
            if not stored or self.wr_run < self.wr_min:
                return
            self._job_start()
        rate = self.wr_fast if self.jb_fast else self.wr_slow
        credit = self.jb_credit + rate
        nblk = int(credit)
        if nblk > 0 and self.jb_i != self.wr_head:
            before = self.jb_n
            self._job_run(nblk)
            credit -= self.jb_n - before
        self.jb_credit = credit if credit < 1.0 + rate else 1.0 + rate
        if stored and self.jb_i == self.wr_head:
            # caught up with the block that ends now: the job's state is at this step
            self._job_finish()

    def _job_start(self) -> None:
        n = self.wr_n
        i0 = self.wr_head - self.wr_run
        if i0 < 0:
            i0 += n
        vy = self.wb_xv[i0]
        r = self.wb_xr[i0]
        self.jb_vy = vy
        self.jb_r = r
        self.jb_wvf = self.jb_wvr = self.jb_wrf = self.jb_wrr = 0.0
        self.jb_i = i0 + 1 if i0 + 1 < n else 0
        self.jb_n = 0
        self.jb_credit = 0.0
        th = self.theta
        jt = self.jb_th
        for k in range(4):
            jt[k] = th[k]
            self.jb_g[k] = 0.0
        jj = self.jb_j
        for k in range(10):
            jj[k] = 0.0
        # outputs at the initial block's end (W = 0 there)
        cf = jt[0]
        cr = jt[1]
        iv = 1.0 / self.wb_v[i0]
        gm = self.gm
        y = self.jb_y
        y[0] = r
        y[1] = y[2] = y[4] = y[5] = 0.0
        y[3] = gm * (cf * (self.wb_d[i0] - (vy + self.lf * r) * iv)
                     + cr * (self.lr * r - vy) * iv)
        self.jb_on = True

    def _job_run(self, n: int) -> None:
        """Re-simulate up to n window blocks at θ_j (not past the newest) and add them to the
        normal equations. The job's state and sums stay in locals over the blocks."""
        head = self.wr_head
        j = self.jb_i
        if n <= 0 or j == head:
            return
        size = self.wr_n
        wb_d = self.wb_d
        wb_v = self.wb_v
        wb_r = self.wb_r
        wb_a = self.wb_a
        predict = self._predict
        jt = self.jb_th
        cf = jt[0]
        cr = jt[1]
        br = jt[2]
        ba = jt[3]
        hb = self.wr_h
        in_d = self.wr_in_d
        in_w = self.wr_in_w
        gm = self.gm
        lf = self.lf
        lr = self.lr
        w = self.wr_wt
        u = 1.0 - w
        ir = self.wr_ir
        ia = self.wr_ia
        gate2 = self.gate2
        burn = self.wr_burn
        nb = self.jb_n
        vy = self.jb_vy
        r = self.jb_r
        wvf = self.jb_wvf
        wvr = self.jb_wvr
        wrf = self.jb_wrf
        wrr = self.jb_wrr
        y = self.jb_y
        y0, y1, y2, y3, y4, y5 = y
        jj = self.jb_j
        j00, j01, j02, j03, j11, j12, j13, j22, j23, j33 = jj
        g = self.jb_g
        g0, g1, g2, g3 = g
        while n > 0 and j != head:
            n -= 1
            jp = j - 1 if j > 0 else size - 1
            dj = wb_d[j]
            vj = wb_v[j]
            vy, r, wvf, wvr, wrf, wrr = predict(vy, r, wvf, wvr, wrf, wrr, cf, cr, wb_d[jp],
                                                dj, wb_v[jp], vj, hb, in_d, in_w)
            nb += 1
            # outputs and regressors at this block's end (as the filter's (E10))
            iv = 1.0 / vj
            af = dj - (vy + lf * r) * iv
            ar = (lr * r - vy) * iv
            ya = gm * (cf * af + cr * ar)
            hv = -gm * (cf + cr) * iv
            hr = gm * (lr * cr - lf * cf) * iv
            c0 = hv * wvf + hr * wrf + gm * af
            c1 = hv * wvr + hr * wrr + gm * ar
            # the block mean of an output ≈ (1 − w)·(previous end) + w·(this end)
            mr = u * y0 + w * r
            mr0 = u * y1 + w * wrf
            mr1 = u * y2 + w * wrr
            ma = u * y3 + w * ya
            ma0 = u * y4 + w * c0
            ma1 = u * y5 + w * c1
            y0 = r
            y1 = wrf
            y2 = wrr
            y3 = ya
            y4 = c0
            y5 = c1
            if nb > burn:
                nu = wb_r[j] - mr - br
                if nu * nu * ir <= gate2:
                    a0 = mr0 * ir
                    a1 = mr1 * ir
                    j00 += mr0 * a0
                    j01 += mr1 * a0
                    j02 += a0
                    j11 += mr1 * a1
                    j12 += a1
                    j22 += ir
                    g0 += a0 * nu
                    g1 += a1 * nu
                    g2 += ir * nu
                nu = wb_a[j] - ma - ba
                if nu * nu * ia <= gate2:
                    a0 = ma0 * ia
                    a1 = ma1 * ia
                    j00 += ma0 * a0
                    j01 += ma1 * a0
                    j03 += a0
                    j11 += ma1 * a1
                    j13 += a1
                    j33 += ia
                    g0 += a0 * nu
                    g1 += a1 * nu
                    g3 += ia * nu
            j = j + 1 if j + 1 < size else 0
        self.jb_i = j
        self.jb_n = nb
        self.jb_vy = vy
        self.jb_r = r
        self.jb_wvf = wvf
        self.jb_wvr = wvr
        self.jb_wrf = wrf
        self.jb_wrr = wrr
        y[0] = y0
        y[1] = y1
        y[2] = y2
        y[3] = y3
        y[4] = y4
        y[5] = y5
        jj[0] = j00
        jj[1] = j01
        jj[2] = j02
        jj[3] = j03
        jj[4] = j11
        jj[5] = j12
        jj[6] = j13
        jj[7] = j22
        jj[8] = j23
        jj[9] = j33
        g[0] = g0
        g[1] = g1
        g[2] = g2
        g[3] = g3

    def _job_solve(self) -> bool:
        """J⁻¹ of the job into jb_p (Cholesky J = UᵀU, J⁻¹ = U⁻¹U⁻ᵀ); False if J is not
        positive definite. (A function of its own: its floats are released before the step
        is applied, "Cost".)"""
        jt = self.jb_th
        jj = self.jb_j
        tu = self._tu
        cf = jt[0]
        cr = jt[1]
        a00 = jj[0] + self.wr_prior / (cf * cf)
        a11 = jj[4] + self.wr_prior / (cr * cr)
        a22 = jj[7] + 1.0 / (tu.br0_std * tu.br0_std)
        a33 = jj[9] + 1.0 / (tu.bay0_std * tu.bay0_std)
        if not a00 > 0.0:
            return False
        u00 = math.sqrt(a00)
        u01 = jj[1] / u00
        u02 = jj[2] / u00
        u03 = jj[3] / u00
        d = a11 - u01 * u01
        if not d > 0.0:
            return False
        u11 = math.sqrt(d)
        u12 = (jj[5] - u01 * u02) / u11
        u13 = (jj[6] - u01 * u03) / u11
        d = a22 - u02 * u02 - u12 * u12
        if not d > 0.0:
            return False
        u22 = math.sqrt(d)
        u23 = (jj[8] - u02 * u03 - u12 * u13) / u22
        d = a33 - u03 * u03 - u13 * u13 - u23 * u23
        if not d > 0.0:
            return False
        u33 = math.sqrt(d)
        v00 = 1.0 / u00
        v11 = 1.0 / u11
        v22 = 1.0 / u22
        v33 = 1.0 / u33
        v01 = -u01 * v11 * v00
        v12 = -u12 * v22 * v11
        v02 = -(u01 * v12 + u02 * v22) * v00
        v23 = -u23 * v33 * v22
        v13 = -(u12 * v23 + u13 * v33) * v11
        v03 = -(u01 * v13 + u02 * v23 + u03 * v33) * v00
        p = self.jb_p
        p[0] = v00 * v00 + v01 * v01 + v02 * v02 + v03 * v03
        p[1] = v01 * v11 + v02 * v12 + v03 * v13
        p[2] = v02 * v22 + v03 * v23
        p[3] = v03 * v33
        p[4] = v11 * v11 + v12 * v12 + v13 * v13
        p[5] = v12 * v22 + v13 * v23
        p[6] = v13 * v33
        p[7] = v22 * v22 + v23 * v23
        p[8] = v23 * v33
        p[9] = v33 * v33
        return True

    def _job_finish(self) -> None:
        """The Gauss–Newton step of the window, applied (or not: the gate)."""
        self.jb_on = False
        if not self._job_solve():
            return
        jt = self.jb_th
        g = self.jb_g
        cf = jt[0]
        cr = jt[1]
        p = self.jb_p
        g0, g1, g2, g3 = g
        dcf = p[0] * g0 + p[1] * g1 + p[2] * g2 + p[3] * g3
        dcr = p[1] * g0 + p[4] * g1 + p[5] * g2 + p[6] * g3
        dbr = p[2] * g0 + p[5] * g1 + p[7] * g2 + p[8] * g3
        dba = p[3] * g0 + p[6] * g1 + p[8] * g2 + p[9] * g3
        # Bound the stiffness step (from a far-off start the quadratic model is local): the
        # change it makes, C_new/C = 1/(1 − x) with x = Δ_C/C (the compliance step below),
        # stays within [1 − m, 1 + m], m = refit_max_step, i.e. x ≤ m/(1 + m) upwards and
        # −x ≤ m/(1 − m) downwards; one factor for both axles keeps the step's direction.
        sc = 1.0
        x = dcf / cf
        b = self.wr_up if x > 0.0 else self.wr_down
        if (x if x >= 0.0 else -x) > b:
            sc = b / (x if x >= 0.0 else -x)
        x = dcr / cr
        b = self.wr_up if x > 0.0 else self.wr_down
        if (x if x >= 0.0 else -x) * sc > b:
            sc = b / (x if x >= 0.0 else -x)
        dcf *= sc
        dcr *= sc
        # The step is taken in the compliance κ = 1/C, in which the steady-state response is
        # linear (understeer ∝ l_r/C_f − l_f/C_r): κ ← κ + Δκ, Δκ = −Δ_C/C² (the same
        # linearization), i.e. C ← C²/(C − Δ_C), exact in one step for a 1/C response, where
        # the step in C falls short from below (C_{n+1} = C_n·(2 − C_n/C)). Its covariance
        # moves with it: P_C = C⁴·P_κ, so the rows of C_f, C_r scale by (C_new/C_old)².
        ncf = cf * cf / (cf - dcf)
        ncr = cr * cr / (cr - dcr)
        if not (self.c_lo <= ncf <= self.c_hi and self.c_lo <= ncr <= self.c_hi):
            return
        sf = ncf / cf
        sf *= sf
        sr = ncr / cr
        sr *= sr
        p[0] *= sf * sf
        p[1] *= sf * sr
        p[2] *= sf
        p[3] *= sf
        p[4] *= sr * sr
        p[5] *= sr
        p[6] *= sr
        dcf = ncf - cf
        dcr = ncr - cr
        # Gate: the recursive estimate stays unless it lies outside the window's confidence
        # region, (θ_f − θ_w)ᵀ·P_w⁻¹·(θ_f − θ_w) > refit_gate (a short window after a change
        # carries less information than the filter already has).
        th = self.theta
        ef = th[0] - ncf
        er = th[1] - ncr
        det = p[0] * p[4] - p[1] * p[1]
        if not det > 0.0 or (ef * ef * p[4] - 2.0 * ef * er * p[1] + er * er * p[0]) \
                <= self.wr_gate * det:
            # consistent: half rate from now, unless the window is still short
            self.jb_fast = self.wr_run < self.wr_fastn
            return
        self.jb_fast = True
        pp = self.p
        for k in range(10):
            pp[k] = p[k]
        th[0] = ncf
        th[1] = ncr
        th[2] = jt[2] + dbr * sc
        th[3] = jt[3] + dba * sc
        self.vys = self.jb_vy + self.jb_wvf * dcf + self.jb_wvr * dcr
        self.rs = self.jb_r + self.jb_wrf * dcf + self.jb_wrr * dcr
        w = self.w
        w[0] = self.jb_wvf
        w[1] = self.jb_wvr
        w[2] = self.jb_wrf
        w[3] = self.jb_wrr
        self.cf = ncf
        self.cr = ncr
        self.var_cf = p[0]
        self.var_cr = p[4]
        self.fl00 = p[0]
        self.fl11 = p[4]
        self.cd_z = self.cd_j = self.cd_j2 = 0.0
        self.refits += 1

    # ----------------------------------------------------------------------------------------
    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        # The parameter path, then the output correction (E21), each in a method of its own so
        # that the float temporaries of one are released before the other runs ("Cost").
        word = self._step(t, yaw_rate, ay, vx, delta)
        if self.wr_on:
            self._window(yaw_rate, ay, delta)
        if self.ran:
            th = self.theta
            self._correct(yaw_rate - th[2], ay - th[3], self.vys, self.rs, self.cf, self.cr,
                          delta, self.iv)
        return word

    def _step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        self.t = t
        hold = self.guard(yaw_rate, ay, vx, delta)
        frozen = self.frozen
        p = self.p
        if hold:
            # Hold every estimate; a stale v_y, r is not valid. Resume from a fresh simulation.
            self.have_prev = False
            self.ran = False
            self.learning = False
            self.nis_ay = 0.0
            self.nis_r = 0.0
            word = hold
            if self.learned_once:
                if p[0] < self.c_valid2 * self.cf * self.cf:
                    word |= st.CF_VALID
                if p[4] < self.c_valid2 * self.cr * self.cr:
                    word |= st.CR_VALID
            if frozen:
                word |= st.FROZEN
            self.status = word
            return word

        word = 0
        h = self.dt
        lf = self.lf
        lr = self.lr
        gm = self.gm
        th = self.theta
        w = self.w
        cf = th[0]
        cr = th[1]
        wvf, wvr, wrf, wrr = w
        vy = self.vys
        r = self.rs
        if not self.have_prev:
            self.n_settle = self.n_settle0
        settling = self.n_settle > 0
        if settling:
            self.n_settle -= 1
        learn = self.excited and not frozen and not settling
        self.learning = learn
        if learn and self.n_free > 0:
            self.n_free -= 1
        # The biases also learn without excitation (a straight shows them best) (E10).
        learn_b = not frozen and not settling

        # ---- Speed: α-β tracker on the measured V_x, lag-free on a ramp (E0) -------------
        #   V⁻ = V + h·a,  e = V_m − V⁻,  V = V⁻ + g_α·e,  a ← a + g_β·e
        # (the per-sample speed noise otherwise biases the stiffness: the kinematic coupling
        # a_y = v̇_y + V_x·r turns it into a bias proportional to its variance)
        if self.have_prev:
            vprev = self.vf
            vpred = vprev + h * self.axf
            ev = vx - vpred
            vx = vpred + self.vab_a * ev
            self.axf += self.vab_b * ev
        else:
            vprev = vx
            self.axf = 0.0
        self.vf = vx
        iv = 1.0 / vx

        if not self.have_prev:
            # First sample (or the first after a hold): start the simulation at rest; nothing
            # learns for `settle_time`, while the start-up transient of the simulation decays.
            r = 0.0
            vy = 0.0
            wvf = wvr = wrf = wrr = 0.0
            self._init_correction()
            self.delta_prev = delta
            self.have_prev = True
            predicted = False
        else:
            predicted = True
            vy, r, wvf, wvr, wrf, wrr = self._predict(vy, r, wvf, wvr, wrf, wrr, cf, cr,
                                                      self.delta_prev, delta, vprev, vx, h,
                                                      self.in_d, self.in_w)
            self.delta_prev = delta
        # (P and the biases are read only now: fewer live floats while predicting, "Cost")
        br = th[2]
        ba = th[3]
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
        if predicted:
            # Parameter random walk (E9): biases always; the stiffness only while learning,
            #   Q_C = q_cc·[[C_f², C_f C_r], [C_f C_r, C_r²]] + q_cd·diag(C_f², C_r²)
            p22 += self.q_br
            p33 += self.q_bay
            if learn:
                qcc = self.q_cc
                qcd = self.q_cd
                p00 += (qcc + qcd) * cf * cf
                p01 += qcc * cf * cr
                p11 += (qcc + qcd) * cr * cr

        # ---- Update 1: yaw rate (E7), (E10) ---------------------------------------------
        #   ŷ = r̂ + b_r,  ψ = dŷ/dθ = [W_rf, W_rr, 1, 0]  (total derivative, through W)
        #   u = P·ψ, S = ψᵀu + R, K = u/S, θ ← θ + K·ν, P ← P − u·uᵀ/S
        # Without learning the stiffness is a Schmidt parameter: K_C = 0 and P_CC stays, every
        # other entry takes the optimal update (written so that k0 = k1 = 0 is exactly the
        # Schmidt–Kalman update). A stiffness step Δθ_C moves the simulated state along its
        # sensitivity:  x̂ ← x̂ + W·Δθ_C                                                (E11)
        u0 = p00 * wrf + p01 * wrr + p02
        u1 = p01 * wrf + p11 * wrr + p12
        u2 = p02 * wrf + p12 * wrr + p22
        u3 = p03 * wrf + p13 * wrr + p23
        s = wrf * u0 + wrr * u1 + u2 + self.r_var_r
        nu_r = yaw_rate - r - br
        inv_s = 1.0 / s
        nis = nu_r * nu_r * inv_s
        self.nis_r = nis
        # GLR direction of a common-mode jump C → (1+ε)·C in this innovation (E12)
        g_r = wrf * cf + wrr * cr
        gs_r = inv_s
        nuc_r = nu_r if nis <= self.cd_clip2 else nu_r * math.sqrt(self.cd_clip2 / nis)
        if nis <= self.gate2:
            if learn:
                k0 = u0 * inv_s
                k1 = u1 * inv_s
                dcf = k0 * nu_r
                dcr = k1 * nu_r
                kap = self._trust(dcf, dcr, cf, cr)
                if kap < 1.0:
                    self.n_clip = self.n_clip0
                    dcf *= kap
                    dcr *= kap
                    kap *= 2.0 - kap
                    k0 *= kap
                    k1 *= kap
                cf += dcf
                cr += dcr
                vy += wvf * dcf + wvr * dcr
                r += wrf * dcf + wrr * dcr
                p00 -= k0 * u0
                p01 -= k0 * u1
                p11 -= k1 * u1
            if learn_b:
                k2 = u2 * inv_s
                k3 = u3 * inv_s
                br += k2 * nu_r
                ba += k3 * nu_r
                p22 -= k2 * u2
                p23 -= k2 * u3
                p33 -= k3 * u3
            if learn or learn_b:
                p02 -= u0 * u2 * inv_s
                p03 -= u0 * u3 * inv_s
                p12 -= u1 * u2 * inv_s
                p13 -= u1 * u3 * inv_s
        else:
            word |= st.INNOVATION_HIGH

        # ---- Update 2: lateral acceleration (E7), (E10) ---------------------------------
        #   â_y = g_m·(C_f α_f + C_r α_r) (no bias), ŷ = â_y + b_ay
        #   ∂ŷ/∂x = [−g_m(C_f+C_r)/V, g_m(l_r C_r − l_f C_f)/V],  ∂ŷ/∂C = g_m·[α_f, α_r]
        #   ψ = [∂ŷ/∂x·W_·f + g_m α_f, ∂ŷ/∂x·W_·r + g_m α_r, 0, 1]
        af = delta - (vy + lf * r) * iv
        ar = (lr * r - vy) * iv
        ahat = gm * (cf * af + cr * ar)
        hv = -gm * (cf + cr) * iv
        hr = gm * (lr * cr - lf * cf) * iv
        c0 = hv * wvf + hr * wrf + gm * af
        c1 = hv * wvr + hr * wrr + gm * ar
        u0 = p00 * c0 + p01 * c1 + p03
        u1 = p01 * c0 + p11 * c1 + p13
        u2 = p02 * c0 + p12 * c1 + p23
        u3 = p03 * c0 + p13 * c1 + p33
        s = c0 * u0 + c1 * u1 + u3 + self.r_var_ay
        nu = ay - ahat - ba
        inv_s = 1.0 / s
        nis = nu * nu * inv_s

        # Excitation (E13): e ← e + a·(|â_y| − e); EXCITED with hysteresis on/off
        ex = self.excite
        ex += self.ex_a * ((ahat if ahat >= 0.0 else -ahat) - ex)
        self.excite = ex
        if self.excited:
            if ex < self.ex_off:
                self.excited = False
        elif ex > self.ex_on:
            self.excited = True
            self.learned_once = True

        if learn:
            # Road-change detector (E12): a common-mode jump C → (1+ε)·C changes the outputs
            # by ε·g with g = C_f·ψ_f + C_r·ψ_r (for both r and a_y). With the innovations
            # clipped to ±c·√S (spikes) and λ = e^{−h/τ_cd}, summed over both measurements:
            #   Z ← λZ + Σ g·ν/S,  J ← λJ + Σ g²/S,  J2 ← λ²·J2 + Σ g²/S
            #   ε̂ = Z/J;  GLR statistic Z²/J2 ~ χ²(1) with no change.
            # A change (Z² > thr·J2 and |ε̂| > ε_min) inflates the stiffness covariance, at
            # least by σ_min² (ε̂ is an underestimate while the parameters follow):
            #   σ² = max(κ·ε̂², σ_min²),
            #   P_CC += σ²·[[C_f², C_f C_r], [C_f C_r, C_r²]] + κ_d·σ²·diag(C_f², C_r²)
            g_a = c0 * cf + c1 * cr
            nuc = nu if nis <= self.cd_clip2 else nu * math.sqrt(self.cd_clip2 / nis)
            lam = self.cd_lam
            wr_ = g_r * gs_r
            wa_ = g_a * inv_s
            cz = lam * self.cd_z + wr_ * nuc_r + wa_ * nuc
            inc = wr_ * g_r + wa_ * g_a
            cj = lam * self.cd_j + inc
            cj2 = self.cd_lam2 * self.cd_j2 + inc
            if self.n_clip > 0:
                # The trust region (E24) held the stiffness back within the last τ_cd: the
                # innovations show that lag, not a change of road. Start the test afresh.
                self.n_clip -= 1
                cz = cj = cj2 = 0.0
            elif cz * cz > self.cd_thr * cj2 and (cz if cz >= 0.0 else -cz) > self.cd_min * cj:
                eps = cz / cj
                ic = self.cd_inf * eps * eps
                if ic < self.cd_inf_min:
                    ic = self.cd_inf_min
                idd = self.cd_inf_d * ic
                p00 += (ic + idd) * cf * cf
                p01 += ic * cf * cr
                p11 += (ic + idd) * cr * cr
                cz = cj = cj2 = 0.0
                self.changes += 1
                self.n_free = self.n_free0
                # P changed: recompute u = P·ψ and S.
                u0 = p00 * c0 + p01 * c1 + p03
                u1 = p01 * c0 + p11 * c1 + p13
                s = c0 * u0 + c1 * u1 + u3 + self.r_var_ay
                inv_s = 1.0 / s
                nis = nu * nu * inv_s
            self.cd_z = cz
            self.cd_j = cj
            self.cd_j2 = cj2

        self.nis_ay = nis
        if nis <= self.gate2:
            self.n_rej = 0
            if learn:
                k0 = u0 * inv_s
                k1 = u1 * inv_s
                dcf = k0 * nu
                dcr = k1 * nu
                kap = self._trust(dcf, dcr, cf, cr)
                if kap < 1.0:
                    self.n_clip = self.n_clip0
                    dcf *= kap
                    dcr *= kap
                    kap *= 2.0 - kap
                    k0 *= kap
                    k1 *= kap
                cf += dcf
                cr += dcr
                vy += wvf * dcf + wvr * dcr
                r += wrf * dcf + wrr * dcr
                p00 -= k0 * u0
                p01 -= k0 * u1
                p11 -= k1 * u1
                word |= st.LEARNING
            if learn_b:
                k2 = u2 * inv_s
                k3 = u3 * inv_s
                br += k2 * nu
                ba += k3 * nu
                p22 -= k2 * u2
                p23 -= k2 * u3
                p33 -= k3 * u3
            if learn or learn_b:
                p02 -= u0 * u2 * inv_s
                p03 -= u0 * u3 * inv_s
                p12 -= u1 * u2 * inv_s
                p13 -= u1 * u3 * inv_s
        else:
            word |= st.INNOVATION_HIGH
            self.n_rej += 1
            if self.n_rej >= self.n_reject:
                # Re-acquire (E14): a long run of rejected a_y means the simulation has left
                # the data: restart it (and let it settle), widen the stiffness.
                r = 0.0
                vy = 0.0
                self.n_settle = self.n_settle0
                wvf = wvr = wrf = wrr = 0.0
                self._init_correction()
                if not frozen:
                    p00 += 0.04 * cf * cf
                    p11 += 0.04 * cr * cr
                self.n_rej = 0

        self.iv = iv
        return self._finish(word, learn, frozen, vy, r, cf, cr, br, ba, wvf, wvr, wrf, wrr,
                            p00, p01, p02, p03, p11, p12, p13, p22, p23, p33)

    def _finish(self, word: int, learn: bool, frozen: bool, vy: float, r: float, cf: float,
                cr: float, br: float, ba: float, wvf: float, wvr: float, wrf: float,
                wrr: float, p00: float, p01: float, p02: float, p03: float, p11: float,
                p12: float, p13: float, p22: float, p23: float, p33: float) -> int:
        """Bounds, health, store and status word of a step (E15)–(E20).

        Split from `_step` to keep each function short: under tracemalloc every float made
        costs a line-number lookup that grows with its offset in the function ("Cost").
        """
        th = self.theta
        w = self.w
        p = self.p
        # ---- Bounds (E15): clamp states and parameters, cap the stiffness variance ------
        if not (-self.vy_max <= vy <= self.vy_max):
            word |= st.CLAMPED
            vy = self.vy_max if vy > 0.0 else -self.vy_max
        if not (-self.r_max <= r <= self.r_max):
            word |= st.CLAMPED
            r = self.r_max if r > 0.0 else -self.r_max
        if not (self.c_lo <= cf <= self.c_hi):
            word |= st.CLAMPED
            cf = self.c_hi if cf > self.c_hi else self.c_lo
        if not (self.c_lo <= cr <= self.c_hi):
            word |= st.CLAMPED
            cr = self.c_hi if cr > self.c_hi else self.c_lo
        if not (-self.br_max <= br <= self.br_max):
            word |= st.CLAMPED
            br = self.br_max if br > 0.0 else -self.br_max
        if not (-self.bay_max <= ba <= self.bay_max):
            word |= st.CLAMPED
            ba = self.bay_max if ba > 0.0 else -self.bay_max
        if learn:
            # Variance decay limit (E19): the stiffness variance may fall by at most e^{−h/T}
            # per step (floor f ← f·e^{−h/T}, raised with P), so that a far-off start is not
            # settled by a few samples at the first linearization points, at any dt.
            fd = self.fl_decay
            f0_ = self.fl00 * fd
            f1_ = self.fl11 * fd
            if p00 < f0_:
                p00 = f0_
            if p11 < f1_:
                p11 = f1_
            self.fl00 = p00
            self.fl11 = p11
        if learn and self.n_anneal > 0:
            # Annealing (E18): after a reset (not after a road change: a false detection on a
            # steady manoeuvre re-armed it and, at 1 ms, ran `step-steer` into a wrong
            # solution, docs/estimator.md), and while it lasts, the stiffness
            # std is held up to a floor that decays to zero, so that the information taken at
            # the first, far-off linearization points is forgotten:
            #   σ_floor = f0·(n/N)  (n: learning steps left of N)
            fl = self.anneal_f0 * self.n_anneal * self.anneal_inv
            fl2 = fl * fl
            if p00 < fl2 * cf * cf:
                p00 = fl2 * cf * cf
            if p11 < fl2 * cr * cr:
                p11 = fl2 * cr * cr
            self.n_anneal -= 1
        cap = self.c_std_max2 * cf * cf
        if p00 > cap:
            # D·P·D with D = diag(√(cap/P00), 1, 1, 1) keeps P positive semi-definite.
            sc = math.sqrt(cap / p00)
            p01 *= sc
            p02 *= sc
            p03 *= sc
            p00 = cap
        cap = self.c_std_max2 * cr * cr
        if p11 > cap:
            sc = math.sqrt(cap / p11)
            p01 *= sc
            p12 *= sc
            p13 *= sc
            p11 = cap
        if p22 < _VAR_FLOOR:
            p22 = _VAR_FLOOR
        if p33 < _VAR_FLOOR:
            p33 = _VAR_FLOOR

        # ---- Health: a non-finite value, a non-positive variance or a bound held for
        # reject_time (a simulation that ran away) is divergence (E20) -------------------
        if word & st.CLAMPED:
            self.n_clamp += 1
        else:
            self.n_clamp = 0
        if self.n_clamp >= self.n_reject or not (
                p00 > 0.0 and p11 > 0.0 and p00 * p11 >= p01 * p01 and p22 < 1e6
                and p33 < 1e6 and vy - vy == 0.0 and r - r == 0.0 and cf - cf == 0.0
                and cr - cr == 0.0 and br - br == 0.0 and ba - ba == 0.0
                and wvf - wvf == 0.0 and wvr - wvr == 0.0 and wrf - wrf == 0.0
                and wrr - wrr == 0.0):
            self._diverged()
            word |= st.RESET
            self.nis_ay = 0.0
            self.nis_r = 0.0
            cf, cr, br, ba = th
            p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
            vy = self.vys
            r = self.rs
            wvf = wvr = wrf = wrr = 0.0

        # ---- Store ---------------------------------------------------------------------
        th[0] = cf
        th[1] = cr
        th[2] = br
        th[3] = ba
        w[0] = wvf
        w[1] = wvr
        w[2] = wrf
        w[3] = wrr
        p[0] = p00
        p[1] = p01
        p[2] = p02
        p[3] = p03
        p[4] = p11
        p[5] = p12
        p[6] = p13
        p[7] = p22
        p[8] = p23
        p[9] = p33
        self.vys = vy
        self.rs = r
        self.cf = cf
        self.cr = cr
        self.var_cf = p00
        self.var_cr = p11
        # State variances implied by the stiffness uncertainty (E16): W·P_CC·Wᵀ
        var_vy = wvf * wvf * p00 + 2.0 * wvf * wvr * p01 + wvr * wvr * p11
        var_r = wrf * wrf * p00 + 2.0 * wrf * wrr * p01 + wrr * wrr * p11
        self.var_vy = var_vy
        self.var_r = var_r
        self.ran = True

        # ---- Status word (E17) ----------------------------------------------------------
        if self.learned_once and var_vy < self.vy_valid2:
            word |= st.VY_VALID
        if self.learned_once and var_r < self.r_valid2:
            word |= st.R_VALID
        cf_ok = self.learned_once and p00 < self.c_valid2 * cf * cf
        cr_ok = self.learned_once and p11 < self.c_valid2 * cr * cr
        if cf_ok:
            word |= st.CF_VALID
        if cr_ok:
            word |= st.CR_VALID
        if self.excited:
            word |= st.EXCITED
        if frozen:
            word |= st.FROZEN
        if cf_ok and cr_ok and not word & (st.CLAMPED | st.INNOVATION_HIGH | st.RESET):
            self.good_cf = cf
            self.good_cr = cr
            self.good_var_cf = p00
            self.good_var_cr = p11
        self.status = word
        return word

    def _correct(self, r_m: float, ay_m: float, vy: float, r: float, cf: float, cr: float,
                 delta: float, iv: float) -> None:
        """Output correction (E21): outputs = simulated states + e, e a random walk.

        The parameter path above simulates [v_y, r] with θ̂ (output error: its stiffness is
        unbiased), so with a wrong stiffness its states leave the car. The outputs add a
        correction e = [e_v, e_r], a random-walk disturbance (offset-free under a persistent
        model error) estimated by a 2-state linear Kalman filter from the bias-corrected
        measurements; the model is linear in x, so with x = x_s + e:
          predict:  e ← e,  P_e ← P_e + m̄·(diag(q_v, q_r) + diag(P_vy, P_r)/τ_e)·h
        (P_vy, P_r = W·P_CC·Wᵀ the state variance implied by the stiffness one, m̄ = max(1, m)
        with m the low-passed NIS of this filter's own innovations: covariance matching)
          r:    ν = (r_m − b_r) − (r_s + e_r),             H = [0, 1]
          a_y:  ν = (a_y,m − b_ay) − â_y(x_s) − H_a·e,      H_a = [h_v, h_r] (E7)
        with the gate of the parameter path. Nothing feeds back into θ̂.
        """
        ev = self.e_v
        er = self.e_r
        # Q_e = (q + W·P_CC·Wᵀ/τ_e)·h: the model error is W·ΔC, so the correction follows the
        # data fast while the stiffness is uncertain and slowly once it is learned.
        # Covariance matching: while the low-passed NIS m of the correction's innovations is
        # above 1 (a model error the random walk does not explain), Q_e is scaled by m.
        m = self.ne_m
        fq = m if m > 1.0 else 1.0
        pvv = self.pe_vv + fq * (self.qe_v + self.qe_tau * self.var_vy)
        pvr = self.pe_vr
        prr = self.pe_rr + fq * (self.qe_r + self.qe_tau * self.var_r)
        g2 = self.gate2
        # yaw rate
        nu = r_m - r - er
        s = prr + self.r_var_r
        nis_e = nu * nu / s
        if nu * nu <= g2 * s:
            inv_s = 1.0 / s
            kv = pvr * inv_s
            kr = prr * inv_s
            ev += kv * nu
            er += kr * nu
            pvv -= kv * pvr
            pvr -= kv * prr
            prr -= kr * prr
        # lateral acceleration
        gm = self.gm
        lf = self.lf
        lr = self.lr
        hv = -gm * (cf + cr) * iv
        hr = gm * (lr * cr - lf * cf) * iv
        nu = ay_m - gm * (cf * (delta - (vy + lf * r) * iv) + cr * (lr * r - vy) * iv) \
            - hv * ev - hr * er
        uv = pvv * hv + pvr * hr
        ur = pvr * hv + prr * hr
        s = hv * uv + hr * ur + self.r_var_ay
        nis_e += nu * nu / s
        if nis_e > self.ne_cap:
            nis_e = self.ne_cap
        self.ne_m = m + self.ne_a * (0.5 * nis_e - m)
        if nu * nu <= g2 * s:
            inv_s = 1.0 / s
            kv = uv * inv_s
            kr = ur * inv_s
            ev += kv * nu
            er += kr * nu
            pvv -= kv * uv
            pvr -= kv * ur
            prr -= kr * ur
        cap = self.pe_max
        if not (0.0 <= pvv <= cap and 0.0 <= prr <= cap and ev - ev == 0.0 and er - er == 0.0):
            ev = er = pvr = 0.0
            pvv = self.pe_vv0
            prr = self.pe_rr0
        self.e_v = ev
        self.e_r = er
        self.pe_vv = pvv
        self.pe_vr = pvr
        self.pe_rr = prr
        self.vy = vy + ev
        self.r = r + er


register("ekf", EkfEstimator)
