"""The paper's goal, measured: Test#1, 1 ms, the paper's noise and nominal m0, I_z0.

GIVEN the full 60 s Test#1 (snow → wet → dry at 36 km/h, the 16.5° steering-wheel sine) with
the paper's sensor noise (five seeds), WHEN the resolved `paper` estimator runs at 1 ms, THEN in
every seed and every segment C_f and C_r averaged over the segment's last half are within 5 %
of (m0/m)·truth (measured: at most 1.6 % on C_f, 2.6 % on C_r over seeds 0-4)
(ERRATA 10: an a_y-only KF identifies C/m, so with m0 = 1155 kg against m = 1270 kg it
converges 9.06 % below the truth), and v_y, r are tracked to a millimetre per second.

The plant is integrated at 0.1 ms here. At the simulator's default 1 ms the front-wheel angle
is a staircase held over each sample interval and the sensors sample right after each step of
it: the a_y samples then miss the mean of the sawtooth the staircase puts on a_y, the strap-down
v_y picks up about (dt/2)·N1·δ ≈ 0.5–1 mm/s of error in phase with the steering, and the rear
stiffness, whose slip carries only ~12 mm/s of v_y signal on the dry road, reads ~16 % high
(docs/paper.md, "The simulator's steering staircase"). A real car's steering is continuous.
"""

from __future__ import annotations

import numpy as np
import pytest

from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.core.params import Params
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS

SEEDS = range(5)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_paper_test1_within_5_percent_of_m0_over_m_truth(seed: int) -> None:
    """The goal in every seed (its 100th percentile over the five)."""
    params = Params(sensors=NOISE_LEVELS["paper"])
    scenario = get_scenario("test1", params.vehicle)
    tr = simulate(scenario, make_estimator("paper", params), params, seed=seed)
    ratio = params.nominal.m0 / params.vehicle.m
    errors = {}
    for seg in scenario.segments:
        sel = (tr.t >= 0.5 * (seg.t0 + seg.t1)) & (tr.t < seg.t1)
        errors[seg.name] = (
            float(np.mean(tr.cf_est[sel])) / (ratio * seg.cf) - 1.0,
            float(np.mean(tr.cr_est[sel])) / (ratio * seg.cr) - 1.0,
        )
    assert set(errors) == {"snow", "wet", "dry"}
    for name, (cf_err, cr_err) in errors.items():
        assert abs(cf_err) < 0.05 and abs(cr_err) < 0.05, (name, errors)
    assert np.sqrt(np.mean((tr.vy_est - tr.vy_true) ** 2)) < 0.001  # m/s; measured ≤ 0.24 mm/s
    assert np.sqrt(np.mean((tr.r_est - tr.r_true) ** 2)) < 0.0002  # rad/s; measured 0.09 mrad/s
    # learned and valid by the end of every segment; never at a termination bound
    for seg in scenario.segments:
        k = int(np.searchsorted(tr.t, seg.t1)) - 1
        assert tr.status[k] & (st.CF_VALID | st.CR_VALID) == st.CF_VALID | st.CR_VALID
    assert not np.any(tr.status & st.CLAMPED)


@pytest.mark.slow
@pytest.mark.parametrize("scenario_name", ["test1", "test2"])
def test_paper_test1_test2_noise_free_exact_nominal_converges(scenario_name: str) -> None:
    """Noise-free, with m0 = m, I_z0 = I_z: the estimates converge on the truth itself."""
    params = Params().with_exact_nominal()
    scenario = get_scenario(scenario_name, params.vehicle)
    tr = simulate(scenario, make_estimator("paper", params), params, seed=0)
    seg = scenario.segments[-1]
    sel = (tr.t >= 0.5 * (seg.t0 + seg.t1)) & (tr.t < seg.t1)
    # ERRATA: with the resolutions the scheme lands within 1–5 %; measured here 0.9 / 2.3 %.
    assert float(np.mean(tr.cf_est[sel])) == pytest.approx(seg.cf, rel=0.03)
    assert float(np.mean(tr.cr_est[sel])) == pytest.approx(seg.cr, rel=0.03)
