"""The axle tire: lateral force against slip angle, linear or saturating (brush or tanh).

Units ("stiffness units", the paper's): the stiffness C is N/deg per tire, and an axle's force
is F = (2/DEG)·Φ [N] with Φ in N/deg·rad, so that for the linear tire Φ = C·α (eqs (3), (4)).
The saturation is the axle's friction limit Φ_max = μ·F_z·DEG/2 (F_z the axle load [N]).

Brush tire with a parabolic pressure distribution (Fiala 1954; Pacejka, "Tire and Vehicle
Dynamics", 3rd ed., §3.2.2), with the slip u normalised to the sliding slip α_sl = 3Φ_max/C:

  u = C·|α|/(3·Φ_max)                                        (T1)
  Φ = Φ_max·(1 − (1 − u)³)·sgn α           for u < 1,  Φ_max·sgn α beyond       (T2)
    = C·α − C²·α|α|/(3Φ_max) + C³·α³/(27Φ_max²)   (the usual polynomial form)
  ∂Φ/∂α     = C·(1 − u)²                   the effective (local) stiffness     (T3)
  ∂Φ/∂C     = α·(1 − u)²                                                        (T4)
  ∂Φ/∂Φ_max = 1 − (1 − u)²·(1 + 2u)        0 in the linear range, 1 sliding     (T5)

The force is odd in α and saturates at Φ_max; (T3)–(T5) are exact derivatives of (T2).

The tanh tire, a smooth saturation that follows the Magic Formula's pure-slip curve
D·sin(C·atan(B·α)) for the usual lateral shape factor C ≈ 1.3–1.4 to within ~1 % of D up to
its peak (x = BCα: at x = 0.5, 1, 2: 0.461, 0.758, 0.955 against tanh 0.462, 0.762, 0.964),
where the brush tire lies up to 8 % of D below it (0.421, 0.704, 0.963):

  x = C·α/Φ_max,  t = tanh x,  Φ = Φ_max·t                                  (T6)
  ∂Φ/∂α = C·(1 − t²),  ∂Φ/∂C = α·(1 − t²),  ∂Φ/∂Φ_max = t − x·(1 − t²)          (T7)

Both tires are exactly linear for Φ_max = NO_LIMIT (the linear tire: Φ = C·α). The usage of an
axle is |Φ|/Φ_max, the share of the available grip in use.
"""

from __future__ import annotations

import math

NO_LIMIT = math.inf
"""Φ_max of the linear tire (no friction limit)."""


def brush(alpha: float, c: float, phimax: float) -> tuple[float, float, float, float]:
    """(Φ, ∂Φ/∂α, ∂Φ/∂C, ∂Φ/∂Φ_max) of (T1)–(T5) at slip `alpha` [rad].

    `c` [N/deg per tire] > 0, `phimax` [N/deg·rad] > 0 (`NO_LIMIT`: the linear tire).
    """
    a = alpha if alpha >= 0.0 else -alpha
    u = c * a / (3.0 * phimax)
    if u >= 1.0:
        return (phimax if alpha >= 0.0 else -phimax), 0.0, 0.0, (1.0 if alpha >= 0.0 else -1.0)
    w = 1.0 - u
    w2 = w * w
    phi = c * a if phimax == NO_LIMIT else phimax * (1.0 - w2 * w)
    dmax = 1.0 - w2 * (1.0 + 2.0 * u)
    if alpha < 0.0:
        return -phi, c * w2, alpha * w2, -dmax
    return phi, c * w2, alpha * w2, dmax


def tanh_tire(alpha: float, c: float, phimax: float) -> tuple[float, float, float, float]:
    """(Φ, ∂Φ/∂α, ∂Φ/∂C, ∂Φ/∂Φ_max) of (T6), (T7) at slip `alpha` [rad]."""
    if phimax == NO_LIMIT:
        return c * alpha, c, alpha, 0.0
    x = c * alpha / phimax
    if x > 20.0 or x < -20.0:
        return (phimax if x > 0.0 else -phimax), 0.0, 0.0, (1.0 if x > 0.0 else -1.0)
    t = math.tanh(x)
    q = 1.0 - t * t
    return phimax * t, c * q, alpha * q, t - x * q
