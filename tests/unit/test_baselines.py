"""The baselines beside every v_y figure, on closed-form cases whose answer is known (the
simulated ones: tests/scenario/test_baselines_sim.py)."""

from __future__ import annotations

import numpy as np
import pytest

from canest.baselines import (
    AY_LOW,
    BaselineCar,
    open_loop,
    vy_errors,
)
from canest.core.model import state_matrices
from canest.core.params import DEG

CAR = BaselineCar(m=1270.0, iz=1537.0, lf=1.015, lr=1.9)


def test_open_loop_settles_at_the_linear_models_steady_state() -> None:
    n, v, delta, cf, cr = 3000, 20.0, 0.02, 1400.0, 1745.0
    t = np.arange(n) * 0.001
    vy, r = open_loop(t, v, delta, CAR, cf, cr)
    m11, m12, m21, m22, n1, n2 = state_matrices(
        v, cf / DEG, cr / DEG, CAR.m, CAR.iz, CAR.lf, CAR.lr
    )
    # 0 = M·x + N·δ
    x = np.linalg.solve(np.array([[m11, m12], [m21, m22]]), -np.array([n1, n2]) * delta)
    assert vy[-1] == pytest.approx(x[0], rel=1e-6)
    assert r[-1] == pytest.approx(x[1], rel=1e-6)


def test_the_low_ay_mask_and_the_skipped_start() -> None:
    t = np.arange(400) * 0.01
    ay = np.where(t < 2.0, 1.0, 6.0)
    errs = vy_errors(t, np.full(400, 0.1), 20.0, 0.0, 0.0, ay, CAR, 1000.0, 1000.0)
    assert errs["rows"] == {"all": 300, "low_ay": 100}  # 1 s skipped; |a_y| < 4 until 2 s
    assert errs["zero"]["low_ay"] == pytest.approx(0.1)
    assert AY_LOW == 4.0
