"""`canest run -i socketcan -c vcan0 [--config FILE.yaml]`: the estimator service."""

from __future__ import annotations

import argparse
import logging
import threading
from typing import Any

from canest.commands._bus import add_bus_arguments, bus_kwargs, load

log = logging.getLogger("canest.run")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run", help="the estimator service: read input frames, send estimate frames",
        description="Read yaw rate, a_y, speed and steering frames from a CAN bus, step the "
                    "estimator at its fixed rate and send the estimate and status frames at "
                    "their DBC cycle times. Stops cleanly on SIGINT and SIGTERM.",
        epilog="example: canest run -i socketcan -c vcan0")
    add_bus_arguments(p)
    p.add_argument("--estimator", default=None, metavar="NAME",
                   help="override the configuration's estimator (paper, paper-literal, ekf)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import can

    from canest.errors import BusError
    from canest.service import Service, install_stop_signals, run_live

    config = load(args)
    service = Service(config)
    kw = bus_kwargs(args, config)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        bus = can.Bus(**kw)
    except (can.CanError, OSError, ValueError) as err:
        raise BusError(f"cannot open the bus {kw}: {err}") from err
    log.info("running %s at dt %g s on %s %s; inputs %s; outputs %s", service.estimator.name,
             service.dt, kw["interface"], kw["channel"],
             ", ".join(f"{i:#x}" for i in sorted(service.input_ids)),
             ", ".join(f"{i:#x}" for i in sorted(service.output_ids)))
    try:
        run_live(service, bus, stop, duration=args.duration)
    finally:
        bus.shutdown()
    c = service.counters
    log.info("stopped: %d steps, %d frames received, %d rejected, %d sent, %d send errors",
             c.steps, c.frames_rx, c.frames_rejected, c.frames_tx, c.tx_errors)
    return 0
