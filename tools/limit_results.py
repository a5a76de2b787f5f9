#!/usr/bin/env python3
"""Where an estimator stands at the limit: every limit scenario, both plants, 10 seeds.

    python tools/limit_results.py                       # paper and ekf; writes docs/results.md
    python tools/limit_results.py -e ekf --dt 0.01 --dt 0.001 --seeds 10
    python tools/limit_results.py -e my-estimator --out out/limits.md --json out/limits.json

For each registered estimator named (`-e`, repeatable; default paper, ekf), scenario at the limit
(`canest.sim.limits`), plant (bicycle, MB car `--car`), estimator step (`--dt`) and seed, on a
real car's sensors (realistic noise with bias, `--no-bias` without; the MB plant's mounting:
IMU 0.3 m ahead of the CG, rolling with the body, wheel speed, the DBC's quantization) and the
car's own nominal m, I_z, l_f, l_r (`nominal exact`):
- v_y RMS error, overall and where |a_y| < 4 m/s², beside the three baselines
  (`canest.baselines`: v_y = 0, the open-loop linear model and a linear KF with the plant's own
  stiffness truth);
- the largest published |v_y| and |r − r_measured|;
- the share of the rows flagged VY_VALID / CF_VALID / CR_VALID whose error is beyond 3σ, σ
  what the estimator exposes (`std_vy`, else √`var_vy`; `var_cf`, `var_cr`), or for v_y
  without either a fixed 0.05 m/s (the ekf's VY_VALID threshold), said in the table;
- the road-change detections (an estimator's `changes` counter, if it has one).
The section is written between markers into `--out` (docs/results.md; `tools/results.py`
keeps it), with the command, the machine and its load. MB plant runs are computed first, once
per scenario (cached: `canest.sim.truth`), and the plant's cost per simulated second measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from mdsection import write_section  # type: ignore[import-not-found]  # tools/, on sys.path

from canest.baselines import AY_LOW, BASELINES, trace_errors
from canest.core.estimator import estimator_names, make_estimator
from canest.core.params import EkfTuning
from canest.core.status import CF_VALID, CR_VALID, VY_VALID
from canest.sim.limits import LIMIT_SCENARIOS, limit_bank
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import Scenario, get_scenario, with_bank
from canest.sim.truth import cache_dir, run_truth

ROOT = Path(__file__).resolve().parent.parent
START = "<!-- limit-results:start (tools/limit_results.py writes this section) -->"
END = "<!-- limit-results:end -->"
VY_SIGMA_FALLBACK = 0.05  # m/s, the ekf's vy_std_valid: for an estimator without a v_y σ
RECORD = ("std_vy", "var_vy", "var_cf", "var_cr", "mu", "var_mu")
CONSTANT_ROAD = tuple(s for s in LIMIT_SCENARIOS if s != "grip-change")


@dataclass(frozen=True)
class Job:
    estimator: str
    scenario: str
    plant: str
    car: int
    dt: float
    seed: int
    bias: bool
    short: bool
    bank: tuple[float, float] | None = None  # deg (corners inward, crown): `limit_bank`
    ekf: tuple[tuple[str, float], ...] = ()  # `EkfTuning` fields set (`--ekf NAME=VALUE`)

    def spec(self) -> PlantSpec:
        return PlantSpec(self.plant, self.car)


def scenario_of(
    name: str, spec: PlantSpec, short: bool, bank: tuple[float, float] | None = None
) -> Scenario:
    """The limit scenario `name` built for `spec`, on the road banked by `bank` (None: flat)."""
    sc = get_scenario(name, spec.vehicle(), spec, short=short)
    return sc if bank is None else with_bank(sc, limit_bank(name, *bank))


def _beyond(valid: np.ndarray, err: np.ndarray, sigma: np.ndarray) -> tuple[int, int]:
    """(rows flagged valid, of them with |err| > 3σ; a non-finite one counts as beyond)."""
    bad = ~(np.abs(err) <= 3.0 * sigma)
    return int(np.count_nonzero(valid)), int(np.count_nonzero(valid & bad))


def _nees(err: np.ndarray, sigma: np.ndarray, rows: np.ndarray) -> float | None:
    """Mean of (err/σ)² over `rows` where σ is finite and positive (None if there are none):
    1 for a calibrated σ, above 1 for an overconfident one."""
    ok = rows & np.isfinite(sigma) & (sigma > 0.0) & np.isfinite(err)
    return float(np.mean((err[ok] / sigma[ok]) ** 2)) if ok.any() else None


def run_job(job: Job) -> dict[str, Any]:
    start = time.perf_counter()
    try:
        spec = job.spec()
        params = sim_params(job.dt, "realistic", job.bias, "exact", plant=spec)
        if job.ekf:
            params = replace(params, ekf=replace(params.ekf, **dict(job.ekf)))
        sc = scenario_of(job.scenario, spec, job.short, job.bank)
        est = make_estimator(job.estimator, params)
        tr = simulate(sc, est, params, seed=job.seed, plant=spec, record=RECORD)
        errs = trace_errors(tr, params)
        ex = tr.extra
        if np.all(np.isfinite(ex["std_vy"])):
            sigma_vy, vy_src = ex["std_vy"], "std_vy"
        elif np.all(np.isfinite(ex["var_vy"])):
            sigma_vy, vy_src = np.sqrt(np.maximum(ex["var_vy"], 0.0)), "√var_vy"
        else:
            sigma_vy, vy_src = np.full(tr.steps, VY_SIGMA_FALLBACK), "fixed"
        st = tr.status
        after = tr.t > 1.0
        sd_cf = np.sqrt(np.maximum(ex["var_cf"], 0.0))
        sd_cr = np.sqrt(np.maximum(ex["var_cr"], 0.0))
        nees = {
            "vy": _nees(tr.vy_est - tr.vy_true, sigma_vy, after) if vy_src != "fixed" else None,
            "cf": _nees(tr.cf_est - tr.cf_true, sd_cf, after),
            "cr": _nees(tr.cr_est - tr.cr_true, sd_cr, after),
            "mu": None,
        }
        if job.plant == "mb" and np.all(np.isfinite(ex["mu"])):
            from canest.sim.mb import MbCar

            mu_true = tr.mu * MbCar(job.car).peak_mu(1.0)
            nees["mu"] = _nees(ex["mu"] - mu_true, np.sqrt(np.maximum(ex["var_mu"], 0.0)), after)
        late = tr.t >= 0.5 * tr.t[-1] if tr.steps else tr.t > 0.0
        mu_err = None
        if job.plant == "mb" and np.all(np.isfinite(ex["mu"])) and late.any():
            mu_err = float(np.mean(np.abs(ex["mu"][late] - mu_true[late])))
        out: dict[str, Any] = {
            "job": asdict(job),
            "plant": tr.plant,
            "run_s": tr.steps * tr.dt,
            "duration_s": sc.duration,
            "ended": tr.ended,
            "errors": errs,
            "max_vy": float(np.max(np.abs(tr.vy_est))) if tr.steps else None,
            "max_r_dev": float(np.max(np.abs(tr.r_est - tr.r_meas))) if tr.steps else None,
            "vy_sigma": vy_src,
            "vy_valid": _beyond(st & VY_VALID != 0, tr.vy_est - tr.vy_true, sigma_vy),
            "cf_valid": _beyond(
                st & CF_VALID != 0, tr.cf_est - tr.cf_true, np.sqrt(np.maximum(ex["var_cf"], 0.0))
            ),
            "cr_valid": _beyond(
                st & CR_VALID != 0, tr.cr_est - tr.cr_true, np.sqrt(np.maximum(ex["var_cr"], 0.0))
            ),
            "rows": tr.steps,
            "changes": getattr(est, "changes", None),
            "nees": nees,
            # mean |relative error| of C_f, C_r and |error| of μ over the run's second half
            "late": {
                "cf": float(np.mean(np.abs(tr.cf_est[late] / tr.cf_true[late] - 1.0)))
                if late.any()
                else None,
                "cr": float(np.mean(np.abs(tr.cr_est[late] / tr.cr_true[late] - 1.0)))
                if late.any()
                else None,
                "mu": mu_err,
            },
        }
    except Exception as err:  # reported in the table and on stderr, never swallowed
        return {
            "job": asdict(job),
            "error": f"{type(err).__name__}: {err}",
            "wall_s": time.perf_counter() - start,
        }
    out["wall_s"] = time.perf_counter() - start
    return out


TruthKey = tuple[str, str, int, float, bool] | tuple[str, str, int, float, bool, Any]


def _truth_job(key: TruthKey) -> tuple[tuple[Any, ...], float, str | None]:
    scenario, plant, car, dt, short = key[:5]
    bank = key[5] if len(key) > 5 else None
    spec = PlantSpec(plant, car)
    sc = scenario_of(scenario, spec, short, bank)
    t0 = time.perf_counter()
    tr = run_truth(sc, spec, dt, spec.vehicle())
    return key, time.perf_counter() - t0, tr.ended


def plant_cost(car: int, dt: float) -> dict[str, float]:
    """Wall ms per simulated second of an uncached plant run (the track's first 20 s)."""
    out = {}
    for kind in ("bicycle", "mb"):
        spec = PlantSpec(kind, car)
        sc = get_scenario("track", spec.vehicle(), spec, short=True)
        t0 = time.perf_counter()
        tr = run_truth(sc, spec, dt, spec.vehicle(), use_cache=False)
        out[kind] = (time.perf_counter() - t0) / (tr.n * dt) * 1e3
    return out


def machine() -> str:
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        if names:
            cpu = f"{names[0]} ({len(names)} logical CPUs)"
    except OSError:
        pass
    return (
        f"{platform.platform()}; CPU {cpu}; {platform.python_implementation()} "
        f"{platform.python_version()}; numpy {np.__version__}"
    )


def _git_rev() -> str | None:
    import subprocess

    try:
        done = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except OSError:
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _f(x: float | None, fmt: str, none: str = "–") -> str:
    return none if x is None or not math.isfinite(x) else format(x, fmt)


def _rms(x: float | None) -> str:
    """m/s with three decimals, or three significant digits past 100 m/s (a divergence)."""
    return _f(x, ".3f" if x is None or abs(x) < 100.0 else ".3g")


def _mean(xs: list[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return None if len(vals) < len(xs) or not vals else float(np.mean(vals))


def _group(reports: list[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [
        r for r in reports if "error" not in r and all(r["job"][k] == v for k, v in match.items())
    ]


def _share(reps: list[dict[str, Any]], key: str) -> str:
    rows = sum(r["rows"] for r in reps)
    valid = sum(r[key][0] for r in reps)
    beyond = sum(r[key][1] for r in reps)
    if not rows:
        return "–"
    head = f"{100.0 * valid / rows:.0f}"
    return f"{head} / {100.0 * beyond / valid:.0f}" if valid else f"{head} / –"


def markdown(reports: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    ests, dts, plants = meta["estimators"], meta["dts"], meta["plants"]
    out = [
        START,
        "",
        "## At the limit: where the estimators stand",
        "",
        "Generated by `tools/limit_results.py`; do not edit by hand. Re-generate with:",
        "",
        "```",
        meta["command"],
        "```",
        "",
        f"- date: {meta['date']}" + (f", commit {meta['commit']}" if meta.get("commit") else ""),
        f"- machine: {meta['machine']}",
        f"- load average (1 min) {meta['load_before']:.2f} before, {meta['load_after']:.2f} "
        f"after; {meta['runs']} runs in {meta['wall_s']:.0f} s on {meta['jobs']} processes"
        + (f"; {meta['errors']} runs failed" if meta["errors"] else ""),
        f"- plant cost (uncached, the track's first 20 s at {meta['cost_dt'] * 1e3:g} ms "
        f"samples, in this run): MB car {meta['car']} {meta['cost']['mb']:.0f} ms, bicycle "
        f"{meta['cost']['bicycle']:.0f} ms of wall time per simulated second "
        f"({meta['cost']['mb'] / meta['cost']['bicycle']:.1f}×)",
        f"- settings: noise realistic{' with bias' if meta['bias'] else ''}, nominal exact "
        f"(the car's own m, I_z, l_f, l_r), seeds {meta['seed0']}–"
        f"{meta['seed0'] + meta['seeds'] - 1}, {'short' if meta['short'] else 'full'} "
        "scenarios; MB sensors: IMU 0.3 m ahead of the CG on the rolling body, speed from "
        "the non-driven wheels, the DBC's quantization",
        "",
        LEGEND.format(ay=AY_LOW, fallback=VY_SIGMA_FALLBACK),
        "",
    ]
    for dt in dts:
        out += [
            f"### v_y RMS error [m/s] at dt {dt * 1e3:g} ms: all rows / |a_y| < {AY_LOW:g}"
            " m/s², mean over the seeds",
            "",
            "| scenario | plant | run s | "
            + " | ".join(b.replace("_", "-") for b in BASELINES)
            + " | "
            + " | ".join(f"**{e}**" for e in ests)
            + " |",
            "|---|---|--:|" + "--:|" * (len(BASELINES) + len(ests)),
        ]
        for scen in LIMIT_SCENARIOS:
            for plant in plants:
                cells = []
                base = _group(reports, scenario=scen, plant=plant, dt=dt)
                if not base:
                    continue
                run_s = max(r["run_s"] for r in base)
                ended = any(r["ended"] for r in base)
                for b in (*BASELINES, *ests):
                    reps = base if b in BASELINES else _group(base, estimator=b)
                    name = "estimator" if b in ests else b
                    if not reps:
                        cells.append("error")
                        continue
                    a = _mean([r["errors"][name]["all"] for r in reps])
                    lo = _mean([r["errors"][name]["low_ay"] for r in reps])
                    cells.append(f"{_rms(a)} / {_rms(lo)}")
                label = "bicycle" if plant == "bicycle" else f"mb {meta['car']}"
                out.append(
                    f"| {scen} | {label} | {run_s:.0f}{'*' if ended else ''} | "
                    + " | ".join(cells)
                    + " |"
                )
        out.append("")
        out += [
            f"### What the estimators publish and claim at dt {dt * 1e3:g} ms",
            "",
            "| scenario | plant | estimator | max \\|v_y\\| m/s | max \\|r − r_m\\| rad/s "
            "| VY_VALID % / > 3σ % | CF_VALID % / > 3σ % | CR_VALID % / > 3σ % "
            "| road changes mean / max | NEES v_y / C_f / C_r / μ |",
            "|---|---|---|--:|--:|--:|--:|--:|--:|--:|",
        ]
        for scen in LIMIT_SCENARIOS:
            for plant in plants:
                for est in ests:
                    reps = _group(reports, scenario=scen, plant=plant, dt=dt, estimator=est)
                    if not reps:
                        continue
                    mvy = max(r["max_vy"] or 0.0 for r in reps)
                    mr = max(r["max_r_dev"] or 0.0 for r in reps)
                    ch = [r["changes"] for r in reps]
                    chs = "–" if any(c is None for c in ch) else f"{np.mean(ch):.1f} / {max(ch)}"
                    if scen not in CONSTANT_ROAD and chs != "–":
                        chs += " (1 real)"
                    src = reps[0]["vy_sigma"]
                    vy = _share(reps, "vy_valid") + (" (σ fixed)" if src == "fixed" else "")
                    label = "bicycle" if plant == "bicycle" else f"mb {meta['car']}"
                    nees = " / ".join(
                        _f(_mean([r["nees"][q] for r in reps]), ".2g")
                        for q in ("vy", "cf", "cr", "mu")
                    )
                    out.append(
                        f"| {scen} | {label} | {est} | {mvy:.3g} | {mr:.3g} | {vy} | "
                        f"{_share(reps, 'cf_valid')} | {_share(reps, 'cr_valid')} | "
                        f"{chs} | {nees} |"
                    )
        out.append("")
    ended = sorted(
        {
            (r["job"]["scenario"], r["plant"], r["ended"])
            for r in reports
            if "error" not in r and r["ended"]
        }
    )
    if ended:
        out += [
            "Runs that end before the scenario does (marked *; the same in every seed "
            "and estimator, the plant run being one):",
            "",
        ]
        out += [f"- {s} on {p}: {e}" for s, p, e in ended]
        out.append("")
    errors = [r for r in reports if "error" in r]
    if errors:
        out += ["Failed runs:", ""] + [f"- {r['job']}: {r['error']}" for r in errors] + [""]
    out.append(END)
    return "\n".join(out)


LEGEND = """\
How to read the tables

- **v_y RMS**: after the first second, over all rows / over the rows where the measured
  |a_y| < {ay:g} m/s² (the linear range). The baselines (`canest.baselines`) get the inputs the
  estimator gets and the plant's own stiffness truth: `zero` answers v_y = 0, `open-loop` is
  the linear bicycle model integrated from the inputs, `linear-kf` a Kalman filter on [v_y, r]
  with the measured r and a_y. An estimator worth its name beats all three.
- **run s**: the simulated time; * = the plant run ends early (a wheel lifts or a spin: the MB
  model's range ends; see the list below the tables), every figure is over that span.
- **max |v_y|**, **max |r − r_m|**: the largest published v_y and the largest difference of the
  published r from the measured one, over every seed.
- **X_VALID % / > 3σ %**: the share of rows flagged valid, then the share of those whose error
  exceeds 3σ of the estimator's own σ (v_y: `std_vy` or √`var_vy` if it has them, else a fixed
  {fallback:g} m/s, marked "σ fixed"; C_f, C_r: √`var_cf`, √`var_cr`). A calibrated σ gives
  0.3 %.
- **road changes**: the estimator's road-change detections (its `changes` counter) per run;
  every road here is constant except grip-change's (one real change).
- **NEES**: the mean of (error/σ)² over every row after the first second, σ the estimator's
  own (μ: on the MB plant, against the tire's peak friction); 1 for a calibrated σ, above 1
  overconfident, below 1 cautious; "–" where the estimator gives no σ."""


def _tuning(text: str) -> tuple[str, float]:
    """NAME=VALUE of a numeric `EkfTuning` field."""
    name, sep, value = text.partition("=")
    fields = {f.name for f in dataclasses.fields(EkfTuning)}
    if not sep or name not in fields:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE of an EkfTuning field, got {text!r}")
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number for {name}, got {value!r}") from None


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument(
        "-e",
        "--estimator",
        action="append",
        metavar="NAME",
        help="a registered estimator (repeatable; default: paper, ekf)",
    )
    ap.add_argument(
        "--dt",
        action="append",
        type=float,
        metavar="S",
        help="estimator step (repeatable; default 0.01)",
    )
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--car", type=int, choices=(1, 2, 3), default=1, help="the MB car")
    ap.add_argument(
        "--plant", action="append", choices=("bicycle", "mb"), help="(repeatable; default both)"
    )
    ap.add_argument("--no-bias", action="store_true", help="without the sensor biases")
    ap.add_argument("--short", action="store_true", help="the short scenarios (a quick check)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--json", type=Path, help="also write every run's figures here")
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument(
        "--ekf",
        action="append",
        type=_tuning,
        default=[],
        metavar="NAME=VALUE",
        help="an EkfTuning field for every run (repeatable), e.g. k_ay0=1.156",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    ests = a.estimator or ["paper", "ekf"]
    missing = [e for e in ests if e not in estimator_names()]
    if missing:
        print(f"limit_results: not registered: {', '.join(missing)}", file=sys.stderr)
        return 2
    dts = a.dt or [0.01]
    plants = a.plant or ["bicycle", "mb"]
    bias = not a.no_bias
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    cost_dt = dts[0]
    cost = plant_cost(a.car, cost_dt)
    print(
        f"limit_results: plant cost {cost} ms per simulated second; cache {cache_dir()}",
        file=sys.stderr,
    )
    truth_keys = [
        (s, "mb", a.car, dt, a.short) for s in LIMIT_SCENARIOS for dt in dts if "mb" in plants
    ]
    jobs = [
        Job(e, s, p, a.car, dt, seed, bias, a.short, ekf=tuple(a.ekf))
        for dt in dts
        for s in LIMIT_SCENARIOS
        for p in plants
        for e in ests
        for seed in range(a.seed0, a.seed0 + a.seeds)
    ]
    # Longest first, so that the processes finish together.
    length = {s: get_scenario(s, short=a.short).duration for s in LIMIT_SCENARIOS}
    jobs.sort(key=lambda j: -length[j.scenario] / j.dt)
    reports = _run_all(truth_keys, jobs, a.jobs)
    wall = time.perf_counter() - start
    cmd = "python tools/limit_results.py" + "".join(
        f" {shlex.quote(x)}" for x in (sys.argv[1:] if argv is None else argv)
    )
    meta = {
        "command": cmd,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _git_rev(),
        "machine": machine(),
        "estimators": ests,
        "dts": dts,
        "plants": plants,
        "car": a.car,
        "seeds": a.seeds,
        "seed0": a.seed0,
        "bias": bias,
        "short": a.short,
        "runs": len(jobs),
        "jobs": a.jobs,
        "wall_s": wall,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "cost": cost,
        "cost_dt": cost_dt,
        "errors": sum("error" in r for r in reports),
    }
    write_section(a.out, markdown(reports, meta), START, END)
    print(f"limit_results: {len(jobs)} runs in {wall:.0f} s -> {a.out}", file=sys.stderr)
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(
            json.dumps({"meta": meta, "runs": reports}, indent=1, default=str) + "\n",
            encoding="utf-8",
        )
    return 1 if meta["errors"] else 0


def _run_all(truth_keys: list[TruthKey], jobs: list[Job], processes: int) -> list[dict[str, Any]]:
    """On a pool of `processes`: the MB plant's truth runs first (cached), then every job;
    each one's line on stderr as it ends. The jobs' reports, in the order they ended."""
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    reports: list[dict[str, Any]] = []
    with ctx.Pool(processes=max(1, processes)) as pool:
        for key, wall, ended in pool.imap_unordered(_truth_job, truth_keys):
            print(
                f"limit_results: MB plant {key[0]} dt {key[3]:g}: {wall:.1f} s"
                + (f" (ends early: {ended})" if ended else ""),
                file=sys.stderr,
                flush=True,
            )
        for i, rep in enumerate(pool.imap_unordered(run_job, jobs), 1):
            reports.append(rep)
            j = rep["job"]
            msg = rep.get("error") or f"{rep['wall_s']:.1f} s"
            print(
                f"[{i:3d}/{len(jobs)}] {j['scenario']:<13} {j['plant']:<7} "
                f"{j['estimator']:<8} {j['dt'] * 1e3:g} ms seed {j['seed']}: {msg}",
                file=sys.stderr,
                flush=True,
            )
    return reports


if __name__ == "__main__":
    raise SystemExit(main())
