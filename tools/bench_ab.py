#!/usr/bin/env python3
"""bench_ab - the live runs of `tools/bench` for two canest trees, interleaved run by run.

    tools/vcan-vm -- python3 tools/bench_ab.py --before DIR --after DIR [--rates R,...]
                                               [--repeat N] [--seconds S] --json FILE

DIR is a folder holding a `canest` package and its `dbc/` (e.g. `git archive HEAD canest dbc
| tar -x -C /tmp/head`; the working tree is `.`). Each repeat runs every rate once per tree,
alternating which tree goes first, so that a host whose load drifts (the VM shares its CPUs)
weighs on both alike. Rates are input frames/s, `400+8600` for 400 mapped plus 8,600 unmapped
frames/s (the full bus). Writes the median of every field per tree and rate (as tools/bench)
and every run. Inside a vcan (tools/vcan-vm) only.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _bench() -> object:
    loader = importlib.machinery.SourceFileLoader("bench", str(ROOT / "tools" / "bench"))
    spec = importlib.util.spec_from_loader("bench", loader)
    assert spec is not None
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    return mod


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--before", type=Path, required=True)
    p.add_argument("--after", type=Path, required=True)
    p.add_argument("--rates", default="4000,9000,400+8600")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--json", type=Path, required=True)
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    b: object = _bench()
    live_run, summarize, input_log = (
        getattr(b, n) for n in ("live_run", "summarize_runs", "input_log")
    )
    trees = {"before": str(args.before.resolve()), "after": str(args.after.resolve())}
    rates = [
        (float(r.partition("+")[0]), float(r.partition("+")[2] or 0)) for r in args.rates.split(",")
    ]
    log = input_log(0.001, 60.0)
    work = Path(tempfile.mkdtemp(prefix="canest-ab-"))
    with open("/proc/loadavg") as f:
        load = [float(x) for x in f.read().split()[:3]]
    runs = []
    for k in range(args.repeat):
        order = list(trees.items()) if k % 2 == 0 else list(reversed(trees.items()))
        for rate, filler in rates:
            for name, path in order:
                os.environ["PYTHONPATH"] = path  # the helpers import canest from there
                r = live_run(work, log, rate, args.seconds, filler=filler)
                r["tree"] = name
                runs.append(r)
                print(
                    f"bench_ab: {name} {rate:g}+{filler:g}: lateness p99 "
                    f"{r['lateness_p99_ms']:.1f} ms, latency p99 {r['latency_p99_ms']:.1f} ms, "
                    f"lost {r['service_dropped']}",
                    file=sys.stderr,
                    flush=True,
                )
    summary = {
        f"{name} {rate:g}+{filler:g}": summarize(
            [
                r
                for r in runs
                if r["tree"] == name and r["rate_inputs"] == rate and r["rate_filler"] == filler
            ]
        )
        for rate, filler in rates
        for name in trees
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "command": " ".join(["tools/bench_ab.py", *sys.argv[1:]]),
                "guest_load_average_at_start": load,
                "trees": trees,
                "summary": summary,
                "runs": runs,
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
