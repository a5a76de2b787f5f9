#!/usr/bin/env python3
"""Ablation of the ekf's mechanisms: each one switched off in turn, on the limit scenarios.

    python tools/ablation.py                        # every variant, 2 seeds; prints the table
    python tools/ablation.py --seeds 3 --out docs/estimator.md   # writes its section there
    python tools/ablation.py --only default,no-trust-region

A mechanism earns its place where switching it off makes some figure worse. Each variant is
the default tuning with one change (`VARIANTS`). The runs: every limit scenario (short variant)
on the multibody plant, car 1, and the paper's Test#1 and Test#2 on the bicycle plant, at dt
10 ms, realistic noise with bias, the car's own nominal, seeds 0..N−1. The figures:
- **v_y / best**: v_y RMS over the best baseline's (`canest.baselines`), geometric mean over
  the MB scenarios (median of the seeds);
- **v_y lin**: the largest (over the MB scenarios) median v_y RMS where |a_y| < 4 m/s²;
- **> 3σ v_y, C**: of the rows flagged VY_VALID (CF_VALID, CR_VALID), the share beyond 3σ of
  the estimator's own σ, pooled over every run (the goal is ≤ 1 %);
- **valid v_y**: the share of rows flagged VY_VALID, pooled;
- **C err MB**: the median |relative error| of the final C_f, C_r on the MB plant;
- **μ ±0.1**: the share of rows with μ within 0.1 of the truth once |a_y| has exceeded 0.6·μ·g
  for a second (MB, the scenarios that reach it), pooled;
- **Test#1/#2**: the worst segment's stiffness error on the bicycle plant, median of the seeds.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from mdsection import machine_line, write_section  # type: ignore[import-not-found]  # tools/, on sys.path

from canest.baselines import trace_errors
from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.sim.limits import LIMIT_SCENARIOS
from canest.sim.metrics import report
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

ROOT = Path(__file__).resolve().parent.parent
START = "<!-- ablation:start (tools/ablation.py writes this section) -->"
END = "<!-- ablation:end -->"
DT = 0.01
MU_PEAK_MB = 1.0489  # the MB tire's p_dy1: its peak friction on a road of μ 1
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "default": ("the default tuning", {}),
    "linear-tire": ("the linear tire in the model (no friction)", {"tire": "linear"}),
    "brush-tire": ("the brush (Fiala) tire in place of tanh", {"tire": "brush"}),
    "no-trust-region": ("no bound on the stiffness's rate of change", {"c_rate_max": 1e9}),
    "no-inflation": ("no innovation-consistency inflation (L7)", {"inflate_max": 1.0}),
    "no-detector": ("no road-change detector", {"cd_threshold": 1e12}),
    "no-linear-gate": ("learning at any tire usage", {"learn_usage": 0.999}),
    "no-huber": ("innovations beyond the gate not clipped (gate 1e6 σ)", {"gate": 1e6}),
    "no-kin-error": ("no relative error of the kinematics", {"obs_kin_error": 0.0}),
    "small-yaw-error": ("the yaw model's error density 1e-4", {"obs_q_r": 1e-4}),
    "no-tire-bias": (
        "v_y's σ without the tire model's persistent error",
        {"obs_tire_bias": 0.0, "obs_slip_offset": 0.0},
    ),
    "no-model-std": ("the stiffness σ without the model's share", {"c_model_std": 0.0}),
    "learn-inertia": ("the yaw-inertia scale learned too", {"learn_inertia": True}),
    "gain-near-straights": (
        "the accelerometer gain learned near straights too (cal_gain_min 0)",
        {"cal_gain_min": 0.0},
    ),
    "roll-lag": (
        "the accelerometer's tilt lagging the body's a_y by 50 ms (roll_lag 0.05)",
        {"roll_lag": 0.05},
    ),
    "no-bank-sigma": (
        "v_y's σ without a road bank's share (obs_bank_std 0)",
        {"obs_bank_std": 0.0},
    ),
}


def _mb_job(args: tuple[str, str, int]) -> dict[str, Any]:
    variant, name, seed = args
    spec = PlantSpec("mb", 1)
    params = sim_params(DT, "realistic", True, "exact", plant=spec)
    params = replace(params, ekf=replace(params.ekf, **VARIANTS[variant][1]))
    est = make_estimator("ekf", params)
    sc = get_scenario(name, params.vehicle, spec, short=True)
    tr = simulate(
        sc, est, params, seed=seed, plant=spec, record=("std_vy", "var_cf", "var_cr", "mu")
    )
    sel = tr.t > 1.0
    err = tr.vy_est - tr.vy_true
    best = min(
        v["all"]
        for k, v in trace_errors(tr, params).items()
        if k in ("zero", "open_loop", "linear_kf") and v["all"] is not None
    )
    lin = sel & (np.abs(tr.ay_true) < 4.0)
    mu = tr.mu * MU_PEAK_MB
    seen = np.cumsum(np.abs(tr.ay_true) > 0.6 * mu * 9.80665) * DT >= 1.0
    out: dict[str, Any] = {
        "variant": variant,
        "plant": "mb",
        "name": name,
        "seed": seed,
        "ratio": float(np.sqrt(np.mean(err[sel] ** 2))) / max(best, 1e-9),
        "lin": float(np.sqrt(np.mean(err[lin] ** 2))) if lin.any() else 0.0,
        "c_err": float(
            np.median(
                [
                    abs(tr.cf_est[-1] / tr.cf_true[-1] - 1.0),
                    abs(tr.cr_est[-1] / tr.cr_true[-1] - 1.0),
                ]
            )
        ),
        "mu_seen": int(seen.sum()),
        "mu_ok": int((np.abs(tr.extra["mu"][seen] - mu[seen]) <= 0.1).sum()),
    }
    out.update(_validity(tr))
    return out


def _validity(tr: Any) -> dict[str, int]:
    out: dict[str, int] = {"rows": int(tr.steps)}
    sd = {
        "vy": tr.extra["std_vy"],
        "cf": np.sqrt(tr.extra["var_cf"]),
        "cr": np.sqrt(tr.extra["var_cr"]),
    }
    err = {"vy": tr.vy_est - tr.vy_true, "cf": tr.cf_est - tr.cf_true, "cr": tr.cr_est - tr.cr_true}
    for q, bit in (("vy", st.VY_VALID), ("cf", st.CF_VALID), ("cr", st.CR_VALID)):
        valid = (tr.status & bit) != 0
        out[f"{q}_valid"] = int(valid.sum())
        out[f"{q}_beyond"] = int((valid & ~(np.abs(err[q]) <= 3.0 * sd[q])).sum())
    return out


def _bicycle_job(args: tuple[str, str, int]) -> dict[str, Any]:
    variant, name, seed = args
    params = sim_params(DT, "realistic", True, "exact")
    over = dict(VARIANTS[variant][1])
    over.pop("tire", None)  # the bicycle plant's tire is linear: so is the model there
    params = replace(params, ekf=replace(params.ekf, **over))
    est = make_estimator("ekf", params)
    tr = simulate(
        get_scenario(name, params.vehicle),
        est,
        params,
        seed=seed,
        record=("std_vy", "var_cf", "var_cr"),
    )
    rep = report(tr, "ekf", "realistic", "exact", params, bias=True, seed=seed)
    worst = max(max(abs(s["cf_err_pct"]), abs(s["cr_err_pct"])) for s in rep["segments"])
    out: dict[str, Any] = {
        "variant": variant,
        "plant": "bicycle",
        "name": name,
        "seed": seed,
        "worst_pct": worst,
    }
    out.update(_validity(tr))
    return out


def _job(args: tuple[str, str, str, int]) -> dict[str, Any]:
    kind, variant, name, seed = args
    return (_mb_job if kind == "mb" else _bicycle_job)((variant, name, seed))


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.1f}" if b else "–"


def summarize(rows: list[dict[str, Any]], variants: list[str]) -> list[dict[str, Any]]:
    out = []
    for v in variants:
        mine = [r for r in rows if r["variant"] == v]
        mb = [r for r in mine if r["plant"] == "mb"]
        ratios = [
            float(np.median([r["ratio"] for r in mb if r["name"] == n])) for n in LIMIT_SCENARIOS
        ]
        lins = [float(np.median([r["lin"] for r in mb if r["name"] == n])) for n in LIMIT_SCENARIOS]
        tot = {
            k: sum(r[k] for r in mine)
            for k in (
                "rows",
                "vy_valid",
                "vy_beyond",
                "cf_valid",
                "cf_beyond",
                "cr_valid",
                "cr_beyond",
            )
        }
        t1 = [r["worst_pct"] for r in mine if r["name"] == "test1"]
        t2 = [r["worst_pct"] for r in mine if r["name"] == "test2"]
        out.append(
            {
                "variant": v,
                "what": VARIANTS[v][0],
                "ratio": math.exp(float(np.mean(np.log(ratios)))),
                "lin": max(lins),
                "vy_beyond": _pct(tot["vy_beyond"], tot["vy_valid"]),
                "c_beyond": _pct(
                    tot["cf_beyond"] + tot["cr_beyond"], tot["cf_valid"] + tot["cr_valid"]
                ),
                "vy_valid": _pct(tot["vy_valid"], tot["rows"]),
                "c_err": 100.0 * float(np.median([r["c_err"] for r in mb])),
                "mu_ok": _pct(sum(r["mu_ok"] for r in mb), sum(r["mu_seen"] for r in mb)),
                "test1": float(np.median(t1)),
                "test2": float(np.median(t2)),
            }
        )
    return out


def markdown(summary: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [
        START,
        "",
        f"Made by `{meta['command']}` in {meta['wall_s']:.0f} s on {meta['machine']} "
        f"(load average {meta['load']}); seeds 0–{meta['seeds'] - 1}.",
        "",
        "| variant | what changes | v_y / best | v_y lin m/s | > 3σ v_y % | > 3σ C % | "
        "valid v_y % | C err MB % | μ ±0.1 % | Test#1 % | Test#2 % |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for s in summary:
        lines.append(
            f"| {s['variant']} | {s['what']} | {s['ratio']:.2f} | {s['lin']:.3f} | "
            f"{s['vy_beyond']} | {s['c_beyond']} | {s['vy_valid']} | {s['c_err']:.1f} | "
            f"{s['mu_ok']} | {s['test1']:.1f} | {s['test2']:.1f} |"
        )
    lines += ["", END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--only", help="comma-separated variants (default: all)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, help="write the table's section into this Markdown")
    args = ap.parse_args(argv)
    variants = args.only.split(",") if args.only else list(VARIANTS)
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"--only: expected one of {', '.join(VARIANTS)}, got {v!r}")
    jobs = [("mb", v, n, s) for v in variants for n in LIMIT_SCENARIOS for s in range(args.seeds)]
    jobs += [
        ("bicycle", v, n, s)
        for v in variants
        for n in ("test1", "test2")
        for s in range(args.seeds)
    ]
    t0 = time.time()
    with multiprocessing.Pool(args.jobs) as pool:
        rows = pool.map(_job, jobs, chunksize=1)
    summary = summarize(rows, variants)

    meta = {
        "command": "python tools/ablation.py " + shlex.join(argv or sys.argv[1:]),
        "wall_s": time.time() - t0,
        "seeds": args.seeds,
        "machine": machine_line(),
        "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
    }
    section = markdown(summary, meta)
    print(section)
    if args.out:
        write_section(args.out, section, START, END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
