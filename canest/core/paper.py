"""The paper's scheme: strap-down v_y, adaptive sliding mode observer (ASMO), KF on the stiffness.

Symbols (the paper's, with this project's names):
  v_y = ẏ   lateral velocity [m/s]           r = ψ̇   yaw rate [rad/s]
  V_x       longitudinal speed [m/s]          δ = δ_fw front-wheel angle [rad]
  a_y       measured lateral acceleration [m/s²]
  w = [C_f, C_r]  cornering stiffness per tire; the KF works in N/deg, the model in N/rad
  m0, I_z0  nominal mass [kg] and yaw inertia [kg·m²]; l_f, l_r [m]

One step, `dt = params.dt`, with the latest sample of each input (zero-order hold):

  1. guard the inputs; on hold bits keep every state, learn nothing, set the bits.
  2. strap-down v_y at t_k (eqs 8–10, trapezoid over the last interval, leak σ).
  3. KF measurement matrix H_k (eq 24) from the strap-down v_y and the measured r at t_k
     (or the ASMO's estimates, `h_states`), before the ASMO moves.
  4. ASMO (eqs 27, 28 with ŵ_{k−1}) and its gains K̂_i (eq 17), forward Euler in n_sub
     sub-steps h = dt/n_sub ≤ asmo_dt_max (1 ms), inputs held; K̂_i ≤ min(k_max, 0.95·2ε_i/h).
  5. excitation detector: |a_y| low-passed; KF prediction and update only while excited and
     not frozen (straight driving cannot drift the stiffness, and P does not wind up).
  6. KF on w (prediction, residual switch e3 with ε3, update), termination bounds on ŵ.

The outputs after the step are v̂_y, r̂ at t_{k+1} (the ASMO's Euler step), ŵ_k, P_k.
CLAMPED flags a state or ŵ that hit its bound this step; K̂_i resting at its bound is normal
(K̂ never decreases, ERRATA 4) and is not flagged.

Every `fix_*` switch of `PaperTuning` selects the ERRATA resolution (True) or the printed text
(False); `paper-literal` is this class with all of them off (`paper_literal_tuning()`).

The step is pure and allocation-free: Python floats in attributes, copied to locals, the 2×2
KF written out by hand, plain-int status bits; no containers are built per step.
"""

from __future__ import annotations

import math
from dataclasses import replace

from canest.core.estimator import Estimator, Learned, register
from canest.core.params import DEG, Params, paper_literal_tuning
from canest.core.status import (
    CF_VALID,
    CLAMPED,
    CR_VALID,
    EXCITED,
    FROZEN,
    LEARNING,
    R_VALID,
    VY_VALID,
)

_sqrt = math.sqrt
_STATES_VALID = VY_VALID | R_VALID
_W_HARD_LO = 1.0e-3  # N/deg, sanity bounds on ŵ when the termination bounds are off (printed
_W_HARD_HI = 1.0e6  # text): positive and finite, nothing more
_P_MIN = 1.0e-12  # (N/deg)², floor of P's diagonal (keeps P positive definite in floats)


def _check(ok: bool, what: str, expected: str, got: object) -> None:
    if not ok:
        raise ValueError(f"PaperTuning.{what}: expected {expected}, got {got!r}")


class PaperEstimator(Estimator):
    """The synchronized ASMO + KF of the paper, with the ERRATA resolutions as switches.

    Outputs (after each `step`): `vy` [m/s] and `r` [rad/s] are the ASMO's v̂_y, r̂; `cf`, `cr`
    [N/deg per tire] the KF's ŵ; `var_cf`, `var_cr` [(N/deg)²] the diagonal of P; `nis_ay`
    e3²/S of the last fused a_y (0 when not fused); `status` the `Status` bits.
    Diagnostics: `vy_strapdown` [m/s] (eq 10), `k1`, `k2` (K̂_i), `e3` [m/s²], `p12`.
    """

    name = "paper"

    def __init__(self, params: Params) -> None:
        super().__init__(params)
        p = params.paper
        dt = params.dt
        _check(dt > 0.0 and math.isfinite(dt), "dt", "a finite step > 0 s", dt)
        _check(p.eps1 > 0.0 and p.eps2 > 0.0, "eps1/eps2", "> 0", (p.eps1, p.eps2))
        _check(p.rho >= 0.0, "rho", ">= 0", p.rho)
        _check(p.k_max > 0.0 and p.k0 >= 0.0, "k_max/k0", "k_max > 0, k0 >= 0", (p.k_max, p.k0))
        _check(
            0.0 < p.w_lower < p.w_upper,
            "w_lower/w_upper",
            "0 < w_lower < w_upper",
            (p.w_lower, p.w_upper),
        )
        _check(
            p.p0 > 0.0 and p.q >= 0.0 and p.r_s > 0.0,
            "p0/q/r_s",
            "p0 > 0, q >= 0, r_s > 0",
            (p.p0, p.q, p.r_s),
        )
        _check(p.sigma >= 0.0, "sigma", ">= 0", p.sigma)
        _check(p.sigma_per in ("step", "second"), "sigma_per", "'step' or 'second'", p.sigma_per)
        _check(p.h_states in ("asmo", "sensor"), "h_states", "'sensor' or 'asmo'", p.h_states)
        _check(
            p.strapdown_rule in ("trapezoid", "euler"),
            "strapdown_rule",
            "'trapezoid' or 'euler'",
            p.strapdown_rule,
        )
        _check(
            p.ref_dt > 0.0 and p.asmo_dt_max > 0.0,
            "ref_dt/asmo_dt_max",
            "> 0",
            (p.ref_dt, p.asmo_dt_max),
        )
        _check(0.0 < p.k_euler_safety <= 1.0, "k_euler_safety", "in (0, 1]", p.k_euler_safety)
        _check(
            params.guards.excitation_tau > 0.0,
            "guards.excitation_tau",
            "> 0",
            params.guards.excitation_tau,
        )

        nom, veh, g = params.nominal, params.vehicle, params.guards
        # Sub-steps: h = dt/n ≤ asmo_dt_max (1 ms: one; 10 ms: ten, the inputs held).
        n_sub = max(1, math.ceil(dt / p.asmo_dt_max - 1e-9))
        h = dt / n_sub
        self._n_sub = n_sub
        self._h = h
        self._lf = veh.lf
        self._lr = veh.lr
        # ERRATA 3: H2 = −(2/m0)·(v_y − l_r·r)/V_x; printed l_f.
        self._l_h2 = veh.lr if p.fix_h_lr else veh.lf
        self._two_m0 = 2.0 / nom.m0
        self._two_iz0 = 2.0 / nom.iz0
        # ERRATA 5: ŵ in N/deg, the model in N/rad (C_rad = C_deg/DEG); printed: no conversion.
        self._unit = 1.0 / DEG if p.fix_units else 1.0
        # ERRATA 2: x̂̇ = +M·x̂ + N·δ + ...; printed −(M11·ŷ + M12·ψ̂) (the N·δ term keeps +).
        self._msign = 1.0 if p.fix_observer_sign else -1.0
        self._fix_ay = p.fix_ay_model
        self._fix_rate = p.fix_gain_rate
        self._h_asmo = p.h_states == "asmo"
        # ERRATA 8: σ per second (leak rate σ 1/s) or per paper step Δk = ref_dt (σ/ref_dt 1/s);
        # per step the strap-down keeps (1 − rate·dt) of v_y.
        rate = p.sigma if p.sigma_per == "second" else p.sigma / p.ref_dt
        self._keep = max(0.0, 1.0 - rate * dt)
        # quadrature of eq (10): trapezoid dt·(f_{k−1} + f_k)/2 or Euler dt·f_{k−1}
        self._w_new = 0.5 * dt if p.strapdown_rule == "trapezoid" else 0.0
        self._w_old = dt - self._w_new
        self._rho = p.rho
        self._eps1 = p.eps1
        self._eps2 = p.eps2
        # ERRATA 4: forward Euler of the boundary layer is stable only while K̂·h/ε < 2.
        self._kb1 = min(p.k_max, p.k_euler_safety * 2.0 * p.eps1 / h)
        self._kb2 = min(p.k_max, p.k_euler_safety * 2.0 * p.eps2 / h)
        self._k0 = p.k0
        # KF noise, constant densities: Q per step ∝ dt, R per sample ∝ 1/dt (paper: at 1 ms).
        self._q = p.q * dt / p.ref_dt
        self._r = p.r_s * p.r_s * p.ref_dt / dt
        self._p0 = p.p0
        self._w0 = p.w0
        # ERRATA 6: the dead band is ε3 and ŵ is clipped to [w_lower, w_upper], P += Q runs while
        # the update is off; printed: "residual bounds" w_lower < |e3| < w_upper, KF off outside.
        if p.fix_bounds:
            self._e3_lo, self._e3_hi = p.eps3, math.inf
            self._w_lo, self._w_hi = p.w_lower, p.w_upper
        else:
            self._e3_lo, self._e3_hi = p.w_lower, p.w_upper
            self._w_lo, self._w_hi = _W_HARD_LO, _W_HARD_HI
        self._predict_off = p.fix_bounds
        self._w_lower = p.w_lower
        self._w_upper = p.w_upper
        self._valid_time = p.valid_time
        self._valid_var = p.valid_std * p.valid_std
        self._vy_max = g.vy_max
        self._r_max = g.r_max
        self._exc_ay = g.excitation_ay
        self._exc_alpha = dt / (g.excitation_tau + dt)
        # diagnostics (public, read-only by convention)
        self.vy_strapdown = 0.0
        self.k1 = 0.0
        self.k2 = 0.0
        self.e3 = 0.0
        self.p12 = 0.0
        self.ay_lp = 0.0
        self.learn_time = 0.0
        self._r_prev = 0.0
        self._f_prev = 0.0
        self._have_prev = False
        self._cvalid = 0
        self.reset()

    def reset(self) -> None:
        self.vy = 0.0  # v̂_y(0)
        self.r = 0.0  # r̂(0)
        self.vy_strapdown = 0.0  # ẏ(0) of eq (10)
        self.k1 = min(self._k0, self._kb1)  # K̂_1(0) = 7.5
        self.k2 = min(self._k0, self._kb2)  # K̂_2(0) = 7.5
        self.cf = self._w0  # ŵ0 = E[w(0)]
        self.cr = self._w0
        self.var_cf = self._p0  # P0 = E[(w(0) − ŵ0)(w(0) − ŵ0)ᵀ]
        self.var_cr = self._p0
        self.p12 = 0.0
        self.e3 = 0.0
        self.nis_ay = 0.0
        self.ay_lp = 0.0
        self.learn_time = 0.0
        self._r_prev = 0.0
        self._f_prev = 0.0
        self._have_prev = False
        self._cvalid = 0
        self.status = 0

    def restore(self, learned: Learned) -> None:
        """Start from persisted ŵ and P's diagonal (bounded; non-finite values are ignored)."""
        lo, hi = self._w_lower, self._w_upper
        if math.isfinite(learned.cf) and math.isfinite(learned.cr):
            self.cf = min(max(learned.cf, lo), hi)
            self.cr = min(max(learned.cr, lo), hi)
        if math.isfinite(learned.var_cf) and math.isfinite(learned.var_cr):
            self.var_cf = min(max(learned.var_cf, _P_MIN), self._p0)
            self.var_cr = min(max(learned.var_cr, _P_MIN), self._p0)
        self.p12 = 0.0
        self.learn_time = self._valid_time  # a persisted value counts as learned

    def hold(self, t: float) -> int:
        self.t = t
        return self._hold(0)

    def _hold(self, bits: int) -> int:
        """Held (`bits`: the guard's reasons): no integration, no learning; the stiffness keeps
        its validity."""
        self._have_prev = False
        self.nis_ay = 0.0
        s = bits | self._cvalid
        if self.frozen:
            s |= FROZEN
        self.status = s
        return s

    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        self.t = t
        hold = self.guard(yaw_rate, ay, vx, delta)
        if hold:
            return self._hold(hold)

        vys = self.vy_strapdown
        vyh = self.vy
        rh = self.r
        k1 = self.k1
        k2 = self.k2
        w1 = self.cf
        w2 = self.cr
        lf = self._lf
        lr = self._lr
        inv_vx = 1.0 / vx
        clamped = False

        # --- Model with the nominal m0, I_z0 and the previous ŵ_{k−1} (eqs 6, 7, 27, 28) -----
        # C [N/rad] = ŵ [N/deg]·(1/DEG)                                            (ERRATA 5)
        # M11 = −2(C_f + C_r)/(m0·V_x)         M12 = −(V_x + 2(l_f·C_f − l_r·C_r)/(m0·V_x))
        # M21 = −2(l_f·C_f − l_r·C_r)/(I_z0·V_x)  M22 = −2(l_f²·C_f + l_r²·C_r)/(I_z0·V_x)
        # N1 = 2·C_f/m0                         N2 = 2·l_f·C_f/I_z0                 [1/s, m/s, ...]
        unit = self._unit
        cf = w1 * unit
        cr = w2 * unit
        am = self._two_m0 * inv_vx
        ai = self._two_iz0 * inv_vx
        lcf = lf * cf
        lcr = lr * cr
        sg = self._msign
        m11 = -sg * am * (cf + cr)
        m12 = -sg * (vx + am * (lcf - lcr))
        m21 = -sg * ai * (lcf - lcr)
        m22 = -sg * ai * (lf * lcf + lr * lcr)
        n1d = self._two_m0 * cf * delta
        n2d = self._two_iz0 * lcf * delta

        # --- Strap-down v_y at t_k, eqs (8)–(10) --------------------------------------- [m/s]
        # a_y = v̇_y + V_x·ψ̇ ⇒ f = v̇_y = a_y − V_x·ψ̇                                (ERRATA 1)
        # printed (8): a_y = v̇_y + V_x·ψ̈, ψ̈ ≈ (ψ̇_k − ψ̇_{k−1})/dt
        # ẏ_k = ẏ_{k−1}·(1 − σ·dt) + dt·(f_{k−1} + f_k)/2     (10), trapezoid; σ per ERRATA 8
        #   (strapdown_rule "euler": ẏ_k = ẏ_{k−1}·(1 − σ·dt) + dt·f_{k−1})
        # (first sample, or first after a hold: no interval to integrate, ẏ_k = ẏ_{k−1})
        if self._fix_ay:
            f = ay - vx * yaw_rate
        elif self._have_prev:
            f = ay - vx * (yaw_rate - self._r_prev) / self.dt
        else:
            f = ay
        if self._have_prev:
            vys = vys * self._keep + self._w_old * self._f_prev + self._w_new * f
        self._f_prev = f
        self._r_prev = yaw_rate
        self._have_prev = True
        if vys > self._vy_max:
            vys = self._vy_max
            clamped = True
        elif vys < -self._vy_max:
            vys = -self._vy_max
            clamped = True
        self.vy_strapdown = vys

        # --- KF measurement matrix at t_k, eq (24) with ERRATA 3, 5 -------- [m/s² per N/deg]
        # H = [−(2/m0)((ẏ + l_f·ψ̇)/V_x − δ),  −(2/m0)(ẏ − l_r·ψ̇)/V_x] = (2/m0)·[α_f, α_r]
        # ẏ, ψ̇: strap-down v_y and measured r ("sensor", as printed) or the ASMO's v̂_y, r̂
        if self._h_asmo:
            vy_h = vyh
            r_h = rh
        else:
            vy_h = vys
            r_h = yaw_rate
        c2 = self._two_m0 * unit
        h1 = c2 * (delta - (vy_h + lf * r_h) * inv_vx)
        h2 = -c2 * (vy_h - self._l_h2 * r_h) * inv_vx

        # --- ASMO (eqs 17, 27, 28), forward Euler, n_sub sub-steps of h, inputs held ----------
        # e1 = ẏ − v̂_y [m/s] (ẏ extrapolated by h·f per sub-step),  e2 = ψ̇_m − r̂ [rad/s]
        # v̂̇_y = M11·v̂_y + M12·r̂ + N1·δ + K̂1·e1/(|e1| + ε1)                  (27), ERRATA 2
        # r̂̇   = M21·v̂_y + M22·r̂ + N2·δ + K̂2·e2/(|e2| + ε2)                  (28), ERRATA 2
        # dK̂_i/dt = ρ_i·|e_i| if |e_i| > ε_i else 0,  K̂_i ≤ min(k_max, s·2ε_i/h)  (17), ERRATA 4
        # printed (17): K̂_i = ρ_i·|e_i| if |e_i| > ε_i else 0
        h = self._h
        rho = self._rho
        eps1 = self._eps1
        eps2 = self._eps2
        kb1 = self._kb1
        kb2 = self._kb2
        vmax = self._vy_max
        rmax = self._r_max
        fix_rate = self._fix_rate
        hf = h * f
        vsd = vys
        n = self._n_sub
        i = 0
        while i < n:
            e1 = vsd - vyh
            e2 = yaw_rate - rh
            ae1 = abs(e1)
            ae2 = abs(e2)
            if fix_rate:
                g1 = k1
                g2 = k2
                if ae1 > eps1:
                    k1 += h * rho * ae1
                    if k1 > kb1:
                        k1 = kb1
                if ae2 > eps2:
                    k2 += h * rho * ae2
                    if k2 > kb2:
                        k2 = kb2
            else:
                g1 = rho * ae1 if ae1 > eps1 else 0.0
                g2 = rho * ae2 if ae2 > eps2 else 0.0
                if g1 > kb1:
                    g1 = kb1
                if g2 > kb2:
                    g2 = kb2
                k1 = g1
                k2 = g2
            dvy = m11 * vyh + m12 * rh + n1d + g1 * e1 / (ae1 + eps1)
            dr = m21 * vyh + m22 * rh + n2d + g2 * e2 / (ae2 + eps2)
            vyh += h * dvy
            rh += h * dr
            vsd += hf
            # Guards.vy_max, r_max bound the states (never inf/NaN, whatever the model does).
            if vyh > vmax:
                vyh = vmax
                clamped = True
            elif vyh < -vmax:
                vyh = -vmax
                clamped = True
            if rh > rmax:
                rh = rmax
                clamped = True
            elif rh < -rmax:
                rh = -rmax
                clamped = True
            i += 1
        self.vy = vyh
        self.r = rh
        self.k1 = k1
        self.k2 = k2

        # --- Excitation: |a_y| low-passed (τ = Guards.excitation_tau) --------------- [m/s²]
        ay_lp = self.ay_lp + self._exc_alpha * (abs(ay) - self.ay_lp)
        self.ay_lp = ay_lp
        excited = ay_lp > self._exc_ay
        s = _STATES_VALID if self.direction_known else 0  # (canest's guard: `direction`)
        if excited:
            s |= EXCITED
        frozen = self.frozen
        if frozen:
            s |= FROZEN

        # --- KF on w = [C_f, C_r] in N/deg (eqs 23–26), only while excited, not frozen ------
        # (and, canest's guard, not before the driving direction is known: a speed without a
        # sign, `canest.core.direction`)
        nis = 0.0
        if excited and not frozen and self.direction_known:
            p11 = self.var_cf
            p12 = self.p12
            p22 = self.var_cr
            # residual (the switch of §3): e3 = z_k − H·ŵ_k⁻, ŵ_k⁻ = ŵ_{k−1}, z = a_y [m/s²]
            e3 = ay - (h1 * w1 + h2 * w2)
            ae3 = abs(e3)
            on = self._e3_lo < ae3 < self._e3_hi
            if on or self._predict_off:
                # prediction: P_k⁻ = P_{k−1} + Q                                  [(N/deg)²]
                q = self._q
                p11 += q
                p22 += q
            if on:
                # measurement update:
                # S = H·P⁻·Hᵀ + R,  K = P⁻·Hᵀ/S,  ŵ = ŵ⁻ + K·e3,  P = (I − K·H)·P⁻ = P⁻ − K·S·Kᵀ
                ph1 = p11 * h1 + p12 * h2  # (P⁻Hᵀ)_1
                ph2 = p12 * h1 + p22 * h2  # (P⁻Hᵀ)_2
                sk = h1 * ph1 + h2 * ph2 + self._r
                kk1 = ph1 / sk
                kk2 = ph2 / sk
                w1 += kk1 * e3
                w2 += kk2 * e3
                p11 -= kk1 * ph1
                p12 -= kk1 * ph2
                p22 -= kk2 * ph2
                nis = e3 * e3 / sk
                s |= LEARNING
                self.learn_time += self.dt
            # termination bounds: ŵ ∈ [w_lower, w_upper] N/deg                         (ERRATA 6)
            if w1 < self._w_lo:
                w1 = self._w_lo
                clamped = True
            elif w1 > self._w_hi:
                w1 = self._w_hi
                clamped = True
            if w2 < self._w_lo:
                w2 = self._w_lo
                clamped = True
            elif w2 > self._w_hi:
                w2 = self._w_hi
                clamped = True
            # P stays symmetric positive definite and below P0 (floats, long runs)
            if p11 < _P_MIN:
                p11 = _P_MIN
            elif p11 > self._p0:
                p11 = self._p0
            if p22 < _P_MIN:
                p22 = _P_MIN
            elif p22 > self._p0:
                p22 = self._p0
            if p12 * p12 >= p11 * p22:
                lim = 0.999 * _sqrt(p11 * p22)
                p12 = lim if p12 > 0.0 else -lim
            self.cf = w1
            self.cr = w2
            self.var_cf = p11
            self.var_cr = p22
            self.p12 = p12
            self.e3 = e3
        self.nis_ay = nis

        # --- Validity: learned once updated for valid_time s, √P_ii ≤ valid_std, off the bounds
        cv = 0
        if self.learn_time >= self._valid_time:
            vv = self._valid_var
            if self.var_cf <= vv and self._w_lower < w1 < self._w_upper:
                cv = CF_VALID
            if self.var_cr <= vv and self._w_lower < w2 < self._w_upper:
                cv |= CR_VALID
        self._cvalid = cv
        s |= cv
        if clamped:
            s |= CLAMPED
        self.status = s
        return s


def _make_paper(params: Params) -> Estimator:
    return PaperEstimator(params)


def _make_paper_literal(params: Params) -> Estimator:
    return PaperEstimator(replace(params, paper=paper_literal_tuning()))


register("paper", _make_paper)
register("paper-literal", _make_paper_literal)
