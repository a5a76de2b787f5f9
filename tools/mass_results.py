#!/usr/bin/env python3
"""The identifiable set with the mass and yaw inertia unknown: a grid of wrong nominals.

    python tools/mass_results.py                          # the grid, 3 seeds, prints the tables
    python tools/mass_results.py --seeds 5 --out docs/results.md   # writes its section there
    python tools/mass_results.py --plants bicycle --scenarios test2 --variants learned

With m and I_z unknown, yaw rate and a_y identify C_f/m, C_r/m and m/I_z; given the nominal
m0, I_z0 that is (m0/m)·C_f, (m0/m)·C_r and I_z/m, and the understeer gradient K_us and the
characteristic speed depend on them alone. Each run gives the estimator m0 = f_m·m and
I_z0 = f_I·I_z for f_m, f_I in the grid (`--grid`, default 0.8, 1.0, 1.2: 9 combinations),
realistic noise with bias, dt 10 ms, on Test#1 and Test#2 on the bicycle plant and on the
multibody plant (car 1, the same open-loop programmes flown by its steering robot). Two
variants of the estimator: `learned` (`learn_inertia: true`, what a car of uncertain mass
should run) and `held` (the default: I_z0/m0 taken as right).

What each figure is against:
- **(m0/m)·C**: per road segment, the estimate's mean over the segment's last half against
  (m0/m)·C_true on the bicycle plant. The MB plant has no bicycle stiffness truth (the fit
  carries roll and compliance: docs/estimator.md), so there it is against (m0/m) times the
  estimate of the exact-nominal run of the same seed: the mass grid must not move it.
- **K_us**: relative and absolute [deg/g] error against the plant's own,
  (m/2L)·g·(l_r/C_f − l_f/C_r) on the bicycle plant; on the MB plant its linear-range
  understeer gradient measured with the ISO 4138 constant-speed ramp (`iso4138-ramp`,
  100 km/h): the slope of δ − L·r/V over a_y for |a_y| ≤ 0.3·μ·g,
  the truth of the plant run, no sensors (`plant_kus`).
- **I_z/m**: at the run's end (the mean over its last 5 s), against I_z/m of the plant
  (the MB model's yaw inertia over its total mass), with the seconds the inertia learned.
- **NEES**: e²/σ² with the published σ (mean variance over the same rows), averaged over
  every run and segment of a plant; calibrated is 1, the goal [0.5, 2].
- **CRB**: the Cramér–Rao bound (1σ, relative) of the same quantity from `tools/ekf_crb.py`
  (`crb_identifiable`: the bicycle model with the true parameters, I_z unknown, the biases,
  the sensors' white noise), over each road segment, the worst segment shown; I_z/m over the
  last segment alone (the run's bound is lower: every segment informs it). Bicycle plant
  only: on the MB plant the bicycle is not the truth.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import shlex
import sys
import time
from dataclasses import replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mdsection import header, write_section  # type: ignore[import-not-found]  # tools/, on sys.path

from canest.core.ekf import EkfEstimator
from canest.core.params import Nominal, Params
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

START = "<!-- mass-results:start (tools/mass_results.py writes this section) -->"
END = "<!-- mass-results:end -->"
DT = 0.01
G = 9.80665
GRID = (0.8, 1.0, 1.2)
RECORD = ("var_cf", "var_cr", "k_us", "var_k_us", "v_char", "var_v_char", "iz_m", "var_iz_m")
IZ_TAIL = 5.0  # s, I_z/m is the mean over the run's last IZ_TAIL seconds
VARIANTS: dict[str, dict[str, Any]] = {
    "learned": {"learn_inertia": True},
    "held": {"learn_inertia": False},
}


def grid_params(plant: str, fm: float, fi: float, tuning: dict[str, Any]) -> Params:
    """The run's parameters: the plant's vehicle, the nominal m0 = fm·m, I_z0 = fi·I_z."""
    spec = PlantSpec("mb", 1) if plant == "mb" else None
    p = sim_params(DT, "realistic", True, "exact", plant=spec)
    v = p.vehicle
    p = replace(p, nominal=Nominal(m0=fm * v.m, iz0=fi * v.iz, imu_x=p.nominal.imu_x))
    return replace(p, ekf=replace(p.ekf, **tuning)) if tuning else p


def kus_of(m: float, lf: float, lr: float, cf: float, cr: float) -> float:
    """K_us [deg/g] of the bicycle with mass m and per-tire stiffness cf, cr [N/deg]."""
    return m * G / (2.0 * (lf + lr)) * (lr / cf - lf / cr)


@cache
def plant_kus() -> float:
    """MB car 1's linear-range understeer gradient [deg/g] from its ISO 4138 ramp: the slope
    of δ − L·r/V over a_y for 0.05·g ≤ |a_y| ≤ 0.3·μ_peak·g (the truth, no sensors)."""
    from canest.sim.truth import run_truth

    spec = PlantSpec("mb", 1)
    v = spec.vehicle()
    sc = get_scenario("iso4138-ramp", v, spec)
    tr = run_truth(sc, spec, DT, v)
    wb = v.lf + v.lr
    ay = tr.ay
    x = tr.delta - wb * tr.r / tr.vx
    mu = spec.make(v).peak_mu(sc.segments[0].road)
    sel = (np.abs(ay) >= 0.05 * G) & (np.abs(ay) <= 0.3 * mu * G)
    slope = float(np.polyfit(ay[sel], x[sel], 1)[0])  # rad/(m/s²)
    return slope * G * 180.0 / math.pi


def _job(args: tuple[str, str, str, float, float, int, dict[str, Any]]) -> dict[str, Any]:
    variant, plant, scenario, fm, fi, seed, tuning = args
    params = grid_params(plant, fm, fi, {**VARIANTS[variant], **tuning})
    v = params.vehicle
    spec = PlantSpec("mb", 1) if plant == "mb" else None
    est = EkfEstimator(params)
    sc = get_scenario(scenario, v)
    tr = simulate(sc, est, params, seed=seed, plant=spec, record=RECORD)
    ex = tr.extra
    segs = []
    for seg in sc.segments:
        sel = (tr.t >= 0.5 * (seg.t0 + seg.t1)) & (tr.t < seg.t1)
        if not sel.any():
            continue

        def mean(x: np.ndarray, sel: np.ndarray = sel) -> float:
            return float(np.mean(x[sel]))

        ctf, ctr = mean(tr.cf_true), mean(tr.cr_true)
        segs.append(
            {
                "name": seg.name,
                "cf": mean(tr.cf_est),
                "cr": mean(tr.cr_est),
                "var_cf": mean(ex["var_cf"]),
                "var_cr": mean(ex["var_cr"]),
                "cf_true": ctf,
                "cr_true": ctr,
                "kus_bicycle": kus_of(v.m, v.lf, v.lr, ctf, ctr),
                "k_us": mean(ex["k_us"]),
                "var_k_us": mean(ex["var_k_us"]),
                "v_char": mean(ex["v_char"]),
                "var_v_char": mean(ex["var_v_char"]),
            }
        )
    tail = tr.t >= tr.t[-1] - IZ_TAIL
    return {
        "variant": variant,
        "plant": plant,
        "scenario": scenario,
        "fm": fm,
        "fi": fi,
        "seed": seed,
        "segments": segs,
        "iz_m": float(np.mean(ex["iz_m"][tail])),
        "var_iz_m": float(np.mean(ex["var_iz_m"][tail])),
        "iz_m_true": v.iz / v.m,
        "lf": v.lf,
        "lr": v.lr,
        "m": v.m,
        "inertia_s": float(est.learner.inertia_steps * est.learner.h),
    }


@cache
def crb_of(scenario: str) -> dict[str, float]:
    """The bicycle's CRB (relative 1σ) on the identifiable set, the worst segment's."""
    from ekf_crb import crb_identifiable  # type: ignore[import-not-found]  # tools/, on sys.path

    sc = get_scenario(scenario, Params().vehicle)
    out = {"c": 0.0, "k_us": 0.0, "iz_m": math.nan}
    for seg in sc.segments:
        b = crb_identifiable(scenario, seg.t0, seg.t1)
        out["c"] = max(out["c"], b["cf"], b["cr"])
        out["k_us"] = max(out["k_us"], b["k_us"] / abs(b["k_us_value"]))
        out["iz_m"] = b["iz_m"]
    return out


def evaluate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per (plant, scenario): errors per run and segment, their percentiles and the NEES."""
    kus_mb = plant_kus() if any(r["plant"] == "mb" for r in rows) else math.nan
    summary: dict[str, Any] = {key: _summary(acc) for key, acc in _errors(rows, kus_mb).items()}
    summary["_kus_mb"] = kus_mb
    return summary


def _errors(rows: list[dict[str, Any]], kus_mb: float) -> dict[str, dict[str, Any]]:
    """Per "variant: plant scenario": the |relative errors| of every run and segment (C,
    K_us, v_ch; I_z/m per run) and their NEES terms, against the truth (the MB plant's: the
    stiffness of the run with exact m0, I_z0, of the same seed; K_us `kus_mb`)."""
    ref = {
        (r["variant"], r["plant"], r["scenario"], r["seed"]): r
        for r in rows
        if r["fm"] == 1.0 and r["fi"] == 1.0
    }
    out: dict[str, Any] = {}
    for r in rows:
        key = f"{r['variant']}: {r['plant']} {r['scenario']}"
        acc = out.setdefault(
            key,
            {
                "c": [],
                "kus": [],
                "kus_abs": [],
                "izm": [],
                "nees_c": [],
                "nees_k": [],
                "nees_i": [],
                "vch": [],
                "inertia_s": [],
                "plant": r["plant"],
                "scenario": r["scenario"],
            },
        )
        base = ref.get((r["variant"], r["plant"], r["scenario"], r["seed"]))
        for i, s in enumerate(r["segments"]):
            if r["plant"] == "mb":
                if base is None:
                    continue
                b = base["segments"][i]
                tf, tr_ = r["fm"] * b["cf"], r["fm"] * b["cr"]
                kt = kus_mb
            else:
                tf, tr_ = r["fm"] * s["cf_true"], r["fm"] * s["cr_true"]
                kt = s["kus_bicycle"]
            ef, er = s["cf"] / tf - 1.0, s["cr"] / tr_ - 1.0
            acc["c"].append(max(abs(ef), abs(er)))
            acc["nees_c"] += [(s["cf"] - tf) ** 2 / s["var_cf"], (s["cr"] - tr_) ** 2 / s["var_cr"]]
            acc["kus"].append(abs(s["k_us"] / kt - 1.0))
            acc["kus_abs"].append(abs(s["k_us"] - kt))
            acc["nees_k"].append((s["k_us"] - kt) ** 2 / s["var_k_us"])
            vt = math.sqrt((r["lf"] + r["lr"]) * G * 180.0 / math.pi / abs(kt))
            acc["vch"].append(abs(s["v_char"] / vt - 1.0))
        ei = r["iz_m"] / r["iz_m_true"] - 1.0
        acc["izm"].append(abs(ei))
        acc["nees_i"].append(
            (r["iz_m"] - r["iz_m_true"]) ** 2 / r["var_iz_m"] if r["var_iz_m"] > 0.0 else math.nan
        )
        acc["inertia_s"].append(r["inertia_s"])
    return out


def _summary(acc: dict[str, Any]) -> dict[str, Any]:
    """The percentiles (in %), mean NEES and the CRB (the bicycle's) of one key's errors."""

    def pct(x: list[float], q: float) -> float:
        return 100.0 * float(np.percentile(x, q)) if x else math.nan

    def nees(x: list[float]) -> float:
        y = [v for v in x if math.isfinite(v)]
        return float(np.mean(y)) if y else math.nan

    crb = (
        crb_of(acc["scenario"])
        if acc["plant"] == "bicycle"
        else {"c": math.nan, "k_us": math.nan, "iz_m": math.nan}
    )
    return {
        "n": len(acc["izm"]),
        "crb_c": 100.0 * crb["c"],
        "crb_k": 100.0 * crb["k_us"],
        "crb_i": 100.0 * crb["iz_m"],
        "kus_abs_p90": float(np.percentile(acc["kus_abs"], 90)),
        "c_p50": pct(acc["c"], 50),
        "c_p90": pct(acc["c"], 90),
        "c_max": pct(acc["c"], 100),
        "kus_p50": pct(acc["kus"], 50),
        "kus_p90": pct(acc["kus"], 90),
        "kus_max": pct(acc["kus"], 100),
        "vch_p50": pct(acc["vch"], 50),
        "vch_p90": pct(acc["vch"], 90),
        "izm_p50": pct(acc["izm"], 50),
        "izm_p90": pct(acc["izm"], 90),
        "izm_max": pct(acc["izm"], 100),
        "nees_c": nees(acc["nees_c"]),
        "nees_k": nees(acc["nees_k"]),
        "nees_i": nees(acc["nees_i"]),
        "inertia_s": float(np.median(acc["inertia_s"])),
    }


def markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    lines = [
        *header(
            START,
            "The mass and the yaw inertia unknown: what is identifiable",
            "mass_results.py",
            meta["command"],
            meta["runs"],
            meta["wall_s"],
            meta["load"],
            meta["seeds"],
        ),
        "- the grid: m0/m and I_z0/I_z each in "
        + ", ".join(f"{g:g}" for g in meta["grid"])
        + f" ({len(meta['grid']) ** 2} combinations), realistic noise with bias, dt 10 ms",
        f"- MB car 1's linear-range K_us from its ISO 4138 ramp: {summary['_kus_mb']:.3f} deg/g",
        "",
        "Errors are |relative errors| in % (K_us also in deg/g), percentiles over every run of the "
        "grid and seed (and every road segment for C, K_us, v_ch); CRB the bound's 1σ in %.",
        "",
        "| variant: plant, scenario | runs | (m0/m)·C err p50 / p90 / max | CRB C | "
        "K_us err p50 / p90 / max | p90 deg/g | CRB K_us | v_ch err p50 / p90 | "
        "I_z/m err p50 / p90 / max | CRB I_z/m | inertia learned s | NEES C / K_us / I_z/m |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for key, s in summary.items():
        if key.startswith("_"):
            continue
        lines.append(
            f"| {key} | {s['n']} | {s['c_p50']:.1f} / {s['c_p90']:.1f} / {s['c_max']:.1f} | "
            f"{_f(s['crb_c'])} | "
            f"{s['kus_p50']:.1f} / {s['kus_p90']:.1f} / {s['kus_max']:.1f} | "
            f"{s['kus_abs_p90']:.3f} | {_f(s['crb_k'], 2)} | "
            f"{s['vch_p50']:.1f} / {s['vch_p90']:.1f} | "
            f"{s['izm_p50']:.1f} / {s['izm_p90']:.1f} / {s['izm_max']:.1f} | "
            f"{_f(s['crb_i'])} | "
            f"{s['inertia_s']:.0f} | {s['nees_c']:.2f} / {s['nees_k']:.2f} / {s['nees_i']:.2f} |"
        )
    lines += ["", END]
    return "\n".join(lines)


def _f(x: float, digits: int = 1) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "–"


def _value(text: str) -> Any:
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--plants", default="bicycle,mb")
    ap.add_argument("--scenarios", default="test1,test2")
    ap.add_argument("--grid", default=",".join(f"{g:g}" for g in GRID))
    ap.add_argument(
        "--variants",
        default=",".join(VARIANTS),
        help="learned (learn_inertia true), held (the default tuning)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an EkfTuning field for every run (repeatable)",
    )
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, help="write the section into this Markdown file")
    ap.add_argument("--json", type=Path, help="write every run's figures here")
    args = ap.parse_args(argv)
    grid = [float(g) for g in args.grid.split(",")]
    tuning = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}
    jobs = [
        (var, p, sc, fm, fi, seed, tuning)
        for var in args.variants.split(",")
        for p in args.plants.split(",")
        for sc in args.scenarios.split(",")
        for fm in grid
        for fi in grid
        for seed in range(args.seeds)
    ]
    t0 = time.time()
    if "mb" in args.plants.split(","):
        plant_kus()  # the MB truth runs once, before the pool (cached on disk)
    with multiprocessing.Pool(args.jobs) as pool:
        rows = pool.map(_job, jobs, chunksize=1)
    summary = evaluate(rows)
    meta = {
        "command": "python tools/mass_results.py " + shlex.join(argv or sys.argv[1:]),
        "wall_s": time.time() - t0,
        "seeds": args.seeds,
        "grid": grid,
        "runs": len(rows),
        "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
    }
    section = markdown(summary, meta)
    print(section)
    if args.out:
        write_section(args.out, section, START, END)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({"meta": meta, "summary": summary, "runs": rows}, indent=1), encoding="utf-8"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
