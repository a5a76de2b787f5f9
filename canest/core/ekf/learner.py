"""The parameter learner: a recursive output-error (prediction-error) EKF on the tire stiffness,
the yaw-inertia scale and the sensors' biases and gain. Pure Python floats; every buffer is
allocated here.

θ = [κ_f, κ_r, s_I, b_r, b_ay, k_ay]: the stiffness as compliance κ = 1/C (C in N/deg per tire),
the yaw-inertia scale s_I = I_z/I_z0 (with the mass unknown: (L9)), the yaw-rate and a_y
biases (rad/s, m/s²) and the accelerometer's gain k_ay (its roll-tilted reading over the
true a_y, `calibration`); P its covariance (`canest.core.ekf.fusion`). The model is
*simulated* with θ̂ and the road friction μ of the observer (`BicycleModel`): the states
v_y,s, r_s are its output, not estimates, and W = ∂x_s/∂[C_f, C_r, s_I] its sensitivity.
Three measurements are fused with their total derivatives:

  ŷ_r = r_s + b_r                       ψ_r = [W_r·, 1, 0, 0]                           (L1)
  ŷ_a = â_b + (k_ay − 1)·LP(â_b) + b_ay, â_b = â_y + x_imu·ṙ_s
        ψ_a = [∂â_b/∂θ + (k_ay − 1)·LP(∂â_b/∂θ), 0, 1, â_b]
    â_y = g_m·(Φ_f + Φ_r)                                                               (L2)

with LP the roll's first-order lag of `roll_lag` (the observer's (O9): the accelerometer's
tilt follows the body's roll, which lags a_y; ∂â_b/∂θ = ∂â/∂x·W + ∂â/∂θ). `roll_lag` 0 is the
instantaneous tilt, ŷ_a = k_ay·â_b + b_ay, ψ_a = [k_ay·∂â_b/∂θ, 0, 1, â_b].
  ā = k_ay·ḡ + b_ay                     ψ_k = [0, 0, 0, 0, 1, ḡ]  (the kinematic relation) (L3)

The measurements are means over the learner's step; the outputs and regressors are taken as
their means over it too, (1 − w)·y(start) + w·y(end) with w = (m+1)/(2m) for m samples (L8):
at the step's end instead, they would lag the data by half a step.

(L1), (L2) are the output-error criterion, which the estimate minimises without the noise-
induced bias of a joint state-and-parameter EKF (the simulated state is not corrected by the
data); (L3) tells the accelerometer's gain and bias without any tire model. The regressors of
κ are ∂ŷ/∂κ = −C²·∂ŷ/∂C: in compliance the steady-state response is linear (the understeer
gradient is l_r/C_f − l_f/C_r), so a sample taken while the estimate is far below the truth
does not claim too much information (∝ 1/C² in C) and settle it there.

What the data identify (L9). The model divides the axle forces by the configured mass m0 and
the yaw moment by s_I·I_z0; yaw rate and a_y see only F/m and M/I_z, so with the true m, I_z

  C_model = (m0/m)·C   (each axle)      s_I = (m0/m)·(I_z/I_z0),  i.e.  I_z/m = s_I·I_z0/m0

give exactly the plant's outputs (the linear range; at the limit μ·g too): the stiffness is
*for the configured mass m0*, and the three identifiable numbers are C_f/m, C_r/m and m/I_z
(tests/unit/test_ekf.py::test_plants_with_the_same_identifiable_set_give_the_same_outputs).
With `learn_inertia` off, s_I = 1 is held: a wrong I_z0/m0 then biases C (the yaw equation
claims the error), while the understeer gradient, a steady-state figure, stays near right.
It is learned in the stiffness's gate (excited, in level and in yaw transients): a steady turn
shows neither the scale of C nor s_I.

A parameter step moves the simulated state along its sensitivity: x_s ← x_s + W·ΔC (L4);
without it the filter diverges (the state would lag the parameter).

Learning is gated (L5), each group by what can show it:
  * the stiffness (and s_I) while the model is excited, in level and in transients: the
    low-passed |a_m − b_ay| above `excite_on` and the low-passed distance of the measured yaw
    rate from its local linear trend above `excite_r_on` (with hysteresis). Steady
    cornering shows the understeer gradient but neither the stiffness's scale nor its
    split, so there a sensor offset the model cannot explain would move it along that
    unseen direction; and both axles in their linear range for any friction the
    data allow: |Φ| ≤ learn_usage·Φ_max at μ_low = μ̂ − 2σ_μ (a saturation read as a low
    stiffness would collapse it, and μ may be lower than believed);
  * the biases whenever both axles are in their linear range (a straight shows them best);
  * k_ay from (L3) alone, whenever the relation has settled and |ḡ| ≥ `cal_gain_min` (a
    turn): in (L1), (L2) it is considered. Near a straight, ḡ is the size of the relation's
    own errors (the v̇_y of small corrections, the gyro's bias times V), which are in phase
    with it: fused there, the gain drifted 0.09 on a lane change (MB car 1: from 1.0 to
    0.91, against a roll gain of 1.16); there the relation tells the bias alone.
    Learned through the model, a gain would soak up the model's own errors (a car is not a
    bicycle) and then corrupt the kinematics, where the observer needs it most.
A parameter that is not learning is a Schmidt parameter: neither corrected nor random-walked.

Each measurement's noise is its sensor figure plus the model's own error (roll, compliance,
relaxation: a real car is not a bicycle), coloured over its correlation time (L6),
  R = σ_sensor² + (e_m²·ŷ² + e_0²)·τ_m/h,
times an inflation learned from its own innovations (L7): the low-passed square of block
means of ν/√S over `inflate_block` s, R_eff = R·max(1, ⟨z²⟩). For white, consistent
innovations ⟨z²⟩ = 1; a model error the figures do not cover raises it, so the covariance stays
honest on a car the model does not fit. A trust region (F4) bounds the stiffness's rate of
change, so that neither a start-up transient nor a model error can run it away in a second.
"""

from __future__ import annotations

import math

from canest.core import status as st
from canest.core.ekf.calibration import KinematicRelation
from canest.core.ekf.fusion import N_COV, fuse
from canest.core.ekf.model import BicycleModel
from canest.core.params import EkfTuning

_VAR_FLOOR = 1e-30
_PRE_TAU = 0.05  # s, the yaw rate's smoothing before the transient test (its noise)
# indices in P (fusion's upper triangle of 6×6)
P_KF, P_KFKR, P_KR, P_SI, P_BR, P_BAY, P_KAY = 0, 1, 6, 11, 15, 18, 20


class Learner:
    """Owns θ, P, the simulated state and its sensitivity; stepped every `h` seconds."""

    def __init__(self, tu: EkfTuning, model: BicycleModel, h: float, imu_x: float) -> None:
        self.tu = tu
        self.model = model
        self.h = h
        self.imu_x = imu_x
        self.r_var_r = tu.r_noise * tu.r_noise * tu.ref_dt / h
        self.r_var_a = tu.ay_noise * tu.ay_noise * tu.ref_dt / h
        self.m_corr = max(1.0, tu.model_tau / h)
        self.q_cc = tu.q_c_common * h
        self.q_cd = tu.q_c_diff * h
        self.q_i = tu.q_iz * h
        self.q_br = tu.q_br * h
        self.q_bay = tu.q_bay * h
        self.q_k = tu.q_k_ay * h
        self.gate2 = tu.gate * tu.gate
        self.ex_a = 1.0 - math.exp(-h / tu.excite_tau)
        self.pre_a = 1.0 - math.exp(-h / _PRE_TAU)
        self.n_settle0 = max(0, round(tu.settle_time / h))
        self.n_block = max(1, round(tu.inflate_block / h))
        self.inf_a = 1.0 - math.exp(-self.n_block * h / tu.inflate_tau)
        self.in_d = min(0.5, max(0.0, tu.input_delay / h))
        self.in_w = min(1.0, max(0.0, 0.5 - tu.input_delay / h))
        self.c_std_max2 = tu.c_std_max * tu.c_std_max
        self.k_lo = 1.0 / tu.c_upper  # compliance bounds
        self.k_hi = 1.0 / tu.c_lower
        self.c_step = tu.c_rate_max * h  # largest relative stiffness step of one update (F4)
        self.roll_b = 1.0 - math.exp(-h / tu.roll_lag) if tu.roll_lag > 0.0 else 0.0
        self.roll = [0.0] * 4  # the lagged tilt's a_y and its regressors (L2 with O9)
        self.theta = [0.0] * 6
        self.p = [0.0] * N_COV
        self.w = [0.0] * 6  # W: ∂v_y/∂[C_f, C_r, s_I], ∂r/∂[C_f, C_r, s_I]
        self.free_steps = 0  # steps left without the trust region (after a detected change)
        self.gain_min = tu.cal_gain_min
        self.kin_every = max(1, round(0.1 / h))  # steps between fusions of the relation (L3)
        self.w_end = 1.0  # (L8): weight of the step's end in its mean output (`set_block`)
        self.prev = [0.0] * 8  # outputs and regressors at the step's start (L8)
        self.n_kin = 0
        self.reset()

    # ---- state ----------------------------------------------------------------------
    def reset(self) -> None:
        tu = self.tu
        p = self.p
        for i in range(N_COV):
            p[i] = 0.0
        c0 = tu.c0
        vc = tu.c0_std_common * tu.c0_std_common * c0 * c0
        vd = tu.c0_std_diff * tu.c0_std_diff * c0 * c0
        self.set_prior(c0, c0, vc + vd, vc + vd, vc)
        th = self.theta
        th[2] = 1.0
        th[3] = 0.0
        th[4] = 0.0
        th[5] = tu.k_ay0
        # s_I: I_z0 is taken as known (variance 0) unless the inertia is learned
        p[P_SI] = tu.iz0_std * tu.iz0_std if tu.learn_inertia else _VAR_FLOOR
        p[P_BR] = tu.br0_std * tu.br0_std
        p[P_BAY] = tu.bay0_std * tu.bay0_std
        p[P_KAY] = tu.k_ay0_std * tu.k_ay0_std
        self.excite = 0.0
        self.ahat = 0.0
        self.excite_r = 0.0
        self.r_lp1 = self.r_lp2 = self.r_pre = 0.0
        self.excited = False
        self.learned_once = False
        self.inertia_steps = 0  # steps s_I has learned (IZ_M_VALID needs one)
        self.learning = False
        self.linear = True
        self.inf_r = 1.0
        self.inf_a_ay = 1.0
        self.z_r = 0.0
        self.z_a = 0.0
        self.n_z = 0
        self.free_steps = 0
        self.start(0.0, 0.0)

    def set_prior(self, cf: float, cr: float, var_cf: float, var_cr: float, cov: float) -> None:
        """The stiffness (cf, cr) with covariance [[var_cf, cov], [cov, var_cr]] in N/deg (held
        as compliance: var κ = var C/C⁴); its correlation with the other parameters is
        dropped."""
        th = self.theta
        th[0] = 1.0 / cf
        th[1] = 1.0 / cr
        p = self.p
        for i in (2, 3, 4, 5, 7, 8, 9, 10):
            p[i] = 0.0
        p[P_KF] = var_cf / (cf * cf * cf * cf)
        p[P_KFKR] = cov / (cf * cf * cr * cr)
        p[P_KR] = var_cr / (cr * cr * cr * cr)
        self._publish()

    def set_inertia_prior(self, s_i: float, var: float) -> None:
        """The yaw-inertia scale s_I with variance `var`; its correlation with the other
        parameters is dropped, and it counts as learned (IZ_M_VALID) once it learns again."""
        self.theta[2] = s_i
        p = self.p
        for i in (2, 7, 12, 13, 14):
            p[i] = 0.0
        p[P_SI] = var
        self.inertia_steps = 0

    def _publish(self) -> None:
        """The stiffness and its (co)variance in N/deg from the compliance."""
        th = self.theta
        p = self.p
        cf = 1.0 / th[0]
        cr = 1.0 / th[1]
        self.cf = cf
        self.cr = cr
        self.var_cf = p[P_KF] * cf * cf * cf * cf
        self.var_cr = p[P_KR] * cr * cr * cr * cr
        self.cov_c = p[P_KFKR] * cf * cf * cr * cr

    def start(self, vy: float, r: float) -> None:
        """(Re)start the simulation at [vy, r] with W = 0; nothing learns for settle_time."""
        self.vys = vy
        self.rs = r
        w = self.w
        for i in range(6):
            w[i] = 0.0
        self.n_settle = self.n_settle0
        self.n_rej = 0
        self.have_prev = False
        pv = self.prev
        for i in range(8):
            pv[i] = 0.0
        pv[0] = r
        roll = self.roll
        for i in range(4):
            roll[i] = 0.0
        self.nis_r = 0.0
        self.nis_a = 0.0
        self.nu_r = self.nu_a = 0.0
        self.s_r = self.s_a = 1.0
        self.g_r = self.g_a = 0.0

    def set_block(self, m: int) -> None:
        """The measurements are means of m samples, one every h/m (L8)."""
        self.w_end = (m + 1) / (2.0 * m)

    def inflate_stiffness(self, var_common: float, var_axle: float, free_steps: int) -> None:
        """Add relative variance to the stiffness (a detected change) and lift the trust
        region for `free_steps` steps:
        P_κκ += var_common·[[κ_f², κ_f κ_r], [κ_f κ_r, κ_r²]] + var_axle·diag(κ_f², κ_r²)."""
        kf = self.theta[0]
        kr = self.theta[1]
        p = self.p
        p[P_KF] += (var_common + var_axle) * kf * kf
        p[P_KFKR] += var_common * kf * kr
        p[P_KR] += (var_common + var_axle) * kr * kr
        self.free_steps = free_steps

    # ---- one learner step -------------------------------------------------------------
    def step(
        self,
        r_m: float,
        a_m: float,
        delta: float,
        vx: float,
        dp: float,
        vprev: float,
        kin: KinematicRelation,
        mu: float,
        mu_low: float,
        frozen: bool,
    ) -> int:
        """One step of h with the measurements (means over the step), the steering angle and
        speed at its end (`delta`, `vx`) and start (`dp`, `vprev`), the kinematic relation,
        the road friction μ and the lowest μ the data allow. Returns status bits."""
        tu = self.tu
        model = self.model
        th = self.theta
        p = self.p
        cf = self.cf
        cr = self.cr
        model.set_inertia(th[2])
        model.set_friction(mu)
        iv = 1.0 / vx
        # (L5): the linear range at the lowest plausible friction, |Φ| ≤ u·Φ_max, is a bound
        # on the linear force C·|α| ≤ x_u·Φ_max (x_u of the tire: `BicycleModel.linear_bound`)
        xu = model.linear_bound(tu.learn_usage) * mu_low
        af = delta - (self.vys + model.lf * self.rs) * iv
        ar = (model.lr * self.rs - self.vys) * iv
        lf_ = cf * (af if af >= 0.0 else -af)
        lr_ = cr * (ar if ar >= 0.0 else -ar)
        self.linear = linear = lf_ <= xu * model.fz_f and lr_ <= xu * model.fz_r
        if self.have_prev:
            vy, r = model.step(
                self.vys,
                self.rs,
                self.w,
                cf,
                cr,
                dp,
                delta,
                vprev,
                vx,
                self.h,
                self.in_d,
                self.in_w,
            )
        else:
            vy = self.vys
            r = self.rs
            self.have_prev = True
        settling = self.n_settle > 0
        if settling:
            self.n_settle -= 1
        # Excitation, from the measurements (a wrong model must not hide it): the level of
        # |a_m − b_ay|, and transients, the pre-smoothed r_m off its local linear trend
        # 2·LP(r) − LP(LP(r)) (zero for a steady turn and for a ramp of it)
        am = a_m - th[4]
        ex = self.excite + self.ex_a * ((am if am >= 0.0 else -am) - self.excite)
        self.excite = ex
        a = self.ex_a
        self.r_pre += self.pre_a * (r_m - self.r_pre)
        rp = self.r_pre
        self.r_lp1 += a * (rp - self.r_lp1)
        self.r_lp2 += a * (self.r_lp1 - self.r_lp2)
        dr = rp - 2.0 * self.r_lp1 + self.r_lp2
        ey = self.excite_r + a * ((dr if dr >= 0.0 else -dr) - self.excite_r)
        self.excite_r = ey
        if self.excited:
            if ex < tu.excite_off or ey < tu.excite_r_off:
                self.excited = False
        elif ex > tu.excite_on and ey > tu.excite_r_on:
            self.excited = True
        live = not frozen and not settling
        learn_c = self.excited and linear and live
        self.learning = learn_c
        ec = 1.0 if learn_c else 0.0
        ei = ec if tu.learn_inertia else 0.0
        if ei > 0.0:
            self.inertia_steps += 1
        eb = 1.0 if linear and live else 0.0
        self._random_walk(learn_c, ei > 0.0, eb > 0.0)
        step01 = self.c_step
        if self.free_steps > 0:
            self.free_steps -= 1
            step01 = 1e30
        me2 = tu.model_error * tu.model_error
        # ---- yaw rate (L1) -------------------------------------------------------------
        # The measurement is the mean of the step's samples: against it the output's mean over
        # the step, ≈ (1 − w)·y(start) + w·y(end), w = (m+1)/(2m) for m samples (L8)
        w = self.w
        pv = self.prev
        ww = self.w_end
        uu = 1.0 - ww
        yr = uu * pv[0] + ww * r
        q0 = uu * pv[1] + ww * w[3]
        q1 = uu * pv[2] + ww * w[4]
        q2 = uu * pv[3] + ww * w[5]
        pv[0] = r
        pv[1] = w[3]
        pv[2] = w[4]
        pv[3] = w[5]
        nu = r_m - yr - th[3]
        r_eff = (self.r_var_r + me2 * r * r * self.m_corr) * self.inf_r
        self.g_r = q0 * cf + q1 * cr
        k0 = th[0]
        k1 = th[1]
        s2 = th[2]
        s = fuse(
            p,
            th,
            -cf * cf * q0,
            -cr * cr * q1,
            q2,
            1.0,
            0.0,
            0.0,
            nu,
            r_eff,
            self.gate2,
            ec,
            ec,
            ei,
            eb,
            eb,
            0.0,
            step01,
        )
        self.nu_r = nu
        self.s_r = s
        self.nis_r = nis = nu * nu / s
        word = st.INNOVATION_HIGH if nis > self.gate2 else 0
        # (L4): the simulated state follows the parameter step
        dcf = 1.0 / th[0] - 1.0 / k0
        dcr = 1.0 / th[1] - 1.0 / k1
        dsi = th[2] - s2
        vy += w[0] * dcf + w[1] * dcr + w[2] * dsi
        r += w[3] * dcf + w[4] * dcr + w[5] * dsi
        # ---- lateral acceleration (L2) ------------------------------------------------
        word |= self._fuse_ay(vy, r, a_m, delta, iv, ec, ei, eb, step01)
        if word & st.INNOVATION_HIGH == 0 and learn_c:
            word |= st.LEARNING
        # ---- the kinematic relation (L3) ----------------------------------------------
        self.n_kin -= 1
        if self.n_kin <= 0 and kin.ready and live:
            # every kin_every steps: the relation is low-passed over τ_c, so its samples are
            # correlated over many steps anyway (C3 counts them at that spacing)
            self.n_kin = self.kin_every
            g = kin.g_lp
            nu = kin.a_lp - th[5] * g - th[4]
            e_gain = 1.0 if (g if g >= 0.0 else -g) >= self.gain_min else 0.0
            fuse(
                p,
                th,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                g,
                nu,
                kin.noise(self.h * self.kin_every),
                self.gate2,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                e_gain,
                step01,
            )
        self._inflation()
        word |= self._bound()
        return word

    def _random_walk(self, learn_c: bool, learn_i: bool, learn_b: bool) -> None:
        """Q of the learning parameters (relative for the stiffness: q·κ²)."""
        p = self.p
        th = self.theta
        if learn_c:
            self.learned_once = True
            qc = self.q_cc
            qd = self.q_cd
            kf = th[0]
            kr = th[1]
            p[P_KF] += (qc + qd) * kf * kf
            p[P_KFKR] += qc * kf * kr
            p[P_KR] += (qc + qd) * kr * kr
        if learn_i:
            p[P_SI] += self.q_i
        if learn_b:
            p[P_BR] += self.q_br
            p[P_BAY] += self.q_bay
            p[P_KAY] += self.q_k

    def _fuse_ay(
        self,
        vy: float,
        r: float,
        a_m: float,
        delta: float,
        iv: float,
        ec: float,
        ei: float,
        eb: float,
        step01: float,
    ) -> int:
        """(L2) at the simulated state [vy, r]; stores the state after (L4)."""
        tu = self.tu
        model = self.model
        th = self.theta
        w = self.w
        lf = model.lf
        lr = model.lr
        gm = model.gm
        gi = model.gi
        cf = 1.0 / th[0]
        cr = 1.0 / th[1]
        phf, kf, sf, _ = model.tire(delta - (vy + lf * r) * iv, cf, model.pmax_f)
        phr, kr, sr, _ = model.tire((lr * r - vy) * iv, cr, model.pmax_r)
        xi = self.imu_x
        # â + x_imu·ṙ and its derivatives (through the state and directly)
        hv = (-gm * (kf + kr) + xi * gi * (lr * kr - lf * kf)) * iv
        hr = (gm * (lr * kr - lf * kf) - xi * gi * (lf * lf * kf + lr * lr * kr)) * iv
        c0 = hv * w[0] + hr * w[3] + (gm + xi * gi * lf) * sf
        c1 = hv * w[1] + hr * w[4] + (gm - xi * gi * lr) * sr
        # s_I acts through the state, and directly on x_imu·ṙ (ṙ ∝ 1/s_I)
        c2 = hv * w[2] + hr * w[5] - xi * gi * (lf * phf - lr * phr) / th[2]
        self.ahat = gm * (phf + phr)
        abody = self.ahat + xi * gi * (lf * phf - lr * phr)
        # (L8): the output's and the regressors' means over the step
        pv = self.prev
        ww = self.w_end
        uu = 1.0 - ww
        ya = uu * pv[4] + ww * abody
        d0 = uu * pv[5] + ww * c0
        d1 = uu * pv[6] + ww * c1
        d2 = uu * pv[7] + ww * c2
        pv[4] = abody
        pv[5] = c0
        pv[6] = c1
        pv[7] = c2
        c0 = d0
        c1 = d1
        c2 = d2
        kay = th[5]
        if self.roll_b > 0.0:
            # the tilt lags the body (O9): ŷ = â + (k_ay − 1)·LP(â), ψ likewise
            roll = self.roll
            b = self.roll_b
            roll[0] += b * (ya - roll[0])
            roll[1] += b * (c0 - roll[1])
            roll[2] += b * (c1 - roll[2])
            roll[3] += b * (c2 - roll[3])
            t = kay - 1.0
            pred = ya + t * roll[0]
            c0 += t * roll[1]
            c1 += t * roll[2]
            c2 += t * roll[3]
        else:
            pred = kay * ya
            c0 *= kay
            c1 *= kay
            c2 *= kay
        nu = a_m - pred - th[4]
        me = tu.model_error
        r_eff = (
            self.r_var_a + (me * me * abody * abody + tu.model_floor * tu.model_floor) * self.m_corr
        ) * self.inf_a_ay
        self.g_a = c0 * cf + c1 * cr
        k0 = th[0]
        k1 = th[1]
        s2 = th[2]
        s = fuse(
            self.p,
            th,
            -c0 * cf * cf,
            -c1 * cr * cr,
            c2,
            0.0,
            1.0,
            ya,  # ∂ŷ/∂k_ay: the steady tilt's, with or without the lag (as the observer's, O9)
            nu,
            r_eff,
            self.gate2,
            ec,
            ec,
            ei,
            eb,
            eb,
            0.0,
            step01,
        )
        self.nu_a = nu
        self.s_a = s
        self.nis_a = nis = nu * nu / s
        dcf = 1.0 / th[0] - 1.0 / k0
        dcr = 1.0 / th[1] - 1.0 / k1
        dsi = th[2] - s2
        self.vys = vy + w[0] * dcf + w[1] * dcr + w[2] * dsi
        self.rs = r + w[3] * dcf + w[4] * dcr + w[5] * dsi
        if nis > self.gate2:
            self.n_rej += 1
            return st.INNOVATION_HIGH
        self.n_rej = 0
        return 0

    def _inflation(self) -> None:
        """(L7): block means of the normalised innovations, their low-passed square."""
        g = self.tu.gate
        z = self.nu_r / math.sqrt(self.s_r)
        self.z_r += g if z > g else (-g if z < -g else z)
        z = self.nu_a / math.sqrt(self.s_a)
        self.z_a += g if z > g else (-g if z < -g else z)
        self.n_z += 1
        if self.n_z < self.n_block:
            return
        n = self.n_z
        a = self.inf_a
        cap = self.tu.inflate_max
        zr = self.z_r * self.z_r / n
        za = self.z_a * self.z_a / n
        # ⟨z²⟩ is relative to S with the present inflation: the fixed point is ⟨z²⟩ = 1
        ir = self.inf_r * (1.0 + a * (zr - 1.0))
        ia = self.inf_a_ay * (1.0 + a * (za - 1.0))
        self.inf_r = 1.0 if ir < 1.0 else (cap if ir > cap else ir)
        self.inf_a_ay = 1.0 if ia < 1.0 else (cap if ia > cap else ia)
        self.z_r = self.z_a = 0.0
        self.n_z = 0

    def _bound(self) -> int:
        """Clamp θ to its bounds (CLAMPED) and cap the stiffness variance; publish C."""
        tu = self.tu
        th = self.theta
        p = self.p
        word = 0
        lo = self.k_lo
        hi = self.k_hi
        word |= _clamp(th, 0, lo, hi)
        word |= _clamp(th, 1, lo, hi)
        word |= _clamp(th, 2, tu.iz_min, tu.iz_max)
        word |= _clamp(th, 3, -tu.br_max, tu.br_max)
        word |= _clamp(th, 4, -tu.bay_max, tu.bay_max)
        word |= _clamp(th, 5, tu.k_ay_min, tu.k_ay_max)
        # Cap the stiffness std at c_std_max·C (relative: the same in κ) by D·P·D on its
        # row and column: P stays PSD
        cap = self.c_std_max2 * th[0] * th[0]
        if p[0] > cap:
            sc = math.sqrt(cap / p[0])
            p[1] *= sc
            p[2] *= sc
            p[3] *= sc
            p[4] *= sc
            p[5] *= sc
            p[0] = cap
        cap = self.c_std_max2 * th[1] * th[1]
        if p[6] > cap:
            sc = math.sqrt(cap / p[6])
            p[1] *= sc
            p[7] *= sc
            p[8] *= sc
            p[9] *= sc
            p[10] *= sc
            p[6] = cap
        if p[P_SI] < _VAR_FLOOR:
            p[P_SI] = _VAR_FLOOR
        if p[P_BR] < _VAR_FLOOR:
            p[P_BR] = _VAR_FLOOR
        if p[P_BAY] < _VAR_FLOOR:
            p[P_BAY] = _VAR_FLOOR
        if p[P_KAY] < _VAR_FLOOR:
            p[P_KAY] = _VAR_FLOOR
        self._publish()
        return word

    def healthy(self) -> bool:
        """θ, P and the simulation are finite and P's stiffness block is positive definite."""
        th = self.theta
        p = self.p
        w = self.w
        ok = (
            p[P_KF] > 0.0
            and p[P_KR] > 0.0
            and p[P_KF] * p[P_KR] >= p[P_KFKR] * p[P_KFKR]
            and p[P_BR] < 1e6
            and p[P_BAY] < 1e6
            and p[P_KAY] < 1e6
            and self.vys - self.vys == 0.0
            and self.rs - self.rs == 0.0
        )
        for i in range(6):
            if not (th[i] - th[i] == 0.0 and w[i] - w[i] == 0.0):
                ok = False
        return ok


def _clamp(th: list[float], i: int, lo: float, hi: float) -> int:
    """Clamp θ_i to [lo, hi]; CLAMPED if it was outside."""
    x = th[i]
    if lo <= x <= hi:
        return 0
    th[i] = hi if x > hi else lo
    return st.CLAMPED
