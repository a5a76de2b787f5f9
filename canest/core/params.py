"""One parameters object: vehicle, nominal model, sensors, tuning. Units on every field.

The single source of truth for parameters and their defaults. YAML configuration is read and
validated at the edge (`canest.config`) and builds these dataclasses; the core only reads them,
once, at construction.

Conventions (SAE-like, the paper's): x forward, y left, yaw positive counter-clockwise seen from
above; a positive front-wheel angle steers left and gives positive r and a_y.
Cornering stiffness is in N/deg *per tire* (the paper's unit); the model uses N/rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

DEG = math.pi / 180.0
"""rad per degree: C[N/rad] = C[N/deg] / DEG."""


@dataclass(frozen=True)
class Vehicle:
    """The true vehicle (the plant the simulator integrates)."""

    m: float = 1270.0  # kg, mass (paper §4)
    iz: float = 1537.0  # kg·m², yaw moment of inertia (paper §4)
    lf: float = 1.015  # m, centre of gravity to front axle (paper §4)
    lr: float = 1.9  # m, centre of gravity to rear axle (paper §4)
    steering_ratio: float = 16.0  # -, steering-wheel angle / front-wheel angle (ERRATA 7)


@dataclass(frozen=True)
class Nominal:
    """The estimator's model of the vehicle: nominal values, separate from the truth."""

    m0: float = 1155.0  # kg, nominal mass (paper §4)
    iz0: float = 1550.0  # kg·m², nominal yaw inertia (paper §4)


@dataclass(frozen=True)
class Sensors:
    """Sensor model for the simulator: white noise (RMS per sample), bias, quantization."""

    r_noise: float = 0.0  # rad/s RMS, yaw-rate white noise per sample
    ay_noise: float = 0.0  # m/s² RMS, lateral-acceleration white noise per sample
    vx_noise: float = 0.0  # m/s RMS
    steer_noise: float = 0.0  # rad RMS (front-wheel equivalent)
    r_bias: float = 0.0  # rad/s, constant yaw-rate bias
    ay_bias: float = 0.0  # m/s², constant lateral-acceleration bias
    r_lsb: float = 0.0  # rad/s, quantization step (0 = none)
    ay_lsb: float = 0.0  # m/s²
    vx_lsb: float = 0.0  # m/s
    steer_lsb: float = 0.0  # rad (steering-wheel angle)


@dataclass(frozen=True)
class PaperTuning:
    """The paper's ASMO + KF tuning (§4) and the switches for each ERRATA resolution.

    Every `fix_*` switch is True for the resolved scheme (`--estimator paper`) and False for the
    scheme as printed (`--estimator paper-literal`).
    """

    k0: float = 7.5  # m/s² (K1) and rad/s² (K2), initial adaptive SMO gains K̂_i(0)
    rho: float = 9.5  # 1/s (adaptation rate, eq 17), ρ1 = ρ2
    k_max: float = 11.0  # upper bound on K̂_i; forward Euler needs K̂·dt/ε < 2 (ERRATA 4)
    eps1: float = 0.006  # m/s, boundary layer / dead band on e1 (eq 17, 21)
    eps2: float = 0.006  # rad/s, boundary layer / dead band on e2 (eq 17, 22)
    sigma: float = 0.0015  # -, forgetting factor of the strap-down v_y (eq 10)
    sigma_per: Literal["second", "step"] = "second"  # ERRATA 8: σ per second (1.5e-6/step at 1 ms)
    eps3: float = 0.0  # m/s², KF residual dead band |e3| <= ε3 switches the update off (ERRATA 6)
    w_lower: float = 8.0  # N/deg, lower termination bound on ŵ (ERRATA 6)
    w_upper: float = 2600.0  # N/deg, upper termination bound on ŵ (ERRATA 6)
    w0: float = 175.0  # N/deg, initial ŵ0 = [175, 175]
    p0: float = 110000.0  # (N/deg)², P0 = 110000·I
    q: float = 10e-6  # (N/deg)² per step, Q = 10e-6·I
    r_s: float = 0.0005  # m/s², a_y sensor noise; R = r_s²
    # ERRATA switches (True = resolved)
    fix_ay_model: bool = True  # ERRATA 1: eq 8 a_y = v̇_y + V_x·ψ̇ (printed: ψ̈)
    fix_observer_sign: bool = True  # ERRATA 2: x̂̇ = +M x̂ + N δ + ... (printed: −M)
    fix_h_lr: bool = True  # ERRATA 3: H2 uses l_r (printed: l_f)
    fix_gain_rate: bool = True  # ERRATA 4: dK̂/dt = ρ|e| (printed: K̂ = ρ|e|)
    fix_units: bool = True  # ERRATA 5: KF in N/deg, model in N/rad (printed: no conversion)


@dataclass(frozen=True)
class EkfTuning:
    """Tuning of canest's own estimator (the joint EKF, `canest.core.ekf`)."""

    q_vy: float = 1e-4  # (m/s)²/s, process noise on v_y (model error)
    q_r: float = 1e-5  # (rad/s)²/s, process noise on r
    q_c: float = 1.0  # (N/deg)²/s, stiffness random walk
    q_br: float = 1e-10  # (rad/s)²/s, yaw-rate bias random walk
    q_bay: float = 1e-8  # (m/s²)²/s, a_y bias random walk
    r_r: float = 0.005  # rad/s, yaw-rate measurement noise RMS per sample
    r_ay: float = 0.05  # m/s², a_y measurement noise RMS per sample
    c0: float = 1000.0  # N/deg, initial stiffness
    p_c0: float = 500.0**2  # (N/deg)², initial stiffness variance
    c_lower: float = 50.0  # N/deg, stiffness bounds
    c_upper: float = 4000.0  # N/deg


@dataclass(frozen=True)
class Guards:
    """Validity guards shared by every estimator."""

    vx_min: float = 2.0  # m/s, below this the model (which divides by V_x) is not stepped
    vy_max: float = 5.0  # m/s, |v̂_y| bound
    r_max: float = 2.0  # rad/s, |r̂| bound
    ay_max: float = 20.0  # m/s², |a_y| input plausibility bound
    r_in_max: float = 3.0  # rad/s, |r| input plausibility bound
    vx_max: float = 90.0  # m/s, V_x input plausibility bound
    delta_max: float = 0.7  # rad, |front-wheel angle| plausibility bound
    excitation_ay: float = 0.1  # m/s², |a_y| (low-passed) above which learning runs
    excitation_tau: float = 0.5  # s, time constant of the excitation detector's low-pass


@dataclass(frozen=True)
class Params:
    """Everything the core and the simulator need, with the paper's values as defaults."""

    dt: float = 0.001  # s, fixed estimator step (paper: Δk = 1 ms; a car's frames: 10–25 ms)
    vehicle: Vehicle = field(default_factory=Vehicle)
    nominal: Nominal = field(default_factory=Nominal)
    sensors: Sensors = field(default_factory=Sensors)
    paper: PaperTuning = field(default_factory=PaperTuning)
    ekf: EkfTuning = field(default_factory=EkfTuning)
    guards: Guards = field(default_factory=Guards)

    def with_exact_nominal(self) -> Params:
        """`--nominal exact`: the estimator's m0, Iz0 equal the plant's m, Iz."""
        return replace(self, nominal=Nominal(m0=self.vehicle.m, iz0=self.vehicle.iz))


def paper_literal_tuning() -> PaperTuning:
    """The scheme exactly as printed: every ERRATA switch off, σ per step."""
    return PaperTuning(
        sigma_per="step",
        fix_ay_model=False,
        fix_observer_sign=False,
        fix_h_lr=False,
        fix_gain_rate=False,
        fix_units=False,
    )
