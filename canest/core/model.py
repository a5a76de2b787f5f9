"""The linear 2-DOF bicycle model, paper eqs (1)–(7), with Python floats.

Symbols and units: v_y lateral velocity [m/s] (the paper's ẏ), r yaw rate [rad/s] (ψ̇),
V_x longitudinal speed [m/s], δ front-wheel angle [rad], C_f, C_r cornering stiffness per tire
[N/rad] (two tires per axle, hence the factor 2), m [kg], I_z [kg·m²], l_f, l_r [m].

These functions are the reference the simulator's plant integrates and the tests check by hand;
the estimators inline the same expressions in their steps (no call overhead, no tuples).
"""

from __future__ import annotations


def slip_angles(
    vy: float, r: float, vx: float, delta: float, lf: float, lr: float
) -> tuple[float, float]:
    """Front and rear slip angles [rad], eqs (3), (4).

    α_f = δ − (v_y + l_f·r)/V_x        (3)
    α_r = −(v_y − l_r·r)/V_x           (4)
    """
    return delta - (vy + lf * r) / vx, -(vy - lr * r) / vx


def lateral_forces(
    vy: float, r: float, vx: float, delta: float, cf: float, cr: float, lf: float, lr: float
) -> tuple[float, float]:
    """Axle lateral forces [N], eqs (3), (4): F_yf = 2·C_f·α_f, F_yr = 2·C_r·α_r."""
    af, ar = slip_angles(vy, r, vx, delta, lf, lr)
    return 2.0 * cf * af, 2.0 * cr * ar


def derivatives(
    vy: float,
    r: float,
    vx: float,
    delta: float,
    cf: float,
    cr: float,
    m: float,
    iz: float,
    lf: float,
    lr: float,
) -> tuple[float, float]:
    """(v̇_y [m/s²], ṙ [rad/s²]) from eqs (1), (2).

    m·(v̇_y + V_x·r) = F_yf + F_yr      (1)
    I_z·ṙ = l_f·F_yf − l_r·F_yr         (2)
    """
    fyf, fyr = lateral_forces(vy, r, vx, delta, cf, cr, lf, lr)
    return (fyf + fyr) / m - vx * r, (lf * fyf - lr * fyr) / iz


def state_matrices(
    vx: float, cf: float, cr: float, m: float, iz: float, lf: float, lr: float
) -> tuple[float, float, float, float, float, float]:
    """(M11, M12, M21, M22, N1, N2) of ẋ = M·x + N·δ, x = [v_y, r], eqs (5)–(7).

    M = [[−2(C_f + C_r)/(m·V_x),          −(V_x + 2(l_f·C_f − l_r·C_r)/(m·V_x))],
         [−2(l_f·C_f − l_r·C_r)/(I_z·V_x), −2(l_f²·C_f + l_r²·C_r)/(I_z·V_x)]]     (6)
    N = [2·C_f/m, 2·l_f·C_f/I_z]                                                  (7)
    """
    m11 = -2.0 * (cf + cr) / (m * vx)
    m12 = -(vx + 2.0 * (lf * cf - lr * cr) / (m * vx))
    m21 = -2.0 * (lf * cf - lr * cr) / (iz * vx)
    m22 = -2.0 * (lf * lf * cf + lr * lr * cr) / (iz * vx)
    return m11, m12, m21, m22, 2.0 * cf / m, 2.0 * lf * cf / iz


def lateral_acceleration(
    vy: float,
    r: float,
    vx: float,
    delta: float,
    cf: float,
    cr: float,
    m: float,
    lf: float,
    lr: float,
) -> float:
    """a_y [m/s²] an accelerometer at the centre of gravity measures.

    a_y = v̇_y + V_x·r = (F_yf + F_yr)/m      (8), with ERRATA 1 (ψ̇, not ψ̈)
    """
    fyf, fyr = lateral_forces(vy, r, vx, delta, cf, cr, lf, lr)
    return (fyf + fyr) / m
