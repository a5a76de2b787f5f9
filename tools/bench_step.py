#!/usr/bin/env python3
"""bench_step - the cost of one estimator step against a plain bicycle-model Kalman filter.

    python tools/bench_step.py [--estimator ekf] [--dt 0.001 --dt 0.01] [--blocks 7]
                               [--seconds 20] [--json FILE]

The yardstick is `PlainBicycleKF` below: the textbook 2-state linear bicycle-model KF
(x = [v_y, r], fixed cornering stiffness, forward-Euler discretization at the step's speed,
yaw rate and lateral acceleration measured), written in the same pure Python as canest's
core, so that the ratio of the two says what canest's extra work costs on any machine.

For each step size both step through the same realistic-noise Test#1 inputs (--seconds of
it; a fresh filter per run, its start-up included), run for run alternately, --repeats runs
each. Every step is timed on its own (time.perf_counter_ns around the call: the timer's own
~0.1-0.2 µs is in both), and a step's cost is its least time over the runs: step k does the
same work in every run, so the least is its cost without the preemptions of a shared machine.

  ratio     mean step cost of the estimator / the KF's (and, beside it, the median ratio of
            whole runs' wall times: the same, with the load's noise)
  p99/p50   percentiles of the estimator's step costs
  x real    the step alone against the sample interval: dt / mean step cost (the whole
            `canest replay` of a 1 kHz log is measured by `tools/bench`)

Goals (issue 16 part 4): ratio ≤ 5 at dt 1 ms and 10 ms; ≥ 100× real time at 1 kHz, dt 1 ms;
p99 ≤ 3× the median.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from canest.core.estimator import make_estimator  # noqa: E402
from canest.core.params import DEG, Params  # noqa: E402
from canest.sim.scenarios import get_scenario  # noqa: E402
from canest.sim.sensors import NOISE_LEVELS  # noqa: E402
from canest.sim.vehicle import VehicleSim  # noqa: E402

Sample = tuple[float, float, float, float, float]  # t, r, a_y, V_x, δ (front wheel)


class PlainBicycleKF:
    """The yardstick: a linear 2-state bicycle-model KF, x = [v_y, r].

      v̇_y = −(C_f + C_r)/(m V)·v_y + ((l_r C_r − l_f C_f)/(m V) − V)·r + C_f/m·δ
      ṙ   = (l_r C_r − l_f C_f)/(I_z V)·v_y − (l_f² C_f + l_r² C_r)/(I_z V)·r + l_f C_f/I_z·δ
      a_y = v̇_y + V·r

    (C per axle, N/rad), x⁺ = (I + hA)·x + hB·δ, P⁺ = F·P·Fᵀ + Q, then the two scalar
    updates: r_m = r + n_r and a_m = a_y + n_a. Pure Python floats, nothing allocated.
    """

    def __init__(self, params: Params, c_per_tire: float = 1000.0) -> None:
        v = params.vehicle
        tu = params.ekf
        self.h = params.dt
        c = 2.0 * c_per_tire / DEG  # N/rad per axle
        self.im = 1.0 / params.nominal.m0
        self.iiz = 1.0 / params.nominal.iz0
        self.lf = v.lf
        self.lr = v.lr
        self.cf = c
        self.cr = c
        self.q_v = tu.ay_noise * tu.ay_noise * tu.ref_dt * self.h
        self.q_r = 1e-4 * self.h
        self.r_r = tu.r_noise * tu.r_noise * tu.ref_dt / self.h
        self.r_a = tu.ay_noise * tu.ay_noise * tu.ref_dt / self.h
        self.reset()

    def reset(self) -> None:
        self.vy = 0.0
        self.r = 0.0
        self.p00 = 1.0
        self.p01 = 0.0
        self.p11 = 0.01

    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        h = self.h
        v = vx if vx > 1.0 else 1.0
        iv = 1.0 / v
        cf = self.cf
        cr = self.cr
        lf = self.lf
        lr = self.lr
        im = self.im
        iiz = self.iiz
        mom = lr * cr - lf * cf
        a00 = -(cf + cr) * im * iv
        a01 = mom * im * iv - v
        a10 = mom * iiz * iv
        a11 = -(lf * lf * cf + lr * lr * cr) * iiz * iv
        b0 = cf * im
        b1 = lf * cf * iiz
        vy = self.vy
        r = self.r
        # predict
        f00 = 1.0 + h * a00
        f01 = h * a01
        f10 = h * a10
        f11 = 1.0 + h * a11
        vy, r = f00 * vy + f01 * r + h * b0 * delta, f10 * vy + f11 * r + h * b1 * delta
        p00 = self.p00
        p01 = self.p01
        p11 = self.p11
        q00 = f00 * p00 + f01 * p01
        q01 = f00 * p01 + f01 * p11
        q10 = f10 * p00 + f11 * p01
        q11 = f10 * p01 + f11 * p11
        p00 = q00 * f00 + q01 * f01 + self.q_v
        p01 = q00 * f10 + q01 * f11
        p11 = q10 * f10 + q11 * f11 + self.q_r
        # update with the yaw rate, H = [0, 1]
        s = p11 + self.r_r
        k0 = p01 / s
        k1 = p11 / s
        nu = yaw_rate - r
        vy += k0 * nu
        r += k1 * nu
        p00 -= k0 * p01
        p01 -= k0 * p11
        p11 -= k1 * p11
        # update with the lateral acceleration, H = [a00, a01 + V]
        h0 = a00
        h1 = a01 + v
        u0 = p00 * h0 + p01 * h1
        u1 = p01 * h0 + p11 * h1
        s = h0 * u0 + h1 * u1 + self.r_a
        k0 = u0 / s
        k1 = u1 / s
        nu = ay - (h0 * vy + h1 * r + b0 * delta)
        self.vy = vy + k0 * nu
        self.r = r + k1 * nu
        self.p00 = p00 - k0 * u0
        self.p01 = p01 - k0 * u1
        self.p11 = p11 - k1 * u1
        return 0


def inputs(dt: float, seconds: float) -> list[Sample]:
    """(t, r, a_y, V_x, δ) of realistic-noise Test#1 every dt (δ at the front wheel)."""
    p = Params(dt=dt, sensors=NOISE_LEVELS["realistic"])
    sc = get_scenario("test1", p.vehicle)
    sim = VehicleSim(sc, p, dt, seed=0)
    out = []
    for _ in range(min(round(seconds / dt), sim.n)):
        s = sim.sample()
        out.append((s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / sc.steering_ratio))
    return out


def time_block(step: Callable[..., int], data: Sequence[Sample]) -> float:
    """Mean ns per step over the data, one timed loop."""
    clock = time.perf_counter_ns
    t0 = clock()
    for t, r, ay, vx, d in data:
        step(t, r, ay, vx, d)
    return (clock() - t0) / len(data)


def time_steps(step: Callable[..., int], data: Sequence[Sample], out: list[int], at: int) -> None:
    """Each step timed on its own, into out[at:at + len(data)] (ns)."""
    clock = time.perf_counter_ns
    k = at
    for t, r, ay, vx, d in data:
        t0 = clock()
        step(t, r, ay, vx, d)
        out[k] = clock() - t0
        k += 1


def pct(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    return float(s[min(len(s) - 1, max(0, round(q / 100.0 * (len(s) - 1))))])


def bench(estimator: str, dt: float, repeats: int, seconds: float) -> dict[str, Any]:
    params = Params(dt=dt)
    data = inputs(dt, seconds)
    n = len(data)
    runs: dict[str, list[list[int]]] = {"est": [], "kf": []}
    walls: dict[str, list[float]] = {"est": [], "kf": []}
    for b in range(repeats):
        order = ("est", "kf") if b % 2 == 0 else ("kf", "est")
        for who in order:
            f = make_estimator(estimator, params) if who == "est" else PlainBicycleKF(params)
            walls[who].append(time_block(f.step, data))
            f = make_estimator(estimator, params) if who == "est" else PlainBicycleKF(params)
            out = [0] * n
            time_steps(f.step, data, out, 0)
            runs[who].append(out)
    # step k does the same work in every run (a fresh filter on the same inputs): its least
    # time over the runs is its cost without the preemptions of a shared machine
    best = {who: [min(col) for col in zip(*rs, strict=True)] for who, rs in runs.items()}
    est, kf = best["est"], best["kf"]
    mean_us = sum(est) / n / 1e3
    kf_us = sum(kf) / n / 1e3
    p50, p99 = pct(est, 50) / 1e3, pct(est, 99) / 1e3
    k50, k99 = pct(kf, 50) / 1e3, pct(kf, 99) / 1e3
    wall_ratios = [a / b for a, b in zip(walls["est"], walls["kf"], strict=True)]
    return {
        "estimator": estimator,
        "dt_s": dt,
        "steps": n,
        "repeats": repeats,
        "us_per_step": mean_us,
        "kf_us_per_step": kf_us,
        "ratio_to_kf": mean_us / kf_us,
        "x_real_time_step_only": dt * 1e6 / mean_us,
        "p50_us": p50,
        "p90_us": pct(est, 90) / 1e3,
        "p99_us": p99,
        "max_us": max(est) / 1e3,
        "p99_over_p50": p99 / p50,
        "kf_p50_us": k50,
        "kf_p99_us": k99,
        "kf_p99_over_p50": k99 / k50,
        "wall_us_per_step": statistics.median(walls["est"]) / 1e3,
        "wall_kf_us_per_step": statistics.median(walls["kf"]) / 1e3,
        "wall_ratio_to_kf": statistics.median(wall_ratios),
        "wall_ratio_range": [min(wall_ratios), max(wall_ratios)],
        "load_average": list(os.getloadavg()),
    }


def run(estimator: str, dts: Sequence[float], repeats: int, seconds: float) -> list[dict[str, Any]]:
    rows = []
    for dt in dts:
        r = bench(estimator, dt, repeats, seconds)
        rows.append(r)
        print(
            f"bench_step: {estimator} dt {dt * 1e3:g} ms: {r['us_per_step']:.2f} µs/step, "
            f"plain KF {r['kf_us_per_step']:.2f} µs: {r['ratio_to_kf']:.2f}× (wall time of whole "
            f"runs: {r['wall_ratio_to_kf']:.2f}×, {r['wall_ratio_range'][0]:.2f}–"
            f"{r['wall_ratio_range'][1]:.2f}); per step p50 "
            f"{r['p50_us']:.2f}, p90 {r['p90_us']:.2f}, p99 {r['p99_us']:.2f} µs "
            f"({r['p99_over_p50']:.1f}×; KF "
            f"{r['kf_p99_over_p50']:.1f}×); step alone {r['x_real_time_step_only']:.0f}× "
            f"real time; load {r['load_average'][0]:.2f}",
            file=sys.stderr,
            flush=True,
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--dt", action="append", type=float, help="s (default 0.001 and 0.01)")
    ap.add_argument("--repeats", type=int, default=5, help="alternating timed runs each")
    ap.add_argument("--seconds", type=float, default=20.0, help="of Test#1 per block")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = run(a.estimator, a.dt or [0.001, 0.01], a.repeats, a.seconds)
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
