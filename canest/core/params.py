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

    A recursive output-error EKF on θ = [C_f, C_r, b_r, b_ay]: the states v_y, r are the model
    simulated with θ̂. Noise figures are RMS per sample at `ref_dt`, scaled to the step as
    R = σ²·ref_dt/dt (constant noise density, as `canest.sim.sensors`); random walks are
    spectral densities, Q = q·dt. "Relative" stiffness figures are fractions of the estimate
    (q_c_common = 1e-6 /s is a 0.1 %/√s random walk).
    """

    # Measurement noise (RMS per sample at ref_dt)
    r_noise: float = 0.005  # rad/s, yaw-rate white noise
    ay_noise: float = 0.05  # m/s², lateral-acceleration white noise
    ref_dt: float = 0.001  # s, the sample interval the two noise figures are given at
    # Inputs
    input_delay: float = 0.0  # s, δ and V_x act this much after their samples (≤ dt/2);
    #                           a real car's sensor latency, to calibrate (the simulator has none)
    vx_filter_hz: float = 2.0  # Hz, bandwidth of the α-β tracker that smooths the measured V_x
    # Parameter random walks (spectral densities)
    q_c_common: float = 2.5e-5  # 1/s, relative stiffness random walk common to both axles
    q_c_diff: float = 1e-5  # 1/s, relative random walk of each axle on its own
    q_br: float = 1e-10  # (rad/s)²/s, yaw-rate bias random walk
    q_bay: float = 1e-8  # (m/s²)²/s, a_y bias random walk
    # Initial values and standard deviations
    c0: float = 1000.0  # N/deg per tire, initial C_f and C_r
    c0_std_common: float = 0.5  # -, relative std of the common part of C_f, C_r at start
    c0_std_diff: float = 0.25  # -, relative std of each axle on its own at start
    br0_std: float = 0.001  # rad/s, yaw-rate bias std at start
    bay0_std: float = 0.02  # m/s², a_y bias std at start
    settle_time: float = 0.5  # s, nothing learns this long after the simulation (re)starts
    # Convergence from far off
    var_decay_time: float = 0.02  # s, the stiffness variance falls at most e-fold in this time
    c_rate_max: float = 1.0  # 1/s, largest relative stiffness change per s of the filter (E24)
    c_rate_free: float = 3.0  # s after a detected road change without that limit
    anneal_time: float = 20.0  # s of learning over which the stiffness std floor decays to 0
    anneal_std: float = 0.05  # -, relative stiffness std floor at the start of the annealing
    # Window re-fit (E23): a Gauss–Newton step over the last refit_window s of learning data,
    # re-simulated at the current estimate, replaces the recursive estimate (0: off)
    refit_window: float = 20.0  # s, longest window re-fitted
    refit_min: float = 2.0  # s of uninterrupted learning before the first re-fit of a window
    refit_burn: float = 1.0  # s at the window's start simulated but not fitted (initial state)
    refit_rate: float = 4.0  # s of window re-simulated per s while converging (> 1; cost)
    refit_block: float = 0.02  # s, the job's step: measurements averaged over blocks this long
    refit_fast: float = 10.0  # s, window below which jobs run at refit_rate even if consistent
    refit_max_step: float = 0.75  # -, largest relative stiffness change of one re-fit (±)
    refit_prior_std: float = 0.5  # -, relative std of the weak prior around the start point
    refit_gate: float = 9.0  # -, χ²(2): a re-fit replaces the recursive estimate only if that
    #                          lies this far outside the window's confidence region
    # Bounds
    c_lower: float = 50.0  # N/deg, stiffness bounds (CLAMPED when hit)
    c_upper: float = 4000.0  # N/deg
    br_max: float = 0.05  # rad/s, |b̂_r| bound
    bay_max: float = 1.0  # m/s², |b̂_ay| bound
    c_std_max: float = 0.6  # -, ceiling of the stiffness std relative to the estimate
    # Innovation gate (PX4 test ratio y²/(gate²·S) > 1 rejects the sample)
    gate: float = 5.0  # σ
    reject_time: float = 1.0  # s of continuous a_y rejection before the simulation restarts
    # Learning gate (excitation: low-passed |â_y| of the model, with hysteresis)
    excite_on: float = 0.1  # m/s², learning starts above this
    excite_off: float = 0.07  # m/s², and stops below this
    excite_tau: float = 0.5  # s, time constant of the excitation low-pass
    # Road-change detector: GLR on the innovations in the direction of a common-mode jump
    cd_tau: float = 0.5  # s, exponential window of the detector
    cd_threshold: float = 30.0  # -, χ²(1) test statistic that declares a change
    cd_min_jump: float = 0.05  # -, smallest relative stiffness jump acted upon
    cd_clip: float = 3.0  # σ, innovations clipped to this in the detector (spike robustness)
    cd_inflate: float = 2.0  # -, common-mode stiffness variance added: cd_inflate·(jump·C)²
    cd_inflate_min: float = 0.3  # -, relative common-mode stiffness std added at the least
    cd_inflate_diff: float = 0.1  # -, per-axle variance added, as a fraction of the common one
    # Output correction (E21): a random-walk disturbance on the simulated v_y, r, estimated by a
    # 2-state Kalman filter from the measured r and a_y (0 and 0: the outputs are the simulation)
    out_q_vy: float = 1e-6  # (m/s)²/s, random walk density of the v_y correction
    out_q_r: float = 1e-7  # (rad/s)²/s, random walk density of the r correction
    out_tau: float = 0.5  # s, the model error W·P_CC·Wᵀ adds to the random walk over this time
    out_nis_tau: float = 0.5  # s, low-pass of the correction's NIS that scales its Q (0: off)
    out_vy0_std: float = 0.1  # m/s, std of the v_y correction at a (re)start
    out_r0_std: float = 0.02  # rad/s, std of the r correction at a (re)start
    # Validity
    vy_std_valid: float = 0.05  # m/s, VY_VALID while the implied √P_vy is below this
    r_std_valid: float = 0.005  # rad/s, R_VALID while the implied √P_r is below this
    c_std_valid: float = 0.05  # -, CF_VALID / CR_VALID while √P_C / C is below this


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
