"""The ekf on 20 s of simulated test2 under two configured nominals 1.25× apart: what scales
with m0, I_z0 and what does not (tests/unit/test_ekf.py has the ekf's parts, no simulation)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from canest.core.ekf import EkfEstimator


def test_the_estimate_scales_with_the_configured_mass_and_the_handling_does_not() -> None:
    """GIVEN the same data and two configured nominals (m0, I_z0) 1.25× apart (c0 with them),
    THEN the learned stiffness is 1.25× apart, (m0/m)·C, and K_us, v_char and I_z/m, which
    depend only on the identifiable set, are the same; their σ too."""
    from canest.sim.run import sim_params, simulate
    from canest.sim.scenarios import get_scenario

    p = sim_params(0.01, "realistic", False, "exact")
    p = replace(p, ekf=replace(p.ekf, learn_inertia=True))
    k = 1.25
    q = replace(
        p,
        nominal=replace(p.nominal, m0=k * p.nominal.m0, iz0=k * p.nominal.iz0),
        ekf=replace(p.ekf, c0=k * p.ekf.c0),
    )
    sc = replace(get_scenario("test2", p.vehicle), duration=20.0)
    rec = ("k_us", "var_k_us", "v_char", "iz_m", "var_iz_m")
    ea, eb = EkfEstimator(p), EkfEstimator(q)
    ta = simulate(sc, ea, p, seed=3, record=rec)
    tb = simulate(sc, eb, q, seed=3, record=rec)
    end = ta.t >= ta.t[-1] - 1.0
    np.testing.assert_allclose(tb.cf_est[end], k * ta.cf_est[end], rtol=1e-6)
    np.testing.assert_allclose(tb.cr_est[end], k * ta.cr_est[end], rtol=1e-6)
    for name in rec:
        np.testing.assert_allclose(
            tb.extra[name][end], ta.extra[name][end], rtol=1e-6, err_msg=name
        )
    assert ea.learner.inertia_steps > 0 and eb.learner.inertia_steps == ea.learner.inertia_steps
    assert eb.status == ea.status  # the validity too
