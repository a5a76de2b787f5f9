"""The steering-angle offset: what the steering sensor reads when the front wheels point straight.

A real car's steering-angle sensor is rarely zeroed to the wheels' straight-ahead: an offset of
1–3° at the steering wheel (alignment, a sensor re-fitted or zeroed off-centre, the steering
needed on a crowned road) is common, and openpilot learns one on every car. The bicycle takes δ
as given, so an offset δ_0 is a steady slip of the front axle: the model then claims a steady
turn the car does not make, and v_y is off by about V·δ_0·C_f/(C_f + C_r) (at 2° of steering
wheel, 20 m/s: 0.03 m/s; on the multibody plant's track, 0.11 → 0.39 m/s RMS).

In steady driving, whatever the tire (its linear range), the bicycle gives (Gillespie, eq 6-9;
Rajamani §3.3):

  δ = L·r/V + K·a_y,   a_y = V·r                                                   (D1)

with K the steady-state understeer gradient [rad/(m/s²)]. With the measured steering δ_m = δ +
δ_0 and yaw rate r_m = r + b_r this is linear in θ = [δ_0, K, b_r] (K·V·b_r, second order, left
out):

  y = δ_m − L·r_m/V = δ_0 + K·V·r_m − (L/V)·b_r + n,   regressor φ = [1, V·r_m, −L/V]   (D2)

The gyro's bias is the tracker's own nuisance parameter, not the learner's b̂_r: the learner
fits its bias through the model, which is driven by the steering, so on a straight at a
steady speed it takes an offset for a bias (both read as a steady yaw rate) and, fed back
here, would hide the offset from (D2). At one speed δ_0 and b_r are one direction of θ
(their priors split it, and its σ says so); speeds that change separate them.

fused by a scalar Kalman update on each steady sample. A straight shows δ_0 alone, a steady turn
δ_0 + K·a_y; turns both ways separate them. The relation's error n (road crown and bank, a
transient not quite over, roll and compliance steer) is coloured over `steer_tau`, so each
sample counts as σ²·τ/h (as the learner's (L6)). A sample is steady while r_m and δ_m stay
within `steer_steady_r`, `steer_steady_d` of their low-passes over 1 s, V ≥ `steer_v_min`
(L·r_m/V's noise grows as 1/V), |V·r_m| ≤ `steer_ay_max` (the tires linear: K grows at the limit)
and |a_x| ≤ `steer_ax_max` (load transfer). θ random-walks slowly (`steer_q`, `steer_q_k`).

What the estimator does with it: δ_m − δ_c is the steering every other part sees, with the
correction δ_c = δ̂_0 once δ_0 is known, 0 before: known once its σ is below
`steer_known_std` and steady straights (|V·r_m| ≤ `steer_straight_ay`) have lasted
`steer_straight_time`. Before a straight has shown δ_0 apart from K, turns to one side alone
(a circle at changing speed) extrapolate it to a_y = 0, and the first steady turn can move δ̂_0
by a degree of steering wheel: a learner fed that would settle its stiffness on it (on the
paper's Test#2, 0.1° of steering wheel is 1–5 % of C). The observer's σ of
v_y carries the correction's error, σ²_δ = P_δδ + (δ̂_0 − δ_c)² (V·C_f/(C_f + C_r)·σ_δ, its
(O7)).
"""

from __future__ import annotations

import math

from canest.core.params import EkfTuning

_LP_TAU = 1.0  # s, the low-passes the steadiness is judged against


class SteerOffset:
    """Owns θ = [δ_0, K, b_r] [rad, rad/(m/s²), rad/s], its covariance and the steadiness
    low-passes."""

    def __init__(self, tu: EkfTuning, h: float, wheelbase: float) -> None:
        self.tu = tu
        self.h = h
        self.wb = wheelbase
        self.enabled = tu.learn_steer_offset
        self.lp_a = 1.0 - math.exp(-h / _LP_TAU)
        self.r_var = tu.steer_sigma * tu.steer_sigma * max(1.0, tu.steer_tau / h)
        self.q_d = tu.steer_q * h
        self.q_k = tu.steer_q_k * h
        self.q_b = tu.q_br * h
        self.n_straight_min = round(tu.steer_straight_time / h)
        self.reset()

    def reset(self) -> None:
        """Back to the prior: δ_0 = 0 with `steer_offset0_std`, K = 0 with `steer_k0_std`."""
        tu = self.tu
        self.offset = 0.0
        self.correction = 0.0
        self.known = False
        self.n_straight = 0
        self.k = 0.0
        self.bias = 0.0
        self.p_dd = tu.steer_offset0_std * tu.steer_offset0_std
        self.p_dk = self.p_db = self.p_kb = 0.0
        self.p_kk = tu.steer_k0_std * tu.steer_k0_std
        self.p_bb = tu.br0_std * tu.br0_std
        self.restart()

    def restart(self) -> None:
        """The steadiness test starts again (after a hold); θ is kept."""
        self.lp_r = 0.0
        self.lp_d = 0.0
        self.n_lp = 0

    def restore(self, offset: float, var: float) -> None:
        """Start from a persisted offset and its variance (K's prior as at reset): known
        again (its straights were seen before the restart) if its σ, at least half of
        `steer_known_std` (a sensor re-zeroed meanwhile is followed within seconds), says so.
        Ignored outside |offset| ≤ `steer_offset_max` or for a variance that is not positive
        and finite."""
        tu = self.tu
        lim = tu.steer_offset_max
        if not (self.enabled and -lim <= offset <= lim and 0.0 < var < 1.0):
            return
        lo = 0.25 * tu.steer_known_std * tu.steer_known_std
        hi = tu.steer_offset0_std * tu.steer_offset0_std
        self.offset = offset
        self.p_dd = min(max(var, lo), hi)
        self.p_dk = self.p_db = 0.0
        self.known = self.p_dd < tu.steer_known_std * tu.steer_known_std
        self._publish()

    @property
    def var_correction(self) -> float:
        """The variance of the correction's error δ_0 − δ_c [rad²]; 0 while not learning (the
        steering is then taken as zeroed, as the estimator did before it learned δ_0)."""
        if not self.enabled:
            return 0.0
        e = self.offset - self.correction
        return self.p_dd + e * e

    def _publish(self) -> None:
        tu = self.tu
        if (
            not self.known
            and self.p_dd < tu.steer_known_std * tu.steer_known_std
            and self.n_straight >= self.n_straight_min
        ):
            self.known = True
        if self.known:
            self.correction = self.offset
            return
        # not known yet: shrunk towards 0 by `steer_shrink`·σ (soft threshold)
        d = self.offset
        m = tu.steer_shrink * math.sqrt(self.p_dd)
        self.correction = d - m if d > m else d + m if d < -m else 0.0

    def update(self, delta: float, r: float, v: float, ax: float) -> None:
        """One step h: δ_m [rad, front wheel], r_m [rad/s, as measured], V [m/s], a_x [m/s²]."""
        tu = self.tu
        if not self.enabled:
            return
        self.p_dd += self.q_d
        self.p_kk += self.q_k
        self.p_bb += self.q_b
        if self.n_lp == 0:
            self.lp_r = r
            self.lp_d = delta
        self.lp_r += self.lp_a * (r - self.lp_r)
        self.lp_d += self.lp_a * (delta - self.lp_d)
        self.n_lp += 1
        dr = r - self.lp_r
        dd = delta - self.lp_d
        ay = v * r
        steady = (
            self.n_lp * self.h >= _LP_TAU
            and v >= tu.steer_v_min
            and -tu.steer_steady_r <= dr <= tu.steer_steady_r
            and -tu.steer_steady_d <= dd <= tu.steer_steady_d
            and -tu.steer_ay_max <= ay <= tu.steer_ay_max
            and -tu.steer_ax_max <= ax <= tu.steer_ax_max
        )
        if not steady:
            return
        if -tu.steer_straight_ay <= ay <= tu.steer_straight_ay:
            self.n_straight += 1
        # (D2): ν = y − φ·θ, φ = [1, V·r_m, −L/V], S = φ·P·φᵀ + R, gain P·φᵀ/S
        x = ay
        z = -self.wb / v
        nu = delta - self.wb * r / v - self.offset - self.k * x - self.bias * z
        u0 = self.p_dd + self.p_dk * x + self.p_db * z
        u1 = self.p_dk + self.p_kk * x + self.p_kb * z
        u2 = self.p_db + self.p_kb * x + self.p_bb * z
        s = u0 + u1 * x + u2 * z + self.r_var
        g0 = u0 / s
        g1 = u1 / s
        g2 = u2 / s
        self.offset += g0 * nu
        self.k += g1 * nu
        self.bias += g2 * nu
        self.p_dd -= g0 * u0
        self.p_dk -= g0 * u1
        self.p_db -= g0 * u2
        self.p_kk -= g1 * u1
        self.p_kb -= g1 * u2
        self.p_bb -= g2 * u2
        if self.p_dd < 1e-14:
            self.p_dd = 1e-14
        lim = tu.steer_offset_max
        if self.offset > lim:
            self.offset = lim
        elif self.offset < -lim:
            self.offset = -lim
        self._publish()
