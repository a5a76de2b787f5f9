"""Measure the `ekf` estimator against the simulator: per segment errors, t10, v_y/r RMS, cost.

For each scenario × dt × seed (× bias): the stiffness estimate averaged over each segment's last
half and its signed error against the truth, t10 (time from the segment start to within ±10 %
for good), v_y and r RMS errors after the first second, and the mean cost of one step.

    python tools/ekf_eval.py                          # the docs/estimator.md tables (10 seeds)
    python tools/ekf_eval.py -s test1 --dt 0.01 --seeds 3
    python tools/ekf_eval.py --set q_c_common=1e-5 --set cd_threshold=40   # try a tuning
    python tools/ekf_eval.py -s test2 --sensor r_noise=0 --sensor vx_noise=0  # a_y noise only
    python tools/ekf_eval.py -s crawl -s lane-change --seeds 3   # any scenario
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from canest.core.estimator import make_estimator
from canest.core.params import EkfTuning, Params
from canest.sim.metrics import report
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario, scenario_names
from canest.sim.sensors import BIAS, NOISE_LEVELS

SCENARIOS = ("test1", "test2", "straight")  # the default set (the goals' scenarios)


def make_params(
    dt: float,
    noise: str,
    bias: bool,
    nominal: str,
    tuning: dict[str, float],
    sensor: dict[str, float] | None = None,
) -> Params:
    sensors = NOISE_LEVELS[noise]
    if bias:
        sensors = replace(sensors, **BIAS)
    if sensor:
        sensors = replace(sensors, **sensor)
    p = Params(dt=dt, sensors=sensors, ekf=replace(EkfTuning(), **tuning))
    return p.with_exact_nominal() if nominal == "exact" else p


Job = tuple[str, float, int, str, bool, str, dict[str, float], str, dict[str, float]]


def run_one(job: Job) -> dict[str, Any]:
    scenario, dt, seed, noise, bias, nominal, tuning, est_name, sensor = job
    params = make_params(dt, noise, bias, nominal, tuning, sensor)
    sc = get_scenario(scenario, params.vehicle)
    est = make_estimator(est_name, params)
    tr = simulate(sc, est, params, seed=seed)
    rep = report(tr, est_name, noise, nominal, params, bias=bias, seed=seed)
    if scenario == "straight":
        # Drift over the straight: estimate at its end vs at its start (t = 20 s + 2 s settle).
        i0 = int(np.searchsorted(tr.t, 22.0))
        rep["cf_drift_pct"] = float((tr.cf_est[-1] / tr.cf_est[i0] - 1.0) * 100.0)
        rep["cr_drift_pct"] = float((tr.cr_est[-1] / tr.cr_est[i0] - 1.0) * 100.0)
    rep["changes"] = getattr(est, "changes", None)
    rep["resets"] = getattr(est, "resets", None)
    rep["resets"] = getattr(est, "resets", None)
    return rep


def fmt(v: float | None, spec: str = "+6.2f") -> str:
    return "  none" if v is None else format(v, spec)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "-s",
        "--scenario",
        action="append",
        choices=scenario_names(),
        help=f"(repeatable; default: {', '.join(SCENARIOS)})",
    )
    ap.add_argument("--dt", action="append", type=float)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("-n", "--noise", default="realistic", choices=sorted(NOISE_LEVELS))
    ap.add_argument("--bias", action="store_true", help="add canest.sim.sensors.BIAS")
    ap.add_argument("--nominal", default="exact", choices=("exact", "paper"))
    ap.add_argument("-e", "--estimator", default="ekf")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an EkfTuning field",
    )
    ap.add_argument(
        "--sensor",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a Sensors field of the noise level (e.g. r_noise=0)",
    )
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("-q", "--quiet", action="store_true", help="only the summary lines")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    tuning = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    sensor = {k: float(v) for k, v in (s.split("=", 1) for s in a.sensor)}
    scenarios = a.scenario or list(SCENARIOS)
    dts = a.dt or [0.001, 0.01]
    print(
        f"# {platform.platform()}, Python {platform.python_version()}, "
        f"noise={a.noise}, bias={a.bias}, nominal={a.nominal}, tuning={tuning}, "
        f"sensor={sensor}"
    )
    jobs: list[Job] = [
        (s, dt, seed, a.noise, a.bias, a.nominal, tuning, a.estimator, sensor)
        for s in scenarios
        for dt in dts
        for seed in range(a.seed0, a.seed0 + a.seeds)
    ]
    with mp.Pool(a.jobs) as pool:
        reps = pool.map(run_one, jobs)
    for s in scenarios:
        for dt in dts:
            rs = [r for r in reps if r["scenario"] == s and r["dt"] == dt]
            print(f"\n## {s}, dt = {dt * 1000:g} ms, {len(rs)} seeds")
            _print_segments(rs, a.quiet)
            _print_run(s, rs)
    return 0


def _print_segments(rs: list[dict[str, Any]], quiet: bool) -> None:
    """Per segment, over the seeds' reports `rs`: the C_f, C_r errors and the t10 times."""
    segs = [seg["name"] for seg in rs[0]["segments"]]
    for i, name in enumerate(segs):
        cf = np.array([r["segments"][i]["cf_err_pct"] or np.nan for r in rs])
        cr = np.array([r["segments"][i]["cr_err_pct"] or np.nan for r in rs])
        tf = [r["segments"][i]["cf_t10_s"] for r in rs]
        tc = [r["segments"][i]["cr_t10_s"] for r in rs]
        t10 = [
            max(x if x is not None else 99.0, y if y is not None else 99.0)
            for x, y in zip(tf, tc, strict=True)
        ]
        print(
            f"  {name:9s} Cf err % mean {np.nanmean(cf):+6.2f} max|.| "
            f"{np.nanmax(np.abs(cf)):5.2f} | Cr err % mean {np.nanmean(cr):+6.2f} "
            f"max|.| {np.nanmax(np.abs(cr)):5.2f} | t10 s median "
            f"{np.median(t10):5.2f} max {max(t10):5.2f}"
        )
        if not quiet:
            print("            Cf " + " ".join(fmt(v) for v in cf))
            print("            Cr " + " ".join(fmt(v) for v in cr))


def _print_run(scenario: str, rs: list[dict[str, Any]]) -> None:
    """Over the seeds' reports `rs`: the v_y and r errors, the step time, the resets, and on
    the straight the stiffness drift."""
    vy = np.array([r["vy_rms"] or np.nan for r in rs]) * 1000.0
    rr = np.array([r["r_rms"] or np.nan for r in rs]) * 1000.0
    us = np.array([r["step_us"] for r in rs])
    ch = [r["changes"] for r in rs]
    print(
        f"  v_y RMS mm/s mean {np.nanmean(vy):5.2f} max {np.nanmax(vy):5.2f} | "
        f"r RMS mrad/s mean {np.nanmean(rr):5.3f} max {np.nanmax(rr):5.3f} | "
        f"step {np.median(us):5.1f} µs (in-sim mean) | changes {ch} | "
        f"resets {[r['resets'] for r in rs]}"
    )
    if scenario == "straight":
        df = np.array([r["cf_drift_pct"] for r in rs])
        dr = np.array([r["cr_drift_pct"] for r in rs])
        print(
            f"  straight drift % Cf max|.| {np.max(np.abs(df)):.3f}, "
            f"Cr max|.| {np.max(np.abs(dr)):.3f}"
        )


if __name__ == "__main__":
    sys.exit(main())
