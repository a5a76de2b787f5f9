#!/usr/bin/env python3
"""Golden traces: short reference runs of each estimator on each scenario, checked in as CSV.

    python tools/golden.py            # regenerate tests/golden/*.csv (review the diff, commit)
    python tools/golden.py --check    # compare a fresh run with them; exit 1 on a difference

Each case runs `canest.sim.run.simulate` (the bicycle plant, realistic sensor noise, the
paper's nominal mass, seed 0) for the first DURATION_S seconds of its scenario at dt 10 ms,
and keeps every `EVERY`-th step: the truth (v_y, r) and the estimates (v_y, r, C_f, C_r, the
status word). A change to the estimator, its tuning, the plant or the sensor model shows as a
change of these files, which a reviewer reads in the diff (tests/scenario/test_golden.py
fails until they are regenerated). Like PX4's `change_indication`: not a pass/fail accuracy
goal, a record of what changed.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"
DURATION_S = 8.0
DT = 0.01
EVERY = 20  # steps between two rows (0.2 s)
SEED = 0
SCENARIOS = ("test1", "test2", "lane-change", "step-steer", "crawl", "sine-dwell")
ESTIMATORS = ("ekf", "paper")
COLUMNS = ("t", "vy_true", "r_true", "vy", "r", "cf", "cr", "status")
FORMATS = ("{:.2f}", "{:.6e}", "{:.6e}", "{:.6e}", "{:.6e}", "{:.6e}", "{:.6e}", "{:d}")
TOLERANCE = {  # column -> (relative, absolute): float noise across machines, not a change
    "t": (0.0, 1e-9),
    "vy_true": (1e-5, 1e-7),
    "r_true": (1e-5, 1e-8),
    "vy": (1e-5, 1e-7),
    "r": (1e-5, 1e-8),
    "cf": (1e-5, 1e-4),
    "cr": (1e-5, 1e-4),
    "status": (0.0, 0.0),
}


@dataclass(frozen=True)
class Case:
    scenario: str
    estimator: str

    @property
    def path(self) -> Path:
        return GOLDEN / f"{self.scenario}--{self.estimator}.csv"


CASES = tuple(Case(s, e) for s in SCENARIOS for e in ESTIMATORS)


def run(case: Case) -> list[tuple[float | int, ...]]:
    """The rows of one case, as written."""
    from canest.core.estimator import make_estimator
    from canest.sim.limits import LIMIT_SCENARIOS
    from canest.sim.run import sim_params, simulate
    from canest.sim.scenarios import get_scenario

    params = sim_params(DT, "realistic", False, "paper")
    scenario = get_scenario(case.scenario, params.vehicle, short=case.scenario in LIMIT_SCENARIOS)
    scenario = replace(scenario, duration=min(scenario.duration, DURATION_S))
    tr = simulate(scenario, make_estimator(case.estimator, params), params, seed=SEED)
    rows: list[tuple[float | int, ...]] = []
    for k in range(0, tr.steps, EVERY):
        rows.append(
            (
                float(tr.t[k]),
                float(tr.vy_true[k]),
                float(tr.r_true[k]),
                float(tr.vy_est[k]),
                float(tr.r_est[k]),
                float(tr.cf_est[k]),
                float(tr.cr_est[k]),
                int(tr.status[k]),
            )
        )
    return rows


def to_csv(rows: list[tuple[float | int, ...]]) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(COLUMNS)
    for row in rows:
        w.writerow([f.format(v) for f, v in zip(FORMATS, row, strict=True)])
    return out.getvalue()


def read(path: Path) -> list[tuple[float, ...]]:
    with path.open(newline="") as f:
        r = csv.reader(f)
        header = next(r)
        if tuple(header) != COLUMNS:
            raise ValueError(
                f"{path}: expected the columns {', '.join(COLUMNS)}, got {', '.join(header)}"
            )
        return [tuple(float(v) for v in row) for row in r]


def differences(case: Case, rows: list[tuple[float | int, ...]] | None = None) -> list[str]:
    """What differs between a fresh run of `case` and its golden file (empty: nothing)."""
    if not case.path.exists():
        return [f"{case.path.name}: missing (run python tools/golden.py)"]
    # the fresh run as written, so that it is compared at the file's precision
    fresh = [
        tuple(float(v) for v in line.split(","))
        for line in to_csv(rows if rows is not None else run(case)).splitlines()[1:]
    ]
    gold = read(case.path)
    if len(fresh) != len(gold):
        return [f"{case.path.name}: {len(fresh)} rows, the golden file has {len(gold)}"]
    out = []
    for a, b in zip(fresh, gold, strict=True):
        for name, x, y in zip(COLUMNS, a, b, strict=True):
            rel, tol = TOLERANCE[name]
            same = (math.isnan(x) and math.isnan(y)) or abs(x - y) <= tol + rel * abs(y)
            if not same:
                out.append(f"{case.path.name}: t = {a[0]:.2f} s, {name} {x:.6g}, golden {y:.6g}")
                break
        if len(out) >= 5:
            out.append(f"{case.path.name}: ... (first differences only)")
            break
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="compare, do not write")
    ap.add_argument("cases", nargs="*", help="SCENARIO--ESTIMATOR names (default: all)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    cases = [c for c in CASES if not args.cases or c.path.stem in args.cases]
    if not cases:
        ap.error(f"expected case names among {', '.join(c.path.stem for c in CASES)}")
    failed = 0
    for case in cases:
        rows = run(case)
        if args.check:
            diff = differences(case, rows)
            failed += bool(diff)
            print("\n".join(diff) if diff else f"{case.path.name}: same")
        else:
            GOLDEN.mkdir(parents=True, exist_ok=True)
            case.path.write_text(to_csv(rows), encoding="utf-8")
            print(f"wrote {case.path.relative_to(ROOT)} ({len(rows)} rows)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
