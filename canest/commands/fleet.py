"""`canest fleet LOG_OR_GLOB... [--config FILE.yaml | --vehicle NAME]`: many logs on Dask;
`canest fleet report SUMMARY`: the fleet's figures and outliers.

Needs the fleet extra (dask[distributed], pyarrow, fsspec; ``pip install 'canest[fleet]'``);
this module imports none of it, so `canest --help` and the other commands run without it.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from canest.commands._bus import add_vehicle_arguments

log = logging.getLogger("canest.fleet")

DEFAULT_SUMMARY = "fleet-summary.parquet"
DEFAULT_REPORT = "fleet-report"
SHOW_ERRORS = 10  # error rows printed after the job (all of them are in the summary)

USAGE = """\
canest fleet LOG_OR_GLOB... [--config FILE.yaml | --vehicle NAME] [--out SUMMARY]
                    [--traces DIR] [--scheduler tcp://HOST:8786 | --workers N] [options]
       canest fleet report SUMMARY [--out DIR] [--z Z]"""

EPILOG = """\
Each log is one task on Dask distributed: replayed as `canest replay LOG` does (the same
configuration, the same results) and reduced to one summary row: log, car, start time,
duration, distance, speed range, excitation share, the final and median C_f, C_r [N/deg per
tire] with their σ and validity share, the understeer gradient K_us [deg/g], the rejected
frames by reason, the replay time. A log that cannot be replayed is a row with its error; it
never fails the job. By default the job runs on a local cluster of one worker process per core
(--workers N); --scheduler runs it on an existing cluster (its workers need canest with the
fleet extra, and must reach the logs). Logs: paths, globs (quote them: "logs/*/*.log.gz") or
fsspec URLs (s3://bucket/car/*.log.gz; the protocol's package, e.g. s3fs, installed).

Outputs: --out SUMMARY, Parquet, or CSV by the suffix .csv; --traces DIR: the per-step trace of
each log (NNNNN-NAME.parquet, or .csv with a CSV summary), its path in the row's `trace`.
The car of a log is its folder's name (CAR/drive.log), or --car REGEX's group `car`.

`canest fleet report SUMMARY` draws C_f, C_r per car over time and a histogram of K_us, and
lists the outliers by a robust z-score (|z| > Z, default 3.5), per car and per log, into --out
DIR (cf-cr-over-time.png, k-us-histogram.png, outliers.csv, index.html).

examples:
  canest fleet "drives/*/*.log.gz" --vehicle toyota-rav4-2018 --vehicle-dbc toyota_2017.dbc
  canest fleet s3://fleet-logs/2026/*/*.log.gz --config model-y.yaml --scheduler \\
      tcp://10.0.0.5:8786 --out s3://fleet-logs/summaries/2026.parquet
  canest fleet report fleet-summary.parquet --out fleet-report
"""


HELP = "replay many logs on Dask (one summary row per log); 'fleet report'"
"""The one-line help of `canest fleet` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fleet",
        help=HELP,
        description="Replay many recorded logs through the estimator on Dask distributed and "
        "write one summary row per log; 'canest fleet report SUMMARY' draws the "
        "fleet's figures and lists its outliers.",
        usage=USAGE,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_job_arguments(p)
    _add_dask_arguments(p.add_argument_group("Dask"))
    _add_replay_arguments(p)
    r = p.add_argument_group("fleet report")
    r.add_argument(
        "--z",
        type=float,
        default=None,
        metavar="Z",
        help="flag |robust z| above Z as an outlier (default: 3.5)",
    )
    p.set_defaults(func=run)


def _add_job_arguments(p: argparse.ArgumentParser) -> None:
    """The logs, the configuration and the outputs."""
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG_OR_GLOB",
        help="logs: paths, globs, fsspec URLs; or 'report SUMMARY'",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.yaml",
        help="YAML configuration (default: the packaged canest/data/default.yaml)",
    )
    add_vehicle_arguments(p)
    p.add_argument(
        "--estimator",
        default=None,
        metavar="NAME",
        help="override the configuration's estimator (paper, paper-literal, ekf)",
    )
    p.add_argument(
        "-o",
        "--out",
        default=None,
        metavar="SUMMARY",
        help=f"the summary table: .parquet or .csv, a path or URL (default: "
        f"{DEFAULT_SUMMARY}); report: the folder (default: {DEFAULT_REPORT})",
    )
    p.add_argument(
        "--traces",
        default=None,
        metavar="DIR",
        help="also write each log's per-step trace into DIR (a path or URL)",
    )


def _add_dask_arguments(g: Any) -> None:
    """Where the job runs: an existing cluster, or a local one of N workers."""
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing cluster's scheduler, e.g. tcp://HOST:8786 (default: a local cluster)",
    )
    g.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    g.add_argument(
        "--dashboard",
        default=":8787",
        metavar="ADDRESS",
        help="the local cluster's dashboard address (default :8787; needs bokeh; "
        "'none': no dashboard)",
    )
    g.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is drawn only on a terminal anyway)",
    )


def _add_replay_arguments(p: argparse.ArgumentParser) -> None:
    """How each log is replayed: its car, frame by frame or vectorised."""
    p.add_argument(
        "--car",
        default=None,
        metavar="REGEX",
        help="the car of a log: REGEX's group 'car' (or first group) in its path "
        "(default: the log's folder name)",
    )
    p.add_argument(
        "--exact",
        action="store_true",
        help="replay frame by frame (as canest replay --exact; the same results)",
    )


RUN_ONLY = (
    "config",
    "vehicle",
    "vehicle_dbc",
    "estimator",
    "traces",
    "scheduler",
    "workers",
    "car",
)


def run(args: argparse.Namespace) -> int:
    if args.logs[0] == "report":
        return _report(args)
    if args.z is not None:
        raise ValueError("--z is an option of 'canest fleet report SUMMARY'")
    return _job(args)


def _job(args: argparse.Namespace) -> int:
    from canest.commands._bus import load
    from canest.fleet import require
    from canest.fleet.job import MODULES, FleetJob, FleetRun, run_fleet
    from canest.fleet.table import is_csv, write_summary

    require(*MODULES)
    from canest.fleet.files import expand
    from canest.fleet.summary import error_row

    if args.scheduler is not None and args.workers is not None:
        raise ValueError(
            "--workers sizes the local cluster: give --scheduler or --workers, not both"
        )
    config = load(args)
    out = args.out or DEFAULT_SUMMARY
    job = FleetJob.make(
        config,
        traces=args.traces,
        trace_format="csv" if is_csv(out) else "parquet",
        exact=args.exact,
        car_pattern=args.car,
    )
    found = expand(args.logs)
    logs = [name for name, why in found if why is None]
    missing = {name: why for name, why in found if why is not None}

    def started(run: FleetRun) -> None:
        where = args.scheduler or "a local cluster"
        print(
            f"cluster    {where}: {run.workers} workers, {run.threads} threads"
            + (f"; dashboard {run.dashboard}" if run.dashboard else ""),
            flush=True,
        )

    if logs:
        result = run_fleet(
            job,
            logs,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.no_progress and sys.stdout.isatty(),
            dashboard_address=None if args.dashboard == "none" else args.dashboard,
            on_start=started,
        )
        rows, wall = result.rows, result.wall_s
    else:
        rows, wall = [], 0.0
    rows += [error_row(name, f"{name!r}: {why}") for name, why in missing.items()]
    write_summary(rows, out)
    errors = [r for r in rows if r["error"]]
    replay_s = sum(r["replay_s"] or 0.0 for r in rows)
    print(
        f"fleet      {len(rows)} logs: {len(rows) - len(errors)} replayed, {len(errors)} "
        f"error rows; {wall:.1f} s wall, {replay_s:.1f} s of replays"
    )
    for r in errors[:SHOW_ERRORS]:
        print(f"  error    {r['error']}")
    if len(errors) > SHOW_ERRORS:
        print(f"  ...      {len(errors) - SHOW_ERRORS} more in the summary's error column")
    print(f"summary    {out}")
    if args.traces is not None:
        print(f"traces     {args.traces}")
    return 0


def _report(args: argparse.Namespace) -> int:
    given = [f"--{n.replace('_', '-')}" for n in RUN_ONLY if getattr(args, n) is not None]
    given += ["--exact"] if args.exact else []
    if given:
        raise ValueError(
            f"canest fleet report SUMMARY: expected only --out and --z, got "
            f"{', '.join(given)} (options of the job)"
        )
    if len(args.logs) != 2:
        raise ValueError(f"canest fleet report: expected one SUMMARY, got {len(args.logs) - 1}")
    from canest.fleet.report import DEFAULT_Z, write_report

    out = args.out or DEFAULT_REPORT
    z = DEFAULT_Z if args.z is None else args.z
    if not z > 0.0:
        raise ValueError(f"--z: expected a positive number, got {args.z}")
    report = write_report(args.logs[1], out, z)
    print(report.text())
    for path in report.files:
        print(f"wrote      {path}")
    return 0
