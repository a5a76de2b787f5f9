"""Replay in constant memory: the RAV4 log once and four times over (each copy shifted by its
span), each replayed by `canest replay` as a process writing CSV and JSON, peaks at the same
RSS, within the 150 MiB goal (issue 16 part 1; tools/bench_replay.py measures 64 times over).

The data is ../shared/data/rav4 (or $CANEST_RAV4_DIR); absent, the test skips, except under
CI=true, where it fails (see test_rav4.py).
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

DATA = Path(
    os.environ.get("CANEST_RAV4_DIR")
    or Path(__file__).resolve().parents[2].parent / "shared" / "data" / "rav4"
)
LOG = DATA / "rav4_2018-08-02_seg40.log.gz"
DBC = DATA / "toyota_2017.dbc"
ROOT = Path(__file__).resolve().parents[2]

_HAVE_DATA = LOG.is_file() and DBC.is_file()
if not _HAVE_DATA and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    pytest.fail(f"CI=true and the RAV4 data is missing from {DATA}", pytrace=False)
pytestmark = pytest.mark.skipif(not _HAVE_DATA, reason=f"RAV4 data not found in {DATA}")

GOAL_MIB = 150.0
GROWTH_MIB = 10.0  # what 3 more minutes of log may add to the peak (noise; not per frame)


def concatenated(copies: int, out: Path) -> Path:
    lines = gzip.decompress(LOG.read_bytes()).decode("ascii").splitlines(keepends=True)
    t = [float(line[1 : line.index(")")]) for line in lines]
    span = max(t) - min(t) + 0.1
    with gzip.open(out, "wt", encoding="ascii", compresslevel=1) as f:
        for c in range(copies):
            f.write(
                "".join(
                    f"({tk + c * span:.6f}{line[line.index(')') :]}"
                    for tk, line in zip(t, lines, strict=True)
                )
            )
    return out


PEAK = (
    "import resource, subprocess, sys\n"
    "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)
"""Run a command from a small process and print its peak RSS (KiB): a child forked from this
big one would count the pages it shares with it at the fork (Linux keeps that peak over exec)."""


def peak_rss_mib(log: Path, tmp: Path) -> tuple[float, dict[str, object], int]:
    """Peak RSS (MiB) of `canest replay LOG --out CSV --json JSON`, its summary, CSV rows."""
    cmd = [
        sys.executable,
        "-m",
        "canest",
        "replay",
        str(log),
        "--vehicle",
        "toyota-rav4-2018",
        "--vehicle-dbc",
        str(DBC),
        "--out",
        str(tmp / "x.csv"),
        "--json",
        str(tmp / "x.json"),
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", PEAK, *cmd], env=env, check=True, capture_output=True, text=True
    ).stdout
    with (tmp / "x.csv").open() as f:
        rows = sum(1 for _ in f) - 1
    return int(out) / 1024.0, json.loads((tmp / "x.json").read_text()), rows


def test_four_times_the_log_takes_no_more_memory_than_the_log(tmp_path: Path) -> None:
    # GIVEN the 60 s log, and 4 minutes of it
    long = concatenated(4, tmp_path / "rav4x4.log.gz")
    # WHEN each is replayed by the command, the CSV and JSON written as they are made
    one, s1, rows1 = peak_rss_mib(LOG, tmp_path)
    four, s4, rows4 = peak_rss_mib(long, tmp_path)
    # THEN the long one was read whole, vectorised, every row written, and its peak memory is
    # that of the short one (constant memory), within the goal
    assert s4["frames_read"] == 4 * s1["frames_read"] == 4 * 53_800
    assert s4["method"] == "vectorised" and rows4 == s4["rows"] and rows4 >= 4 * rows1 - 4
    assert four <= GOAL_MIB, f"peak RSS {four:.0f} MiB"
    assert four - one <= GROWTH_MIB, f"peak RSS {one:.0f} MiB for 1 min, {four:.0f} for 4"
