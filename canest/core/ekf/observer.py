"""The lateral-state observer: the published v_y and r, from the kinematics and the tire.

An extended Kalman filter on x = [v_y, r], with the learner's, the calibration's and the
friction estimate's parameters as given:

  ã   = (a_m − b_ay)/k_ay − x_imu·ṙ        the body's lateral acceleration at the CG   (O1)
  v̇_y = ã − V·r                            kinematics: exact, whatever the tire does   (O2)
  ṙ   = g_i·(l_f·Φ_f − l_r·Φ_r)            the yaw moment of the tire forces, eq (2)   (O3)
  measurements:  r_m − b_r = r + n_r,   a_m = k_ay·(g_m(Φ_f + Φ_r) + x_imu·ṙ) + b_ay + n_t  (O4)

The second measurement is the tire model against the measured acceleration. Its Jacobian
∂â/∂v_y = −g_m(k_f + k_r)/V is large while the tires are linear (the model tells v_y) and
vanishes as they saturate, where v_y follows the kinematics (O2) alone: v_y is never taken
from a model that has left its range (the friction μ of `canest.core.ekf.friction` sets where
that is). The tire model's noise n_t is the
sensor's plus the model's own error, coloured over `model_tau` (the learner's (L5)), so the
kinematics carry the fast part of v_y and the model its slow part.

Discretization: linearly implicit Euler (Rosenbrock), unconditionally stable at any speed,
  x⁺ = x + M·h·f(x),  M = (I − h·J)⁻¹,  J = ∂f/∂x,  with the trapezoid of ã in (O2)      (O5)

The parameters c = [C_f, C_r, μ, k_ay] are considered (a Schmidt–Kalman filter): not estimated
here, but their uncertainty P_cc (the other parts') is carried through the sensitivity of the
state to them, W = ∂x̂/∂c (2×4). The state error is e = e_n + W·e_c with
e_n (noise) independent of e_c, so for any gain K:

  predict   P ← M·P·Mᵀ + Q,       W ← M·(W + h·∂f/∂c)                                (O6)
  update    E = H·W + ∂h/∂c,  g = P_cc·Eᵀ,  u = P·Hᵀ + W·g,  S = H·P·Hᵀ + E·g + R
            K = u/S (the model is trusted as far as c is known)
            P ← P − K·(PHᵀ)ᵀ − (PHᵀ)·Kᵀ + K·(HPHᵀ + R)·Kᵀ   (Joseph),   W ← W − K·E

and the variance it reports includes the parameters':  σ²_x = P + W·P_cc·Wᵀ           (O7)
"""

from __future__ import annotations

from canest.core.ekf.model import G, BicycleModel
from canest.core.params import EkfTuning


_INV_G = 1.0 / G


class Observer:
    """Owns x = [v_y, r], its noise covariance P (2×2) and the sensitivity W (2×4)."""

    def __init__(self, tu: EkfTuning, model: BicycleModel, h: float, imu_x: float) -> None:
        self.tu = tu
        self.model = model
        self.h = h
        self.imu_x = imu_x
        self.r_var_r = tu.r_noise * tu.r_noise * tu.ref_dt / h
        self.r_var_a = tu.ay_noise * tu.ay_noise * tu.ref_dt / h
        self.m_corr = max(1.0, tu.model_tau / h)
        # Process noise per step: the kinematics' own (a_y noise integrated, plus what ã misses:
        # road bank, roll dynamics) and the yaw model's
        self.q_v = (tu.ay_noise * tu.ay_noise * tu.ref_dt + tu.obs_q_vy) * h
        self.q_r = tu.obs_q_r * h
        self.gate2 = tu.gate * tu.gate
        self.w = [0.0] * 8  # W row-major: rows v_y, r; columns C_f, C_r, μ, k_ay
        self.pc = [0.0] * 10  # P_cc, upper triangle of 4×4 over [C_f, C_r, μ, k_ay]
        self.start(0.0, 0.0)

    def start(self, vy: float, r: float) -> None:
        """(Re)start at [vy, r] with the start-up covariance and W = 0."""
        tu = self.tu
        self.vy = vy
        self.r = r
        self.p_vv = tu.obs_vy0_std * tu.obs_vy0_std
        self.p_vr = 0.0
        self.p_rr = tu.obs_r0_std * tu.obs_r0_std
        w = self.w
        for i in range(8):
            w[i] = 0.0
        self.a_prev = 0.0
        self.a_now = 0.0
        self.have_prev = False
        self.t_vy = self.t_r = 0.0
        self.t_phf = self.t_kf = self.t_sf = self.t_mf = 0.0
        self.t_phr = self.t_kr = self.t_sr = self.t_mr = 0.0
        self.nis_a = 0.0
        self.nis_r = 0.0

    def set_parameters(self, var_cf: float, cov_c: float, var_cr: float, var_mu: float,
                       var_k: float) -> None:
        """P_cc from the learner's stiffness covariance [N/deg]², μ's and the accelerometer
        gain's variances (estimates of different parts, taken as independent)."""
        pc = self.pc
        pc[0] = var_cf
        pc[1] = cov_c
        pc[4] = var_cr
        pc[7] = var_mu
        pc[9] = var_k

    def step(self, r_m: float, a_m: float, vx: float, delta: float, cf: float, cr: float,
             mu: float, br: float, kay: float, bay: float) -> int:
        """One step h with the measurements and the parameters. Returns 1 if a measurement
        failed its gate."""
        model = self.model
        model.set_friction(mu)
        self.mu = mu
        iv = 1.0 / vx
        if not self.have_prev:
            self._tires(delta, iv, cf, cr)
        self._predict(a_m, vx, cf, cr, kay, bay)
        word = self._update_r(r_m - br)
        word |= self._update_a(a_m, vx, kay, bay)
        if self.p_vv < 1e-12:
            self.p_vv = 1e-12
        if self.p_rr < 1e-14:
            self.p_rr = 1e-14
        # the tires at the new state: the next step's prediction starts there (O5), and its
        # a_y update linearizes about it (the step moves the state little)
        self._tires(delta, iv, cf, cr)
        return word

    def _tires(self, delta: float, iv: float, cf: float, cr: float) -> None:
        """Both axles' (Φ, ∂Φ/∂α, ∂Φ/∂C, ∂Φ/∂Φ_max) at the present state, kept."""
        m = self.model
        vy = self.vy
        r = self.r
        self.t_vy = vy
        self.t_r = r
        self.t_phf, self.t_kf, self.t_sf, self.t_mf = m.tire(delta - (vy + m.lf * r) * iv, cf,
                                                              m.pmax_f)
        self.t_phr, self.t_kr, self.t_sr, self.t_mr = m.tire((m.lr * r - vy) * iv, cr,
                                                              m.pmax_r)

    def _predict(self, a_m: float, vx: float, cf: float, cr: float, kay: float,
                 bay: float) -> None:
        """(O1)–(O3), (O5), (O6), from the state and its tires at the step's start."""
        model = self.model
        lf = model.lf
        lr = model.lr
        gi = model.gi
        h = self.h
        vy = self.vy
        r = self.r
        iv = 1.0 / vx
        phf = self.t_phf
        kf = self.t_kf
        sf = self.t_sf
        mf = self.t_mf
        phr = self.t_phr
        kr = self.t_kr
        sr = self.t_sr
        mr = self.t_mr
        rdot = gi * (lf * phf - lr * phr)
        a_body = (a_m - bay) / kay
        a_now = a_body - self.imu_x * rdot
        a_bar = 0.5 * (self.a_prev + a_now) if self.have_prev else a_now
        self.a_prev = a_now
        self.a_now = a_now
        self.have_prev = True
        f0 = a_bar - vx * r
        j10 = gi * (lr * kr - lf * kf) * iv
        j11 = -gi * (lf * lf * kf + lr * lr * kr) * iv
        # M = (I − hJ)⁻¹, J = [[0, −V], [j10, j11]]
        hv = h * vx
        d = 1.0 / (1.0 - h * j11 + h * hv * j10)
        m00 = (1.0 - h * j11) * d
        m01 = -hv * d
        m10 = h * j10 * d
        m11 = d
        self.vy = vy + h * (m00 * f0 + m01 * rdot)
        self.r = r + h * (m10 * f0 + m11 * rdot)
        pvv = self.p_vv
        pvr = self.p_vr
        prr = self.p_rr
        a0 = m00 * pvv + m01 * pvr
        a1 = m00 * pvr + m01 * prr
        b0 = m10 * pvv + m11 * pvr
        b1 = m10 * pvr + m11 * prr
        self.p_vv = a0 * m00 + a1 * m01 + self.q_v
        self.p_vr = a0 * m10 + a1 * m11
        self.p_rr = b0 * m10 + b1 * m11 + self.q_r
        # W ← M·(W + h·∂f/∂c): ∂f/∂C_f = [0, g_i l_f ∂Φ_f/∂C], ∂f/∂C_r = [0, −g_i l_r ∂Φ_r/∂C],
        # ∂f/∂μ = [0, g_i(l_f ∂Φ_f/∂μ − l_r ∂Φ_r/∂μ)], ∂f/∂k_ay = [−a_body/k_ay, 0]
        w = self.w
        hg = h * gi
        x0 = w[0]
        x1 = w[4] + hg * lf * sf
        w[0] = m00 * x0 + m01 * x1
        w[4] = m10 * x0 + m11 * x1
        x0 = w[1]
        x1 = w[5] - hg * lr * sr
        w[1] = m00 * x0 + m01 * x1
        w[5] = m10 * x0 + m11 * x1
        x0 = w[2]
        x1 = w[6] + hg * (lf * mf * model.fz_f - lr * mr * model.fz_r)
        w[2] = m00 * x0 + m01 * x1
        w[6] = m10 * x0 + m11 * x1
        x0 = w[3] - h * a_body / kay
        x1 = w[7]
        w[3] = m00 * x0 + m01 * x1
        w[7] = m10 * x0 + m11 * x1

    def _gain(self, v0: float, v1: float, s0: float, e0: float, e1: float, e2: float,
              e3: float) -> tuple[float, float, float]:
        """(O6): u = P·Hᵀ + W·g and S, with E = [e0..e3], P·Hᵀ = [v0, v1], s0 = H·P·Hᵀ + R."""
        pc = self.pc
        g0 = pc[0] * e0 + pc[1] * e1 + pc[2] * e2 + pc[3] * e3
        g1 = pc[1] * e0 + pc[4] * e1 + pc[5] * e2 + pc[6] * e3
        g2 = pc[2] * e0 + pc[5] * e1 + pc[7] * e2 + pc[8] * e3
        g3 = pc[3] * e0 + pc[6] * e1 + pc[8] * e2 + pc[9] * e3
        w = self.w
        u0 = v0 + w[0] * g0 + w[1] * g1 + w[2] * g2 + w[3] * g3
        u1 = v1 + w[4] * g0 + w[5] * g1 + w[6] * g2 + w[7] * g3
        return u0, u1, s0 + e0 * g0 + e1 * g1 + e2 * g2 + e3 * g3

    def _apply(self, nu: float, u0: float, u1: float, s: float, v0: float, v1: float,
               s0: float, e0: float, e1: float, e2: float, e3: float) -> None:
        """x ← x + K·ν, the Joseph update of P and W ← W − K·E (O6), K = u/S."""
        k0 = u0 / s
        k1 = u1 / s
        self.vy += k0 * nu
        self.r += k1 * nu
        self.p_vv += -2.0 * k0 * v0 + s0 * k0 * k0
        self.p_vr += -k0 * v1 - v0 * k1 + s0 * k0 * k1
        self.p_rr += -2.0 * k1 * v1 + s0 * k1 * k1
        w = self.w
        w[0] -= k0 * e0
        w[1] -= k0 * e1
        w[2] -= k0 * e2
        w[3] -= k0 * e3
        w[4] -= k1 * e0
        w[5] -= k1 * e1
        w[6] -= k1 * e2
        w[7] -= k1 * e3

    def _update_r(self, y: float) -> int:
        """The yaw rate (O4): H = [0, 1], ∂h/∂c = 0."""
        w = self.w
        e0 = w[4]
        e1 = w[5]
        e2 = w[6]
        e3 = w[7]
        v0 = self.p_vr
        v1 = self.p_rr
        s0 = v1 + self.r_var_r
        u0, u1, s = self._gain(v0, v1, s0, e0, e1, e2, e3)
        nu = y - self.r
        nis = nu * nu / s
        self.nis_r = nis
        if nis > self.gate2:
            return 1
        self._apply(nu, u0, u1, s, v0, v1, s0, e0, e1, e2, e3)
        return 0

    def _update_a(self, a_m: float, vx: float, kay: float, bay: float) -> int:
        """The tire model against the measured a_y (O4), linearized about the step's start
        (the tires kept there): â(x) = â(x_0) + ∂â/∂x·(x − x_0)."""
        model = self.model
        lf = model.lf
        lr = model.lr
        gm = model.gm
        gi = model.gi
        iv = 1.0 / vx
        phf = self.t_phf
        kf = self.t_kf
        sf = self.t_sf
        phr = self.t_phr
        kr = self.t_kr
        sr = self.t_sr
        mf = self.t_mf * model.fz_f
        mr = self.t_mr * model.fz_r
        xi = self.imu_x
        # H = k_ay·∂â/∂x (â with the IMU's lever arm on ṙ), ∂h/∂c = [k_ay·∂â/∂C_f,
        # k_ay·∂â/∂C_r, k_ay·∂â/∂μ, â]
        dv = (-gm * (kf + kr) + xi * gi * (lr * kr - lf * kf)) * iv
        dr = (gm * (lr * kr - lf * kf) - xi * gi * (lf * lf * kf + lr * lr * kr)) * iv
        ahat = (gm * (phf + phr) + xi * gi * (lf * phf - lr * phr)
                + dv * (self.vy - self.t_vy) + dr * (self.r - self.t_r))
        hv = kay * dv
        hr = kay * dr
        w = self.w
        e0 = hv * w[0] + hr * w[4] + kay * (gm + xi * gi * lf) * sf
        e1 = hv * w[1] + hr * w[5] + kay * (gm - xi * gi * lr) * sr
        e2 = hv * w[2] + hr * w[6] + kay * (gm * (mf + mr) + xi * gi * (lf * mf - lr * mr))
        e3 = hv * w[3] + hr * w[7] + ahat
        v0 = self.p_vv * hv + self.p_vr * hr
        v1 = self.p_vr * hv + self.p_rr * hr
        tu = self.tu
        # The tire model's error grows towards the limit: relative e_m + e_s·u², with u the
        # share of the grip in use at μ̂ (a the body's acceleration)
        a_body = kay * ahat
        u = (a_body if a_body >= 0.0 else -a_body) * _INV_G / self.mu
        me = tu.obs_model_error + tu.obs_model_sat * u * u
        rt = self.r_var_a + (me * me * a_body * a_body
                             + tu.obs_model_floor * tu.obs_model_floor) * self.m_corr
        s0 = hv * v0 + hr * v1 + rt
        u0, u1, s = self._gain(v0, v1, s0, e0, e1, e2, e3)
        nu = a_m - bay - kay * ahat
        nis = nu * nu / s
        self.nis_a = nis
        if nis > self.gate2:
            return 1
        self._apply(nu, u0, u1, s, v0, v1, s0, e0, e1, e2, e3)
        return 0

    def variance(self, row: int) -> float:
        """σ² of state `row` (0 v_y, 1 r) with the parameters' share (O7)."""
        w = self.w
        j = 4 * row
        a = w[j]
        b = w[j + 1]
        c = w[j + 2]
        d = w[j + 3]
        pc = self.pc
        own = self.p_vv if row == 0 else self.p_rr
        return (own + a * a * pc[0] + b * b * pc[4] + c * c * pc[7] + d * d * pc[9]
                + 2.0 * (a * b * pc[1] + a * c * pc[2] + a * d * pc[3] + b * c * pc[5]
                         + b * d * pc[6] + c * d * pc[8]))

    def finite(self) -> bool:
        return (self.vy - self.vy == 0.0 and self.r - self.r == 0.0
                and self.p_vv - self.p_vv == 0.0 and self.p_rr - self.p_rr == 0.0)
