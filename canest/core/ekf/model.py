"""The bicycle model with its tire, and its exact one-step discretization (pure Python floats).

Model (paper eqs (1)–(8) with ERRATA 1; the tire of `canest.core.ekf.tire`):

  α_f = δ − (v_y + l_f·r)/V,   α_r = (l_r·r − v_y)/V                          (3), (4)
  v̇_y = g_m·(Φ_f + Φ_r) − V·r,    g_m = 2/(m0·DEG)                            (1), (5)
  ṙ   = g_i·(l_f·Φ_f − l_r·Φ_r),   g_i = 2/(I_z0·DEG)                          (2), (5)
  a_y = g_m·(Φ_f + Φ_r)                                                        (8)

with Φ = Φ(α; C, Φ_max) per axle in N/deg·rad (C in N/deg per tire; DEG = π/180, two tires
per axle: hence the 2). The friction limit of an axle is Φ_max = μ·F_z·DEG/2 with its static
load F_z,f = m0·g·l_r/L, F_z,r = m0·g·l_f/L [N].

Discretization (M1)–(M4). Over one step h the model is linearized at the step's start, with
the tire's local stiffness k = ∂Φ/∂α (T3) in place of C (for the linear tire k = C):

  A = [[−g_m(k_f+k_r)/V,            g_m(l_r k_r − l_f k_f)/V − V],
       [ g_i(l_r k_r − l_f k_f)/V, −g_i(l_f² k_f + l_r² k_r)/V]]                 (M1)

and integrated exactly for a first-order-hold steering input (an exponential integrator; for
the linear tire it is the exact discretization of eqs (5)–(7)):

  x_{k+1} = x_k + Ψ·f(x_k, u_a) + Γ·B·(δ_k − δ_{k−1})/h,   B = [g_m k_f, g_i l_f k_f]  (M2)
  Ψ = ∫_0^h e^{A(h−s)} ds,  Γ = ∫_0^h e^{A(h−s)}·s ds,  Φ = e^{Ah} = I + Ψ·A         (M3)

The 2×2 matrix functions are computed in the {I, M} algebra (Cayley–Hamilton: M² = τM − ΔI,
M = A·h_s, τ = tr M, Δ = det M) from a 5th-order series with scaling and squaring (see
`phi_series`). The input is u(s) = u_a + (δ_k − δ_{k−1})·s/h with u_a = δ_{k−1} − τ_δ/h·(δ_k −
δ_{k−1}) (an input delay τ_δ ≤ h/2), and V is taken at V̄ = V_{k−1} + w·(V_k − V_{k−1}),
w = 1/2 − τ_δ/h. The sensitivity of the simulated state to the stiffness, W = ∂x/∂C, moves
with the model:

  W_{k+1} = Φ·W_k + Ψ·∂f/∂θ,  ∂f/∂C_f = ∂Φ_f/∂C·[g_m, g_i l_f],  ∂f/∂C_r = ∂Φ_r/∂C·[g_m, −g_i l_r],
  ∂f/∂s_I = [0, −ṙ/s_I]                                                           (M4)
with the tire's derivative (T4) and ṙ at the mid-step slips (second order in h). W has a
column per parameter: C_f, C_r and the yaw-inertia scale s_I = I_z/I_z0 (`set_inertia`).
"""

from __future__ import annotations

import math

from canest.core.ekf.tire import NO_LIMIT, brush, tanh_tire

G = 9.80665  # m/s², standard gravity
_TR_MAX = 0.5  # squaring threshold: |τ| ≤ 0.5 and |Δ| ≤ 1/16 keep the series accurate (~1e-6)
_DET_MAX = 0.0625
_MAX_HALVINGS = 12


def phi_series(
    tau: float, dlt: float, hs: float, k: int
) -> tuple[float, float, float, float, float, float]:
    """Ψ, Γ, Φ of (M3) in the {I, M} algebra: (s0, s1) of Ψ, (t0, t1) of Γ, (e0, e1) of Φ.

    M^n = α_n·I + β_n·M, α_{n+1} = −Δ·β_n, β_{n+1} = α_n + τ·β_n; φ_j(M) = Σ M^n/(n+j)! to
    n = 5; Ψ = h_s·φ1(M), Γ = h_s²·φ2(M), Φ = I + M·φ1(M); then k doublings of the sub-step:
      Γ ← (I + Φ)·Γ + h_c·Ψ,  Ψ ← (I + Φ)·Ψ,  Φ ← Φ²
    with (u0 I + u1 M)(v0 I + v1 M) = (u0 v0 − u1 v1 Δ)·I + (u0 v1 + u1 v0 + u1 v1 τ)·M.
    """
    a2 = -dlt
    b2 = tau
    a3 = -dlt * b2
    b3 = a2 + tau * b2
    a4 = -dlt * b3
    b4 = a3 + tau * b3
    a5 = -dlt * b4
    b5 = a4 + tau * b4
    s0 = 1.0 + a2 * (1.0 / 6.0) + a3 * (1.0 / 24.0) + a4 * (1.0 / 120.0) + a5 * (1.0 / 720.0)
    s1 = 0.5 + b2 * (1.0 / 6.0) + b3 * (1.0 / 24.0) + b4 * (1.0 / 120.0) + b5 * (1.0 / 720.0)
    t0 = 0.5 + a2 * (1.0 / 24.0) + a3 * (1.0 / 120.0) + a4 * (1.0 / 720.0) + a5 * (1.0 / 5040.0)
    t1 = (
        1.0 / 6.0
        + b2 * (1.0 / 24.0)
        + b3 * (1.0 / 120.0)
        + b4 * (1.0 / 720.0)
        + b5 * (1.0 / 5040.0)
    )
    e0 = 1.0 - s1 * dlt
    e1 = s0 + s1 * tau
    s0 *= hs
    s1 *= hs
    hh = hs * hs
    t0 *= hh
    t1 *= hh
    hc = hs
    while k > 0:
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


_SLIP_USAGE_MAX = 0.98  # `slip_at`: the share of the grip taken as the whole of it


def _unit_slip(kind: int, usage: float) -> float:
    """x = C·|α|/Φ_max at which a saturating tire (kind 1 tanh, 2 brush) uses `usage` of its
    grip: the inverse of (T6), of (T1)–(T2)."""
    if kind == 1:
        return 0.5 * math.log((1.0 + usage) / (1.0 - usage))  # atanh u
    return 3.0 * (1.0 - (1.0 - usage) ** (1.0 / 3.0))


class BicycleModel:
    """Constants of the model and its discretized step (M1)–(M4); the friction limit is set
    with `set_friction` (μ) and may change from step to step."""

    def __init__(self, m0: float, iz0: float, lf: float, lr: float, tire: str) -> None:
        deg = 3.141592653589793 / 180.0
        self.lf = lf
        self.lr = lr
        self.gm = 2.0 / (m0 * deg)  # m/s² per N/deg·rad, eq (1)
        self.gi0 = 2.0 / (iz0 * deg)  # rad/s² per N/deg·rad·m, eq (2), at I_z0
        self.gi = self.gi0
        self.s_inertia = 1.0
        wheelbase = lf + lr
        # Φ_max per unit μ: μ·F_z·DEG/2, F_z the static axle load
        self.fz_f = m0 * G * lr / wheelbase * deg / 2.0
        self.fz_r = m0 * G * lf / wheelbase * deg / 2.0
        self.saturating = tire != "linear"
        self.saturating_kind = {"linear": 0, "tanh": 1, "brush": 2}[tire]
        self.tire = tanh_tire if tire == "tanh" else brush  # (Φ, ∂Φ/∂α, ∂Φ/∂C, ∂Φ/∂Φ_max)
        self.pmax_f = NO_LIMIT
        self.pmax_r = NO_LIMIT
        self._xu = 0.0
        self._xu_for = -1.0

    def set_friction(self, mu: float) -> None:
        """The axles' friction limits Φ_max for the road friction μ (no effect if linear)."""
        if self.saturating:
            self.pmax_f = mu * self.fz_f
            self.pmax_r = mu * self.fz_r

    def linear_bound(self, usage: float) -> float:
        """x_u: an axle uses at most `usage` of its grip while its linear force C·|α| is at most
        x_u·Φ_max (tanh: atanh u; brush: 3·(1 − (1 − u)^(1/3)); linear: no bound)."""
        return self._xu if usage == self._xu_for else self._linear_bound(usage)

    def _linear_bound(self, usage: float) -> float:
        k = self.saturating_kind
        xu = NO_LIMIT if k == 0 else _unit_slip(k, usage)
        self._xu = xu
        self._xu_for = usage
        return xu

    def slip_at(self, phi: float, c: float, phimax: float) -> float:
        """The slip [rad] at which the tire gives Φ = `phi` (the inverse of T2, T6 on the
        rising branch); beyond _SLIP_USAGE_MAX of Φ_max, the slip there (the least slip that
        gives about the whole grip)."""
        k = self.saturating_kind
        if k == 0:
            return phi / c
        u = (phi if phi >= 0.0 else -phi) / phimax
        if u > _SLIP_USAGE_MAX:
            u = _SLIP_USAGE_MAX
        a = _unit_slip(k, u) * phimax / c
        return a if phi >= 0.0 else -a

    def set_inertia(self, s: float) -> None:
        """The yaw inertia I_z = s·I_z0 (s > 0)."""
        self.s_inertia = s
        self.gi = self.gi0 / s

    def step(
        self,
        vy: float,
        r: float,
        w: list[float],
        cf: float,
        cr: float,
        dp: float,
        delta: float,
        vprev: float,
        vx: float,
        h: float,
        in_d: float,
        in_w: float,
    ) -> tuple[float, float]:
        """One step h of the state [v_y, r] (returned) and of its sensitivity W (in place:
        `w` = [∂v_y/∂C_f, ∂v_y/∂C_r, ∂v_y/∂s_I, ∂r/∂C_f, ∂r/∂C_r, ∂r/∂s_I]), (M1)–(M4)."""
        lf = self.lf
        lr = self.lr
        gm = self.gm
        gi = self.gi
        dsl = delta - dp
        ua = dp - in_d * dsl
        dmid = ua + 0.5 * dsl
        vm = vprev + in_w * (vx - vprev)
        ivm = 1.0 / vm
        tire = self.tire
        phf, kf, _, _ = tire(ua - (vy + lf * r) * ivm, cf, self.pmax_f)
        phr, kr, _, _ = tire((lr * r - vy) * ivm, cr, self.pmax_r)
        f0 = gm * (phf + phr) - vm * r
        f1 = gi * (lf * phf - lr * phr)
        mom = (lr * kr - lf * kf) * ivm
        a00 = -gm * (kf + kr) * ivm
        a01 = gm * mom - vm
        a10 = gi * mom
        a11 = -gi * (lf * lf * kf + lr * lr * kr) * ivm
        hs = h
        tau = (a00 + a11) * hs
        dlt = (a00 * a11 - a01 * a10) * hs * hs
        k = 0
        while (
            tau > _TR_MAX or tau < -_TR_MAX or dlt > _DET_MAX or dlt < -_DET_MAX
        ) and k < _MAX_HALVINGS:
            hs *= 0.5
            tau *= 0.5
            dlt *= 0.25
            k += 1
        s0, s1, t0, t1, e0, e1 = phi_series(tau, dlt, hs, k)
        psi1 = hs * s1
        gam1 = hs * t1
        phi1 = hs * e1
        q00 = s0 + psi1 * a00
        q01 = psi1 * a01
        q10 = psi1 * a10
        q11 = s0 + psi1 * a11
        bs = kf * dsl / h
        bs0 = gm * bs
        bs1 = gi * lf * bs
        dvy = q00 * f0 + q01 * f1 + t0 * bs0 + gam1 * (a00 * bs0 + a01 * bs1)
        dr = q10 * f0 + q11 * f1 + t0 * bs1 + gam1 * (a10 * bs0 + a11 * bs1)
        # (M4): ∂Φ/∂C at the mid-step slips
        vym = vy + 0.5 * dvy
        rmd = r + 0.5 * dr
        pf, _, sf, _ = tire(dmid - (vym + lf * rmd) * ivm, cf, self.pmax_f)
        pr, _, sr, _ = tire((lr * rmd - vym) * ivm, cr, self.pmax_r)
        f00 = e0 + phi1 * a00
        f01 = phi1 * a01
        f10 = phi1 * a10
        f11 = e0 + phi1 * a11
        gil = gi * lf
        gir = gi * lr
        wv = w[0]
        wr = w[3]
        w[0] = f00 * wv + f01 * wr + sf * (q00 * gm + q01 * gil)
        w[3] = f10 * wv + f11 * wr + sf * (q10 * gm + q11 * gil)
        wv = w[1]
        wr = w[4]
        w[1] = f00 * wv + f01 * wr + sr * (q00 * gm - q01 * gir)
        w[4] = f10 * wv + f11 * wr + sr * (q10 * gm - q11 * gir)
        g1 = -(gil * pf - gir * pr) / self.s_inertia
        wv = w[2]
        wr = w[5]
        w[2] = f00 * wv + f01 * wr + q01 * g1
        w[5] = f10 * wv + f11 * wr + q11 * g1
        return vy + dvy, r + dr
