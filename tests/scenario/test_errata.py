"""Each ERRATA resolution that is a code switch: put the typo back, see what the ERRATA says.

GIVEN the first 20 s of Test#1 (snow, 36 km/h, the 16.5° sine read as a steering-wheel angle)
at 1 ms with the paper's noise (seed 0), WHEN a single `PaperTuning` switch is reverted to the
printed text, THEN the consequence /work/shared/paper/ERRATA.md describes is measured, while
the resolved scheme on the same run is within 5 % of (m0/m)·truth with millimetre v_y errors.

Averages are over the run's last half (10–20 s); v_y and r errors are RMS over the whole run.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache

import numpy as np
import pytest

from canest.core import status as st
from canest.core.paper import PaperEstimator
from canest.core.params import Params
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS

DURATION = 20.0  # s: the snow segment of Test#1


@dataclass(frozen=True)
class Outcome:
    cf_err: float  # -, mean ŵ_f over the last half / ((m0/m)·truth) − 1
    cr_err: float
    cf_end: float  # N/deg, at the end of the run
    cr_end: float
    vy_rms: float  # m/s
    r_rms: float  # rad/s
    learning: float  # -, fraction of steps with LEARNING
    clamped: float  # -, fraction of steps with CLAMPED


@cache
def run(**tuning: object) -> Outcome:
    params = Params(sensors=NOISE_LEVELS["paper"])
    params = replace(params, paper=replace(params.paper, **tuning))  # type: ignore[arg-type]
    scenario = replace(get_scenario("test1", params.vehicle), duration=DURATION)
    tr = simulate(scenario, PaperEstimator(params), params, seed=0)
    ratio = params.nominal.m0 / params.vehicle.m
    half = tr.t >= DURATION / 2.0
    return Outcome(
        cf_err=float(np.mean(tr.cf_est[half]) / (ratio * np.mean(tr.cf_true[half])) - 1.0),
        cr_err=float(np.mean(tr.cr_est[half]) / (ratio * np.mean(tr.cr_true[half])) - 1.0),
        cf_end=float(tr.cf_est[-1]),
        cr_end=float(tr.cr_est[-1]),
        vy_rms=float(np.sqrt(np.mean((tr.vy_est - tr.vy_true) ** 2))),
        r_rms=float(np.sqrt(np.mean((tr.r_est - tr.r_true) ** 2))),
        learning=float(np.mean((tr.status & st.LEARNING) != 0)),
        clamped=float(np.mean((tr.status & st.CLAMPED) != 0)),
    )


def assert_resolved(o: Outcome) -> None:
    assert abs(o.cf_err) < 0.05 and abs(o.cr_err) < 0.05, o
    assert o.vy_rms < 0.002 and o.r_rms < 0.0005, o
    assert o.clamped == 0.0, o


@pytest.mark.parametrize("h_states", ["sensor", "asmo"])
def test_resolved_scheme_is_fine(h_states: str) -> None:
    assert_resolved(run(h_states=h_states))


def test_errata_1_yaw_acceleration_in_eq8_wrecks_strapdown_vy() -> None:
    # printed a_y = v̇_y + V_x·ψ̈: the strap-down v_y is off by ~0.5 m/s RMS, Cr collapses
    o = run(fix_ay_model=False)
    assert o.vy_rms > 0.2, o
    assert o.cr_end == 8.0, o  # at the lower termination bound


def test_errata_2_minus_m_is_hidden_in_r_and_biases_cr() -> None:
    # printed −(M11·ŷ + M12·ψ̂): the sliding term hides the unstable model part in r̂
    o = run(fix_observer_sign=False)
    assert o.r_rms > 5.0 * run().r_rms, o
    assert o.vy_rms > 3.0 * run().vy_rms, o
    # and when the KF is fed the ASMO's states, Cr ends off
    oa = run(fix_observer_sign=False, h_states="asmo")
    assert oa.cr_err > 0.06 and oa.cr_err > 3.0 * abs(run(h_states="asmo").cr_err), oa


def test_errata_3_lf_in_h2_pins_cr_at_lower_bound() -> None:
    o = run(fix_h_lr=False)
    assert o.cr_end == 8.0, o
    assert o.cr_err < -0.9, o
    assert o.clamped > 0.5, o


def test_errata_4_proportional_gain_law() -> None:
    # printed K̂ = ρ|e|: the gains collapse to ~0 inside ε, the ASMO runs open loop
    o = run(fix_gain_rate=False)
    assert o.vy_rms > 2.5 * run().vy_rms, o
    assert o.r_rms > 5.0 * run().r_rms, o
    # fed to the KF, Cr runs into a termination bound
    oa = run(fix_gain_rate=False, h_states="asmo")
    assert oa.cr_end in (8.0, 2600.0), oa
    assert abs(oa.cr_err) > 0.5, oa


def test_errata_5_n_per_deg_read_as_n_per_rad() -> None:
    # no conversion: H is 57× too small per unit of ŵ, the stiffness runs into the upper bound
    o = run(fix_units=False)
    assert max(abs(o.cf_err), abs(o.cr_err)) > 1.0, o
    assert o.clamped > 0.5, o


def test_errata_6_residual_bounds_switch_the_kf_off() -> None:
    # "residual bound for e3: 8, 2600" read literally: |a_y| < 8 m/s², the KF never updates
    o = run(fix_bounds=False)
    assert o.learning == 0.0, o
    assert (o.cf_end, o.cr_end) == (175.0, 175.0), o
    assert run().learning > 0.9


def test_errata_8_sigma_per_step_drives_cr_to_lower_bound() -> None:
    o = run(sigma=0.0015, sigma_per="step")
    assert o.cr_end < 10.0, o  # 8 N/deg is the bound; the update drags it just above
    assert o.vy_rms > 0.02, o  # the 0.67 s leak high-passes v_y
    # read per second (1.5e-6 per 1 ms step), the printed σ is harmless here
    assert_resolved(run(sigma=0.0015, sigma_per="second"))
