"""Cramér–Rao bounds for C_f, C_r from r and a_y over a window of a scenario (numpy, offline).

Output-error model: the true bicycle model (exact nominal), parameters θ = [C_f, C_r, v_y(t0),
r(t0)] and optionally the biases [b_r, b_ay], white measurement noise (the `realistic` level by
default, per 1 kHz sample). The Fisher information is J = Σ_k (∂y_k/∂θ)ᵀ R⁻¹ (∂y_k/∂θ), with the
sensitivities ∂x/∂θ integrated along the true trajectory; the bound on the relative std is
√(J⁻¹)_ii / θ_i. This is the floor for any unbiased estimator using that window alone.

    python tools/ekf_crb.py                 # test1 segments' last 10 s and test2 windows
    python tools/ekf_crb.py --window 3      # 3 s windows (what t10 ≤ 3 s has to work with)
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from canest.core.params import DEG, Params
from canest.sim.scenarios import get_scenario


def fisher(
    scenario: str,
    t0: float,
    t1: float,
    biases: bool,
    inertia: bool = False,
    r_sigma: float = 0.005,
    ay_sigma: float = 0.05,
    dt: float = 0.001,
) -> np.ndarray:
    """The covariance bound J⁻¹ over [t0, t1) at 1 kHz sampling (constant noise density) of
    θ = [ln C_f, ln C_r, (ln I_z if `inertia`), v_y(t0), r(t0), (b_r, b_ay if `biases`)]."""
    p = Params().with_exact_nominal()
    v = p.vehicle
    sc = get_scenario(scenario, v)
    gm, gi = 2.0 / (v.m * DEG), 2.0 / (v.iz * DEG)
    lf, lr = v.lf, v.lr
    # True trajectory from t = 0 (the plant's RK4 at 1 ms), then sensitivities in the window.
    n0, n1 = round(t0 / dt), round(t1 / dt)
    x = np.zeros(2)
    ni = 1 if inertia else 0
    iv0 = 2 + ni  # index of v_y(t0)
    npar = iv0 + 2 + (2 if biases else 0)
    S = np.zeros((2, npar))
    J = np.zeros((npar, npar))

    def f(x: np.ndarray, t: float) -> np.ndarray:
        vx = sc.vx(t)
        d = sc.steer(t) / sc.steering_ratio
        cf, cr = sc.road(t)
        af = d - (x[0] + lf * x[1]) / vx
        ar = (lr * x[1] - x[0]) / vx
        return np.array([gm * (cf * af + cr * ar) - vx * x[1], gi * (lf * cf * af - lr * cr * ar)])

    rinv = np.diag([1.0 / r_sigma**2, 1.0 / ay_sigma**2])
    for k in range(n1):
        t = k * dt
        if k == n0:
            S[:] = 0.0
            S[0, iv0] = 1.0  # ∂x/∂v_y(t0)
            S[1, iv0 + 1] = 1.0  # ∂x/∂r(t0)
        if k >= n0:
            vx = sc.vx(t)
            d = sc.steer(t) / sc.steering_ratio
            cf, cr = sc.road(t)
            af = d - (x[0] + lf * x[1]) / vx
            ar = (lr * x[1] - x[0]) / vx
            mom = (lr * cr - lf * cf) / vx
            A = np.array(
                [
                    [-gm * (cf + cr) / vx, gm * mom - vx],
                    [gi * mom, -gi * (lf * lf * cf + lr * lr * cr) / vx],
                ]
            )
            Hx = np.array([[0.0, 1.0], [A[0, 0], A[0, 1] + vx]])
            Hth = np.zeros((2, npar))
            Hth[1, 0] = gm * af * cf  # relative parameters: ∂/∂ln C
            Hth[1, 1] = gm * ar * cr
            if biases:
                Hth[0, iv0 + 2] = 1.0
                Hth[1, iv0 + 3] = 1.0
            D = Hx @ S + Hth
            J += D.T @ rinv @ D
            # Ṡ = A·S + ∂f/∂θ (Euler at 1 ms is plenty for a bound)
            fth = np.zeros((2, npar))
            fth[0, 0] = gm * af * cf
            fth[1, 0] = gi * lf * af * cf
            fth[0, 1] = gm * ar * cr
            fth[1, 1] = -gi * lr * ar * cr
            if inertia:
                fth[1, 2] = -gi * (lf * cf * af - lr * cr * ar)  # ∂ṙ/∂ln I_z = −ṙ
            S = S + dt * (A @ S + fth)
        # RK4 on the true state
        k1 = f(x, t)
        k2 = f(x + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = f(x + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = f(x + dt * k3, t + dt)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.linalg.inv(J)


def crb(
    scenario: str,
    t0: float,
    t1: float,
    biases: bool,
    r_sigma: float = 0.005,
    ay_sigma: float = 0.05,
    dt: float = 0.001,
) -> tuple[float, float]:
    """Relative CRB std (C_f, C_r) over [t0, t1) at 1 kHz sampling (constant noise density)."""
    cov = fisher(scenario, t0, t1, biases, False, r_sigma, ay_sigma, dt)
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


def crb_identifiable(scenario: str, t0: float, t1: float, biases: bool = True) -> dict[str, float]:
    """With m and I_z unknown (θ has ln I_z: the bound on (m0/m)·C and I_z/m for any m0):
    relative 1σ of C_f, C_r and I_z/m, and the 1σ of K_us [deg/g] by the delta method,
    K_us = a·(l_r/C_f − l_f/C_r), ∂K/∂ln C_f = −a·l_r/C_f, ∂K/∂ln C_r = a·l_f/C_r."""
    cov = fisher(scenario, t0, t1, biases, True)
    v = Params().vehicle
    sc = get_scenario(scenario, v)
    cf, cr = sc.road(0.5 * (t0 + t1))
    a = v.m * 9.80665 / (2.0 * (v.lf + v.lr))
    g = np.array([-a * v.lr / cf, a * v.lf / cr])
    k = a * (v.lr / cf - v.lf / cr)
    return {
        "cf": float(np.sqrt(cov[0, 0])),
        "cr": float(np.sqrt(cov[1, 1])),
        "iz_m": float(np.sqrt(cov[2, 2])),
        "k_us": float(np.sqrt(g @ cov[:2, :2] @ g)),
        "k_us_value": float(k),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=10.0, help="s, window length")
    a = ap.parse_args(argv)
    w = a.window
    print(f"CRB, relative 1σ [%], {w:g} s windows, realistic noise, exact nominal")
    print(
        f"{'window':24s} {'Cf':>6s} {'Cr':>6s} {'Cf+b':>6s} {'Cr+b':>6s}  (+b: biases unknown too)"
    )
    cases = [
        ("test1", "snow", 20.0),
        ("test1", "wet", 40.0),
        ("test1", "dry", 60.0),
        ("test2", "dry", 20.0),
        ("test2", "dry", 40.0),
        ("test2", "dry", 60.0),
    ]
    for scn, name, t1 in cases:
        cf, crr = crb(scn, t1 - w, t1, False)
        cfb, crb_ = crb(scn, t1 - w, t1, True)
        label = f"{scn} {name} [{t1 - w:g}, {t1:g})"
        print(f"{label:24s} {cf * 100:6.2f} {crr * 100:6.2f} {cfb * 100:6.2f} {crb_ * 100:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
