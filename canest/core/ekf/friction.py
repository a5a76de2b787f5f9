"""The road friction μ: each axle's share of its linear force, against the tire's curve.

An axle's force and slip tell its friction limit once the tire bends away from its linear
range. The force follows from the measured acceleration (calibrated) and yaw acceleration,

  F_f = (m0·l_r·ã + I_z·ṙ)/L,   F_r = (m0·l_f·ã − I_z·ṙ)/L                         (R1)

and the slip from the observer's state (whose v_y is the kinematics' where the tires
saturate). Measured and modelled share of the linear force C·α that the tire gives:

  ρ_m = |Φ|/(C·|α|),   ρ(μ) = tanh(x)/x  (brush: 1 − x/3 + x²/27, x ≤ 3; 1/x beyond),
  x = C·|α|/(μ·F_z)                                                                 (R2)
  ∂ρ/∂μ = −(x/μ)·dρ/dx,   var ρ_m = ρ_m²·(σ_Φ²/Φ² + σ_α²/α² + σ_C²/C²)·τ_m/h            (R3)

A scalar Kalman filter on μ with that measurement, from both axles. In the linear range ρ
does not depend on μ (dρ/dx → 0 as x → 0) and nothing is learned; a share below or above
the curve is evidence for a lower or a higher μ alike (a test on ρ < 1 alone would be a
selection, biased low by the noise). The errors of consecutive samples are correlated (the
observer's slip, the model's error), hence the factor τ_m/h. A share above 1 (more than the
linear force) counts as 1. μ has a random walk (its σ grows back towards mu0_std while nothing
shows it), and the measured acceleration bounds it from below: μ ≥ |ã|/g (R4). An axle is
used only near its limit for any μ the data allow: |Φ| ≥ mu_usage·μ_low·F_z with
μ_low = μ̂ − 2σ_μ (R5); below, the "information" would be the model's mismatch.
"""

from __future__ import annotations

import math

from canest.core.ekf.model import G, BicycleModel
from canest.core.params import EkfTuning

_ALPHA_MIN = 1e-4  # rad, an axle with less slip than this says nothing of its limit
_C_REL_VAR_MIN = 0.05 * 0.05  # the stiffness's relative variance taken at least (mismatch)


class Friction:
    """Owns μ and its variance."""

    def __init__(self, tu: EkfTuning, model: BicycleModel, h: float, m0: float,
                 iz0: float) -> None:
        """`h`: the interval between steps (the learner's)."""
        self.tu = tu
        self.model = model
        self.h = h
        deg = math.pi / 180.0
        wheelbase = model.lf + model.lr
        # Φ per unit (F = (2/DEG)·Φ): Φ_f = (m0·l_r·ã + I_z·ṙ)·DEG/(2L), likewise the rear
        self.kf_a = m0 * model.lr * deg / (2.0 * wheelbase)
        self.kr_a = m0 * model.lf * deg / (2.0 * wheelbase)
        self.k_i = iz0 * deg / (2.0 * wheelbase)
        self.q = tu.mu_q * h
        self.a_d = 1.0 - math.exp(-h / tu.mu_rdot_tau)  # low-pass of the yaw acceleration
        self.gate2 = tu.gate * tu.gate
        self.kind = model.saturating_kind
        self.m_corr = max(1.0, tu.model_tau / h)
        self.usage_min = 0.0
        self.reset()

    def reset(self) -> None:
        tu = self.tu
        self.mu = tu.mu0
        self.var = tu.mu0_std * tu.mu0_std
        self.restart()

    def restart(self) -> None:
        """The next sample starts the yaw-acceleration filter afresh."""
        self.r_prev = 0.0
        self.rdot = 0.0
        self.started = False
        self.seen = 0.0  # |ã|/g of this step (R4)

    def step(self, r_m: float, a_body: float, alpha_f: float, alpha_r: float, var_alpha: float,
             cf: float, cr: float, var_cf: float, var_cr: float, s_inertia: float,
             frozen: bool) -> None:
        """One step: the yaw rate and calibrated acceleration ã, the observer's slips (and
        their variance) and the learner's stiffness."""
        tu = self.tu
        if self.started:
            d = (r_m - self.r_prev) / self.h
            self.rdot += self.a_d * (d - self.rdot)
        self.started = True
        self.r_prev = r_m
        var = self.var + self.q
        cap = tu.mu0_std * tu.mu0_std
        if var > cap:
            var = cap
        mu = self.mu
        if self.kind and not frozen:
            ki = self.k_i * s_inertia * self.rdot
            model = self.model
            me = tu.obs_model_error
            fl = tu.obs_model_floor
            phf = self.kf_a * a_body + ki
            phr = self.kr_a * a_body - ki
            # σ_Φ: the model's error in force units (the observer's figures)
            sf = me * phf + fl * self.kf_a
            sr = me * phr + fl * self.kr_a
            # An axle tells μ only near its limit for any μ the data allow (R5): at least
            # mu_usage of the grip at μ_low = μ̂ − 2σ
            ml = mu - 2.0 * math.sqrt(var)
            self.usage_min = tu.mu_usage * (ml if ml > tu.mu_min else tu.mu_min)
            mu, var = self._fuse(mu, var, phf, alpha_f, cf, model.fz_f, var_alpha, var_cf,
                                 sf * sf)
            mu, var = self._fuse(mu, var, phr, alpha_r, cr, model.fz_r, var_alpha, var_cr,
                                 sr * sr)
        a = a_body if a_body >= 0.0 else -a_body
        self.seen = lb = a / G
        if mu < lb:
            mu = lb
        if mu < tu.mu_min:
            mu = tu.mu_min
        elif mu > tu.mu_max:
            mu = tu.mu_max
        if var < 1e-8:
            var = 1e-8
        self.mu = mu
        self.var = var

    def _fuse(self, mu: float, var: float, phi: float, alpha: float, c: float, fz: float,
              var_alpha: float, var_c: float, var_phi: float) -> tuple[float, float]:
        """(R2), (R3): one axle's scalar Kalman update of μ (gated)."""
        if phi * alpha <= 0.0 or -_ALPHA_MIN < alpha < _ALPHA_MIN:
            return mu, var
        p = phi if phi > 0.0 else -phi
        if p < self.usage_min * fz:
            return mu, var
        a = alpha if alpha > 0.0 else -alpha
        rho_m = p / (c * a)
        if rho_m > 1.0:
            rho_m = 1.0  # more than the linear force: the tire is linear there, no more
        x = c * a / (mu * fz)
        if self.kind == 1:
            if x > 20.0:
                rho = 1.0 / x
                drho = -rho / x
            else:
                t = math.tanh(x)
                rho = t / x
                drho = (x * (1.0 - t * t) - t) / (x * x)
        elif x < 3.0:
            rho = 1.0 - x / 3.0 + x * x / 27.0
            drho = -1.0 / 3.0 + 2.0 * x / 27.0
        else:
            rho = 1.0 / x
            drho = -rho / x
        hm = -x / mu * drho
        vc = var_c / (c * c)
        if vc < _C_REL_VAR_MIN:
            vc = _C_REL_VAR_MIN
        r = rho_m * rho_m * (var_phi / (p * p) + var_alpha / (a * a) + vc) * self.m_corr
        s = hm * hm * var + r
        nu = rho_m - rho
        if nu * nu > self.gate2 * s:
            return mu, var
        k = hm * var / s
        return mu + k * nu, var - k * hm * var

    def finite(self) -> bool:
        return self.mu - self.mu == 0.0 and self.var - self.var == 0.0
