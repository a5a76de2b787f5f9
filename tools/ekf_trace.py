"""Trace one `ekf` run: the estimate, its claimed σ and the events of the filter over time.

For a simulator run (either plant), at each requested time: C_f and C_r against the truth
(error %) with their claimed relative σ, the Mahalanobis distance of that error under the
published covariance (how many claimed σ the estimate is off), v_y's error against its σ, μ
and its σ, and the biases. For every run (also a recorded log, `--log`): each road-change
detection and each reset, with the stiffness before and after.

    python tools/ekf_trace.py test2 --seed 4                       # Test#2 at 10 ms
    python tools/ekf_trace.py track --plant mb --car 1 --every 5
    python tools/ekf_trace.py test2 --set c_rate_max=1e9           # without the trust region
    python tools/ekf_trace.py --log rav4.log.gz --vehicle toyota-rav4-2018 --vehicle-dbc x.dbc
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from canest.core.ekf import EkfEstimator
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario, scenario_names
from canest.sim.sensors import NOISE_LEVELS

# t, C_f, C_r, var C_f, cov, var C_r, b_r, b_ay, μ, σ_μ, v_y, σ_vy
Row = tuple[float, float, float, float, float, float, float, float, float, float, float, float]


class Tracer:
    """Wraps an `EkfEstimator`'s step: records its outputs after each step, prints its
    events (road-change detections, resets)."""

    def __init__(self, est: EkfEstimator) -> None:
        self.est = est
        self.rows: list[Row] = []
        self._step = est.step
        est.step = self.step  # type: ignore[method-assign, assignment]

    def step(self, t: float, *inputs: float) -> int:
        est = self.est
        changes, resets, cf, cr = est.changes, est.resets, est.cf, est.cr
        word = self._step(t, *inputs)
        self.rows.append(
            (
                t,
                est.cf,
                est.cr,
                est.var_cf,
                est.cov_c,
                est.var_cr,
                est.bias_r,
                est.bias_ay,
                est.mu,
                est.std_mu,
                est.vy,
                est.std_vy,
            )
        )
        if est.changes != changes:
            print(
                f"t {t:8.3f}  road change detected: C_f {est.cf:7.1f}, C_r {est.cr:7.1f} "
                f"N/deg, σ {math.sqrt(est.var_cf):.0f} / {math.sqrt(est.var_cr):.0f}"
            )
        if est.resets != resets:
            print(
                f"t {t:8.3f}  reset: C_f {cf:7.1f} -> {est.cf:7.1f}, C_r {cr:7.1f} -> "
                f"{est.cr:7.1f} N/deg"
            )
        return word


def trace_simulation(a: argparse.Namespace, tuning: dict[str, Any]) -> None:
    spec = PlantSpec(a.plant, a.car)
    params = sim_params(a.dt, a.noise, a.bias, a.nominal, plant=spec)
    params = replace(params, ekf=replace(params.ekf, **tuning))
    est = EkfEstimator(params)
    tracer = Tracer(est)
    sc = get_scenario(a.scenario, params.vehicle, spec)
    tr = simulate(sc, est, params, seed=a.seed, plant=spec)
    rows = np.array(tracer.rows)
    print(
        f"\n# {a.scenario} on {tr.plant}, seed {a.seed}, dt {a.dt * 1e3:g} ms, noise "
        f"{a.noise}, bias {a.bias}, tuning {tuning}: {est.changes} detections, {est.resets} "
        "resets"
    )
    print(
        "    t s   C_f err %  (σ %)   C_r err %  (σ %)   Mahalanobis   v_y err m/s (σ)   "
        "μ (σ)         b_r mrad/s  b_ay mm/s²"
    )
    times = a.at or list(np.arange(a.every, tr.t[-1] + 1e-9, a.every))
    for t in times:
        i = min(int(np.searchsorted(tr.t, t)), len(rows) - 1)
        _, cf, cr, p00, p01, p11, br, bay, mu, smu, vy, svy = rows[i]
        ef, er = cf - tr.cf_true[i], cr - tr.cr_true[i]
        det = p00 * p11 - p01 * p01
        md = math.sqrt(max(0.0, (ef * ef * p11 - 2 * ef * er * p01 + er * er * p00) / det))
        sf, sr = 100 * math.sqrt(p00) / cf, 100 * math.sqrt(p11) / cr
        print(
            f"{tr.t[i]:7.2f}   {100 * ef / tr.cf_true[i]:+8.1f}  ({sf:4.1f})"
            f"   {100 * er / tr.cr_true[i]:+8.1f}  ({sr:4.1f})"
            f"   {md:10.1f}   {vy - tr.vy_true[i]:+8.3f} ({svy:.3f})   {mu:.2f} ({smu:.2f})"
            f"   {1e3 * br:+9.3f}   {1e3 * bay:+9.1f}"
        )


def trace_log(a: argparse.Namespace, tuning: dict[str, Any]) -> None:
    from canest.core.estimator import make_estimator
    from canest.replay import replay
    from canest.vehicles import load_vehicle_config

    config = load_vehicle_config(a.config, a.vehicle, a.vehicle_dbc)
    config = replace(
        config, params=replace(config.params, ekf=replace(config.params.ekf, **tuning))
    )
    params = replace(config.params, dt=config.estimator.dt)
    est: Any = make_estimator("ekf", params)
    Tracer(est)
    res = replay(config, a.log, estimator=est)
    tr = res.trace
    print(
        f"\n# {a.log}: {res.method} path, {est.changes} detections, {est.resets} resets; "
        f"v_y and r valid {100 * tr.fraction(3):.1f} % of the steps, max |v_y| "
        f"{float(np.max(np.abs(tr.vy))):.3f} m/s, C_f {tr.cf.min():.0f}..{tr.cf.max():.0f}, "
        f"C_r {tr.cr.min():.0f}..{tr.cr.max():.0f} N/deg"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="test2", choices=scenario_names())
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("-n", "--noise", default="realistic", choices=sorted(NOISE_LEVELS))
    ap.add_argument("--bias", action="store_true")
    ap.add_argument("--nominal", default="exact", choices=("exact", "paper"))
    ap.add_argument("--plant", default="bicycle", choices=("bicycle", "mb"))
    ap.add_argument("--car", type=int, default=1, help="the MB plant's car (1-3)")
    ap.add_argument("--at", type=float, action="append", help="a time to print (repeatable)")
    ap.add_argument("--every", type=float, default=2.5, help="s between printed times")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an EkfTuning field",
    )
    ap.add_argument("--log", type=Path, help="trace a recorded log instead (canest replay's)")
    ap.add_argument("--config", type=Path)
    ap.add_argument("--vehicle")
    ap.add_argument("--vehicle-dbc", type=Path)
    a = ap.parse_args(argv)
    tuning: dict[str, Any] = {}
    for item in a.set:
        k, v = item.split("=", 1)
        try:
            tuning[k] = float(v)
        except ValueError:
            tuning[k] = v
    if a.log is not None:
        trace_log(a, tuning)
    else:
        trace_simulation(a, tuning)
    return 0


if __name__ == "__main__":
    sys.exit(main())
