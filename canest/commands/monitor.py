"""`canest monitor -i socketcan -c vcan0`: a live view of canest's frames on a bus."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from canest.commands._bus import (
    add_bus_arguments,
    add_vehicle_arguments,
    bus_kwargs,
    load,
    open_bus,
)

EPILOG = """\
Shows the estimate, stiffness and status frames (and the simulator's truth, when the emulator
sends it) as they arrive: rates, ages, counter/CRC errors, values, validity, status bits and
input health, redrawn in place on a terminal. When stdout is not a terminal, one line per
--interval instead; --once prints the full view once and exits (1 if no canest frame came).
canest's frames are decoded with the DBC of --config (dbc.path) or of --vehicle NAME (a
packaged profile); the vehicle's own DBC is not needed (a --vehicle-dbc given must exist).

examples:
  canest monitor -i socketcan -c vcan0
  canest monitor -i socketcan -c vcan0 --once --duration 2
  canest monitor -i socketcan -c vcan0 --duration 60 > monitor.txt
  canest monitor -i socketcan -c can0 --vehicle toyota-rav4-2018
"""


HELP = "live view of canest's estimate and status frames on a bus"
"""The one-line help of `canest monitor` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "monitor",
        help=HELP,
        description="Decode and show canest's frames on a CAN bus, live.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_arguments(p)
    add_vehicle_arguments(p)
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: until Ctrl-C; with --once: 1)",
    )
    p.add_argument(
        "--once",
        action="store_true",
        help="print the full view once and exit: after --duration S of watching, "
        "or (without it) as soon as every canest message was seen",
    )
    p.add_argument(
        "--interval",
        type=float,
        default=None,
        metavar="S",
        help="seconds between redraws (default: 0.25 on a terminal, else 1)",
    )
    p.add_argument("--plain", action="store_true", help="plain lines even on a terminal")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import signal
    import threading

    from canest.frames.codec import load_dbc
    from canest.live import install_stop_signals
    from canest.monitor import Monitor, run_monitor

    config = load(args, vehicle_dbc_needed=False)  # it reads canest's frames only
    monitor = Monitor(load_dbc(config.dbc.path))
    kw = bus_kwargs(args, config)
    if args.interval is not None and not args.interval > 0.0:
        raise ValueError(f"--interval: expected a positive number, got {args.interval}")
    bus = open_bus(kw)
    tty = sys.stdout.isatty() and not args.plain and not args.once
    stop = threading.Event()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    install_stop_signals(stop)
    try:
        seen = run_monitor(
            bus,
            monitor,
            sys.stdout,
            stop,
            tty=tty,
            interval=args.interval,
            duration=args.duration,
            once=args.once,
            header=f"{kw['interface']} {kw['channel']}",
        )
    finally:
        for s, handler in previous.items():  # a caller's (a test's) handlers back
            signal.signal(s, handler)
        bus.shutdown()
    return 0 if seen or not args.once else 1
