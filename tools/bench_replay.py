#!/usr/bin/env python3
"""Replay benchmarks (issue 16 parts 1-3): memory at any log length, glitches, start-up.

    python tools/bench_replay.py [--data ../shared/data/rav4] [--quick] [--only NAME ...]

Every figure is a ratio to a baseline measured in the same run (or a memory figure), printed
as a Markdown table with the machine and its load:

  startup   `canest --help` and an argument error (`canest replay` without LOG), each as a
            whole process, against bare `python -c pass` (median of interleaved runs)
  rav4      `canest replay` of the 60 s RAV4 log as a whole process, against a plain
            `can.LogReader` loop over the same file (median of interleaved runs): with the
            DBC cache warm (`canest.frames.dbcache`; the warm-up run fills it), as every start
            after the first, and with it off (CANEST_DBC_CACHE=off: both DBCs parsed by
            cantools, as a first start)
  memory    peak RSS of `canest replay LOG --out x.csv --json x.json --plot x.png` of the
            RAV4 log concatenated 1, 16 and 64 times (each copy shifted by its span), and its
            replay speed
  glitch    the RAV4 log concatenated 4 times, and the same with one single-sample steering
            spike per minute: in-process replay time of the glitched log over the clean one,
            and the glitched trace against `--exact` (identical or not)
  paths     the block path against the per-frame one (`--exact`), in process: the RAV4 log
            concatenated 4 times, and 60 s of test1 at 1 kHz (canest's four E2E-protected
            input frames each millisecond, ekf at dt 10 ms and paper at dt 1 ms): is the
            vectorised path worth keeping?
  ab        with --ab TREE (another checkout, e.g. /work/main): in-process replay time of the
            RAV4 log concatenated 16 times on this tree over that tree's (the speed kept?),
            and each one's peak RSS

The RAV4 data (not in the repository) is ../shared/data/rav4 beside the clone, or --data.
"""

from __future__ import annotations

import argparse
import gzip
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "rav4"
LOG_NAME = "rav4_2018-08-02_seg40.log.gz"
DBC_NAME = "toyota_2017.dbc"
LOGREADER = "import sys, can\nn = 0\nfor m in can.LogReader(sys.argv[1]):\n    n += 1\n"


def env_for(tree: Path = ROOT) -> dict[str, str]:
    """The environment of a measured process: `tree` first on the path, and byte code cached
    (as an installed package has it: PYTHONDONTWRITEBYTECODE would compile every module of
    canest at every start, while python-can's come compiled from its install)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


PEAK = (
    "import os, resource, sys\n"
    "pid = os.fork()\n"
    "if not pid:\n"
    "    os.execv(sys.argv[1], sys.argv[1:])\n"
    "_, status, usage = os.wait4(pid, 0)\n"
    "print(usage.ru_maxrss, os.waitstatus_to_exitcode(status), file=sys.stderr)\n"
)
"""Run a command from a small process, print its peak RSS (KiB) and exit code: a child forked
from a big process would count the pages it shares with it at the fork (Linux keeps that peak
over exec)."""


def run(cmd: list[str]) -> float:
    """Wall time (s) of a process (its output discarded)."""
    t0 = time.perf_counter()
    subprocess.run(
        cmd, env=env_for(), check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return time.perf_counter() - t0


def peak(cmd: list[str]) -> tuple[float, int, int]:
    """Wall time (s; with a small process's start-up), peak RSS (KiB), exit code."""
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", PEAK, *cmd],
        env=env_for(),
        check=False,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wall = time.perf_counter() - t0
    rss, code = p.stderr.split()[-2:]
    return wall, int(rss), int(code)


def median_times(cmds: dict[str, list[str]], n: int) -> dict[str, float]:
    """Median wall time of each command over n interleaved runs (after one warm-up each)."""
    for c in cmds.values():
        run(c)
    times: dict[str, list[float]] = {k: [] for k in cmds}
    for _ in range(n):
        for k, c in cmds.items():
            times[k].append(run(c))
    return {k: statistics.median(v) for k, v in times.items()}


def replay_cmd(log: Path, dbc: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "canest",
        "replay",
        str(log),
        "--vehicle",
        "toyota-rav4-2018",
        "--vehicle-dbc",
        str(dbc),
        *extra,
    ]


def concatenated(
    src: Path, copies: int, out: Path, glitch_every_s: float = 0.0, dbc: Path | None = None
) -> Path:
    """The log `copies` times over, each copy shifted by the span (+ 0.1 s); with
    `glitch_every_s`, one STEER_ANGLE_SENSOR frame per that many seconds gets a +300° spike."""
    lines = gzip.decompress(src.read_bytes()).decode("ascii").splitlines(keepends=True)
    t = [float(line[1 : line.index(")")]) for line in lines]
    span = max(t) - min(t) + 0.1
    spike_at: set[int] = set()
    steer = None
    if glitch_every_s:
        import cantools

        assert dbc is not None
        db = cantools.database.load_file(str(dbc), strict=False)
        steer = db.get_message_by_name("STEER_ANGLE_SENSOR")
        want = f" {steer.frame_id:03X}#"
        next_t = t[0] + glitch_every_s / 2
        for k, line in enumerate(lines):
            if want in line and t[k] >= next_t:
                spike_at.add(k)
                next_t += glitch_every_s
    with gzip.open(out, "wt", encoding="ascii", compresslevel=1) as f:
        for c in range(copies):
            shift = c * span
            chunk = []
            for k, line in enumerate(lines):
                rest = line[line.index(")") :]
                if k in spike_at and steer is not None:
                    data = rest.split(" ")[-1].strip().split("#")[1]
                    values = steer.decode(bytes.fromhex(data), decode_choices=False)
                    values["STEER_ANGLE"] = values["STEER_ANGLE"] + 300.0
                    payload = steer.encode(values, strict=False).hex().upper()
                    rest = rest.replace(f"#{data}", f"#{payload}")
                chunk.append(f"({t[k] + shift:.6f}{rest}")
            f.write("".join(chunk))
    return out


AB_SNIPPET = """
import sys, time, resource
try:
    from canest.vehicles import load_vehicle_config
except ImportError:
    from canest.replay import load_vehicle_config
from canest.replay import replay
config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=sys.argv[2])
best = min(replay(config, sys.argv[1]).wall_s for _ in range(3))
print(best, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def bench_ab(log: Path, dbc: Path, tmp: Path, other: Path) -> list[str]:
    big = concatenated(log, 16, tmp / "rav4x16.log.gz")
    got = {}
    for _ in range(2):  # alternating, the better of two (each the best of 3 in process)
        for name, tree in (("this", ROOT), ("other", other)):
            out = subprocess.run(
                [sys.executable, "-c", AB_SNIPPET, str(big), str(dbc)],
                env=env_for(tree),
                cwd=tmp,
                check=True,
                capture_output=True,
                text=True,
            ).stdout.split()
            wall, rss = float(out[0]), int(out[1])
            old = got.get(name, (float("inf"), 0))
            got[name] = (min(old[0], wall), max(old[1], rss))
    (a, ra), (b, rb) = got["this"], got["other"]
    return [
        f"| RAV4 × 16 in process, this tree | {a / b:.2f}× | `{other}` {b:.2f} s | ≤ 1× "
        f"(speed kept) | {a:.2f} s; peak RSS {ra >> 10} MiB here, {rb >> 10} MiB there |"
    ]


def khz_log(path: Path, seconds: float = 60.0) -> Path:
    """test1 with realistic sensors, canest's four input frames every millisecond."""
    sys.path.insert(0, str(ROOT))
    from dataclasses import replace

    from canest.config import load_config
    from canest.core.params import DEG
    from canest.emulator import INPUT_MESSAGES
    from canest.frames.codec import Codec, load_dbc
    from canest.sim.scenarios import get_scenario
    from canest.sim.sensors import NOISE_LEVELS
    from canest.sim.vehicle import VehicleSim

    config = load_config()
    codec = Codec(load_dbc(config.dbc.path), INPUT_MESSAGES)
    msgs = [codec[n] for n in INPUT_MESSAGES]
    names = ("YAW_RATE", "ACCEL_Y", "SPEED", "STEER_WHEEL_ANGLE")
    sc = get_scenario("test1", config.params.vehicle)
    car = VehicleSim(sc, replace(config.params, sensors=NOISE_LEVELS["realistic"]), 0.001, 0)
    ratio = config.params.vehicle.steering_ratio / sc.steering_ratio
    with path.open("w") as f:
        for k in range(round(seconds / 0.001)):
            smp = car.sample()
            for j, v in enumerate(
                (smp.r_meas / DEG, smp.ay_meas, smp.vx_meas, smp.steer_meas * ratio / DEG)
            ):
                c = msgs[j]
                buf = c.new_buffer()
                buf[c.index(names[j])] = v
                data, _ = c.pack(buf, k % 16)
                f.write(f"({1.7e9 + smp.t:.6f}) vcan0 {c.frame_id:03X}#{data.hex().upper()}\n")
    return path


def bench_paths(log: Path, dbc: Path, tmp: Path) -> list[str]:
    sys.path.insert(0, str(ROOT))
    from dataclasses import replace

    from canest.config import load_config
    from canest.replay import replay
    from canest.vehicles import load_vehicle_config

    rav4 = concatenated(log, 4, tmp / "rav4x4.log.gz")
    khz = khz_log(tmp / "test1-1khz.log")
    base = load_config()
    cases = [
        (
            "RAV4 × 4, ekf dt 12 ms",
            rav4,
            load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=dbc),
        ),
        ("test1 1 kHz 60 s, ekf dt 10 ms", khz, base),
        (
            "test1 1 kHz 60 s, paper dt 1 ms",
            khz,
            replace(base, estimator=replace(base.estimator, name="paper", dt=0.001)),
        ),
    ]
    rows = []
    for name, path, config in cases:
        best = {"block": float("inf"), "exact": float("inf")}
        for _ in range(3):
            best["block"] = min(best["block"], replay(config, path, keep_trace=False).wall_s)
            best["exact"] = min(
                best["exact"], replay(config, path, exact=True, keep_trace=False).wall_s
            )
        rows.append(
            f"| per-frame path (`--exact`), {name}, in process | "
            f"{best['exact'] / best['block']:.2f}× | the block path {best['block']:.2f} s "
            f"| — | {best['exact']:.2f} s |"
        )
    return rows


def machine() -> str:
    load = os.getloadavg()
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, load average "
        f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)"
    )


def bench_startup(n: int) -> list[str]:
    py = sys.executable
    m = median_times(
        {
            "pass": [py, "-c", "pass"],
            "help": [py, "-m", "canest", "--help"],
            "error": [py, "-m", "canest", "replay"],
        },
        n,
    )
    return [
        f"| `canest --help` | {m['help'] / m['pass']:.2f}× | `python -c pass` "
        f"{m['pass'] * 1e3:.0f} ms | ≤ 3× | {m['help'] * 1e3:.0f} ms |",
        f"| `canest replay` (no LOG: argument error) | {m['error'] / m['pass']:.2f}× | "
        f"`python -c pass` | ≤ 3× | {m['error'] * 1e3:.0f} ms |",
    ]


def bench_rav4(log: Path, dbc: Path, n: int, tmp: Path) -> list[str]:
    script = tmp / "logreader.py"
    script.write_text(LOGREADER)
    m = median_times(
        {
            "logreader": [sys.executable, str(script), str(log)],
            "replay": replay_cmd(log, dbc),
            "cold": ["env", "CANEST_DBC_CACHE=off", *replay_cmd(log, dbc)],
        },
        n,
    )
    return [
        f"| `canest replay` RAV4 60 s, whole process | {m['replay'] / m['logreader']:.2f}× |"
        f" plain `can.LogReader` loop {m['logreader'] * 1e3:.0f} ms | ≤ 0.8× | "
        f"{m['replay'] * 1e3:.0f} ms (DBC cache warm) |",
        f"| the same, DBC cache off (both DBCs parsed) | {m['cold'] / m['logreader']:.2f}× |"
        f" the same loop | ≤ 0.8× | {m['cold'] * 1e3:.0f} ms |",
    ]


BREAKDOWN = """
import sys, time
t = [time.perf_counter()]
import numpy
t.append(time.perf_counter())
import yaml
from canest.cli import build_parser
from canest.replay import replay
from canest.service import Service
from canest.vehicles import load_vehicle_config
build_parser()
t.append(time.perf_counter())
config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=sys.argv[2])
svc = Service.from_config(config)
t.append(time.perf_counter())
r = replay(config, sys.argv[1], keep_trace=False, service=svc)  # handed over: built once
t.append(time.perf_counter())
print(" ".join(f"{(b - a) * 1e3:.0f}" for a, b in zip(t, t[1:])), f"{r.wall_s * 1e3:.0f}",
      int("cantools" in sys.modules), int("can" in sys.modules))
"""


def bench_breakdown(log: Path, dbc: Path, tmp: Path, n: int) -> list[str]:
    """Where the whole-process replay goes: in one process, each phase's median over n."""
    names = (
        "numpy",
        "yaml, canest, the parser",
        "configuration + Service (both DBCs, from the DBC cache)",
        "replay() (the steps)",
    )
    rows: list[list[float]] = []
    loaded = ""
    for _ in range(n):
        out = subprocess.run(
            [sys.executable, "-c", BREAKDOWN, str(log), str(dbc)],
            cwd=tmp,
            env=env_for(),
            check=True,
            capture_output=True,
            text=True,
        ).stdout.split()
        rows.append([float(x) for x in out[:4]])
        libs = [
            name
            for name, flag in zip(("cantools", "python-can"), out[5:7], strict=True)
            if flag == "1"
        ]
        loaded = " and ".join(libs) or "neither cantools nor python-can"
    med = [statistics.median(r[k] for r in rows) for k in range(4)]
    parts = ", ".join(f"{name} {m:.0f} ms" for name, m in zip(names, med, strict=True))
    return [
        f"| (where `canest replay` RAV4 goes, in process) | — | — | — | {parts}; "
        f"{loaded} imported |"
    ]


def bench_memory(log: Path, dbc: Path, tmp: Path, copies: list[int]) -> list[str]:
    rows = []
    for c in copies:
        big = log if c == 1 else concatenated(log, c, tmp / f"rav4x{c}.log.gz")
        wall, rss, code = peak(
            replay_cmd(
                big,
                dbc,
                "--out",
                str(tmp / "x.csv"),
                "--json",
                str(tmp / "x.json"),
                "--plot",
                str(tmp / "x.png"),
            )
        )
        assert code == 0, f"replay of {big} failed ({code})"
        mib = big.stat().st_size / 2**20
        rows.append(
            f"| peak RSS, RAV4 × {c} ({c} min, {mib:.1f} MiB .gz), CSV + JSON + "
            f"plot | {rss / 1024:.0f} MiB | — | ≤ 150 MiB | "
            f"{wall:.1f} s ({c * 60.0 / wall:.0f}× real time, whole process) |"
        )
        if c != 1:
            big.unlink()
    return rows


def bench_glitch(log: Path, dbc: Path, tmp: Path, copies: int) -> list[str]:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from canest.replay import replay
    from canest.vehicles import load_vehicle_config

    clean = concatenated(log, copies, tmp / "clean.log.gz")
    glitched = concatenated(log, copies, tmp / "glitched.log.gz", glitch_every_s=60.0, dbc=dbc)
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=dbc)
    best: dict[str, float] = {}
    results = {}
    for _ in range(7):  # alternating; the best of each (the machine is shared)
        for name, path in (("clean", clean), ("glitched", glitched)):
            r = replay(config, path)
            best[name] = min(best.get(name, np.inf), r.wall_s)
            results[name] = r
    exact = replay(config, glitched, exact=True)
    g = results["glitched"]
    same = all(
        np.array_equal(getattr(g.trace, col), getattr(exact.trace, col), equal_nan=True)
        for col in g.trace.COLUMNS
    )
    spikes = sum(g.input_checks["spikes"])
    return [
        f"| RAV4 × {copies} with a steering spike per minute ({spikes} spikes found), "
        f"in process | {best['glitched'] / best['clean']:.2f}× | the same log without "
        f"them {best['clean']:.2f} s | ≤ 1.3× | {g.frames_exact} of {g.frames_read} frames "
        f"per frame; trace {'identical to' if same else 'DIFFERENT from'} `--exact` |"
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DATA, help=f"the RAV4 data (default: {DATA})")
    ap.add_argument("--quick", action="store_true", help="fewer runs, copies 1 and 16 only")
    ap.add_argument(
        "--only",
        nargs="*",
        default=None,
        choices=("startup", "rav4", "memory", "glitch", "paths", "ab"),
    )
    ap.add_argument(
        "--ab",
        type=Path,
        default=None,
        metavar="TREE",
        help="another checkout to compare the replay speed with (e.g. /work/main)",
    )
    args = ap.parse_args()
    log, dbc = args.data / LOG_NAME, args.data / DBC_NAME
    if not (log.is_file() and dbc.is_file()):
        print(f"bench_replay: the RAV4 data is missing from {args.data}", file=sys.stderr)
        return 2
    only = set(args.only or ("startup", "rav4", "memory", "glitch", "paths"))
    n = 5 if args.quick else 11
    print(f"machine: {machine()}")
    print("| what | measured | baseline (same run) | goal | notes |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "startup" in only:
            print("\n".join(bench_startup(n)), flush=True)
        if "rav4" in only:
            print("\n".join(bench_rav4(log, dbc, n, tmp)), flush=True)
            print("\n".join(bench_breakdown(log, dbc, tmp, n)), flush=True)
        if "memory" in only:
            print(
                "\n".join(bench_memory(log, dbc, tmp, [1, 16] if args.quick else [1, 16, 64])),
                flush=True,
            )
        if "glitch" in only:
            print("\n".join(bench_glitch(log, dbc, tmp, 4)), flush=True)
        if "paths" in only:
            print("\n".join(bench_paths(log, dbc, tmp)), flush=True)
        if args.ab is not None and ("ab" in only or args.only is None):
            print("\n".join(bench_ab(log, dbc, tmp, args.ab.resolve())), flush=True)
    load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"after: load average {load}; peak RSS of this "
        f"script {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss >> 10} MiB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
