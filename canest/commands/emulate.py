"""`canest emulate -i socketcan -c vcan0 --scenario test1 [--speed X]`: the fake ECU."""

from __future__ import annotations

import argparse
import logging
import threading
from typing import Any

from canest.commands._bus import add_bus_arguments, add_sim_arguments, bus_kwargs, load, sim_params
from canest.sim.scenarios import scenario_names

log = logging.getLogger("canest.emulate")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "emulate", help="the plant-emulator ECU: send a simulated car's sensor frames",
        description="Simulate a scenario's vehicle and sensors in real time (or --speed times "
                    "it) and send its yaw rate, a_y, speed and steering-wheel angle frames, with "
                    "alive counters and CRCs, plus the truth frames (true v_y, r, Cf, Cr).",
        epilog="example: canest emulate -i socketcan -c vcan0 --scenario test1")
    add_bus_arguments(p)
    p.add_argument("--scenario", choices=scenario_names(), default="test1", metavar="NAME",
                   help="one of: " + ", ".join(scenario_names()) + " (default: test1)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="run X times real time (default: 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S simulated seconds (default: the scenario's duration)")
    p.add_argument("--no-truth", action="store_true", help="do not send the truth frames")
    add_sim_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import can

    from canest.emulator import Emulator, default_speed, run_emulator
    from canest.errors import BusError
    from canest.frames.codec import Codec, load_dbc
    from canest.service import install_stop_signals
    from canest.sim.scenarios import get_scenario

    speed = default_speed(args.speed)
    config = load(args)
    params = sim_params(config, args.noise, args.bias)
    scenario = get_scenario(args.scenario, params.vehicle)
    emu = Emulator(Codec(load_dbc(config.dbc.path)), scenario, params, args.seed,
                   truth=not args.no_truth)
    if args.duration is not None:
        emu.car.n = min(emu.car.n, max(1, round(args.duration / emu.dt)))
    kw = bus_kwargs(args, config)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        bus = can.Bus(**kw)
    except (can.CanError, OSError, ValueError) as err:
        raise BusError(f"cannot open the bus {kw}: {err}") from err
    log.info("emulating %s (%g s) at %gx on %s %s", scenario.name, emu.duration, speed,
             kw["interface"], kw["channel"])
    try:
        failed = run_emulator(emu, bus, stop, speed)
    finally:
        bus.shutdown()
    log.info("sent %d frames, %d failed", emu.frames_tx - failed, failed)
    return 0
