"""The lateral-state observer: the published v_y, r and the road friction μ.

An extended Kalman filter on x = [v_y, r, μ], with the learner's and the calibration's
parameters as given:

  ã   = a_b − x_imu·ṙ                     the body's lateral acceleration at the CG   (O1)
  a_b = a_m − b_ay − (k_ay − 1)·ā_φ         the accelerometer's reading less its tilt
  ā_φ ← ā_φ + β·(a_b − ā_φ),  β = 1 − e^(−h/τ_φ)  the a_y the body has rolled to (O9)
  v̇_y = ã − V·r + w_v                      kinematics: exact, whatever the tire does   (O2)
  ṙ   = g_i·(l_f·Φ_f − l_r·Φ_r)            the yaw moment of the tire forces, eq (2)   (O3)
  μ̇   = w_μ                                a random walk (mu_q)
  measurements:  r_m − b_r = r + n_r,
                 a_m = g_m(Φ_f + Φ_r) + x_imu·ṙ + (k_ay − 1)·ā_φ + b_ay + n_t             (O4)

with Φ = Φ(α; C, μ·F_z) of the tire (`canest.core.ekf.tire`). The second measurement is the
tire model against the measured acceleration. Its Jacobian ∂â/∂v_y = −g_m(k_f + k_r)/V is
large while the tires are linear (the model tells v_y) and vanishes as they saturate, where
v_y follows the kinematics (O2) and ∂â/∂μ takes over: μ is learned only where the force
depends on it, near the limit. Being one filter, the observer knows how far v_y and μ can
trade for each other: μ is never inferred from a slip that was itself inferred with μ.

The roll (O9). The body rolls by φ ≈ (dφ/da_y)·a_y and tilts the accelerometer, which reads
g·sin φ more: k_ay − 1 = g·dφ/da_y is that tilt per a_y (`calibration`). But the roll is a
mode of the body (1.5–3 Hz, damped), so φ lags a_y by about 2ζ/ω_n, τ_φ = `roll_lag`: the
tilt is (k_ay − 1)·ā_φ with ā_φ a first-order lag of the body's a_y, not (k_ay − 1)·a_y. On
MB car 1 (k_ay 1.16) the tilt's error in a double lane change is 0.12 m/s² RMS taken
instantaneous, 0.055 m/s² with a 50 ms lag. The sensitivity to the gain's error, carried in W
and E, is the steady tilt's (∂ã/∂k_ay = −ã/k_ay, ∂a_m/∂k_ay = â): with the lagged one (−ā_φ)
a gain not yet learned counted less at a corner's entry, where it is most wrong, and the
short track's v_y went from 0.053 to 0.066 m/s (3 seeds, by hand). τ_φ = 0 is the
instantaneous model, ã = (a_m − b_ay)/k_ay and a_m = k_ay·(g_m(Φ_f + Φ_r) + x_imu·ṙ) + b_ay.

The kinematics' error w_v is the integrated sensor noise, what ã misses (road bank, roll
dynamics) and the calibration's error: ã − V·r is the small difference of two large terms in a
turn, and a relative error e_k of it (the gyro's cos φ on the rolled body, a gain that lags a
change of the roll gradient), correlated over τ_k, has the density 2·(e_k·ã)²·τ_k. Without it
a long corner lets v_y drift with the integral of that error.

The tire model's noise n_t is the sensor's plus the model's own error, coloured over
`model_tau` (the learner's (L5)), so the kinematics carry the fast part of v_y and the model
its slow part. The measured acceleration bounds μ from below, μ ≥ LP(|ã|)/g (O8).

Both axles at their limit (O11). There each axle gives μ·F_z whatever its slip, and the yaw
moments of the two balance (l_f·F_z,f = l_r·F_z,r), so neither a_y nor r tells one slip from
another: v_y follows the kinematics alone and μ = |ã|/g explains the force. A road's bank
drives v_y off there (to its clamp on a corner banked 3°, μ falling with it), and the state
cannot leave by itself; no flat road of the limit scenarios puts both axles there, on either
plant. The health part restarts it (`restart_at_grip`) where the rear tire gives the rear's
share of the measured force at μ's prior, from ã = g_m(Φ_f + Φ_r) and (O3):

  Φ_r = (l_f·ã/g_m − ṙ/g_i)/L,   α_r = Φ⁻¹(Φ_r; C_r, μ_0·F_z,r),   v_y = l_r·r − V·α_r

with Φ⁻¹ the tire's inverse on its rising branch (`BicycleModel.slip_at`).

Discretization: linearly implicit Euler (Rosenbrock), unconditionally stable at any speed,
  x⁺ = x + M·h·f(x),  M = (I − h·J)⁻¹,  J = ∂f/∂x,  with the trapezoid of ã in (O2)      (O5)
J = [[0, −V, 0], [j10, j11, j12], [0, 0, 0]] is block-triangular, so M = [[A⁻¹, h·j12·A⁻¹e₂],
[0, 1]] with A the 2×2 block of I − h·J.

The parameters c = [C_f, C_r, k_ay] are considered (a Schmidt–Kalman filter): not estimated
here, but their uncertainty P_cc (the learner's) is carried through the sensitivity of the
state to them, W = ∂x̂/∂c (3×3). The state error is e = e_n + W·e_c with e_n (noise)
independent of e_c, so for any gain K:

  predict   P ← M·P·Mᵀ + Q,       W ← M·(W + h·∂f/∂c)                                (O6)
  update    E = H·W + ∂h/∂c,  g = P_cc·Eᵀ,  u = P·Hᵀ + W·g,  S = H·P·Hᵀ + E·g + R
            K = u/S (the model is trusted as far as c is known)
            P ← P − K·(PHᵀ)ᵀ − (PHᵀ)·Kᵀ + K·(HPHᵀ + R)·Kᵀ   (Joseph),   W ← W − K·E

The variance reported includes the parameters' share and the tire model's persistent error,
which no averaging removes: v_y = l_r·r − V·α_r exactly, so an error of the rear slip at a
given force, relative ε (obs_tire_bias) plus an offset α_0 (obs_slip_offset: conicity, ply
steer, alignment), is V times as much in v_y:

  σ²_vy = P + W·P_cc·Wᵀ + V²·(α_0² + ε²·α_r²),   σ²_r, σ²_μ = P + W·P_cc·Wᵀ          (O7)
"""

from __future__ import annotations

import math

from canest.core.ekf.model import BicycleModel, G
from canest.core.params import EkfTuning

_INV_G = 1.0 / G
_DEG = math.pi / 180.0


class Observer:
    """Owns x = [v_y, r, μ], its noise covariance P (3×3) and the sensitivity W (3×3)."""

    def __init__(self, tu: EkfTuning, model: BicycleModel, h: float, imu_x: float) -> None:
        self.tu = tu
        self.model = model
        self.h = h
        self.imu_x = imu_x
        self.r_var_r = tu.r_noise * tu.r_noise * tu.ref_dt / h
        self.r_var_a = tu.ay_noise * tu.ay_noise * tu.ref_dt / h
        self.m_corr = max(1.0, tu.model_tau / h)
        # Process noise per step: the kinematics' own (a_y noise integrated, plus what ã misses:
        # road bank, roll dynamics), the yaw model's and μ's random walk
        self.q_v = (tu.ay_noise * tu.ay_noise * tu.ref_dt + tu.obs_q_vy) * h
        self.q_va = 2.0 * tu.obs_kin_error * tu.obs_kin_error * tu.obs_kin_tau * h  # × ã²
        self.q_r = tu.obs_q_r * h
        self.q_mu = tu.mu_q * h
        self.mu_var_max = tu.mu0_std * tu.mu0_std
        self.a_lp = 1.0 - math.exp(-h / tu.mu_bound_tau)
        self.offset2 = (tu.obs_slip_offset * _DEG) ** 2
        self.bias2 = tu.obs_tire_bias * tu.obs_tire_bias
        # a road bank's share of a_y, as the rear slip it takes at the linear C_r (O7)
        b = model.lf / (model.lf + model.lr) * tu.obs_bank_std / model.gm
        self.bank2 = b * b
        self.gate2 = tu.gate * tu.gate
        self.roll_b = 1.0 - math.exp(-h / tu.roll_lag) if tu.roll_lag > 0.0 else 0.0  # (O9)
        self.var_steer = 0.0  # rad², the steering offset's variance (`canest.core.ekf.steer`)
        self.w = [0.0] * 9  # W row-major: rows v_y, r, μ; columns C_f, C_r, k_ay
        self.pc = [0.0] * 6  # P_cc, upper triangle of 3×3 over [C_f, C_r, k_ay]
        self.mu = tu.mu0
        self.p_mm = self.mu_var_max
        self.start(0.0, 0.0)

    def reset_friction(self) -> None:
        """μ back to its initial value and variance."""
        self.mu = self.tu.mu0
        self.p_mm = self.mu_var_max
        self.p_vm = self.p_rm = 0.0
        self.w[6] = self.w[7] = self.w[8] = 0.0

    def start(self, vy: float, r: float) -> None:
        """(Re)start v_y, r at [vy, r] with the start-up covariance; μ is kept (its
        correlations with v_y, r go)."""
        tu = self.tu
        self.vy = vy
        self.r = r
        self.p_vv = tu.obs_vy0_std * tu.obs_vy0_std
        self.p_vr = 0.0
        self.p_rr = tu.obs_r0_std * tu.obs_r0_std
        self.p_vm = self.p_rm = 0.0
        w = self.w
        for i in range(9):
            w[i] = 0.0
        self.a_prev = 0.0
        self.a_now = 0.0
        self.a_roll = 0.0  # ā_φ (O9)
        self.rdot = 0.0  # the yaw model's ṙ at the step's start (O3)
        self.a_abs = 0.0
        self.have_prev = False
        self.t_vy = self.t_r = 0.0
        self.t_mu = self.mu
        self.t_phf = self.t_kf = self.t_sf = self.t_mf = 0.0
        self.t_phr = self.t_kr = self.t_sr = self.t_mr = 0.0
        self.alpha_r = 0.0
        self.usage = 0.0
        self.usage_both = 0.0  # the smaller share of its grip an axle uses
        self.v = 1.0
        self.nis_a = 0.0
        self.nis_r = 0.0
        self.var_vy = self.p_vv
        self.var_r = self.p_rr
        self.var_mu = self.p_mm

    def restart_at_grip(self, cr: float) -> None:
        """μ back to its prior and v_y, r restarted (`start`) where the rear tire gives the
        rear's share of the measured force at that μ (O11)."""
        self.reset_friction()
        m = self.model
        m.set_friction(self.mu)
        phr = (m.lf * self.a_now / m.gm - self.rdot / m.gi) / (m.lf + m.lr)
        self.start(m.lr * self.r - self.v * m.slip_at(phr, cr, m.pmax_r), self.r)

    def set_parameters(self, var_cf: float, cov_c: float, var_cr: float, var_k: float) -> None:
        """P_cc from the learner's stiffness covariance [N/deg]² and the accelerometer gain's
        variance (taken as independent of the stiffness)."""
        pc = self.pc
        pc[0] = var_cf
        pc[1] = cov_c
        pc[3] = var_cr
        pc[5] = var_k

    def step(
        self,
        r_m: float,
        a_m: float,
        vx: float,
        delta: float,
        cf: float,
        cr: float,
        br: float,
        kay: float,
        bay: float,
    ) -> int:
        """One step h with the measurements and the parameters. Returns 1 if a measurement
        was beyond its gate."""
        iv = 1.0 / vx
        self.v = vx
        if not self.have_prev:
            self._tires(delta, iv, cf, cr)
        self._predict(a_m, vx, cf, cr, kay, bay)
        word = self._update_r(r_m - br)
        word |= self._update_a(a_m, vx, kay, bay)
        self._bound()
        # the tires at the new state: the next step's prediction starts there (O5), and its
        # a_y update linearizes about it (the step moves the state little)
        self._tires(delta, iv, cf, cr)
        self._variances(cr)
        return word

    def _bound(self) -> None:
        """Variances kept positive, μ within its bounds (O8) and its variance at most the
        initial one (a congruence of P and W by the scale of μ's row keeps P positive)."""
        if self.p_vv < 1e-12:
            self.p_vv = 1e-12
        if self.p_rr < 1e-14:
            self.p_rr = 1e-14
        tu = self.tu
        lb = self.a_abs * _INV_G
        if lb < tu.mu_min:
            lb = tu.mu_min
        if self.mu < lb:
            self.mu = lb
        elif self.mu > tu.mu_max:
            self.mu = tu.mu_max
        if self.p_mm > self.mu_var_max:
            s = math.sqrt(self.mu_var_max / self.p_mm)
            self.p_mm = self.mu_var_max
            self.p_vm *= s
            self.p_rm *= s
            w = self.w
            w[6] *= s
            w[7] *= s
            w[8] *= s
        elif self.p_mm < 1e-8:
            self.p_mm = 1e-8

    def _tires(self, delta: float, iv: float, cf: float, cr: float) -> None:
        """Both axles' (Φ, ∂Φ/∂α, ∂Φ/∂C, ∂Φ/∂Φ_max) at the present state, kept."""
        m = self.model
        m.set_friction(self.mu)
        vy = self.vy
        r = self.r
        self.t_vy = vy
        self.t_r = r
        self.t_mu = self.mu
        self.alpha_r = ar = (m.lr * r - vy) * iv
        self.t_phf, self.t_kf, self.t_sf, self.t_mf = m.tire(
            delta - (vy + m.lf * r) * iv, cf, m.pmax_f
        )
        self.t_phr, self.t_kr, self.t_sr, self.t_mr = m.tire(ar, cr, m.pmax_r)
        if m.saturating:  # the larger share of its grip an axle uses
            uf = self.t_phf / m.pmax_f
            ur = self.t_phr / m.pmax_r
            uf = uf if uf >= 0.0 else -uf
            ur = ur if ur >= 0.0 else -ur
            if uf > ur:
                self.usage = uf
                self.usage_both = ur
            else:
                self.usage = ur
                self.usage_both = uf

    def _predict(self, a_m: float, vx: float, cf: float, cr: float, kay: float, bay: float) -> None:
        """(O1)–(O3), (O5), (O6), from the state and its tires at the step's start."""
        model = self.model
        lf = model.lf
        lr = model.lr
        gi = model.gi
        h = self.h
        iv = 1.0 / vx
        kf = self.t_kf
        kr = self.t_kr
        rdot = gi * (lf * self.t_phf - lr * self.t_phr)
        self.rdot = rdot
        if self.roll_b > 0.0:  # (O9), started at the steady tilt
            if not self.have_prev:
                self.a_roll = (a_m - bay) / kay
            a_body = a_m - bay - (kay - 1.0) * self.a_roll
            self.a_roll += self.roll_b * (a_body - self.a_roll)
        else:
            a_body = (a_m - bay) / kay
        a_now = a_body - self.imu_x * rdot
        a_bar = 0.5 * (self.a_prev + a_now) if self.have_prev else a_now
        self.a_prev = a_now
        self.a_now = a_now
        self.a_abs += self.a_lp * ((a_now if a_now >= 0.0 else -a_now) - self.a_abs)
        self.have_prev = True
        f0 = a_bar - vx * self.r
        j10 = gi * (lr * kr - lf * kf) * iv
        j11 = -gi * (lf * lf * kf + lr * lr * kr) * iv
        j12 = gi * (lf * self.t_mf * model.fz_f - lr * self.t_mr * model.fz_r)  # ∂ṙ/∂μ
        # M = (I − hJ)⁻¹ (module docstring)
        hv = h * vx
        d = 1.0 / (1.0 - h * j11 + h * hv * j10)
        m00 = (1.0 - h * j11) * d
        m01 = -hv * d
        m10 = h * j10 * d
        m11 = d
        m02 = h * j12 * m01
        m12 = h * j12 * m11
        self.vy += h * (m00 * f0 + m01 * rdot)
        self.r += h * (m10 * f0 + m11 * rdot)
        # P ← M·P·Mᵀ + Q, the third row of M being [0, 0, 1]
        pvv = self.p_vv
        pvr = self.p_vr
        pvm = self.p_vm
        prr = self.p_rr
        prm = self.p_rm
        pmm = self.p_mm
        a0 = m00 * pvv + m01 * pvr + m02 * pvm
        a1 = m00 * pvr + m01 * prr + m02 * prm
        a2 = m00 * pvm + m01 * prm + m02 * pmm
        b0 = m10 * pvv + m11 * pvr + m12 * pvm
        b1 = m10 * pvr + m11 * prr + m12 * prm
        b2 = m10 * pvm + m11 * prm + m12 * pmm
        self.p_vv = a0 * m00 + a1 * m01 + a2 * m02 + self.q_v + self.q_va * a_now * a_now
        self.p_vr = a0 * m10 + a1 * m11 + a2 * m12
        self.p_vm = a2
        self.p_rr = b0 * m10 + b1 * m11 + b2 * m12 + self.q_r
        self.p_rm = b2
        self.p_mm = pmm + self.q_mu
        # W ← M·(W + h·∂f/∂c): ∂f/∂C_f = [0, g_i l_f ∂Φ_f/∂C, 0],
        # ∂f/∂C_r = [0, −g_i l_r ∂Φ_r/∂C, 0], ∂f/∂k_ay = [−a_b/k_ay, 0, 0] (the steady
        # tilt's: with the lagged one the gain's error would count less at a corner's entry)
        w = self.w
        hg = h * gi
        x0 = w[0]
        x1 = w[3] + hg * lf * self.t_sf
        w[0] = m00 * x0 + m01 * x1 + m02 * w[6]
        w[3] = m10 * x0 + m11 * x1 + m12 * w[6]
        x0 = w[1]
        x1 = w[4] - hg * lr * self.t_sr
        w[1] = m00 * x0 + m01 * x1 + m02 * w[7]
        w[4] = m10 * x0 + m11 * x1 + m12 * w[7]
        x0 = w[2] - h * a_body / kay
        x1 = w[5]
        w[2] = m00 * x0 + m01 * x1 + m02 * w[8]
        w[5] = m10 * x0 + m11 * x1 + m12 * w[8]

    def _update(
        self, nu: float, h0: float, h1: float, h2: float, rm: float, e0: float, e1: float, e2: float
    ) -> int:
        """(O6) for one scalar measurement: innovation ν, H = [h0, h1, h2], noise variance rm,
        E = [e0, e1, e2]. An innovation beyond the gate is clipped to it (a Huber update: a
        spike moves the state by a bounded step, a lasting mismatch is still followed) and
        1 is returned."""
        v0 = self.p_vv * h0 + self.p_vr * h1 + self.p_vm * h2
        v1 = self.p_vr * h0 + self.p_rr * h1 + self.p_rm * h2
        v2 = self.p_vm * h0 + self.p_rm * h1 + self.p_mm * h2
        s0 = h0 * v0 + h1 * v1 + h2 * v2 + rm
        pc = self.pc
        g0 = pc[0] * e0 + pc[1] * e1 + pc[2] * e2
        g1 = pc[1] * e0 + pc[3] * e1 + pc[4] * e2
        g2 = pc[2] * e0 + pc[4] * e1 + pc[5] * e2
        w = self.w
        u0 = v0 + w[0] * g0 + w[1] * g1 + w[2] * g2
        u1 = v1 + w[3] * g0 + w[4] * g1 + w[5] * g2
        u2 = v2 + w[6] * g0 + w[7] * g1 + w[8] * g2
        s = s0 + e0 * g0 + e1 * g1 + e2 * g2
        nis = nu * nu / s
        self.nis = nis
        word = 0
        if nis > self.gate2:
            nu *= math.sqrt(self.gate2 / nis)
            word = 1
        k0 = u0 / s
        k1 = u1 / s
        k2 = u2 / s
        self.vy += k0 * nu
        self.r += k1 * nu
        self.mu += k2 * nu
        self.p_vv += -2.0 * k0 * v0 + s0 * k0 * k0
        self.p_vr += -k0 * v1 - v0 * k1 + s0 * k0 * k1
        self.p_vm += -k0 * v2 - v0 * k2 + s0 * k0 * k2
        self.p_rr += -2.0 * k1 * v1 + s0 * k1 * k1
        self.p_rm += -k1 * v2 - v1 * k2 + s0 * k1 * k2
        self.p_mm += -2.0 * k2 * v2 + s0 * k2 * k2
        w[0] -= k0 * e0
        w[1] -= k0 * e1
        w[2] -= k0 * e2
        w[3] -= k1 * e0
        w[4] -= k1 * e1
        w[5] -= k1 * e2
        w[6] -= k2 * e0
        w[7] -= k2 * e1
        w[8] -= k2 * e2
        return word

    def _update_r(self, y: float) -> int:
        """The yaw rate (O4): H = [0, 1, 0], ∂h/∂c = 0 (_update with those, written out)."""
        w = self.w
        e0 = w[3]
        e1 = w[4]
        e2 = w[5]
        v0 = self.p_vr
        v1 = self.p_rr
        v2 = self.p_rm
        s0 = v1 + self.r_var_r
        pc = self.pc
        g0 = pc[0] * e0 + pc[1] * e1 + pc[2] * e2
        g1 = pc[1] * e0 + pc[3] * e1 + pc[4] * e2
        g2 = pc[2] * e0 + pc[4] * e1 + pc[5] * e2
        s = s0 + e0 * g0 + e1 * g1 + e2 * g2
        nu = y - self.r
        nis = nu * nu / s
        self.nis_r = nis
        word = 0
        if nis > self.gate2:
            nu *= math.sqrt(self.gate2 / nis)
            word = 1
        k0 = (v0 + w[0] * g0 + w[1] * g1 + w[2] * g2) / s
        k1 = (v1 + e0 * g0 + e1 * g1 + e2 * g2) / s
        k2 = (v2 + w[6] * g0 + w[7] * g1 + w[8] * g2) / s
        self.vy += k0 * nu
        self.r += k1 * nu
        self.mu += k2 * nu
        self.p_vv += -2.0 * k0 * v0 + s0 * k0 * k0
        self.p_vr += -k0 * v1 - v0 * k1 + s0 * k0 * k1
        self.p_vm += -k0 * v2 - v0 * k2 + s0 * k0 * k2
        self.p_rr += -2.0 * k1 * v1 + s0 * k1 * k1
        self.p_rm += -k1 * v2 - v1 * k2 + s0 * k1 * k2
        self.p_mm += -2.0 * k2 * v2 + s0 * k2 * k2
        w[0] -= k0 * e0
        w[1] -= k0 * e1
        w[2] -= k0 * e2
        w[3] = e0 - k1 * e0
        w[4] = e1 - k1 * e1
        w[5] = e2 - k1 * e2
        w[6] -= k2 * e0
        w[7] -= k2 * e1
        w[8] -= k2 * e2
        return word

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
        phr = self.t_phr
        kr = self.t_kr
        mf = self.t_mf * model.fz_f
        mr = self.t_mr * model.fz_r
        xi = self.imu_x
        # H = g_k·∂â/∂x (â with the IMU's lever arm on ṙ), ∂h/∂c = [g_k·∂â/∂C_f,
        # g_k·∂â/∂C_r, ∂h/∂k_ay = â]: with the roll's lag (O9) g_k = 1, without it k_ay
        dv = (-gm * (kf + kr) + xi * gi * (lr * kr - lf * kf)) * iv
        dr = (gm * (lr * kr - lf * kf) - xi * gi * (lf * lf * kf + lr * lr * kr)) * iv
        dm = gm * (mf + mr) + xi * gi * (lf * mf - lr * mr)
        ahat = (
            gm * (phf + phr)
            + xi * gi * (lf * phf - lr * phr)
            + dv * (self.vy - self.t_vy)
            + dr * (self.r - self.t_r)
            + dm * (self.mu - self.t_mu)
        )
        lag = self.roll_b > 0.0
        gk = 1.0 if lag else kay
        hv = gk * dv
        hr = gk * dr
        hm = gk * dm
        w = self.w
        e0 = hv * w[0] + hr * w[3] + hm * w[6] + gk * (gm + xi * gi * lf) * self.t_sf
        e1 = hv * w[1] + hr * w[4] + hm * w[7] + gk * (gm - xi * gi * lr) * self.t_sr
        e2 = hv * w[2] + hr * w[5] + hm * w[8] + ahat
        tu = self.tu
        # The tire model's error: relative to the body's acceleration, with a floor; in the
        # units of a_m (a tire force's error reaches a_m times g_k: the lagged tilt is not its)
        a_body = gk * ahat
        me = tu.obs_model_error
        rt = (
            self.r_var_a
            + (me * me * a_body * a_body + tu.obs_model_floor * tu.obs_model_floor) * self.m_corr
        )
        pred = ahat + (kay - 1.0) * self.a_roll if lag else kay * ahat
        word = self._update(a_m - bay - pred, hv, hr, hm, rt, e0, e1, e2)
        self.nis_a = self.nis
        return word

    def _variances(self, cr: float) -> None:
        """σ² of v_y, r and μ with the parameters' share, and for v_y the tire model's
        persistent error (O7) and a bank's share at the rear stiffness `cr`: var_vy, var_r,
        var_mu."""
        w = self.w
        pc = self.pc
        c00 = pc[0]
        c01 = pc[1]
        c02 = pc[2]
        c11 = pc[3]
        c12 = pc[4]
        c22 = pc[5]
        a = w[0]
        b = w[1]
        c = w[2]
        ar = self.alpha_r
        v = self.v
        kf = self.t_kf
        ks = kf + self.t_kr
        front = kf / ks if ks > 0.0 else 0.5
        self.var_vy = (
            self.p_vv
            + v
            * v
            * (
                self.offset2
                + self.bias2 * ar * ar
                + front * front * self.var_steer
                + self.bank2 / (cr * cr)
            )
            + a * a * c00
            + b * b * c11
            + c * c * c22
            + 2.0 * (a * b * c01 + a * c * c02 + b * c * c12)
        )
        a = w[3]
        b = w[4]
        c = w[5]
        self.var_r = (
            self.p_rr
            + a * a * c00
            + b * b * c11
            + c * c * c22
            + 2.0 * (a * b * c01 + a * c * c02 + b * c * c12)
        )
        a = w[6]
        b = w[7]
        c = w[8]
        self.var_mu = (
            self.p_mm
            + a * a * c00
            + b * b * c11
            + c * c * c22
            + 2.0 * (a * b * c01 + a * c * c02 + b * c * c12)
        )

    def finite(self) -> bool:
        return (
            self.vy - self.vy == 0.0
            and self.r - self.r == 0.0
            and self.mu - self.mu == 0.0
            and self.p_vv - self.p_vv == 0.0
            and self.p_rr - self.p_rr == 0.0
            and self.p_mm - self.p_mm == 0.0
        )
