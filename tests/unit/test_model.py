"""The bicycle model, paper eqs (1)–(8), against numbers worked out by hand.

Hand case (round numbers so that every line can be checked on paper):
  v_y = 0.1 m/s, r = 0.2 rad/s, V_x = 10 m/s, δ = 0.05 rad,
  l_f = 1 m, l_r = 2 m, m = 1000 kg, I_z = 2000 kg·m², C_f = 1000 N/rad, C_r = 2000 N/rad.
"""

from __future__ import annotations

import math

import pytest

from canest.core.model import (
    derivatives,
    lateral_acceleration,
    lateral_forces,
    slip_angles,
    state_matrices,
)
from canest.core.params import DEG, Vehicle
from canest.sim.plant import Plant

VY, R, VX, DELTA = 0.1, 0.2, 10.0, 0.05
LF, LR, M, IZ = 1.0, 2.0, 1000.0, 2000.0
CF, CR = 1000.0, 2000.0


def test_slip_angles_eqs_3_4() -> None:
    # α_f = δ − (v_y + l_f·r)/V_x = 0.05 − (0.1 + 0.2)/10 = 0.02
    # α_r = −(v_y − l_r·r)/V_x = −(0.1 − 0.4)/10 = 0.03
    af, ar = slip_angles(VY, R, VX, DELTA, LF, LR)
    assert af == pytest.approx(0.02, abs=1e-15)
    assert ar == pytest.approx(0.03, abs=1e-15)


def test_lateral_forces_eqs_3_4_two_tires_per_axle() -> None:
    # F_yf = 2·C_f·α_f = 2·1000·0.02 = 40 N;  F_yr = 2·C_r·α_r = 2·2000·0.03 = 120 N
    fyf, fyr = lateral_forces(VY, R, VX, DELTA, CF, CR, LF, LR)
    assert fyf == pytest.approx(40.0, rel=1e-12)
    assert fyr == pytest.approx(120.0, rel=1e-12)


def test_derivatives_eqs_1_2() -> None:
    # (1) v̇_y = (F_yf + F_yr)/m − V_x·r = 160/1000 − 10·0.2 = −1.84 m/s²
    # (2) ṙ = (l_f·F_yf − l_r·F_yr)/I_z = (40 − 240)/2000 = −0.1 rad/s²
    dvy, dr = derivatives(VY, R, VX, DELTA, CF, CR, M, IZ, LF, LR)
    assert dvy == pytest.approx(-1.84, rel=1e-12)
    assert dr == pytest.approx(-0.1, rel=1e-12)


def test_state_matrices_eqs_5_6_7() -> None:
    # M11 = −2(1000 + 2000)/(1000·10) = −0.6
    # M12 = −(10 + 2(1·1000 − 2·2000)/(1000·10)) = −(10 − 0.6) = −9.4
    # M21 = −2(1000 − 4000)/(2000·10) = 0.3
    # M22 = −2(1·1000 + 4·2000)/(2000·10) = −0.9
    # N1 = 2·1000/1000 = 2,  N2 = 2·1·1000/2000 = 1
    m11, m12, m21, m22, n1, n2 = state_matrices(VX, CF, CR, M, IZ, LF, LR)
    assert (m11, m12, m21, m22, n1, n2) == pytest.approx(
        (-0.6, -9.4, 0.3, -0.9, 2.0, 1.0), rel=1e-12
    )
    # (5) ẋ = M·x + N·δ = [−0.06 − 1.88 + 0.1, 0.03 − 0.18 + 0.05] = [−1.84, −0.1], as (1), (2)
    assert m11 * VY + m12 * R + n1 * DELTA == pytest.approx(-1.84, rel=1e-12)
    assert m21 * VY + m22 * R + n2 * DELTA == pytest.approx(-0.1, rel=1e-12)


def test_lateral_acceleration_eq_8_uses_yaw_rate() -> None:
    # ERRATA 1: a_y = v̇_y + V_x·ψ̇ = −1.84 + 10·0.2 = 0.16 m/s² = (F_yf + F_yr)/m
    ay = lateral_acceleration(VY, R, VX, DELTA, CF, CR, M, LF, LR)
    assert ay == pytest.approx(0.16, rel=1e-12)
    dvy, dr = derivatives(VY, R, VX, DELTA, CF, CR, M, IZ, LF, LR)
    assert ay == pytest.approx(dvy + VX * R, rel=1e-12)
    # the printed reading v̇_y + V_x·ψ̈ would give −1.84 + 10·(−0.1) = −2.84: not what we return
    assert ay != pytest.approx(dvy + VX * dr, rel=1e-3)


def test_units_n_per_deg_against_n_per_rad() -> None:
    # 1 N/deg = 180/π N/rad ≈ 57.2958 N/rad; the plant takes N/deg per tire.
    assert pytest.approx(57.29577951308232, rel=1e-15) == 1.0 / DEG
    v = Vehicle()
    plant = Plant(v)
    plant.vy, plant.r = VY, R
    cf_deg, cr_deg = 1400.0, 1745.0
    ay = plant.accel(VX, DELTA, cf_deg, cr_deg)
    expect = lateral_acceleration(
        VY, R, VX, DELTA, cf_deg * 180.0 / math.pi, cr_deg * 180.0 / math.pi, v.m, v.lf, v.lr
    )
    assert ay == pytest.approx(expect, rel=1e-12)
    # Reading N/deg as N/rad would give a 57× smaller force
    wrong = lateral_acceleration(VY, R, VX, DELTA, cf_deg, cr_deg, v.m, v.lf, v.lr)
    assert abs(ay / wrong) == pytest.approx(1.0 / DEG, rel=1e-12)


def _steady(delta: float, vx: float, cf_deg: float, cr_deg: float, seconds: float = 10.0) -> Plant:
    plant = Plant(Vehicle())
    dt = 0.001
    for _ in range(int(seconds / dt)):
        plant.step(dt, vx, delta, cf_deg, cr_deg)
    return plant


def test_left_steer_gives_positive_yaw_rate_and_lateral_acceleration() -> None:
    plant = _steady(0.5 * DEG, 15.0, 977.4, 1222.0, seconds=3.0)
    assert plant.r > 0.0
    assert plant.ay > 0.0
    right = _steady(-0.5 * DEG, 15.0, 977.4, 1222.0, seconds=3.0)
    assert right.r == pytest.approx(-plant.r, rel=1e-12)
    assert right.ay == pytest.approx(-plant.ay, rel=1e-12)


@pytest.mark.parametrize("vx", [5.0, 10.0, 25.0])
def test_rk4_steady_state_matches_analytic_yaw_gain(vx: float) -> None:
    # Steady state of (5): r/δ = V_x/(L + K·V_x²), K = m/L·(l_r/C_αf − l_f/C_αr) [rad/(m/s²)],
    # C_α = 2·C per axle in N/rad; rear slip α_r = m·l_f·a_y/(L·C_αr), v_y = l_r·r − V_x·α_r.
    v = Vehicle()
    cf_deg, cr_deg = 1400.0, 1745.0
    caf, car = 2.0 * cf_deg / DEG, 2.0 * cr_deg / DEG
    wheelbase = v.lf + v.lr
    k_us = v.m / wheelbase * (v.lr / caf - v.lf / car)
    delta = 1.0 * DEG
    r_ss = vx / (wheelbase + k_us * vx * vx) * delta
    vy_ss = v.lr * r_ss - vx * v.m * v.lf * (vx * r_ss) / (wheelbase * car)
    plant = _steady(delta, vx, cf_deg, cr_deg)
    assert plant.r == pytest.approx(r_ss, rel=1e-9)
    assert plant.vy == pytest.approx(vy_ss, rel=1e-7, abs=1e-12)
    assert plant.ay == pytest.approx(vx * r_ss, rel=1e-9)  # steady: v̇_y = 0, a_y = V_x·r
