"""The road-change detector: a GLR test on the learner's innovations in the direction of a
common-mode stiffness jump C → (1 + ε)·C (a change of road surface).

Such a jump changes each output by ε·g, with g = C_f·ψ_f + C_r·ψ_r its stiffness regressors
(the learner's `g_r`, `g_a`). With the innovations ν (clipped to ±c·√S against spikes),
their variances S (which include the learner's noise inflation, so a model the car does not
fit raises S instead of the statistic) and λ = e^{−h/τ}, summed over both measurements:

  Z ← λ·Z + Σ g·ν/S,   J ← λ·J + Σ g²/S,   J2 ← λ²·J2 + Σ g²/S                      (D1)
  ε̂ = Z/J,   GLR statistic Z²/J2 ~ χ²(1) without a change                               (D2)

A change is declared when Z² > threshold·J2 and |ε̂| > ε_min (D3); the statistic then starts
afresh. The test runs only while the learner learns (excited, tires in their linear range), so
neither a straight nor a tire at its limit can fire it.
"""

from __future__ import annotations

import math

from canest.core.params import EkfTuning


class ChangeDetector:
    """Owns the test statistic; `update` returns the estimated relative jump, or 0.0."""

    def __init__(self, tu: EkfTuning, h: float) -> None:
        self.lam = math.exp(-h / tu.cd_tau)
        self.lam2 = self.lam * self.lam
        self.threshold = tu.cd_threshold
        self.min_jump = tu.cd_min_jump
        self.clip2 = tu.cd_clip * tu.cd_clip
        self.changes = 0  # detections since reset (diagnostic)
        self.reset()

    def reset(self) -> None:
        """Start the test afresh."""
        self.z = 0.0
        self.j = 0.0
        self.j2 = 0.0

    def update(
        self, nu_r: float, s_r: float, g_r: float, nu_a: float, s_a: float, g_a: float
    ) -> float:
        """(D1)–(D3) with one step's innovations; ε̂ on a detection, else 0."""
        c2 = self.clip2
        nis = nu_r * nu_r / s_r
        if nis > c2:
            nu_r *= math.sqrt(c2 / nis)
        nis = nu_a * nu_a / s_a
        if nis > c2:
            nu_a *= math.sqrt(c2 / nis)
        wr = g_r / s_r
        wa = g_a / s_a
        inc = wr * g_r + wa * g_a
        z = self.lam * self.z + wr * nu_r + wa * nu_a
        j = self.lam * self.j + inc
        j2 = self.lam2 * self.j2 + inc
        if z * z > self.threshold * j2 and (z if z >= 0.0 else -z) > self.min_jump * j:
            self.changes += 1
            self.reset()
            return z / j
        self.z = z
        self.j = j
        self.j2 = j2
        return 0.0
