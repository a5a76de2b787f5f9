#!/usr/bin/env python3
"""fleet_bench - `canest fleet` on Dask: scaling with workers, the job's overhead (issue 17).

    python tools/fleet_bench.py [--logs 50] [--duration 180] [--workers 1,2] [--repeat 1]
                                [--json FILE] [--keep DIR] [--hour] [--no-sizing]

1. Makes --logs emulator logs (`canest.fleet.synth`: cars of one model, lane changes, step
   steers and the Test#2 circle, --duration s each) in a temporary folder (or --keep DIR).
2. baseline: each log replayed alone, one after the other, in this process:
   `canest.replay.replay(config, log)` timed around the call (its Service and DBC included);
   their sum is what one core needs for the fleet.
3. For each worker count: the whole job (`canest.fleet.job.run_fleet` on a LocalCluster of N
   single-threaded worker processes; cluster start and shut-down included) and its map alone
   (the job less the cluster's start and stop); throughput in logs/s; and the CPU seconds of
   every process of the job (client, scheduler, nannies, workers) against those of the single
   replays: a figure that other load on the machine barely moves, unlike the wall times.
4. The scheduler's cost per task: 2000 empty tasks through the same kind of cluster (one worker).
5. Sizing figures: replay speed (× real time) and log bytes per hour, of the emulator's logs and,
   if it is there, the real RAV4 log (../shared/data/rav4: a real powertrain bus's traffic);
   with --hour, one emulator log of an hour: the task's time and its process's peak memory
   (`summarize_log` in a fresh process, as a worker runs it; ru_maxrss).

Figures are medians over --repeat; each ratio (N workers against 1, the job against the sum of
the single replays) is taken within one repeat, then its median (and range) over the repeats.
Every other repeat runs in the reverse order, so that a load that drifts biases no ratio. The
machine (CPUs, load average before each measurement) is recorded with them.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from canest.config import load_config  # noqa: E402
from canest.fleet.job import FleetJob, quiet_dask, run_fleet  # noqa: E402
from canest.fleet.synth import SynthLog, plan, write_log  # noqa: E402
from canest.fleet.table import write_summary  # noqa: E402
from canest.replay import replay  # noqa: E402
from canest.vehicles import load_vehicle_config  # noqa: E402

RAV4 = ROOT.parent / "shared" / "data" / "rav4"
NOOP_TASKS = 2000


def machine() -> dict[str, Any]:
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "")
    except OSError:
        pass
    return {
        "cpus": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "loadavg": list(os.getloadavg()),
    }


def _write(args: tuple[SynthLog, str]) -> str:
    log, path = args
    write_log(load_config(), log, path)
    return path


def make_logs(folder: Path, n: int, duration: float) -> list[str]:
    cars = max(1, n // 5)
    logs = plan(cars, -(-n // cars), duration, seed=5)[:n]
    jobs = []
    for log in logs:
        (folder / log.car).mkdir(parents=True, exist_ok=True)
        jobs.append((log, str(folder / log.path)))
    with multiprocessing.get_context("spawn").Pool(os.cpu_count() or 1) as pool:
        return pool.map(_write, jobs)


def cpu_s() -> float:
    """CPU seconds of this process (the client, and a local cluster's scheduler: it runs in
    the client's process) and of its descendants that have ended (the nannies and workers of
    a closed local cluster)."""
    import resource

    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def single_replays(config: Any, logs: list[str]) -> tuple[list[float], float]:
    """Wall time of each log's replay alone, and their CPU time in all."""
    out = []
    c0 = cpu_s()
    for log in logs:
        t0 = time.perf_counter()
        replay(config, log)
        out.append(time.perf_counter() - t0)
    return out, cpu_s() - c0


def noop(i: int) -> int:
    return i


def scheduler_cost() -> dict[str, float]:
    """Seconds per task of empty tasks through a one-worker LocalCluster (after a warm-up)."""
    import logging

    import distributed

    quiet_dask()
    with (
        distributed.LocalCluster(
            n_workers=1,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        ) as c,
        distributed.Client(c) as client,
    ):
        client.gather(client.map(noop, range(100), pure=False))
        t0 = time.perf_counter()
        client.gather(client.map(noop, range(NOOP_TASKS), pure=False))
        wall = time.perf_counter() - t0
    return {"tasks": NOOP_TASKS, "wall_s": wall, "ms_per_task": 1e3 * wall / NOOP_TASKS}


def rav4_sizing() -> dict[str, Any] | None:
    log, dbc = RAV4 / "rav4_2018-08-02_seg40.log.gz", RAV4 / "toyota_2017.dbc"
    if not log.is_file() or not dbc.is_file():
        return None
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=dbc)
    walls, span, frames = [], 0.0, 0
    for _ in range(3):
        t0 = time.perf_counter()
        res = replay(config, log)
        walls.append(time.perf_counter() - t0)
        span, frames = res.span_s, res.frames_read
    wall = statistics.median(walls)
    return {
        "log": str(log),
        "span_s": span,
        "frames": frames,
        "bytes_gz": log.stat().st_size,
        "replay_s": wall,
        "x_realtime": span / wall,
        "core_s_per_hour": 3600.0 * wall / span,
        "gz_mb_per_hour": log.stat().st_size / span * 3600.0 / 1e6,
    }


HOUR_SCRIPT = """
import resource, sys, time
from canest.config import load_config
from canest.fleet.summary import summarize_log
t0 = time.perf_counter()
row = summarize_log(load_config(), sys.argv[1], trace=True).row
wall = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(wall, row["replay_s"], row["steps"], row["duration_s"], rss)
"""


def hour_log() -> dict[str, Any]:
    """One emulator log of an hour (lane changes, periodic): its task in a fresh process."""
    with tempfile.TemporaryDirectory(prefix="canest-fleet-hour-") as tmp:
        return _hour_log(Path(tmp) / "drive.log")


def _hour_log(path: Path) -> dict[str, Any]:
    import subprocess

    t0 = time.perf_counter()
    write_log(load_config(), SynthLog("hour", "drive.log", "lane-change", 3600.0, 1, 1.7e9), path)
    made = time.perf_counter() - t0
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", HOUR_SCRIPT, str(path)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    wall, replay_s, steps, span, rss = (float(x) for x in done.stdout.split())
    return {
        "make_s": made,
        "bytes": path.stat().st_size,
        "span_s": span,
        "steps": int(steps),
        "task_s": wall,
        "replay_s": replay_s,
        "x_realtime": span / replay_s,
        "peak_rss_mb": rss / 1e6,
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--logs", type=int, default=50)
    ap.add_argument("--duration", type=float, default=180.0, help="s per log")
    ap.add_argument("--workers", default="1,2", help="worker counts, e.g. 1,2")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="make (or reuse) the logs here")
    ap.add_argument("--hour", action="store_true", help="also a one-hour log's task")
    ap.add_argument(
        "--no-sizing",
        action="store_true",
        help="skip the scheduler's cost per task and the RAV4 sizing (steps 4, 5)",
    )
    args = ap.parse_args()
    counts = [int(x) for x in args.workers.split(",")]
    out: dict[str, Any] = {
        "command": " ".join(["python", *sys.argv]),
        "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine_start": machine(),
        "logs": args.logs,
        "duration_s": args.duration,
    }
    tmp = None
    if args.keep is not None:
        folder = args.keep
        logs = sorted(str(p) for p in folder.glob("*/*.log"))
        if len(logs) != args.logs:
            shutil.rmtree(folder, ignore_errors=True)
            logs = make_logs(folder, args.logs, args.duration)
    else:
        tmp = tempfile.mkdtemp(prefix="canest-fleet-bench-")
        folder = Path(tmp)
        t0 = time.perf_counter()
        logs = make_logs(folder, args.logs, args.duration)
        out["make_logs_s"] = time.perf_counter() - t0
    out["log_bytes"] = sum(os.path.getsize(p) for p in logs)
    config = load_config()
    job = FleetJob.make(config)
    try:
        runs: list[dict[str, Any]] = []
        for rep in range(args.repeat):
            # every other repeat in the reverse order: a drifting load biases no ratio
            order = ["single", *counts]
            r: dict[str, Any] = {"order": order if rep % 2 == 0 else order[::-1]}
            for what in r["order"]:
                r["load_before_" + str(what)] = os.getloadavg()[0]
                if what == "single":
                    walls, cpu = single_replays(config, logs)
                    r["single_replays_s"], r["single_replays_cpu_s"] = sum(walls), cpu
                    continue
                c0 = cpu_s()
                res = run_fleet(job, logs, workers=int(what), dashboard_address=None)
                cpu = cpu_s() - c0
                assert not res.errors, res.errors[:3]
                t0 = time.perf_counter()
                write_summary(res.rows, str(folder / f"summary-{what}.parquet"))
                r[f"w{what}"] = {
                    "wall_s": res.wall_s,
                    "start_s": res.start_s,
                    "map_s": res.map_s,
                    "write_s": time.perf_counter() - t0,
                    "tasks_replay_s": sum(x["replay_s"] for x in res.rows),
                    "tasks_s": sum(x["task_s"] for x in res.rows),
                    "cpu_s": cpu,
                    "workers": res.workers,
                }
            if "w1" in r:
                r["overhead_vs_single"] = r["w1"]["wall_s"] / r["single_replays_s"] - 1.0
                r["map_overhead_vs_single"] = r["w1"]["map_s"] / r["single_replays_s"] - 1.0
                for n in counts:
                    r[f"w{n}"]["cpu_overhead_vs_single"] = (
                        r[f"w{n}"]["cpu_s"] / r["single_replays_cpu_s"] - 1.0
                    )
                for n in counts:
                    r[f"w{n}"]["speedup_vs_w1"] = r["w1"]["wall_s"] / r[f"w{n}"]["wall_s"]
                    r[f"w{n}"]["map_speedup_vs_w1"] = r["w1"]["map_s"] / r[f"w{n}"]["map_s"]
            runs.append(r)
            print(f"repeat {rep + 1}: " + json.dumps(r), flush=True)
        out["runs"] = runs
        med = statistics.median
        base_s = med(r["single_replays_s"] for r in runs)
        span = args.logs * args.duration
        summary: dict[str, Any] = {
            "single_replays_s": base_s,
            "single_replays_cpu_s": med(r["single_replays_cpu_s"] for r in runs),
            "x_realtime_single": span / base_s,
            "core_s_per_log_hour": 3600.0 * base_s / span,
            "log_mb_per_hour": out["log_bytes"] / span * 3600 / 1e6,
        }
        if "w1" in runs[0]:
            for key in ("overhead_vs_single", "map_overhead_vs_single"):
                summary[key] = med(r[key] for r in runs)
                summary[key + "_range"] = [min(r[key] for r in runs), max(r[key] for r in runs)]
        for n in counts:
            wall = med(r[f"w{n}"]["wall_s"] for r in runs)
            mapped = med(r[f"w{n}"]["map_s"] for r in runs)
            summary[f"w{n}"] = {
                "wall_s": wall,
                "start_s": med(r[f"w{n}"]["start_s"] for r in runs),
                "map_s": mapped,
                "logs_per_s": args.logs / wall,
                "logs_per_s_map": args.logs / mapped,
            }
            for key in ("speedup_vs_w1", "map_speedup_vs_w1", "cpu_overhead_vs_single"):
                if key in runs[0][f"w{n}"]:
                    vals = [r[f"w{n}"][key] for r in runs]
                    summary[f"w{n}"][key] = med(vals)
                    summary[f"w{n}"][key + "_range"] = [min(vals), max(vals)]
        if not args.no_sizing:
            summary["scheduler"] = scheduler_cost()
            summary["rav4"] = rav4_sizing()
        if args.hour:
            summary["hour"] = hour_log()
        out["summary"] = summary
        out["machine_end"] = machine()
        print(json.dumps(summary, indent=2))
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=2) + "\n")
            print(f"wrote {args.json}")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
