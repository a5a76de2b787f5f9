#!/usr/bin/env python3
"""The steering sensor not zeroed: v_y with the steering offset learned and not learned.

    python tools/steer_offset_results.py                      # prints the table
    python tools/steer_offset_results.py --seeds 3 --jobs 2 --out docs/results.md

Every limit scenario (full runs) on the multibody plant, car 1, at dt 10 ms, realistic noise
with bias, the car's own nominal, the steering-wheel angle sensor reading `--offsets` degrees
off the wheels' straight-ahead; the ekf with `learn_steer_offset` on (the default) and off.
The figures, mean over the seeds: v_y RMS over all rows / where |a_y| < 4 m/s², and the largest
share (over the seeds) of the rows flagged VY_VALID whose error is beyond 3σ.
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
from mdsection import header, write_section  # type: ignore[import-not-found]  # tools/, on sys.path

from canest.baselines import trace_errors
from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.sim.limits import LIMIT_SCENARIOS
from canest.sim.plants import PlantSpec
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

START = "<!-- steer-offset:start (tools/steer_offset_results.py writes this section) -->"
END = "<!-- steer-offset:end -->"
SPEC = PlantSpec("mb", 1)
Job = tuple[str, float, bool, int]


def run_job(job: Job) -> tuple[Job, float, float, float]:
    scenario, offset, learn, seed = job
    base = sim_params(0.01, "realistic", True, "exact", plant=SPEC)
    params = replace(
        base,
        sensors=replace(base.sensors, steer_bias=offset * math.pi / 180.0),
        ekf=replace(base.ekf, learn_steer_offset=learn),
    )
    sc = get_scenario(scenario, params.vehicle, SPEC, short=False)
    est = make_estimator("ekf", params)
    tr = simulate(sc, est, params, seed=seed, plant=SPEC, record=("std_vy",))
    e = trace_errors(tr, params)["estimator"]
    err = np.abs(np.asarray(tr.vy_est) - np.asarray(tr.vy_true))
    valid = (np.asarray(tr.status) & st.VY_VALID) != 0
    beyond = float(np.mean(err[valid] > 3.0 * tr.extra["std_vy"][valid])) if valid.any() else 0.0
    return job, float(e["all"]), float(e["low_ay"]), beyond


def markdown(results: list[tuple[Job, float, float, float]], meta: dict[str, Any]) -> str:
    offsets = meta["offsets"]
    head = " | ".join(f"{o:+g}° learned | {o:+g}° not" for o in offsets)
    lines = [
        *header(
            START,
            "A steering sensor not zeroed",
            "steer_offset_results.py",
            meta["command"],
            meta["runs"],
            meta["wall"],
            meta["load"],
            meta["seeds"],
        ),
        "- MB car 1, full runs, dt 10 ms, realistic noise with bias, the car's own nominal; the "
        "steering-wheel angle offset in degrees; the ekf with `learn_steer_offset` on (learned, "
        "the default) and off (not)",
        "- v_y RMS [m/s] over all rows / where |a_y| < 4 m/s², mean over the seeds; in brackets "
        "the largest share of the VY_VALID rows beyond 3σ (%) where it is not 0",
        "",
        f"| scenario | {head} |",
        "|---|" + "--:|" * (2 * len(offsets)),
    ]
    for scenario in meta["scenarios"]:
        cells = []
        for o in offsets:
            for learn in (True, False):
                rows = [
                    r for r in results if r[0][0] == scenario and r[0][1] == o and r[0][2] == learn
                ]
                a = np.mean([r[1] for r in rows])
                lo = np.mean([r[2] for r in rows])
                b = max(r[3] for r in rows) * 100.0
                cells.append(f"{a:.3f} / {lo:.3f}" + (f" ({b:.1f})" if b > 0.0 else ""))
        lines.append(f"| {scenario} | " + " | ".join(cells) + " |")
    lines += ["", END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--offsets", default="0,2,-3", help="steering-wheel offsets, degrees")
    ap.add_argument("--only", default=",".join(LIMIT_SCENARIOS), help="scenarios")
    ap.add_argument("--out", type=Path, help="write the section into this Markdown file")
    args = ap.parse_args(argv)
    offsets = [float(x) for x in args.offsets.split(",")]
    scenarios = args.only.split(",")
    jobs = [
        (s, o, learn, seed)
        for s in scenarios
        for o in offsets
        for learn in (True, False)
        for seed in range(args.seeds)
    ]
    load0 = os.getloadavg()[0]
    t0 = time.time()
    if args.jobs > 1:
        with multiprocessing.Pool(args.jobs) as pool:
            results = pool.map(run_job, jobs, chunksize=1)
    else:
        results = [run_job(j) for j in jobs]

    meta = {
        "command": "python tools/steer_offset_results.py "
        + shlex.join(sys.argv[1:] if argv is None else argv),
        "runs": len(jobs),
        "wall": time.time() - t0,
        "load": f"{load0:.1f} before, {os.getloadavg()[0]:.1f} after",
        "seeds": args.seeds,
        "offsets": offsets,
        "scenarios": scenarios,
    }
    text = markdown(results, meta)
    if args.out:
        write_section(args.out, text, START, END)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
