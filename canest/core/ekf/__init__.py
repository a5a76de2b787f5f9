"""canest's own estimator (`ekf`): named parts with one job each, pure Python floats.

Design and measurements: docs/estimator.md. The parts, and what each hands to the next:

  speed     `SpeedTracker`   V_x → the tracked speed V (lag-free α-β)
  tire      `brush`          slip → force, its local stiffness and sensitivities
  model     `BicycleModel`   the bicycle with that tire, discretized exactly (M1)–(M4)
  calibration `KinematicRelation`  a_y = k_ay·V·r + b_ay in steady driving (no tire model):
                             the accelerometer's roll-tilted gain and bias, for the learner
  learner   `Learner`        output-error EKF on θ = [C_f, C_r, s_I, b_r, b_ay, k_ay] (s_I the
                             yaw-inertia scale), gated to the tires' linear range
  detector  `ChangeDetector` GLR test for a road change on the learner's innovations; a
                             detection widens the learner's stiffness covariance
  observer  `Observer`       v_y, r and the road friction μ from the kinematics and the tire
                             (Schmidt–Kalman on θ̂); hands μ to the learner
  health    this module      bounds, validity from calibrated σ, divergence, the status word

One step (dt): guard the inputs → speed → calibration → (every `learn_dt`) learner and
detector on the block means of the measurements → (every `obs_dt`) observer on theirs →
health; between the observer's steps its last output holds. Every buffer is allocated at
construction and a step allocates nothing.

Units: v_y m/s, r rad/s, C N/deg per tire (the paper's unit), b_r rad/s, b_ay m/s², μ -.
The handling figures that hold whatever the mass (`_publish_handling`): K_us deg/g, the
characteristic speed m/s, I_z/m m².
"""

from __future__ import annotations

import math

from canest.core import status as st
from canest.core.ekf.calibration import KinematicRelation
from canest.core.ekf.detector import ChangeDetector
from canest.core.ekf.learner import P_KAY, P_SI, Learner
from canest.core.ekf.model import BicycleModel, G
from canest.core.ekf.observer import Observer
from canest.core.ekf.speed import SpeedTracker
from canest.core.ekf.steer import SteerOffset
from canest.core.estimator import Estimator, Learned, register
from canest.core.params import Params

_VALID_BLOCKERS = st.CLAMPED | st.RESET
_LEARNED_VALID = st.CF_VALID | st.CR_VALID | st.KUS_VALID | st.IZ_M_VALID  # kept over a hold
# An observer sliding straight (`_check_slide`): a tire at this share of its grip while the
# car goes straight, |r| and |a_y| (bias removed) within these
_SLIDE_USAGE = 0.95
_STRAIGHT_R = 0.03  # rad/s
_STRAIGHT_AY = 1.0  # m/s²
# An observer with both axles at this share of their grip (`_check_saturated`)
_STUCK_USAGE = 0.98


class EkfEstimator(Estimator):
    """v_y, r, C_f, C_r and μ from r, a_y, V_x, δ (see the module docstring)."""

    name = "ekf"

    def __init__(self, params: Params) -> None:
        super().__init__(params)
        tu = params.ekf
        v = params.vehicle
        nom = params.nominal
        h = params.dt
        self.tu = tu
        self.model = BicycleModel(nom.m0, nom.iz0, v.lf, v.lr, tu.tire)
        # The observer steps on block means of m_obs samples, the learner on m_block (a
        # multiple of m_obs, so that both blocks end together)
        self.m_obs = max(1, round(tu.obs_dt / h))
        self.n_slide_max = max(1, round(tu.obs_slide_s / (self.m_obs * h)))
        self.n_stuck_max = max(1, round(tu.obs_stuck_s / (self.m_obs * h)))
        self.m_block = self.m_obs * max(1, round(tu.learn_dt / (h * self.m_obs)))
        self.speed = SpeedTracker(tu.vx_filter_hz, h)
        self.kinematics = KinematicRelation(tu, h, nom.imu_x)
        self.learner = Learner(tu, self.model, h * self.m_block, nom.imu_x)
        self.learner.set_block(self.m_block)
        self.detector = ChangeDetector(tu, h * self.m_block)
        self.steer = SteerOffset(tu, h * self.m_block, v.lf + v.lr)
        self.observer = Observer(tu, self.model, h * self.m_obs, nom.imu_x)
        self.n_reject = max(1, round(tu.reject_time / (h * self.m_block)))
        self.n_check = max(1, round(tu.restore_check_time / (h * self.m_block)))
        self.n_free = max(0, round(tu.c_rate_free / (h * self.m_block)))
        self.vy_valid2 = tu.vy_std_valid * tu.vy_std_valid
        self.r_valid2 = tu.r_std_valid * tu.r_std_valid
        self.c_valid2 = tu.c_std_valid * tu.c_std_valid
        self.c_model2 = tu.c_model_std * tu.c_model_std
        # The handling quantities (`_publish_handling`): K_us = a·(l_r/C_f − l_f/C_r) with
        # a = m0·g/(2L) [deg/g for C in N/deg per tire], v_ch² = L/|K_us| with K_us in
        # rad/(m/s²), I_z/m = s_I·I_z0/m0
        wb = v.lf + v.lr
        self.wb = wb
        self.kus_lf = v.lf
        self.kus_lr = v.lr
        self.kus_a = nom.m0 * G / (2.0 * wb)
        self.kus_rad = math.pi / 180.0 / G  # rad/(m/s²) per deg/g
        self.izm0 = nom.iz0 / nom.m0
        self.learn_izm = tu.learn_inertia
        self.iz_model2 = tu.iz_model_std * tu.iz_model_std
        self.kus_valid2 = tu.kus_std_valid * tu.kus_std_valid
        self.kus_rel2 = tu.kus_rel_valid * tu.kus_rel_valid
        self.izm_valid2 = tu.iz_m_std_valid * tu.iz_m_std_valid
        self.vy_max = params.guards.vy_max
        self.r_max = params.guards.r_max
        self.mu_valid2 = tu.mu_std_valid * tu.mu_std_valid
        self.cd_active2 = tu.cd_active_std * tu.cd_active_std
        self.r_lim = 5.0 * math.sqrt(tu.r_noise * tu.r_noise * tu.ref_dt / h)
        self.resets = 0
        self.reset()

    # ---- state ----------------------------------------------------------------------
    def reset(self) -> None:
        self.learner.reset()
        self.kinematics.restart()
        self.observer.start(0.0, 0.0)
        self.observer.reset_friction()
        self.detector.reset()
        self.detector.changes = 0
        self.speed.restart()
        self.steer.reset()
        self._restart_block()
        self.restarting = True
        self.checking = 0  # learner steps left to confirm a restored prior (0: none)
        self.prior_cf = self.prior_cr = self.prior_vf = self.prior_vr = 1.0
        self.check_sum = 0.0
        self.check_n = 0
        self.good_cf = self.good_cr = self.good_vf = self.good_vr = 0.0
        self.have_good = False
        self.n_slide = 0  # observer steps in a row sliding straight (`_check_slide`)
        self.n_stuck = 0  # observer steps in a row with both axles saturated
        self.observer_restarts = 0
        self.good_si = 1.0  # the last valid yaw-inertia scale s_I and its learner variance
        self.good_vsi = 0.0
        self.have_good_si = False
        self.resets = 0
        self.changes = 0
        self._publish_learner()
        self.vy = 0.0
        self.r = 0.0
        self.var_vy = self.var_r = 0.0
        self.std_vy = self.std_r = 0.0
        self.mu = self.tu.mu0
        self.std_mu = self.tu.mu0_std
        self.var_mu = self.std_mu * self.std_mu
        self.bias_r = self.bias_ay = 0.0
        self.k_ay = self.tu.k_ay0
        self.status = 0
        self.nis_ay = 0.0

    def _restart_block(self) -> None:
        self.o_n = 0
        self.o_r = 0.0
        self.o_a = 0.0
        self.b_n = 0
        self.blk_r = 0.0
        self.blk_a = 0.0
        self.b_have = False
        self.b_dp = 0.0
        self.b_vp = 0.0

    def restore(self, learned: Learned) -> None:
        """Start from a persisted stiffness, as a prior: at least `restore_std_min` uncertain,
        valid only once the data confirm it, dropped if the data contradict it."""
        cf, cr, vf, vr = learned[:4]
        tu = self.tu
        if learned.steer_offset is not None and learned.var_steer_offset is not None:
            self.steer.restore(learned.steer_offset, learned.var_steer_offset)
        if not (
            tu.c_lower <= cf <= tu.c_upper
            and tu.c_lower <= cr <= tu.c_upper
            and 0.0 < vf < 1e12
            and 0.0 < vr < 1e12
        ):
            return
        lo = tu.restore_std_min * tu.restore_std_min
        hi = tu.c_std_max * tu.c_std_max
        vf = min(max(vf, lo * cf * cf), hi * cf * cf)
        vr = min(max(vr, lo * cr * cr), hi * cr * cr)
        self.learner.set_prior(cf, cr, vf, vr, 0.0)
        self.learner.learned_once = False
        self.checking = self.n_check
        self.prior_cf = cf
        self.prior_cr = cr
        self.prior_vf = vf
        self.prior_vr = vr
        self.check_sum = 0.0
        self.check_n = 0
        if self.learn_izm and learned.iz_m is not None and learned.var_iz_m is not None:
            self._restore_inertia(learned.iz_m, learned.var_iz_m)
        self._publish_learner()

    def _restore_inertia(self, iz_m: float, var_iz_m: float) -> None:
        """Start s_I from a persisted I_z/m and its published variance: the model's share
        (`iz_model_std`, added again when it is published) comes off, so that I_z/m and its σ
        are what they were; σ at least `restore_std_min` of I_z/m, at most `iz0_std`. Valid
        (IZ_M_VALID) again once it has learned (as the stiffness); dropped with the restored
        stiffness if the data contradict that (`_check_prior`)."""
        tu = self.tu
        s_i = iz_m / self.izm0
        if not (tu.iz_min <= s_i <= tu.iz_max and 0.0 < var_iz_m < 1e12):
            return
        s2 = s_i * s_i
        v = var_iz_m / (self.izm0 * self.izm0)
        lo = tu.restore_std_min * tu.restore_std_min * s2
        if v < lo:
            v = lo
        v -= self.iz_model2 * s2
        lo = 1e-6 * s2
        hi = tu.iz0_std * tu.iz0_std
        v = min(max(v, lo), hi)
        self.learner.set_inertia_prior(s_i, v)

    def learned(self) -> Learned:
        out = Learned(self.cf, self.cr, self.var_cf, self.var_cr)
        if self.learn_izm and self.learner.inertia_steps > 0:
            out = out._replace(iz_m=self.iz_m, var_iz_m=self.var_iz_m)
        steer = self.steer
        if steer.enabled and steer.known:
            out = out._replace(steer_offset=steer.offset, var_steer_offset=steer.p_dd)
        return out

    def _publish_learner(self) -> None:
        """The learner's stiffness with its covariance and the model's own share: a bicycle
        fitted to a car's transients is off by a relative c_model_std that no amount of data
        averages out (compliance, roll and relaxation it lacks; docs/estimator.md), partly in
        common to both axles (correlation 1/2)."""
        lrn = self.learner
        cf = lrn.cf
        cr = lrn.cr
        s2 = self.c_model2
        self.cf = cf
        self.cr = cr
        self.var_cf = lrn.var_cf + s2 * cf * cf
        self.var_cr = lrn.var_cr + s2 * cr * cr
        self.cov_c = lrn.cov_c + 0.5 * s2 * cf * cr
        self._publish_handling()

    def _publish_handling(self) -> None:
        """What the identifiable set [C_f/m, C_r/m, m/I_z] says whatever the mass (H1)–(H3):

          K_us = a·(l_r/C_f − l_f/C_r),  a = m0·g/(2L)   [deg/g: C in N/deg per tire]  (H1)
          v_ch = √(L/|K_us|)  (K_us in rad/(m/s²)); characteristic for K_us > 0,
                 critical for K_us < 0                                                 (H2)
          I_z/m = s_I·I_z0/m0  [m²]                                                    (H3)

        K_us is the same for any m0 (the learned C scale with m0/m), and so is v_ch. σ by the
        delta method on the published covariance of C (the model's share included): with
        u = a·l_r/C_f, w = a·l_f/C_r, σ²_K = u²·σ²_f/C_f² + w²·σ²_r/C_r² − 2uw·cov/(C_f·C_r);
        σ_v = v·σ_K/(2|K|). I_z/m has s_I's σ and the model's share, σ² = (P_ss +
        e_I²·s_I²)·(I_z0/m0)² (a bicycle fitted to a car: on the multibody plant it ends 15 %
        low, docs/estimator.md); none (NaN) while the inertia is not learned."""
        cf = self.cf
        cr = self.cr
        u = self.kus_a * self.kus_lr / cf
        w = self.kus_a * self.kus_lf / cr
        k = u - w
        var_k = (
            u * u * self.var_cf / (cf * cf)
            + w * w * self.var_cr / (cr * cr)
            - 2.0 * u * w * self.cov_c / (cf * cr)
        )
        if var_k < 0.0:
            var_k = 0.0
        self.k_us = k
        self.var_k_us = var_k
        ka = (k if k >= 0.0 else -k) * self.kus_rad
        if ka > 0.0:
            v = math.sqrt(self.wb / ka)
            self.v_char = v
            self.var_v_char = 0.25 * v * v * var_k / (k * k)
        else:
            self.v_char = math.inf
            self.var_v_char = math.inf
        lrn = self.learner
        s_i = lrn.theta[2]
        self.iz_m = s_i * self.izm0
        if self.learn_izm:
            self.var_iz_m = (lrn.p[P_SI] + self.iz_model2 * s_i * s_i) * self.izm0 * self.izm0
        else:
            self.var_iz_m = math.nan

    # ---- one step -------------------------------------------------------------------
    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        self.t = t
        hold = self.guard(yaw_rate, ay, vx, delta)
        if hold:
            return self._hold(hold)
        v = self.speed.update(vx)
        lrn = self.learner
        obs = self.observer
        th = lrn.theta
        if self.restarting:
            self.restarting = False
            obs.start(0.0, yaw_rate - th[3])
            lrn.start(0.0, yaw_rate - th[3])
            self.kinematics.restart()
            self._restart_block()
            # the hold is over; v_y and r are valid again only once the observer says so
            self.status &= _LEARNED_VALID | st.FROZEN
        self.kinematics.step(yaw_rate - th[3], ay, v)
        word = self._learn(yaw_rate, ay, delta, v)
        self.o_r += yaw_rate
        self.o_a += ay
        self.o_n += 1
        m = self.m_obs
        if self.o_n < m:
            return self.status  # between the observer's steps: its last output holds
        r_b = self.o_r / m
        a_b = self.o_a / m
        self.o_n = 0
        self.o_r = 0.0
        self.o_a = 0.0
        obs.set_parameters(self.var_cf, self.cov_c, self.var_cr, lrn.p[P_KAY])
        steer = self.steer
        obs.var_steer = steer.var_correction
        self.model.set_inertia(th[2])
        delta -= steer.correction
        if obs.step(r_b, a_b, v, delta, lrn.cf, lrn.cr, th[3], th[5], th[4]):
            word |= st.INNOVATION_HIGH
        word |= self._check_slide(r_b - th[3], a_b - th[4])
        word |= self._check_saturated(lrn.cr)
        return self._health(word, r_b)

    def _check_slide(self, r: float, a: float) -> int:
        """A car that goes straight (|r| ≤ 0.03 rad/s, |a_y| ≤ 1 m/s²) with a tire at its
        grip limit in the observer (usage ≥ 0.95) for `obs_slide_s`: a state the observer
        cannot leave by itself. Deep in the tire's saturation a_y no longer moves v_y, and
        μ explains the small a_y instead, down to its bound (seen after a banked corner:
        v_y held at its clamp, μ at 0.1, for the rest of the drive). It restarts from the
        no-slip state and μ's prior (RESET); the learned parameters stay."""
        if (
            self.observer.usage >= _SLIDE_USAGE
            and -_STRAIGHT_R <= r <= _STRAIGHT_R
            and -_STRAIGHT_AY <= a <= _STRAIGHT_AY
        ):
            self.n_slide += 1
            if self.n_slide >= self.n_slide_max:
                self.n_slide = 0
                self.observer_restarts += 1
                self.observer.reset_friction()
                self.restarting = True
                return st.RESET
        else:
            self.n_slide = 0
        return 0

    def _check_saturated(self, cr: float) -> int:
        """Both axles at their grip limit in the observer (usage ≥ 0.98) for `obs_stuck_s`:
        a state the tire relation cannot tell apart from any other slip (each axle gives μ·F_z
        whatever its slip, and the yaw moments balance), so v_y follows the kinematics alone,
        and a road's bank drives it off (v_y at its clamp, μ at |a_y|/g, on a corner banked
        3°) while μ explains the force. No flat road of the limit scenarios puts both axles
        there, neither plant. It restarts v_y where the rear tire gives its share of the
        measured force at μ's prior (RESET)."""
        if self.observer.usage_both >= _STUCK_USAGE:
            self.n_stuck += 1
            if self.n_stuck >= self.n_stuck_max:
                self.n_stuck = 0
                self.observer_restarts += 1
                self.observer.restart_at_grip(cr)
                return st.RESET
        else:
            self.n_stuck = 0
        return 0

    def _hold(self, hold: int) -> int:
        """Inputs unusable: hold every estimate; v_y, r are not valid; restart afterwards."""
        self.restarting = True
        self.speed.restart()
        self.steer.restart()
        word = hold | (self.status & _LEARNED_VALID)
        if self.frozen:
            word |= st.FROZEN
        self.status = word
        self.nis_ay = 0.0
        return word

    def _learn(self, r_m: float, a_m: float, delta: float, v: float) -> int:
        """Block means of the measurements; a learner and detector step at each block's end."""
        self.blk_r += r_m
        self.blk_a += a_m
        self.b_n += 1
        m = self.m_block
        if self.b_n < m:
            return self.status & (st.LEARNING | st.EXCITED)
        lrn = self.learner
        steer = self.steer
        hold = self.frozen or not self.direction_known  # (an input stale or stuck, reverse)
        if not hold:
            steer.update(delta, self.blk_r / m, v, self.speed.ax)
        delta -= steer.correction
        if not self.b_have:
            self.b_have = True
            self.b_dp = delta
            self.b_vp = v
        obs = self.observer
        mu_low = obs.mu - 2.0 * math.sqrt(obs.p_mm)
        if mu_low < self.tu.mu_min:
            mu_low = self.tu.mu_min
        word = lrn.step(
            self.blk_r / m,
            self.blk_a / m,
            delta,
            v,
            self.b_dp,
            self.b_vp,
            self.kinematics,
            obs.mu,
            mu_low,
            hold,
        )
        self.b_dp = delta
        self.b_vp = v
        self.b_n = 0
        self.blk_r = 0.0
        self.blk_a = 0.0
        self.nis_ay = lrn.nis_a
        # The change test runs only while the learner is confident (σ_C/C below cd_active_std
        # on both axles): an uncertain filter follows a change by itself, and a start-up
        # transient must not be taken for one (the trust region is lifted after a detection)
        cd2 = self.cd_active2
        confident = lrn.var_cf < cd2 * lrn.cf * lrn.cf and lrn.var_cr < cd2 * lrn.cr * lrn.cr
        # ... and at a steady speed: braking and traction move load between the axles and use
        # up the driven axle's grip, which the bicycle reads as a stiffness change
        ax = self.speed.ax
        steady = -self.tu.cd_ax_max <= ax <= self.tu.cd_ax_max
        if lrn.learning and confident and steady:
            eps = self.detector.update(lrn.nu_r, lrn.s_r, lrn.g_r, lrn.nu_a, lrn.s_a, lrn.g_a)
            if eps != 0.0:
                tu = self.tu
                vc = max(tu.cd_inflate * eps * eps, tu.cd_inflate_min * tu.cd_inflate_min)
                lrn.inflate_stiffness(vc, tu.cd_inflate_diff * vc, self.n_free)
                self.changes += 1
        if self.checking > 0 and lrn.excited and not self.frozen:
            self._check_prior(lrn.nis_r + lrn.nis_a)
        if lrn.n_rej >= self.n_reject:
            # The simulation has left the data (a limit excursion the model did not follow):
            # restart it where the observer says the car is.
            lrn.start(self.observer.vy, self.observer.r)
        if lrn.excited:
            word |= st.EXCITED
        return word

    def _check_prior(self, nis2: float) -> None:
        """A restored prior must explain the first `restore_check_time` s of excited driving:
        the mean test ratio of both innovations (χ²(2) per step, mean 2) stays below 2·3;
        else, or as soon as the estimate leaves the prior's 99 % region, it is dropped for
        the initial one."""
        self.check_sum += nis2
        self.check_n += 1
        self.checking -= 1
        lrn = self.learner
        df = lrn.cf - self.prior_cf
        dr = lrn.cr - self.prior_cr
        # the estimate has left the prior's 99 % region (χ²(2) = 9.21): the data contradict it
        left = df * df / self.prior_vf + dr * dr / self.prior_vr > 9.21
        if left or (self.checking == 0 and self.check_sum > 6.0 * self.check_n):
            # dropped: what was learned with it (the biases too) goes with it; the observer's
            # covariance starts afresh (P0, W = 0), so that σ says so
            self.checking = 0
            obs = self.observer
            lrn.reset()
            lrn.start(obs.vy, obs.r)
            obs.start(obs.vy, obs.r)

    def _handling_valid(self) -> int:
        """KUS_VALID, IZ_M_VALID from their own σ, the stiffness learned: K_us (and v_ch) is
        known better than either C (the common scale cancels), valid while its σ is below
        kus_std_valid or, for a car far from neutral, kus_rel_valid·|K_us|; I_z/m once s_I has
        learned (a NaN σ, the inertia not learned, fails the test)."""
        word = 0
        kus = self.k_us
        rel2 = self.kus_rel2 * kus * kus
        if self.var_k_us < (rel2 if rel2 > self.kus_valid2 else self.kus_valid2):
            word |= st.KUS_VALID
        izm = self.iz_m
        if self.learner.inertia_steps > 0 and self.var_iz_m < self.izm_valid2 * izm * izm:
            word |= st.IZ_M_VALID
        return word

    def _recover(self) -> int:
        """A diverged learner or observer restarts from the last good stiffness (RESET);
        else, at a block's end, the learner's parameters are published."""
        lrn = self.learner
        if not self.observer.finite() or (self.b_n == 0 and not lrn.healthy()):
            self.resets += 1
            lrn.reset()
            self.observer.reset_friction()
            if self.have_good:
                lrn.set_prior(
                    self.good_cf, self.good_cr, 4.0 * self.good_vf, 4.0 * self.good_vr, 0.0
                )
            if self.have_good_si:  # as the stiffness: the inertia learned is not lost
                v = 4.0 * self.good_vsi
                hi = self.tu.iz0_std * self.tu.iz0_std
                lrn.set_inertia_prior(self.good_si, v if v < hi else hi)
            self.restarting = True
            self._publish_learner()
            return st.RESET
        if self.b_n == 0:
            self._publish_learner()
        return 0

    def _health(self, word: int, r_m: float) -> int:
        """Divergence, bounds of the published values, σ's and validity; the status word."""
        word |= self._recover()
        lrn = self.learner
        obs = self.observer
        var_vy = obs.var_vy
        var_r = obs.var_r
        var_mu = obs.var_mu
        # Published values inside physical bounds (CLAMPED); r within a few σ of the
        # measured yaw rate less its bias.
        vy = obs.vy
        lim = self.vy_max
        if not -lim <= vy <= lim:
            vy = lim if vy > 0.0 else -lim
            word |= st.CLAMPED
        r = obs.r
        rc = r_m - lrn.theta[3]
        dr = self.r_lim + 3.0 * math.sqrt(var_r)
        if not rc - dr <= r <= rc + dr:
            r = rc + dr if r > rc else rc - dr
            word |= st.CLAMPED
        lim = self.r_max
        if not -lim <= r <= lim:
            r = lim if r > 0.0 else -lim
            word |= st.CLAMPED
        self.vy = vy
        self.r = r
        self.var_vy = var_vy
        self.var_r = var_r
        self.std_vy = math.sqrt(var_vy)
        self.std_r = math.sqrt(var_r)
        self.mu = obs.mu
        self.std_mu = math.sqrt(var_mu)
        self.var_mu = var_mu
        th = lrn.theta
        self.bias_r = th[3]
        self.bias_ay = th[4]
        self.k_ay = th[5]
        # Validity from σ alone (it carries the stiffness's uncertainty, O7), except while a
        # restored prior is still being checked against the data; v_y and r not while the
        # driving direction is unknown (the first fraction of a second of reversing is stepped
        # as forward); the stiffness needs to have been learned at least once
        ok = self.checking == 0 and not word & _VALID_BLOCKERS
        states_ok = ok and self.direction_known
        if states_ok and var_vy < self.vy_valid2:
            word |= st.VY_VALID
        if states_ok and var_r < self.r_valid2:
            word |= st.R_VALID
        ok = ok and lrn.learned_once
        cf = self.cf
        cr = self.cr
        cf_ok = ok and self.var_cf < self.c_valid2 * cf * cf
        cr_ok = ok and self.var_cr < self.c_valid2 * cr * cr
        if cf_ok:
            word |= st.CF_VALID
        if cr_ok:
            word |= st.CR_VALID
        if var_mu < self.mu_valid2 and self.model.saturating:
            word |= st.MU_VALID
        if ok:
            word |= self._handling_valid()
        if self.frozen:
            word |= st.FROZEN
        if cf_ok and cr_ok and not word & st.INNOVATION_HIGH:
            self.good_cf = cf
            self.good_cr = cr
            self.good_vf = self.var_cf
            self.good_vr = self.var_cr
            self.have_good = True
            if self.learn_izm and word & st.IZ_M_VALID:
                self.good_si = lrn.theta[2]
                self.good_vsi = lrn.p[P_SI]
                self.have_good_si = True
        self.status = word
        return word


register("ekf", EkfEstimator)
