"""tools/bench_step.py: the yardstick KF is a working filter, and the bench reports its figures."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from canest.core.params import Params

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def _bench_step():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_step", TOOLS / "bench_step.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_step"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_plain_kf_converges_to_its_models_steady_turn() -> None:
    bs = _bench_step()
    kf = bs.PlainBicycleKF(Params(dt=0.01))
    v, delta = 20.0, 0.02
    # the model's own steady state: A·x + B·δ = 0, then r and a_y = V·r measured exactly
    mom = kf.lr * kf.cr - kf.lf * kf.cf
    a00, a01 = -(kf.cf + kf.cr) * kf.im / v, mom * kf.im / v - v
    a10, a11 = mom * kf.iiz / v, -(kf.lf**2 * kf.cf + kf.lr**2 * kf.cr) * kf.iiz / v
    b0, b1 = kf.cf * kf.im, kf.lf * kf.cf * kf.iiz
    det = a00 * a11 - a01 * a10
    vy = -(a11 * b0 - a01 * b1) * delta / det
    r = -(a00 * b1 - a10 * b0) * delta / det
    for k in range(1000):
        kf.step(k * 0.01, r, v * r, v, delta)
    assert abs(kf.r - r) < 1e-3 * abs(r) and abs(kf.vy - vy) < 1e-3 * abs(vy) + 1e-6
    assert kf.p00 > 0.0 and kf.p11 > 0.0 and kf.p00 * kf.p11 > kf.p01 * kf.p01


def test_bench_reports_ratio_and_percentiles() -> None:
    bs = _bench_step()
    r = bs.bench("ekf", 0.01, 2, 2.0)
    assert r["steps"] == 200
    assert r["us_per_step"] > 0.0 and r["kf_us_per_step"] > 0.0
    assert r["ratio_to_kf"] == r["us_per_step"] / r["kf_us_per_step"]
    assert r["p50_us"] <= r["p90_us"] <= r["p99_us"] <= r["max_us"]
