"""Trace one `ekf` run: the estimate, its claimed std and the events of the filter over time.

For a simulator run, at each requested time: C_f and C_r against the truth (error %), the
claimed relative std √P/C, the Mahalanobis distance of the error under P_CC (how many claimed
σ the estimate is off), and the biases. For every run (also a recorded log, `--log`): each
road-change detection and each window re-fit the gate accepted (E12, E23 of
docs/estimator.md), with the stiffness before and after.

    python tools/ekf_trace.py test2 --seed 4                       # Test#2 at 10 ms
    python tools/ekf_trace.py test2 --seed 4 --noise none --set refit_window=0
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
from canest.core.params import EkfTuning, Params
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario, scenario_names
from canest.sim.sensors import BIAS, NOISE_LEVELS

Row = tuple[float, float, float, float, float, float, float, float, float]


class Tracer:
    """Wraps an `EkfEstimator`'s step: records its state after each step, prints its events."""

    def __init__(self, est: EkfEstimator) -> None:
        self.est = est
        self.rows: list[Row] = []  # t, C_f, C_r, P00, P01, P11, b_r, b_ay, refits
        self._step = est.step
        est.step = self.step  # type: ignore[method-assign]

    def step(self, t: float, *inputs: float) -> int:
        est = self.est
        changes, refits, cf, cr = est.changes, est.refits, est.cf, est.cr
        word = self._step(t, *inputs)
        p = est.p
        self.rows.append((t, est.cf, est.cr, p[0], p[1], p[4], est.theta[2], est.theta[3],
                          float(est.refits)))
        if est.changes != changes:
            print(f"t {t:8.3f}  road change detected")
        if est.refits != refits:
            print(f"t {t:8.3f}  re-fit taken: C_f {cf:7.1f} -> {est.cf:7.1f}, C_r {cr:7.1f} -> "
                  f"{est.cr:7.1f} N/deg (window {est.wr_run * est.wr_h:.1f} s, std "
                  f"{math.sqrt(p[0]):.1f} / {math.sqrt(p[4]):.1f})")
        return word


def trace_simulation(a: argparse.Namespace, tuning: dict[str, float]) -> None:
    sensors = NOISE_LEVELS[a.noise]
    if a.bias:
        sensors = replace(sensors, **BIAS)
    params = Params(dt=a.dt, sensors=sensors, ekf=replace(EkfTuning(), **tuning))
    if a.nominal == "exact":
        params = params.with_exact_nominal()
    est = EkfEstimator(params)
    tracer = Tracer(est)
    tr = simulate(get_scenario(a.scenario, params.vehicle), est, params, seed=a.seed)
    rows = np.array(tracer.rows)
    print(f"\n# {a.scenario}, seed {a.seed}, dt {a.dt * 1e3:g} ms, noise {a.noise}, "
          f"bias {a.bias}, tuning {tuning}: {est.refits} re-fits, {est.changes} detections")
    print("    t s   C_f err %  (std %)   C_r err %  (std %)   Mahalanobis   b_r mrad/s  "
          "b_ay mm/s²")
    times = a.at or list(np.arange(a.every, tr.t[-1] + 1e-9, a.every))
    for t in times:
        i = min(int(np.searchsorted(tr.t, t)), len(rows) - 1)
        _, cf, cr, p00, p01, p11, br, bay, _ = rows[i]
        ef, er = cf - tr.cf_true[i], cr - tr.cr_true[i]
        det = p00 * p11 - p01 * p01
        md = math.sqrt(max(0.0, (ef * ef * p11 - 2 * ef * er * p01 + er * er * p00) / det))
        sf, sr = 100 * math.sqrt(p00) / cf, 100 * math.sqrt(p11) / cr
        print(f"{tr.t[i]:7.2f}   {100 * ef / tr.cf_true[i]:+8.1f}  ({sf:5.1f})"
              f"   {100 * er / tr.cr_true[i]:+8.1f}  ({sr:5.1f})"
              f"   {md:10.1f}   {1e3 * br:+9.3f}   {1e3 * bay:+9.1f}")


def trace_log(a: argparse.Namespace, tuning: dict[str, float]) -> None:
    from canest.core.estimator import make_estimator
    from canest.replay import load_vehicle_config, replay

    config = load_vehicle_config(a.config, a.vehicle, a.vehicle_dbc)
    config = replace(config, params=replace(config.params,
                                            ekf=replace(config.params.ekf, **tuning)))
    params = replace(config.params, dt=config.estimator.dt)
    est: Any = make_estimator("ekf", params)
    Tracer(est)
    res = replay(config, a.log, estimator=est)
    tr = res.trace
    print(f"\n# {a.log}: {res.method} path, {est.refits} re-fits, {est.changes} detections; "
          f"v_y and r valid {100 * tr.fraction(3):.1f} % of the steps, max |v_y| "
          f"{float(np.max(np.abs(tr.vy))):.3f} m/s, C_f {tr.cf.min():.0f}..{tr.cf.max():.0f}, "
          f"C_r {tr.cr.min():.0f}..{tr.cr.max():.0f} N/deg")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="test2", choices=scenario_names())
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("-n", "--noise", default="realistic", choices=sorted(NOISE_LEVELS))
    ap.add_argument("--bias", action="store_true")
    ap.add_argument("--nominal", default="exact", choices=("exact", "paper"))
    ap.add_argument("--at", type=float, action="append", help="a time to print (repeatable)")
    ap.add_argument("--every", type=float, default=2.5, help="s between printed times")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override an EkfTuning field")
    ap.add_argument("--log", type=Path, help="trace a recorded log instead (canest replay's)")
    ap.add_argument("--config", type=Path)
    ap.add_argument("--vehicle")
    ap.add_argument("--vehicle-dbc", type=Path)
    a = ap.parse_args(argv)
    tuning = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    if a.log is not None:
        trace_log(a, tuning)
    else:
        trace_simulation(a, tuning)
    return 0


if __name__ == "__main__":
    sys.exit(main())
