"""Baselines for a v_y estimate: what any figure of canest's v_y error must stand next to.

For one run (a simulator trace, or a replayed log's rows with a truth column), from the inputs
an estimator gets (measured r, a_y, V_x, front-wheel angle δ), three answers nobody would call
an estimator:
- `zero`:      v_y = 0;
- `open_loop`: the linear bicycle model (paper eqs 1–7) with a fixed stiffness, integrated from
               rest with the measured V_x and δ, no measurement used;
- `linear_kf`: a Kalman filter on the state [v_y, r] of the same model, updated with the
               measured r and a_y (a_y = (F_yf + F_yr)/m, eq 8), with the same fixed stiffness.
Their v_y RMS error, overall and where |a_y| (measured) < 4 m/s², is reported beside the
estimator's own (`vy_errors`). The first `SKIP_S` = 1 s is left out, as in the run reports.

Discretization: per step of length h with V_x and δ held, the RK4 transition of the linear
system, F = I + Ah + (Ah)²/2 + (Ah)³/6 + (Ah)⁴/24, G = (Ih + Ah²/2 + A²h³/6 + A³h⁴/24)·B, the
exact one to O(h⁵). Below `VX_MIN` the states are held (the model divides by V_x).

Pure numpy; the car is `BaselineCar` (the estimator's nominal m, I_z, l_f, l_r) and the
stiffness per tire [N/deg] either a constant (a log: the configuration's c0 or `--cf/--cr`) or
per sample (a simulated run: the plant's own stiffness truth, the strongest honest baseline).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from canest.core.params import Params
    from canest.sim.run import SimTrace

DEG = math.pi / 180.0
SKIP_S = 1.0  # s, left out at the start (as canest.sim.metrics.SKIP_S)
AY_LOW = 4.0  # m/s², the "linear range" mask: |a_y measured| below this
VX_MIN = 2.0  # m/s, below this the model is not stepped (as canest.core.params.Guards)
BASELINES = ("zero", "open_loop", "linear_kf")


@dataclass(frozen=True)
class BaselineCar:
    """The vehicle the baselines model (the estimator's nominal values)."""

    m: float  # kg
    iz: float  # kg·m²
    lf: float  # m
    lr: float  # m


@dataclass(frozen=True)
class KfTuning:
    """The linear KF's noise figures (white, continuous-time process noise; per-sample RMS
    measurement noise at `ref_dt`, scaled as R = σ²·ref_dt/dt like the simulator's sensors)."""

    q_vy: float = 0.3  # m/s² RMS per √s-density: model error on v̇_y
    q_r: float = 0.05  # rad/s² likewise on ṙ
    r_noise: float = 0.005  # rad/s at ref_dt (canest's realistic IMU)
    ay_noise: float = 0.05  # m/s² at ref_dt
    ref_dt: float = 0.001  # s
    vy0_std: float = 0.1  # m/s
    r0_std: float = 0.01  # rad/s


def _step_matrices(
    vx: float, cf: float, cr: float, car: BaselineCar, h: float
) -> tuple[float, float, float, float, float, float]:
    """(F11, F12, F21, F22, G1, G2) of x_{k+1} = F·x_k + G·δ_k; C in N/rad per tire."""
    m, iz, lf, lr = car.m, car.iz, car.lf, car.lr
    a11 = -2.0 * (cf + cr) / (m * vx) * h
    a12 = -(vx + 2.0 * (lf * cf - lr * cr) / (m * vx)) * h
    a21 = -2.0 * (lf * cf - lr * cr) / (iz * vx) * h
    a22 = -2.0 * (lf * lf * cf + lr * lr * cr) / (iz * vx) * h
    b1, b2 = 2.0 * cf / m * h, 2.0 * lf * cf / iz * h
    # Ah powers (2×2), then the series
    p11, p12, p21, p22 = a11, a12, a21, a22  # (Ah)¹
    f11, f12, f21, f22 = 1.0 + a11, a12, a21, 1.0 + a22
    s11, s12, s21, s22 = 1.0 + 0.5 * a11, 0.5 * a12, 0.5 * a21, 1.0 + 0.5 * a22  # Σ (Ah)^k/(k+1)!
    fact = 1.0
    for k in (2, 3, 4):
        p11, p12, p21, p22 = (
            p11 * a11 + p12 * a21,
            p11 * a12 + p12 * a22,
            p21 * a11 + p22 * a21,
            p21 * a12 + p22 * a22,
        )
        fact *= k
        f11 += p11 / fact
        f12 += p12 / fact
        f21 += p21 / fact
        f22 += p22 / fact
        if k < 4:
            s11 += p11 / (fact * (k + 1))
            s12 += p12 / (fact * (k + 1))
            s21 += p21 / (fact * (k + 1))
            s22 += p22 / (fact * (k + 1))
    return f11, f12, f21, f22, s11 * b1 + s12 * b2, s21 * b1 + s22 * b2


def _per_sample(x: npt.ArrayLike, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, dtype=float), (n,))


def open_loop(
    t: npt.ArrayLike,
    vx: npt.ArrayLike,
    delta: npt.ArrayLike,
    car: BaselineCar,
    cf: npt.ArrayLike,
    cr: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """(v_y, r) of the linear model integrated from rest with the inputs held per sample."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    n = tt.size
    v, d = _per_sample(vx, n), _per_sample(delta, n)
    kf, kr = _per_sample(cf, n) / DEG, _per_sample(cr, n) / DEG
    vy = np.zeros(n)
    r = np.zeros(n)
    y = q = 0.0
    for k in range(n):
        vy[k], r[k] = y, q
        if k + 1 < n:
            vk = float(v[k])
            if not (vk >= VX_MIN and math.isfinite(y + q)):
                continue
            f11, f12, f21, f22, g1, g2 = _step_matrices(
                vk, float(kf[k]), float(kr[k]), car, float(tt[k + 1] - tt[k])
            )
            dk = float(d[k])
            y, q = f11 * y + f12 * q + g1 * dk, f21 * y + f22 * q + g2 * dk
    return vy, r


def linear_kf(
    t: npt.ArrayLike,
    vx: npt.ArrayLike,
    delta: npt.ArrayLike,
    r_meas: npt.ArrayLike,
    ay_meas: npt.ArrayLike,
    car: BaselineCar,
    cf: npt.ArrayLike,
    cr: npt.ArrayLike,
    tuning: KfTuning | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(v_y, r) of a Kalman filter on [v_y, r] with fixed stiffness, fusing r and a_y.

    Each step: the update with the sample's r and a_y (H_r = [0, 1];
    H_ay = [−2(C_f + C_r)/(mV), −2(l_f·C_f − l_r·C_r)/(mV)], a_y = H_ay·x + 2C_f/m·δ), then
    the prediction to the next sample with Q = diag(q_vy², q_r²)·h.
    """
    tun = tuning or KfTuning()
    tt = np.asarray(t, dtype=float).reshape(-1)
    n = tt.size
    v, d = _per_sample(vx, n), _per_sample(delta, n)
    rm, am = _per_sample(r_meas, n), _per_sample(ay_meas, n)
    kf, kr = _per_sample(cf, n) / DEG, _per_sample(cr, n) / DEG
    vy = np.zeros(n)
    r = np.zeros(n)
    x1 = x2 = 0.0
    p11, p12, p22 = tun.vy0_std**2, 0.0, tun.r0_std**2
    m = car.m
    for k in range(n):
        vk = float(v[k])
        h = float(tt[k + 1] - tt[k]) if k + 1 < n else float(tt[k] - tt[k - 1]) if k else 0.0
        if vk >= VX_MIN and h > 0.0 and math.isfinite(float(rm[k]) + float(am[k])):
            c_f, c_r, dk = float(kf[k]), float(kr[k]), float(d[k])
            scale = tun.ref_dt / h
            # Update with r: H = [0, 1]
            s = p22 + tun.r_noise**2 * scale
            k1, k2 = p12 / s, p22 / s
            e = float(rm[k]) - x2
            x1, x2 = x1 + k1 * e, x2 + k2 * e
            p11, p12, p22 = p11 - k1 * p12, p12 - k1 * p22, p22 - k2 * p22
            # Update with a_y
            h1 = -2.0 * (c_f + c_r) / (m * vk)
            h2 = -2.0 * (car.lf * c_f - car.lr * c_r) / (m * vk)
            ph1 = p11 * h1 + p12 * h2
            ph2 = p12 * h1 + p22 * h2
            s = h1 * ph1 + h2 * ph2 + tun.ay_noise**2 * scale
            k1, k2 = ph1 / s, ph2 / s
            e = float(am[k]) - (h1 * x1 + h2 * x2 + 2.0 * c_f / m * dk)
            x1, x2 = x1 + k1 * e, x2 + k2 * e
            p11, p12, p22 = p11 - k1 * ph1, p12 - k1 * ph2, p22 - k2 * ph2
        vy[k], r[k] = x1, x2
        if k + 1 < n and vk >= VX_MIN and h > 0.0:
            f11, f12, f21, f22, g1, g2 = _step_matrices(vk, float(kf[k]), float(kr[k]), car, h)
            dk = float(d[k])
            x1, x2 = f11 * x1 + f12 * x2 + g1 * dk, f21 * x1 + f22 * x2 + g2 * dk
            # P = F·P·Fᵀ + Q
            a11 = f11 * p11 + f12 * p12
            a12 = f11 * p12 + f12 * p22
            a21 = f21 * p11 + f22 * p12
            a22 = f21 * p12 + f22 * p22
            p11 = a11 * f11 + a12 * f12 + tun.q_vy**2 * h
            p12 = a11 * f21 + a12 * f22
            p22 = a21 * f21 + a22 * f22 + tun.q_r**2 * h
    return vy, r


def rms(err: np.ndarray, mask: np.ndarray) -> float | None:
    """RMS of err over mask; None if the mask is empty or an error is not finite."""
    e = err[mask]
    if e.size == 0 or not np.all(np.isfinite(e)):
        return None
    return float(np.sqrt(np.mean(e * e)))


def vy_errors(
    t: npt.ArrayLike,
    vy_true: npt.ArrayLike,
    vx: npt.ArrayLike,
    delta: npt.ArrayLike,
    r_meas: npt.ArrayLike,
    ay_meas: npt.ArrayLike,
    car: BaselineCar,
    cf: npt.ArrayLike,
    cr: npt.ArrayLike,
    vy_est: npt.ArrayLike | None = None,
    tuning: KfTuning | None = None,
    skip_s: float = SKIP_S,
) -> dict[str, Any]:
    """v_y RMS error of each baseline (and of `vy_est`, as "estimator"), overall ("all") and
    where |a_y measured| < AY_LOW ("low_ay") after `skip_s`, plus the rows counted."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    n = tt.size
    truth = _per_sample(vy_true, n)
    ay = _per_sample(ay_meas, n)
    keep = tt >= (tt[0] + skip_s if n else 0.0)
    low = keep & (np.abs(ay) < AY_LOW)
    answers: dict[str, np.ndarray] = {
        "zero": np.zeros(n),
        "open_loop": open_loop(tt, vx, delta, car, cf, cr)[0],
        "linear_kf": linear_kf(tt, vx, delta, r_meas, ay_meas, car, cf, cr, tuning)[0],
    }
    if vy_est is not None:
        answers["estimator"] = _per_sample(vy_est, n)
    out: dict[str, Any] = {
        name: {"all": rms(est - truth, keep), "low_ay": rms(est - truth, low)}
        for name, est in answers.items()
    }
    out["rows"] = {"all": int(np.count_nonzero(keep)), "low_ay": int(np.count_nonzero(low))}
    return out


def car_of(params: Params) -> BaselineCar:
    """The estimator's nominal car: m0, Iz0 and the vehicle's l_f, l_r."""
    return BaselineCar(
        m=params.nominal.m0, iz=params.nominal.iz0, lf=params.vehicle.lf, lr=params.vehicle.lr
    )


def trace_errors(trace: SimTrace, params: Params, tuning: KfTuning | None = None) -> dict[str, Any]:
    """`vy_errors` of a simulator run: its measured inputs, the estimator's nominal car and
    the plant's own stiffness truth per sample."""
    ratio = trace.scenario.steering_ratio
    vx = trace.vx_meas if trace.vx_meas.size == trace.steps else trace.vx
    return vy_errors(
        trace.t,
        trace.vy_true,
        vx,
        trace.steer_meas / ratio,
        trace.r_meas,
        trace.ay_meas,
        car_of(params),
        trace.cf_true,
        trace.cr_true,
        vy_est=trace.vy_est,
        tuning=tuning,
    )


def format_errors(errs: dict[str, Any]) -> str:
    """One line: the estimator's v_y RMS beside the baselines', overall / |a_y| < 4."""

    def cell(name: str) -> str:
        e = errs.get(name)
        if e is None:
            return ""
        f = [("–" if v is None else f"{v:.3g}") for v in (e["all"], e["low_ay"])]
        return f"{name} {f[0]} / {f[1]}"

    parts = [cell(n) for n in ("estimator", *BASELINES) if n in errs]
    return "v_y RMS    " + ";  ".join(parts) + f" m/s (all / |a_y| < {AY_LOW:g} m/s²)"
