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
    imu_x: float = 0.0  # m, the accelerometer's position ahead of the centre of gravity


@dataclass(frozen=True)
class Sensors:
    """Sensor model for the simulator: white noise (RMS per sample), bias, quantization."""

    r_noise: float = 0.0  # rad/s RMS, yaw-rate white noise per sample
    ay_noise: float = 0.0  # m/s² RMS, lateral-acceleration white noise per sample
    vx_noise: float = 0.0  # m/s RMS
    steer_noise: float = 0.0  # rad RMS (front-wheel equivalent)
    r_bias: float = 0.0  # rad/s, constant yaw-rate bias
    ay_bias: float = 0.0  # m/s², constant lateral-acceleration bias
    steer_bias: float = 0.0  # rad, constant steering-wheel angle offset (sensor zero)
    r_lsb: float = 0.0  # rad/s, quantization step (0 = none)
    ay_lsb: float = 0.0  # m/s²
    vx_lsb: float = 0.0  # m/s
    steer_lsb: float = 0.0  # rad (steering-wheel angle)


@dataclass(frozen=True)
class PaperTuning:
    """The paper's ASMO + KF tuning (§4) and the switches for each ERRATA resolution.

    Every `fix_*` switch is True for the resolved scheme (`--estimator paper`) and False for the
    scheme as printed (`--estimator paper-literal`). The paper's printed values (§4) are the
    defaults except σ and Q (each marked with its printed value; docs/paper.md says why); the
    fields after r_s are this implementation's choices where the paper is silent or ambiguous.
    """

    k0: float = 7.5  # m/s² (K1) and rad/s² (K2), initial adaptive SMO gains K̂_i(0)
    rho: float = 9.5  # 1/s (adaptation rate, eq 17), ρ1 = ρ2
    k_max: float = 11.0  # m/s², rad/s², bound on K̂_i; forward Euler needs K̂·h/ε < 2 (ERRATA 4)
    eps1: float = 0.006  # m/s, boundary layer / dead band on e1 (eq 17, 21)
    eps2: float = 0.006  # rad/s, boundary layer / dead band on e2 (eq 17, 22)
    sigma: float = 0.0  # -, forgetting factor of the strap-down v_y (eq 10); paper 0.0015
    sigma_per: Literal["second", "step"] = "second"  # ERRATA 8: σ per second (1.5e-6/step at 1 ms)
    eps3: float = 0.0  # m/s², KF residual dead band |e3| <= ε3 switches the update off (ERRATA 6)
    w_lower: float = 8.0  # N/deg, lower termination bound on ŵ (ERRATA 6)
    w_upper: float = 2600.0  # N/deg, upper termination bound on ŵ (ERRATA 6)
    w0: float = 175.0  # N/deg, initial ŵ0 = [175, 175]
    p0: float = 110000.0  # (N/deg)², P0 = 110000·I (also the ceiling of P's diagonal)
    q: float = 3e-5  # (N/deg)² per step of ref_dt, Q = q·I (scaled by dt/ref_dt); paper 10e-6
    r_s: float = 0.0005  # m/s² RMS per sample at ref_dt, a_y noise; R = r_s²·ref_dt/dt
    # Where the paper is silent or ambiguous (canest's choices, docs/paper.md)
    ref_dt: float = 0.001  # s, the paper's step Δk, at which q, r_s and a per-step σ are given
    h_states: Literal["sensor", "asmo"] = "sensor"  # v_y, r in H (eq 24): strap-down v_y and
    #                                                 measured r, or the ASMO's v̂_y, r̂
    strapdown_rule: Literal["trapezoid", "euler"] = "trapezoid"  # quadrature of eq (10)'s ∫
    asmo_dt_max: float = 0.001  # s, strap-down + ASMO sub-step at most this (10 ms → 10 × 1 ms)
    k_euler_safety: float = 0.95  # -, K̂_i also bounded by this fraction of the limit 2·ε_i/h
    valid_time: float = 2.0  # s of KF updates before CF_VALID / CR_VALID can be set
    valid_std: float = 20.0  # N/deg, √P_ii below which ŵ_i counts as learned
    # ERRATA switches (True = resolved)
    fix_ay_model: bool = True  # ERRATA 1: eq 8 a_y = v̇_y + V_x·ψ̇ (printed: ψ̈)
    fix_observer_sign: bool = True  # ERRATA 2: x̂̇ = +M x̂ + N δ + ... (printed: −M)
    fix_h_lr: bool = True  # ERRATA 3: H2 uses l_r (printed: l_f)
    fix_gain_rate: bool = True  # ERRATA 4: dK̂/dt = ρ|e| (printed: K̂ = ρ|e|)
    fix_units: bool = True  # ERRATA 5: KF in N/deg, model in N/rad (printed: no conversion)
    fix_bounds: bool = True  # ERRATA 6: [w_lower, w_upper] clip ŵ, P += Q runs while the update
    #                          is off (printed: residual bounds w_lower < |e3| < w_upper, KF off)


@dataclass(frozen=True)
class EkfTuning:
    """Tuning of canest's own estimator (`ekf`, `canest.core.ekf`; docs/estimator.md).

    Grouped by the part that reads it: the speed tracker, the tire, the parameter learner, the
    change detector, the lateral-state observer and the validity rules. Sensor noise figures
    are RMS per sample at `ref_dt`, scaled to a step as R = σ²·ref_dt/h (constant density);
    random walks are spectral densities (Q = q·h). "Relative" stiffness figures are fractions
    of the estimate.
    """

    # Sensors (learner and observer)
    r_noise: float = 0.005  # rad/s, yaw-rate white noise
    ay_noise: float = 0.05  # m/s², lateral-acceleration white noise
    ref_dt: float = 0.001  # s, the sample interval the two noise figures are given at
    # Inputs
    input_delay: float = 0.0  # s, δ and V_x act this much after their samples (≤ a step/2)
    vx_filter_hz: float = 2.0  # Hz, bandwidth of the speed tracker
    # Tire (canest.core.ekf.tire)
    tire: Literal["tanh", "brush", "linear"] = "tanh"  # saturating (tanh, brush) or linear
    # The kinematic relation (canest.core.ekf.calibration): a_y gain and bias
    cal_tau: float = 0.3  # s, low-pass of a_m and V·r_m in the kinematic relation
    cal_tau_v: float = 0.2  # s, weight of the relation's error while V·r changes (C3)
    cal_sigma: float = 0.01  # m/s², the relation's error in steady driving
    cal_steady: float = 0.2  # m/s², the relation is used while V·r stays this near its LP
    cal_gain_min: float = 0.2  # m/s², |ḡ| below which the relation tells the bias, not k_ay
    roll_lag: float = 0.0  # s, the roll (the accelerometer's tilt) lags a_y by this (0: none)
    # Parameter learner (canest.core.ekf.learner): θ = [κ_f, κ_r, s_I, b_r, b_ay, k_ay]
    learn_dt: float = 0.02  # s, the learner's step (a multiple of dt; block means of samples)
    c0: float = 1000.0  # N/deg per tire, initial C_f and C_r
    c0_std_common: float = 0.5  # -, relative std of the common part of C_f, C_r at start
    c0_std_diff: float = 0.25  # -, relative std of each axle on its own at start
    br0_std: float = 0.005  # rad/s, yaw-rate bias std at start
    bay0_std: float = 0.1  # m/s², a_y bias std at start
    k_ay0: float = 1.0  # -, initial a_y gain (the sensor's roll-tilted reading / true a_y)
    k_ay0_std: float = 0.1  # -, its std at start
    learn_inertia: bool = False  # -, learn the yaw-inertia scale s_I = (m0/m)·I_z/I_z0 too:
    #                               for a mass or inertia not known to a few % (it costs
    #                               Test#2 with an exact nominal: docs/estimator.md)
    iz0_std: float = 0.4  # -, std of s_I at start (m0, I_z0 each ±20 % off: s_I 0.67-1.5)
    q_iz: float = 1e-7  # 1/s, its random walk
    iz_min: float = 0.5  # -, bounds of s_I
    iz_max: float = 2.0  # -
    q_c_common: float = 2.5e-5  # 1/s, relative stiffness random walk common to both axles
    q_c_diff: float = 1e-5  # 1/s, relative random walk of each axle on its own
    q_br: float = 1e-10  # (rad/s)²/s, yaw-rate bias random walk
    q_bay: float = 1e-8  # (m/s²)²/s, a_y bias random walk
    q_k_ay: float = 1e-8  # 1/s, a_y gain random walk
    # Steering-angle offset (canest.core.ekf.steer), front-wheel angle
    learn_steer_offset: bool = True  # -, learn it (off: the steering is taken as zeroed)
    steer_offset0_std: float = 0.004  # rad, δ_0 std at start (3.7° of steering wheel at 16:1)
    steer_offset_max: float = 0.015  # rad, |δ̂_0| bound
    steer_known_std: float = 6e-4  # rad, δ̂_0 corrects the steering once its σ is below this
    steer_shrink: float = 1.0  # -, before: δ̂_0 shrunk towards 0 by this many σ
    steer_straight_ay: float = 0.3  # m/s², and steady straights (|V·r| below this) ...
    steer_straight_time: float = 2.0  # s, ... have lasted this long
    steer_k0_std: float = 0.005  # rad/(m/s²), std of the steady-state understeer K at start
    steer_q: float = 1e-10  # rad²/s, δ_0 random walk (crown, a re-zeroed sensor)
    steer_q_k: float = 1e-8  # (rad/(m/s²))²/s, K random walk (load, the tires' state)
    steer_sigma: float = 3e-4  # rad, error of the steady-state relation (crown, bank, roll)
    steer_tau: float = 2.0  # s, its correlation time
    steer_v_min: float = 8.0  # m/s, the relation is used above this speed
    steer_ay_max: float = 3.0  # m/s², and while |V·r| is below this (the tires linear)
    steer_ax_max: float = 6.0  # m/s², and |a_x| below this (a braked straight tells δ_0 too)
    steer_steady_r: float = 0.01  # rad/s, steady: r within this of its 1 s low-pass
    steer_steady_d: float = 0.002  # rad, and δ within this of its own
    c_rate_max: float = 0.3  # 1/s, largest relative stiffness change per s (trust region)
    c_rate_free: float = 3.0  # s after a detected road change without that limit
    settle_time: float = 0.5  # s, nothing learns this long after the simulation (re)starts
    excite_on: float = 0.1  # m/s², the stiffness learns above this low-passed |â_y|
    excite_off: float = 0.07  # m/s², and stops below this
    excite_r_on: float = 0.002  # rad/s, and while r of the model is this far off its local
    excite_r_off: float = 0.0014  # rad/s, linear trend (transients: a steady turn does not
    #                               show the stiffness's scale)
    excite_tau: float = 0.5  # s, time constant of those low-passes
    learn_usage: float = 0.5  # -, the stiffness learns while both axles use at most this share
    #                           of their grip, |F_y|/(μ·F_z)
    model_error: float = 0.01  # -, the model's relative output error (r and a_y), coloured:
    model_floor: float = 0.01  # m/s², its a_y floor
    model_tau: float = 0.2  # s, its correlation time (per step it counts as σ²·τ/h)
    gate: float = 5.0  # σ, innovation gate (PX4 test ratio ν²/(gate²·S) > 1 rejects)
    reject_time: float = 1.0  # s of rejected a_y before the simulation restarts
    inflate_block: float = 0.2  # s, block of the innovation-consistency test (L5)
    inflate_tau: float = 10.0  # s, its low-pass
    inflate_max: float = 100.0  # -, largest noise inflation
    c_lower: float = 50.0  # N/deg, stiffness bounds (CLAMPED when hit)
    c_upper: float = 4000.0  # N/deg
    c_model_std: float = 0.08  # -, relative stiffness error of the bicycle on a real car
    iz_model_std: float = 0.12  # -, relative error of its I_z/m there (MB car 1: 15 % low)
    c_std_max: float = 0.6  # -, ceiling of the stiffness std relative to the estimate
    br_max: float = 0.05  # rad/s, |b̂_r| bound
    bay_max: float = 1.0  # m/s², |b̂_ay| bound
    k_ay_min: float = 0.8  # -, a_y gain bounds
    k_ay_max: float = 1.3  # -
    restore_std_min: float = 0.1  # -, a restored stiffness is a prior at least this uncertain
    restore_check_time: float = 3.0  # s of learning in which a restored prior must hold
    # Road-change detector (canest.core.ekf.detector)
    cd_active_std: float = 0.1  # -, the test runs while σ_C/C of both axles is below this
    cd_tau: float = 0.5  # s, exponential window of the test
    cd_threshold: float = 30.0  # -, χ²(1) statistic that declares a change
    cd_min_jump: float = 0.15  # -, smallest relative stiffness jump acted upon
    cd_ax_max: float = 1.0  # m/s², the test runs while |a_x| is at most this
    cd_clip: float = 3.0  # σ, innovations clipped to this in the test (spike robustness)
    cd_inflate: float = 2.0  # -, common-mode stiffness variance added: cd_inflate·(jump·C)²
    cd_inflate_min: float = 0.3  # -, relative common-mode stiffness std added at the least
    cd_inflate_diff: float = 0.1  # -, per-axle variance added, as a fraction of the common one
    # Road friction μ (a state of the observer)
    mu_bound_tau: float = 0.05  # s, low-pass of |ã| in the lower bound μ ≥ |ã|/g
    mu0: float = 1.0  # -, initial μ (the peak friction coefficient of the tires on the road)
    mu0_std: float = 0.3  # -, its std at start, and the ceiling of its std
    mu_q: float = 0.0025  # 1/s, its random walk (unobserved, σ_μ grows back to mu0_std)
    mu_min: float = 0.1  # -, bounds of μ
    mu_max: float = 2.0  # -
    # Lateral-state observer (canest.core.ekf.observer)
    obs_dt: float = 0.005  # s, the observer's step (a multiple of dt; block means of samples)
    obs_q_vy: float = 1e-5  # (m/s²)²/s, kinematic error density: road bank, roll dynamics
    obs_kin_error: float = 0.01  # -, relative error of ã − V·r (calibration, roll), coloured:
    obs_kin_tau: float = 2.0  # s, its correlation time
    obs_q_r: float = 0.03  # (rad/s²)²/s, yaw model error density (combined slip, load
    #                         transfer: a yaw-rate surprise is the yaw model's, not v_y's)
    obs_model_error: float = 0.1  # -, relative error of the tire model's a_y, coloured over
    obs_model_floor: float = 0.05  # m/s², and its floor                     model_tau
    obs_tire_bias: float = 0.15  # -, persistent relative error of the rear slip at a force
    obs_slip_offset: float = 0.03  # deg, persistent offset of the rear slip (ply steer, toe)
    obs_bank_std: float = 0.26  # m/s², a road's unmodelled bank in a_y (g·sin 1.5°: a crown)
    obs_vy0_std: float = 0.3  # m/s, v_y std at a (re)start
    obs_r0_std: float = 0.02  # rad/s, r std at a (re)start
    obs_slide_s: float = 1.0  # s, sliding straight this long restarts the observer
    obs_stuck_s: float = 0.5  # s, and both axles at their grip limit this long
    # Validity
    vy_std_valid: float = 0.05  # m/s, VY_VALID while σ_vy is below this
    r_std_valid: float = 0.005  # rad/s, R_VALID while σ_r is below this
    c_std_valid: float = 0.1  # -, CF_VALID / CR_VALID while σ_C/C is below this
    mu_std_valid: float = 0.05  # -, MU_VALID while σ_μ is below this
    kus_std_valid: float = 0.3  # deg/g, KUS_VALID while σ of K_us is below this (C learned)
    kus_rel_valid: float = 0.1  # -, or below this share of |K_us| (a car far from neutral)
    iz_m_std_valid: float = 0.15  # -, IZ_M_VALID while σ of I_z/m over I_z/m is below this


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
    # Reverse driving with an unsigned speed (canest.core.direction)
    reverse_v_max: float = 7.0  # m/s, above this the car is taken as going forward
    reverse_r_evidence: float = 0.05  # rad/s, |V·δ/L| (and |r_m| half of it) to judge from
    reverse_confirm: float = 0.3  # s, net agreement of r_m with ±V·δ/L that sets the direction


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
        return replace(self, nominal=replace(self.nominal, m0=self.vehicle.m, iz0=self.vehicle.iz))


def paper_literal_tuning() -> PaperTuning:
    """The scheme exactly as printed: every ERRATA switch off, the printed σ (per step) and Q."""
    return PaperTuning(
        sigma=0.0015,
        sigma_per="step",
        q=10e-6,
        fix_ay_model=False,
        fix_observer_sign=False,
        fix_h_lr=False,
        fix_gain_rate=False,
        fix_units=False,
        fix_bounds=False,
    )


# --- physical ranges ----------------------------------------------------------------------------

LIMITS: dict[str, tuple[float, float, str]] = {
    # key (the configuration's): (lowest, highest, unit), what a real vehicle and ECU can be
    "estimator.dt": (0.0005, 0.1, "s"),  # the input frames' cycle: 2 kHz down to 10 Hz
    "vehicle.m": (100.0, 60000.0, "kg"),  # a quadricycle up to a loaded 60 t combination
    "vehicle.iz": (10.0, 5e6, "kg·m²"),  # ≈ m·lf·lr over that range of masses and wheelbases
    "vehicle.lf": (0.05, 10.0, "m"),  # centre of gravity to an axle; both > 0
    "vehicle.lr": (0.05, 10.0, "m"),
    "vehicle.steering_ratio": (1.0, 40.0, "-"),  # 1: the angle is the front wheel's already
    "nominal.m0": (100.0, 60000.0, "kg"),
    "nominal.iz0": (10.0, 5e6, "kg·m²"),
}
"""Where each physical parameter of a configuration must lie (`canest.config` checks them; a
value outside is a ConfigError naming the key, the range and the value). Outside these, the
bicycle model divides by zero, integrates backwards or steps a million times per frame."""
