"""The contract every registered estimator keeps (`estimator_names()`: paper, paper-literal, ekf…).

(a) the step allocates nothing (tracemalloc: no net growth, no per-step transient);
(b) any input — NaN, ±inf, huge, zero or negative speed — gives finite, bounded outputs and the
    guard's status bits; (c) after invalid inputs the estimator resumes; (d) 60 s of straight
    driving after convergence moves C_f, C_r by less than 1 %; (e) it works at dt = 10 ms.
"""

from __future__ import annotations

import math
import random
import sys
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from canest.core import status as st
from canest.core.estimator import Estimator, estimator_names, make_estimator
from canest.core.paper import PaperEstimator
from canest.core.params import Params
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS
from canest.sim.vehicle import VehicleSim

NAMES = estimator_names()
ACCURATE = [n for n in NAMES if not n.endswith("-literal")]  # the printed scheme is known broken
Sample = tuple[float, float, float, float, float]  # t, yaw rate, a_y, V_x, δ


@cache
def realistic_samples(n: int, dt: float = 0.001) -> tuple[Sample, ...]:
    """`n` samples of Test#1 from the simulator with realistic IMU noise (seed 3)."""
    params = Params(dt=dt, sensors=NOISE_LEVELS["realistic"])
    scenario = get_scenario("test1", params.vehicle)
    car = VehicleSim(replace(scenario, duration=n * dt), params, dt, seed=3)
    out = []
    for _ in range(n):
        s = car.sample()
        out.append((s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / scenario.steering_ratio))
    return tuple(out)


def traced_growth(
    make: Callable[[], Estimator], warmup: Sequence[Sample], samples: Sequence[Sample]
) -> tuple[int, int]:
    """(net growth, peak above start) in bytes of traced memory over `samples` steps of the
    estimator `make()` builds.

    The estimator is built and the `warmup` steps run under tracing too, so that every float
    the estimator keeps in its attributes was allocated while traced: otherwise replacing a
    float made before tracing started by one made after it (when CPython's float free list
    runs dry) would read as growth, bounded by the number of float attributes, without
    anything leaking (an attribute a rare event replaces, such as a learned parameter, keeps
    its untraced float for thousands of steps).

    A line tracer (coverage's, under `tools/run-tests`) is paused meanwhile: it allocates on
    its own line events (e.g. an int per line number above 256: a 1-3 kB transient peak over
    these steps), which is the tracer's memory, not the step's. It is put back as it was.
    """
    tracer = sys.gettrace()
    sys.settrace(None)
    tracemalloc.start()
    try:
        step = make().step
        for t, r, ay, vx, delta in warmup:
            step(t, r, ay, vx, delta)
        start = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for t, r, ay, vx, delta in samples:
            step(t, r, ay, vx, delta)
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        sys.settrace(tracer)
    return current - start, peak - start


class _Leaky(PaperEstimator):
    """Keeps a log: grows by one entry per step (must fail the allocation test)."""

    def __init__(self, params: Params) -> None:
        super().__init__(params)
        self.log: list[float] = []

    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        self.log.append(t * 2.0)
        return super().step(t, yaw_rate, ay, vx, delta)


class _Transient(PaperEstimator):
    """Builds a scratch list each step and drops it (no net growth, a per-step transient)."""

    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        scratch = [yaw_rate] * 1024
        return super().step(t, scratch[-1], ay, vx, delta)


# bytes: a few float objects (24 B each), not growth. Measured (Python 3.11, with and without
# coverage: its tracer is paused) over this test's 10,000 steps, the estimator built under
# tracing: net 104 B and peak 248 B for the ekf, 32 B and 80 B for the paper's; the count of
# allocated blocks (sys.getallocatedblocks) stays flat. A leak of even one 8-byte object per
# step would show as 80 kB here (`_Leaky`), a per-step scratch list of 1,024 items as 8 kB
# (`_Transient`).
ALLOWED = 1024


@pytest.mark.parametrize("name", NAMES)
def test_a_step_allocates_nothing(name: str) -> None:
    samples = realistic_samples(18000)
    # warm-up: caches, first learning, lazily built state
    net, peak = traced_growth(
        lambda: make_estimator(name, Params()), samples[:8000], samples[8000:]
    )
    assert net < ALLOWED, f"{name}: {net} B retained over 10,000 steps"
    assert peak < ALLOWED, f"{name}: {peak} B transient peak over 10,000 steps"


@pytest.mark.parametrize("cls, what", [(_Leaky, "net"), (_Transient, "peak")])
def test_a_allocation_test_can_fail(cls: type[PaperEstimator], what: str) -> None:
    samples = realistic_samples(12000)
    net, peak = traced_growth(lambda: cls(Params()), samples[:2000], samples[2000:4000])
    assert (net if what == "net" else peak) >= ALLOWED


SPECIAL = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0, 1e-300]
_speed = hs.one_of(
    hs.sampled_from([*SPECIAL, -10.0, -1.0, 0.5, 1.99, 2.0, 90.0, 90.1]), hs.floats(-100.0, 100.0)
)
_rate = hs.one_of(hs.sampled_from(SPECIAL), hs.floats(-3.5, 3.5))
_acc = hs.one_of(hs.sampled_from(SPECIAL), hs.floats(-25.0, 25.0))
_steer = hs.one_of(hs.sampled_from(SPECIAL), hs.floats(-0.8, 0.8))


def expected_hold(params: Params, r: float, ay: float, vx: float, delta: float) -> int:
    g = params.guards
    if not all(math.isfinite(x) for x in (r, ay, vx, delta)) or not (
        abs(r) <= g.r_in_max
        and abs(ay) <= g.ay_max
        and abs(vx) <= g.vx_max
        and abs(delta) <= g.delta_max
    ):
        return st.INPUT_INVALID
    if vx < 0.0:
        return st.REVERSING | (st.SPEED_LOW if vx > -g.vx_min else 0)
    return st.SPEED_LOW if vx < g.vx_min else 0


def check_outputs(est: Estimator, params: Params) -> None:
    g = params.guards
    for key in ("vy", "r", "cf", "cr", "var_cf", "var_cr", "nis_ay"):
        value = getattr(est, key)
        assert isinstance(value, float) and math.isfinite(value), (key, value)
    assert abs(est.vy) <= g.vy_max and abs(est.r) <= g.r_max
    assert est.cf > 0.0 and est.cr > 0.0
    assert est.var_cf >= 0.0 and est.var_cr >= 0.0 and est.nis_ay >= 0.0
    assert isinstance(est.status, int) and 0 <= est.status < 1 << 16


@pytest.mark.parametrize("name", NAMES)
@settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(steps=hs.lists(hs.tuples(_rate, _acc, _speed, _steer), min_size=1, max_size=40))
def test_b_any_input_gives_finite_bounded_outputs_and_status(
    name: str, steps: list[tuple[float, float, float, float]]
) -> None:
    params = Params()
    est = make_estimator(name, params)
    for k, (r, ay, vx, delta) in enumerate(steps):
        word = est.step(k * params.dt, r, ay, vx, delta)
        assert word == est.status
        hold = expected_hold(params, r, ay, vx, delta)
        assert word & st.HOLD_MASK == hold, (r, ay, vx, delta, word)
        if hold:
            assert not word & (st.VY_VALID | st.R_VALID | st.LEARNING)
        check_outputs(est, params)


@pytest.mark.parametrize("name", NAMES)
def test_b_seeded_random_stress(name: str) -> None:
    """20 s of wild but mostly valid inputs (speed through zero, bursts of garbage)."""
    params = Params()
    est = make_estimator(name, params)
    rng = random.Random(7)
    seen = 0
    for k in range(20000):
        t = k * params.dt
        vx = 12.0 * math.cos(t / 3.0) + rng.gauss(0.0, 0.3)
        r = rng.uniform(-1.0, 1.0) if rng.random() < 0.05 else 0.3 * math.sin(2.0 * t)
        ay = rng.uniform(-15.0, 15.0) if rng.random() < 0.05 else 4.0 * math.sin(2.0 * t - 0.3)
        delta = 0.1 * math.sin(2.0 * t)
        if rng.random() < 0.01:
            r, ay, vx, delta = rng.choice(SPECIAL), rng.choice(SPECIAL), vx, delta
        word = est.step(t, r, ay, vx, delta)
        assert word & st.HOLD_MASK == expected_hold(params, r, ay, vx, delta)
        seen |= word
        check_outputs(est, params)
    assert seen & st.INPUT_INVALID and seen & st.SPEED_LOW and seen & st.REVERSING
    assert seen & st.VY_VALID


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "bad",
    [
        (math.nan, 0.0, 10.0, 0.0),
        (0.0, math.inf, 10.0, 0.0),
        (0.0, 0.0, -math.inf, 0.0),
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, -3.0, 0.0),
        (0.0, 0.0, 10.0, 1e9),
    ],
)
def test_c_resumes_after_invalid_inputs(name: str, bad: tuple[float, float, float, float]) -> None:
    samples = realistic_samples(8000)
    params = Params()
    est = make_estimator(name, params)
    for s in samples[:4000]:
        est.step(*s)
    held = (est.vy, est.r, est.cf, est.cr)
    for k in range(500):  # 0.5 s of garbage
        word = est.step(samples[4000][0] + k * 1e-3, *bad)
        assert word & st.HOLD_MASK
        assert not word & (st.VY_VALID | st.R_VALID | st.LEARNING)
        check_outputs(est, params)
    assert (est.vy, est.r, est.cf, est.cr) == held  # held, not integrated
    moved = False
    for i, s in enumerate(samples[4500:]):
        word = est.step(*s)
        assert not word & st.HOLD_MASK
        # valid again from the estimator's first output step after the hold (the ekf's
        # observer steps on 5 ms blocks)
        assert i < 10 or (word & st.VY_VALID and word & st.R_VALID)
        check_outputs(est, params)
        moved = moved or est.r != held[1]
    assert moved
    assert abs(est.r - samples[-1][1]) < 0.05  # tracking the (noisy) yaw rate again


@cache
def straight_run(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    params = Params(sensors=NOISE_LEVELS["realistic"])
    tr = simulate(
        get_scenario("straight", params.vehicle), make_estimator(name, params), params, seed=11
    )
    return tr.t, tr.cf_est, tr.cr_est


@pytest.mark.parametrize("name", NAMES)
def test_d_straight_driving_does_not_drift_stiffness(name: str) -> None:
    # 20 s of sine steering (wet) to converge, then 60 s dead straight with realistic noise
    # (a_y is noise only, 0.05 m/s² RMS). From 2 s after the last turn to the end: < 1 %.
    t, cf, cr = straight_run(name)
    k0 = int(np.searchsorted(t, 22.0))
    for est in (cf, cr):
        ref = est[k0]
        assert np.max(np.abs(est[k0:] / ref - 1.0)) < 0.01, (name, ref, est[-1])


def segment_means(name: str, dt: float) -> list[tuple[float, float]]:
    params = Params(dt=dt, sensors=NOISE_LEVELS["paper"])
    scenario = replace(get_scenario("test1", params.vehicle), duration=40.0)
    est = make_estimator(name, params)
    tr = simulate(scenario, est, params, seed=5)
    out = []
    for seg in scenario.segments[:2]:
        sel = (tr.t >= 0.5 * (seg.t0 + seg.t1)) & (tr.t < seg.t1)
        out.append((float(np.mean(tr.cf_est[sel])), float(np.mean(tr.cr_est[sel]))))
    for key in ("vy_est", "r_est", "cf_est", "cr_est"):
        assert np.all(np.isfinite(getattr(tr, key)))
    settled = tr.t >= 1.0
    assert np.all(tr.status[settled] & (st.VY_VALID | st.R_VALID) == st.VY_VALID | st.R_VALID)
    if name in ACCURATE:
        assert np.sqrt(np.mean((tr.vy_est - tr.vy_true) ** 2)) < 0.01, name  # m/s
        assert np.sqrt(np.mean((tr.r_est - tr.r_true) ** 2)) < 0.005, name  # rad/s
    return out


@pytest.mark.parametrize("name", NAMES)
def test_e_works_at_10ms(name: str) -> None:
    """Test#1 (snow, wet) at dt = 10 ms: finite, valid, and — for the resolved estimators —
    accurate states and the stiffness of the 1 ms run within 5 % (and 20 % of (m0/m)·truth)."""
    coarse = segment_means(name, 0.01)
    if name not in ACCURATE:
        return
    fine = segment_means(name, 0.001)
    p = Params()
    ratio = p.nominal.m0 / p.vehicle.m
    truth = [(558.5, 698.0), (977.4, 1222.0)]
    for (cf10, cr10), (cf1, cr1), (cft, crt) in zip(coarse, fine, truth, strict=True):
        assert cf10 == pytest.approx(cf1, rel=0.05) and cr10 == pytest.approx(cr1, rel=0.05)
        assert cf10 == pytest.approx(ratio * cft, rel=0.2)
        assert cr10 == pytest.approx(ratio * crt, rel=0.2)
