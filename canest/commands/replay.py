"""`canest replay LOG [--config FILE.yaml | --vehicle NAME]`: a recorded log through the service."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from canest.commands._bus import (
    add_bus_arguments,
    add_vehicle_arguments,
    bus_kwargs,
    default_speed,
    load,
    open_bus,
)

log = logging.getLogger("canest.replay")

EPILOG = """\
The recorded timestamps are the clock: before each frame the estimator steps due up to its time
run, then the frame is taken; as fast as the machine allows (--realtime: at the recorded pace,
onto a bus). Logs: anything can.LogReader reads (candump .log, .asc, .blf, .trc; also .gz).
A candump log is read a block at a time, each block vectorised as far as it is clean (every
frame accepted, no input check raised), the rest frame by frame, with the same results; the
summary says which path ran (--exact: always frame by frame). Memory stays bounded whatever
the length of the log: the outputs are written as they are made, the plot is drawn from a
decimated trace.
--out by suffix: .csv the estimates per step (t, v_y, r, C_f, C_r, status and input-health
bits, inputs); .log/.asc/.blf the estimate frames (canest's DBC) with the recording's times.

vehicle profiles (--vehicle): {vehicles}. A profile names the vehicle DBC it needs; give it
with --vehicle-dbc PATH or put its folder in CANEST_DBC_PATH.

examples:
  canest replay drive.log.gz --vehicle toyota-rav4-2018 --vehicle-dbc toyota_2017.dbc \\
      --plot rav4.png --out rav4.csv
  canest replay drive.asc --config my-car.yaml --out estimates.log
  canest replay drive.log --vehicle toyota-rav4-2018 --realtime -i socketcan -c vcan0
"""


HELP = "replay a recorded CAN log through the estimator; summary, CSV, plot"
"""The one-line help of `canest replay` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    from canest.vehicles import vehicle_names

    p = subparsers.add_parser(
        "replay",
        help=HELP,
        description="Feed the frames of a recorded CAN log to the estimator service at their "
        "recorded times, write the estimates and print a summary.",
        epilog=EPILOG.format(vehicles=", ".join(vehicle_names()) or "none"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, metavar="LOG", help="the recorded log")
    add_bus_arguments(p)  # --config, and -i/-c/-b for --realtime
    add_vehicle_arguments(p)
    p.add_argument(
        "--estimator",
        default=None,
        metavar="NAME",
        help="override the configuration's estimator (paper, paper-literal, ekf)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the estimates: .csv, or .log/.asc/.blf (estimate frames)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="FILE.png",
        help="draw inputs, estimates and status over time (needs matplotlib)",
    )
    p.add_argument(
        "--json", type=Path, default=None, metavar="FILE.json", help="write the summary as JSON"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="at the recorded pace, sending the recorded and the estimate frames "
        "onto the bus of -i/-c (like canplayer)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="with --realtime, X times faster (default: 1)",
    )
    p.add_argument(
        "--keep-own-frames",
        action="store_true",
        help="with --realtime, also send the log's recorded frames of canest's own "
        "output IDs (by default they are dropped, and counted: beside the new "
        "estimates a monitor would see both)",
    )
    p.add_argument(
        "--exact",
        action="store_true",
        help="the per-frame path even for a clean candump log (the vectorised "
        "one gives the same results; also: CANEST_REPLAY_EXACT=1)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canest.io.logs import FrameLog
    from canest.progress import ProgressBar
    from canest.replay import format_summary, replay
    from canest.replay.table import CsvTrace
    from canest.replay.trace import RowSink

    config = load(args)
    out: Path | None = args.out
    frame_log = None
    rows: list[RowSink] = []
    if out is not None and out.suffix.lower() != ".csv":
        frame_log = FrameLog(out)  # ValueError (exit 2) for a suffix python-can does not know
    bus = None
    try:
        if out is not None and frame_log is None:
            rows.append(CsvTrace(out))
        if args.realtime:
            kw = bus_kwargs(args, config)
            bus = open_bus(kw)
        with ProgressBar(f"replay {args.log.name}", unit="B") as bar:
            result = replay(
                config,
                args.log,
                sink=frame_log,
                progress=bar,
                realtime_bus=bus,
                speed=default_speed(args.speed),
                exact=args.exact,
                keep_own=args.keep_own_frames,
                keep_trace=False,
                row_sinks=rows,
            )
    finally:
        if frame_log is not None:
            frame_log.close()
        for r in rows:
            r.close()
        if bus is not None:
            bus.shutdown()
    print(format_summary(result))
    if out is not None:
        print(f"out        {out}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.summary(), indent=2) + "\n")
        print(f"json       {args.json}")
    if args.plot is not None:
        from canest.replay.plot import plot_replay

        ratio = config.inputs.steer.steering_ratio
        title = (
            f"canest replay {args.log.name}: {config.source.stem if config.source else ''}"
            f", estimator {result.estimator}, dt {result.dt * 1e3:g} ms"
        )
        print(f"plot       {plot_replay(result, args.plot, title, steering_ratio=ratio)}")
    return 0
