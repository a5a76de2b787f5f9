"""Measure the paper estimator (and any other registered one) against the simulator.

For each scenario × noise level × estimator: per segment, the stiffness estimate averaged over
the segment's last half, its error against the truth and against (m0/m)·truth (ERRATA 10), the
RMS v_y and r errors over the run, and the mean cost of one step.

    python tools/paper_check.py                       # the docs/paper.md tables
    python tools/paper_check.py -s test1 -n paper -e paper --dt 0.01
    python tools/paper_check.py --ablate              # one ERRATA switch reverted at a time
    python tools/paper_check.py --bench -e paper -e paper-literal -e ekf   # µs/step alone
    python tools/paper_check.py --plant-dt 1e-4       # plant RK4 at 0.1 ms (docs/paper.md)
"""

from __future__ import annotations

import argparse
import ast
import math
import platform
import random
import sys
import time
import tracemalloc
from dataclasses import replace

import numpy as np

import canest.sim.vehicle as vehicle_sim
from canest.core.estimator import Estimator, make_estimator
from canest.core.paper import PaperEstimator
from canest.core.params import Params
from canest.sim.run import SimTrace, simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS

ABLATIONS: dict[str, dict[str, object]] = {
    "1 ψ̈ in eq 8": {"fix_ay_model": False},
    "2 −M sign": {"fix_observer_sign": False},
    "3 l_f in H2": {"fix_h_lr": False},
    "4 K̂ = ρ·abs(e)": {"fix_gain_rate": False},
    "5 no N/deg↔N/rad": {"fix_units": False},
    "6 e3 bounds 8/2600": {"fix_bounds": False},
    "8 σ per step": {"sigma": 0.0015, "sigma_per": "step"},
    "8 σ = 0.0015 per second": {"sigma": 0.0015, "sigma_per": "second"},
}


def segment_rows(tr: SimTrace, params: Params) -> list[dict[str, float | str]]:
    ratio = params.nominal.m0 / params.vehicle.m
    rows: list[dict[str, float | str]] = []
    for seg in tr.scenario.segments:
        mid = 0.5 * (seg.t0 + seg.t1)
        sel = (tr.t >= mid) & (tr.t < seg.t1)
        cf = float(np.mean(tr.cf_est[sel]))
        cr = float(np.mean(tr.cr_est[sel]))
        rows.append(
            {
                "segment": seg.name,
                "cf": cf,
                "cr": cr,
                "cf_truth": 100.0 * (cf / seg.cf - 1.0),
                "cr_truth": 100.0 * (cr / seg.cr - 1.0),
                "cf_m0": 100.0 * (cf / (ratio * seg.cf) - 1.0),
                "cr_m0": 100.0 * (cr / (ratio * seg.cr) - 1.0),
            }
        )
    return rows


def run(
    scenario: str,
    noise: str,
    estimator: str,
    dt: float,
    seed: int,
    tuning: dict[str, object] | None = None,
) -> tuple[SimTrace, Params]:
    """One run; `tuning` overrides PaperTuning fields of the `paper` estimator."""
    params = Params(dt=dt, sensors=NOISE_LEVELS[noise])
    est: Estimator
    if tuning:
        params = replace(params, paper=replace(params.paper, **tuning))  # type: ignore[arg-type]
        est = PaperEstimator(params)
    else:
        est = make_estimator(estimator, params)
    tr = simulate(get_scenario(scenario, params.vehicle), est, params, seed=seed)
    return tr, params


HEADER = (
    "| run | segment | Cf N/deg | vs truth | vs (m0/m)·truth | Cr N/deg | vs truth "
    "| vs (m0/m)·truth | v_y RMS mm/s | r RMS mrad/s | µs/step |\n"
    "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def report(label: str, tr: SimTrace, params: Params) -> None:
    vy_rms = float(np.sqrt(np.mean((tr.vy_est - tr.vy_true) ** 2)))
    r_rms = float(np.sqrt(np.mean((tr.r_est - tr.r_true) ** 2)))
    for i, r in enumerate(segment_rows(tr, params)):
        tail = f"{1000 * vy_rms:.2f} | {1000 * r_rms:.3f} | {tr.step_us:.2f}" if i == 0 else " | | "
        print(
            f"| {label if i == 0 else ''} | {r['segment']} | {r['cf']:.1f} | "
            f"{r['cf_truth']:+.1f} % | {r['cf_m0']:+.1f} % | {r['cr']:.1f} | "
            f"{r['cr_truth']:+.1f} % | {r['cr_m0']:+.1f} % | {tail} |"
        )


def bench(names: list[str], dt: float, n: int = 100_000) -> None:
    """Cost of one step alone (best of 3 over n pre-drawn samples) and traced allocations."""
    rng = random.Random(1)
    w = 0.5 * math.pi
    samples = [
        (
            k * dt,
            0.05 * math.sin(w * k * dt) + rng.gauss(0.0, 0.005),
            0.5 * math.sin(w * k * dt - 0.3) + rng.gauss(0.0, 0.05),
            10.0,
            0.018 * math.sin(w * k * dt),
        )
        for k in range(n)
    ]
    print(
        "| estimator | dt s | µs/step | traced net B | traced peak B (10,000 steps) |\n"
        "|---|---:|---:|---:|---:|"
    )
    for name in names:
        est = make_estimator(name, Params(dt=dt))
        step = est.step
        for t, r, ay, vx, d in samples[:2000]:
            step(t, r, ay, vx, d)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for t, r, ay, vx, d in samples:
                step(t, r, ay, vx, d)
            best = min(best, (time.perf_counter() - t0) / n * 1e6)
        window = samples[:10_000]
        tracemalloc.start()
        for t, r, ay, vx, d in samples[:1000]:
            step(t, r, ay, vx, d)
        start = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for t, r, ay, vx, d in window:
            step(t, r, ay, vx, d)
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"| {name} | {dt} | {best:.2f} | {cur - start} | {peak - start} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-s", "--scenario", action="append")
    ap.add_argument("-n", "--noise", action="append")
    ap.add_argument("-e", "--estimator", action="append")
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ablate", action="store_true", help="revert one ERRATA switch at a time")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a PaperTuning field of `paper` (Python literal), repeatable",
    )
    ap.add_argument(
        "--bench",
        action="store_true",
        help="time one step alone (no simulator) and trace its allocations",
    )
    ap.add_argument(
        "--plant-dt",
        type=float,
        default=None,
        help="the plant's RK4 step (canest.sim.vehicle.PLANT_DT, default 1 ms)",
    )
    a = ap.parse_args(argv)
    overrides: dict[str, object] = {}
    for item in a.set:
        key, _, value = item.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    if a.plant_dt is not None:
        vehicle_sim.PLANT_DT = a.plant_dt
    scenarios = a.scenario or ["test1", "test2"]
    noises = a.noise or ["none", "paper", "realistic"]
    estimators = a.estimator or ["paper", "paper-literal"]
    print(
        f"# {platform.platform()}, Python {sys.version.split()[0]}, dt = {a.dt} s, "
        f"seed {a.seed}, plant RK4 step {vehicle_sim.PLANT_DT} s, overrides {overrides}"
    )
    if a.bench:
        bench(estimators, a.dt)
        return 0
    print(
        "# per segment: stiffness averaged over its last half; v_y, r RMS over the run; "
        "µs/step as the simulator times it"
    )
    print(HEADER)
    for sc in scenarios:
        for nz in noises:
            if a.ablate:
                for label, tuning in ABLATIONS.items():
                    tr, params = run(sc, nz, "paper", a.dt, a.seed, {**overrides, **tuning})
                    report(f"{sc} {nz} ERRATA {label}", tr, params)
                continue
            for es in estimators:
                tr, params = run(sc, nz, es, a.dt, a.seed, overrides if es == "paper" else None)
                report(f"{sc} {nz} {es}", tr, params)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
