#!/usr/bin/env python3
"""A banked, crowned road: the default estimator there against the same runs on a flat one.

    python tools/bank_results.py                      # prints the table
    python tools/bank_results.py --seeds 5 --out docs/results.md

The ekf on two limit scenarios of `canest.sim.limits` and the paper's Test#2 (full runs),
both plants (the MB plant: car 1), dt 10 ms, realistic noise with bias, the car's own nominal,
the runs and figures of `tools/limit_results.py` (`run_job`): the `track` lap flat and with its
corners banked 3° and 6° toward their inside and its straights crowned 1.5°
(`canest.sim.limits.track_bank`), the double lane change and Test#2 flat and on a road crowned
1.5° throughout. The bank's sign: θ > 0 when the road's left side is higher; the accelerometer
reads the specific force, so the kinematics are v̇_y = a_y − V_x·r − g·sin θ
(`canest.sim.roads.Bank`).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from limit_results import Job, TruthKey, _run_all  # type: ignore[import-not-found]  # tools/
from mdsection import header, write_section  # type: ignore[import-not-found]  # tools/, on sys.path

from canest.baselines import AY_LOW

START = "<!-- bank-results:start (tools/bank_results.py writes this section) -->"
END = "<!-- bank-results:end -->"
DT = 0.01
CAR = 1
# scenario -> the roads it runs on: None flat, (corner °, crown °)
ROADS: dict[str, tuple[tuple[float, float] | None, ...]] = {
    "track": (None, (3.0, 1.5), (6.0, 1.5)),
    "iso3888-2": (None, (0.0, 1.5)),
    "test2": (None, (0.0, 1.5)),
}


def _road(bank: tuple[float, float] | None) -> str:
    if bank is None:
        return "flat"
    corner, crown = bank
    return f"corners {corner:g}°, crown {crown:g}°" if corner else f"crown {crown:g}°"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def markdown(reports: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [
        *header(
            START,
            "A banked, crowned road",
            "bank_results.py",
            meta["command"],
            meta["runs"],
            meta["wall"],
            meta["load"],
            meta["seeds"],
        ),
        f"- the ekf, full runs, dt {DT * 1e3:g} ms, realistic noise with bias, the car's own "
        f"nominal; MB car {CAR} with a real car's sensors (as `tools/limit_results.py`)",
        "- bank: the track's corners banked toward their inside, its straights (and the lane "
        "change's and Test#2's roads) crowned, falling to the right (the right-hand lane); "
        "over a corner's transitions the bank follows the curvature",
        f"- v_y RMS [m/s] after the first second, all rows / |a_y| < {AY_LOW:g} m/s², mean over "
        "the seeds; VY_VALID: the share of rows flagged valid / of those, beyond 3σ of the "
        "estimator's own σ (pooled; in brackets the worst seed); C_f, C_r: mean |relative "
        "error| over the run's second half (%), μ: mean |error| there against the tire's "
        "peak (MB plant only), means over the seeds",
        "",
        "The ekf has no bank term: its kinematic relation (`canest.core.ekf.calibration`, "
        "(C1)) takes a crown's g·sin θ for an accelerometer bias b_ay and a banked corner's "
        "for part of the gain k_ay, which the tire relation then carries too, while the "
        "tires' force has no bank in it; in the observer's kinematics (O2) a bank is an "
        "error of ã − V·r it does not model (`obs_q_vy`).",
        "",
        "| scenario | road | plant | v_y RMS | VY_VALID % / > 3σ % | C_f % | C_r % | μ |"
        " max \\|v_y\\| |",
        "|---|---|---|--:|--:|--:|--:|--:|--:|",
    ]
    for scen, banks in ROADS.items():
        for bank in banks:
            for plant in ("bicycle", "mb"):
                reps = [
                    r
                    for r in reports
                    if "error" not in r
                    and r["job"]["scenario"] == scen
                    and r["job"]["plant"] == plant
                    and (tuple(r["job"]["bank"]) if r["job"]["bank"] else None) == bank
                ]
                if not reps:
                    continue
                a = np.mean([r["errors"]["estimator"]["all"] for r in reps])
                lo = np.mean([r["errors"]["estimator"]["low_ay"] for r in reps])
                valid = sum(r["vy_valid"][0] for r in reps)
                beyond = sum(r["vy_valid"][1] for r in reps)
                rows = sum(r["rows"] for r in reps)
                worst = max(r["vy_valid"][1] / max(r["vy_valid"][0], 1) for r in reps)
                share = f"{100.0 * valid / rows:.0f} / " + (
                    f"{100.0 * beyond / valid:.1f} ({100.0 * worst:.1f})" if valid else "–"
                )

                def late(q: str, rs: list[dict[str, Any]] = reps) -> float | None:
                    vals = [r["late"][q] for r in rs]
                    return None if any(v is None for v in vals) else float(np.mean(vals))

                mu = late("mu")
                mvy = max(r["max_vy"] or 0.0 for r in reps)
                label = "bicycle" if plant == "bicycle" else f"mb {CAR}"
                lines.append(
                    f"| {scen} | {_road(bank)} | {label} | {a:.3f} / {lo:.3f} | {share} | "
                    f"{_pct(late('cf'))} | {_pct(late('cr'))} | "
                    f"{'–' if mu is None else f'{mu:.3f}'} | {mvy:.2f} |"
                )
    failed = [r for r in reports if "error" in r]
    if failed:
        lines += ["", "Failed runs:", ""] + [f"- {r['job']}: {r['error']}" for r in failed]
    lines += ["", END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, help="write the section into this Markdown file")
    args = ap.parse_args(argv)
    jobs = [
        Job("ekf", scen, plant, CAR, DT, seed, True, False, bank)
        for scen, banks in ROADS.items()
        for bank in banks
        for plant in ("mb", "bicycle")
        for seed in range(args.seeds)
    ]
    truth: list[TruthKey] = [
        (scen, "mb", CAR, DT, False, bank) for scen, banks in ROADS.items() for bank in banks
    ]
    load0 = os.getloadavg()[0]
    t0 = time.time()
    reports = _run_all(truth, jobs, args.jobs)
    meta = {
        "command": "python tools/bank_results.py"
        + "".join(f" {shlex.quote(x)}" for x in (sys.argv[1:] if argv is None else argv)),
        "runs": len(jobs),
        "wall": time.time() - t0,
        "load": f"{load0:.1f} before, {os.getloadavg()[0]:.1f} after",
        "seeds": args.seeds,
    }
    text = markdown(reports, meta)
    if args.out:
        write_section(args.out, text, START, END)
    print(text)
    return 1 if any("error" in r for r in reports) else 0


if __name__ == "__main__":
    raise SystemExit(main())
