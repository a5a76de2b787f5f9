#!/usr/bin/env python3
"""Run every registered estimator over the paper's scenarios and noise levels; write the results.

    python tools/results.py [--quick] [--out docs/results.md] [--json out/results.json] [-j 2]

Grid (full): estimators {paper, paper-literal, ekf} (those registered) × scenarios {test1,
test1-fw, test2, straight, lane-change, step-steer, crawl} × noise {none, paper, realistic} ×
nominal {paper, exact}, plus realistic/exact with sensor bias, at dt = 1 ms; and the same noise
and nominal rows at dt = 10 ms for ekf and paper on test1 and test2. Seed 0 throughout, so the
tables are reproducible; `--quick` runs a small subset (test1, test2, straight; no bias, no
10 ms) to check the pipeline. The runs go to `--jobs` processes (default 2).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from canest.baselines import trace_errors
from canest.core.estimator import estimator_names, make_estimator
from canest.progress import ProgressBar
from canest.sim.metrics import report, summary
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import PAPER_SCENARIOS, get_scenario

LIMIT_START = "<!-- limit-results:start"  # the section tools/limit_results.py writes
LIMIT_END = "<!-- limit-results:end -->"


def scenario_names() -> list[str]:
    """The paper's seven (the scenarios at the limit are tools/limit_results.py's)."""
    return list(PAPER_SCENARIOS)


ROOT = Path(__file__).resolve().parent.parent
ESTIMATORS = ("paper", "paper-literal", "ekf")
NOISES = ("none", "paper", "realistic")
NOMINALS = ("paper", "exact")
COARSE_ESTIMATORS = ("ekf", "paper")  # the 10 ms rows
COARSE_SCENARIOS = ("test1", "test2")
COARSE_DT = 0.01  # s
QUICK_SCENARIOS = ("test1", "test2", "straight")
SEED = 0


@dataclass(frozen=True)
class Job:
    estimator: str
    scenario: str
    noise: str
    nominal: str
    bias: bool
    dt: float


def jobs_for(estimators: list[str], quick: bool) -> list[Job]:
    jobs: list[Job] = []
    scenarios = [s for s in scenario_names() if not quick or s in QUICK_SCENARIOS]
    for est in estimators:
        for scen in scenarios:
            for noise in NOISES:
                for nominal in NOMINALS:
                    if quick and noise == "none":
                        continue
                    jobs.append(Job(est, scen, noise, nominal, False, 0.001))
            if quick:
                continue
            jobs.append(Job(est, scen, "realistic", "exact", True, 0.001))
            if est in COARSE_ESTIMATORS and scen in COARSE_SCENARIOS:
                for noise in NOISES:
                    for nominal in NOMINALS:
                        jobs.append(Job(est, scen, noise, nominal, False, COARSE_DT))
                jobs.append(Job(est, scen, "realistic", "exact", True, COARSE_DT))
    return jobs


def run_job(job: Job) -> dict[str, Any]:
    """One simulator run → its report (with `wall_s`), or {"job", "error"} if it raised."""
    start = time.perf_counter()
    try:
        params = sim_params(job.dt, job.noise, job.bias, job.nominal)
        scenario = get_scenario(job.scenario, params.vehicle)
        trace = simulate(scenario, make_estimator(job.estimator, params), params, seed=SEED)
        rep = report(trace, job.estimator, job.noise, job.nominal, params, bias=job.bias, seed=SEED)
        base = trace_errors(trace, params)
        rep["baselines"] = {name: base[name]["all"] for name in ("zero", "open_loop", "linear_kf")}
    except Exception as err:  # reported in the table and on stderr, never swallowed
        return {
            "job": asdict(job),
            "error": f"{type(err).__name__}: {err}",
            "wall_s": time.perf_counter() - start,
        }
    rep["wall_s"] = time.perf_counter() - start
    return rep


def _key(job: Job | dict[str, Any]) -> tuple[Any, ...]:
    d = asdict(job) if isinstance(job, Job) else job
    est = ESTIMATORS.index(d["estimator"]) if d["estimator"] in ESTIMATORS else len(ESTIMATORS)
    return (
        scenario_names().index(d["scenario"]),
        est,
        d["estimator"],
        d["dt"],
        NOISES.index(d["noise"]),
        NOMINALS.index(d["nominal"]),
        d["bias"],
    )


def _job_of(rep: dict[str, Any]) -> dict[str, Any]:
    if "error" in rep:
        return dict(rep["job"])
    return {k: rep[k] for k in ("estimator", "scenario", "noise", "nominal", "bias", "dt")}


def machine() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        if names:
            cpu = f"{names[0]} ({len(names)} logical CPUs)"
    except OSError:
        pass
    import numpy

    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "numpy": numpy.__version__,
    }


def _git_rev() -> str | None:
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
    return none if x is None else format(x, fmt)


def _row(rep: dict[str, Any]) -> str:
    job = _job_of(rep)
    head = (
        f"| {job['estimator']} | {job['noise']} | {job['nominal']} | "
        f"{'yes' if job['bias'] else ''} | {job['dt'] * 1e3:g} |"
    )
    if "error" in rep:
        return head + f" error: {rep['error']} |" + " |" * 9
    s = summary(rep)
    cells = [
        _f(s["cf_err_pct"], "+.1f"),
        _f(s["cr_err_pct"], "+.1f"),
        _f(s["cf_err_ident_pct"], "+.1f"),
        _f(s["cr_err_ident_pct"], "+.1f"),
        _f(s["t10_max"], ".1f", "never"),
        _f(None if s["vy_rms"] is None else s["vy_rms"] * 1e3, ".2f", "diverged"),
        " / ".join(
            _f(None if b is None else b * 1e3, ".2f") for b in rep.get("baselines", {}).values()
        )
        or "–",
        _f(None if s["r_rms"] is None else s["r_rms"] * 1e3, ".3f", "diverged"),
        _f(s["step_us"], ".1f"),
    ]
    return head + " " + " | ".join(cells) + " |"


TABLE_HEAD = (
    "| estimator | noise | nominal | bias | dt ms | Cf err % | Cr err % | Cf vs m0/m % "
    "| Cr vs m0/m % | max t10 s | v_y RMS mm/s | baselines: v_y=0 / open-loop / linear KF "
    "mm/s | r RMS mrad/s | µs/step |\n"
    "|---|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"
)

LEGEND = """\
How to read the tables

- **Cf err %, Cr err %**: the worst road segment's error of the stiffness estimate against the
  truth, signed (the segment with the largest |error|): `(est − true)/true·100`, the estimate
  averaged over the last half of the segment. Negative = below the truth.
- **vs m0/m %**: the same against the identifiable `(m0/m)·truth` (ERRATA 10). With the paper's
  nominal mass (m0 = 1155 kg, true m = 1270 kg) an a_y-based estimator converges to 0.909·truth,
  i.e. −9.1 % in the first columns; with `nominal exact` both columns are the same.
- **max t10 s**: the slowest segment's time from its start to enter and stay within ±10 % of
  the truth (Cf or Cr); "never" if some segment does not settle there.
- **v_y RMS, r RMS**: RMS estimation error after the first second.
- **baselines**: the v_y RMS error, over the same rows, of answers nobody would call an
  estimator (`canest.baselines`): v_y = 0; the open-loop linear bicycle model and a linear
  Kalman filter on [v_y, r] (fusing the measured r and a_y), both with the plant's own
  stiffness and the estimator's nominal m0, Iz0, from the inputs the estimator gets.
- **µs/step**: mean wall time of one estimator step (Python), measured inside the simulator loop
  while {jobs} runs shared the machine.
- Noise `paper`: a_y 5e-4 m/s², r 5e-5 rad/s; `realistic`: a_y 0.05 m/s², r 0.005 rad/s,
  V_x 0.02 m/s RMS per sample at 1 kHz (scaled to keep the density at other rates); bias:
  a_y 0.05 m/s², r 0.002 rad/s. Seed {seed}.
"""


def markdown(reports: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    by_scen: dict[str, list[dict[str, Any]]] = {}
    for rep in sorted(reports, key=lambda r: _key(_job_of(r))):
        by_scen.setdefault(_job_of(rep)["scenario"], []).append(rep)
    m = meta["machine"]
    out = [
        "# canest results",
        "",
        "Generated by `tools/results.py`; do not edit by hand. Re-generate with:",
        "",
        "```",
        meta["command"],
        "```",
        "",
        f"- date: {meta['date']}" + (f", commit {meta['commit']}" if meta.get("commit") else ""),
        f"- machine: {m['platform']}; CPU {m['cpu']}; {m['python']}; numpy {m['numpy']}",
        f"- estimators: {', '.join(meta['estimators'])}"
        + (f" (not registered: {', '.join(meta['missing'])})" if meta["missing"] else ""),
        f"- {meta['runs']} runs in {meta['wall_s']:.0f} s on {meta['jobs']} processes",
        "",
        LEGEND.format(jobs=meta["jobs"], seed=SEED),
    ]
    out += _glance(reports)
    for scen, reps in by_scen.items():
        desc = get_scenario(scen).description
        out += [f"## {scen}", "", desc, "", TABLE_HEAD]
        out += [_row(r) for r in reps]
        out.append("")
    return "\n".join(out)


def _glance(reports: list[dict[str, Any]]) -> list[str]:
    """Scenario × estimator at the realistic default (realistic noise, paper nominal, 1 ms)."""
    cells: dict[tuple[str, str], str] = {}
    ests: list[str] = []
    for rep in reports:
        job = _job_of(rep)
        if (job["noise"], job["nominal"], job["bias"], job["dt"]) != (
            "realistic",
            "paper",
            False,
            0.001,
        ):
            continue
        if job["estimator"] not in ests:
            ests.append(job["estimator"])
        if "error" in rep:
            cells[job["scenario"], job["estimator"]] = "error"
            continue
        s = summary(rep)
        cells[job["scenario"], job["estimator"]] = (
            f"{_f(s['cf_err_ident_pct'], '+.1f')} / {_f(s['cr_err_ident_pct'], '+.1f')}"
        )
    if not cells:
        return []
    ests.sort(key=lambda e: ESTIMATORS.index(e) if e in ESTIMATORS else len(ESTIMATORS))
    lines = [
        "## At a glance",
        "",
        "Worst segment Cf / Cr error in % against (m0/m)·truth, realistic noise, the paper's "
        "nominal mass, dt 1 ms (the `canest simulate` defaults):",
        "",
        "| scenario | " + " | ".join(ests) + " |",
        "|---|" + "--:|" * len(ests),
    ]
    for scen in scenario_names():
        if any((scen, e) in cells for e in ests):
            lines.append(f"| {scen} | " + " | ".join(cells.get((scen, e), "") for e in ests) + " |")
    return [*lines, ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="a small subset, to check the pipeline")
    ap.add_argument(
        "--out",
        type=Path,
        default=ROOT / "docs" / "results.md",
        help="markdown output (default: docs/results.md)",
    )
    ap.add_argument("--json", type=Path, help="also write every report to this JSON file")
    ap.add_argument("-j", "--jobs", type=int, default=2, help="processes (default: 2)")
    args = ap.parse_args(argv)

    registered = estimator_names()
    estimators = [e for e in ESTIMATORS if e in registered]
    estimators += [e for e in registered if e not in ESTIMATORS and not e.startswith("test")]
    missing = [e for e in ESTIMATORS if e not in registered]
    if not estimators:
        print("results: no estimator registered", file=sys.stderr)
        return 1
    if missing:
        print(f"results: not registered (skipped): {', '.join(missing)}", file=sys.stderr)
    jobs = sorted(jobs_for(estimators, args.quick), key=_key)
    # Longest first, so that the two processes finish together.
    jobs.sort(key=lambda j: -get_scenario(j.scenario).duration / j.dt)

    start = time.perf_counter()
    reports = _run_all(jobs, args.jobs)
    wall = time.perf_counter() - start

    cmd = "python tools/results.py" + "".join(
        f" {shlex.quote(a)}" for a in (sys.argv[1:] if argv is None else argv)
    )
    meta = {
        "command": cmd,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _git_rev(),
        "machine": machine(),
        "estimators": estimators,
        "missing": missing,
        "runs": len(jobs),
        "jobs": args.jobs,
        "wall_s": wall,
    }
    _write_markdown(args.out, markdown(reports, meta))
    print(f"results: {len(jobs)} runs in {wall:.0f} s -> {args.out}", file=sys.stderr)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {"meta": meta, "runs": sorted(reports, key=lambda r: _key(_job_of(r)))},
                indent=1,
                allow_nan=False,
            )
            + "\n",
            encoding="utf-8",
        )
    return 1 if any("error" in r for r in reports) else 0


def _run_all(jobs: list[Job], processes: int) -> list[dict[str, Any]]:
    """Every job on a pool of `processes`, with a progress bar on a terminal (else a line
    per run); the reports in the order they ended."""
    reports: list[dict[str, Any]] = []
    tty = sys.stderr.isatty()
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    with (
        ProgressBar("results", unit="runs", enabled=tty) as bar,
        ctx.Pool(processes=max(1, processes)) as pool,
    ):
        for i, rep in enumerate(pool.imap_unordered(run_job, jobs), 1):
            reports.append(rep)
            job = _job_of(rep)
            if "error" in rep:
                print(f"\nresults: {job}: {rep['error']}", file=sys.stderr)
            if tty:
                bar(i, len(jobs))
            else:
                print(
                    f"[{i:3d}/{len(jobs)}] {job['scenario']:<11} {job['estimator']:<13} "
                    f"{job['noise']:<9} {job['nominal']:<5} {'bias ' if job['bias'] else ''}"
                    f"{job['dt'] * 1e3:g} ms  {rep['wall_s']:.1f} s",
                    file=sys.stderr,
                    flush=True,
                )
    return reports


def _write_markdown(out: Path, text: str) -> None:
    """`text` to `out`, keeping the section tools/limit_results.py wrote there."""
    out.parent.mkdir(parents=True, exist_ok=True)
    old = out.read_text(encoding="utf-8") if out.exists() else ""
    if LIMIT_START in old and LIMIT_END in old:  # keep tools/limit_results.py's section
        section = LIMIT_START + old.split(LIMIT_START, 1)[1].split(LIMIT_END, 1)[0] + LIMIT_END
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(main())
