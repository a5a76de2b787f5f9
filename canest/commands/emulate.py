"""`canest emulate -i socketcan -c vcan0 --scenario test1 [--speed X]`: the fake ECU."""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canest.commands._bus import (
    add_bus_arguments,
    add_sim_arguments,
    bus_kwargs,
    load,
    mounting,
    open_bus,
    plant_spec,
    sim_params,
    with_plant,
)

if TYPE_CHECKING:
    from canest.emulator import Emulator
    from canest.faults import FaultInjector, FaultSpec

log = logging.getLogger("canest.emulate")


HELP = "the plant-emulator ECU: send a simulated car's sensor frames"
"""The one-line help of `canest emulate` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    from canest.sim.scenarios import scenario_names  # (not for the others' parsers)

    p = subparsers.add_parser(
        "emulate",
        help=HELP,
        description="Simulate a scenario's vehicle and sensors in real time (or --speed times "
        "it) and send its yaw rate, a_y, speed and steering-wheel angle frames, with "
        "alive counters and CRCs, plus the truth frames (true v_y, r, Cf, Cr).",
        epilog="example: canest emulate -i socketcan -c vcan0 --scenario test1",
    )
    add_bus_arguments(p)
    p.add_argument(
        "--scenario",
        choices=scenario_names(),
        default="test1",
        metavar="NAME",
        help="one of: " + ", ".join(scenario_names()) + " (default: test1)",
    )
    p.add_argument(
        "--speed", type=float, default=1.0, metavar="X", help="run X times real time (default: 1)"
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S simulated seconds (default: the scenario's duration)",
    )
    p.add_argument("--no-truth", action="store_true", help="do not send the truth frames")
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE.log",
        help="write the frames to FILE.log (candump -L format; .log.gz gzipped) "
        "instead of sending them: no CAN needed, as fast as the machine allows; "
        "`canest replay FILE.log` reads it",
    )
    add_sim_arguments(p)
    add_fault_arguments(p)
    p.set_defaults(func=run)


def add_fault_arguments(p: argparse.ArgumentParser) -> None:
    from canest.frames.inputs import INPUTS

    names = ", ".join(INPUTS)
    g = p.add_argument_group(
        "fault injection (canest.faults; input frames only, inside --fault-window)"
    )
    g.add_argument(
        "--drop",
        type=float,
        default=0.0,
        metavar="RATE",
        help="drop each input frame with probability RATE",
    )
    g.add_argument(
        "--delay", type=float, default=0.0, metavar="S", help="send the input frames S seconds late"
    )
    g.add_argument(
        "--spike",
        default=None,
        metavar="INPUT[:RATE]",
        help=f"add a spike to INPUT ({names}) with probability RATE per frame (default 0.02)",
    )
    g.add_argument(
        "--stuck",
        default=None,
        metavar="INPUT",
        help="freeze INPUT at its value at the window start",
    )
    g.add_argument(
        "--fault-bias",
        default=None,
        metavar="INPUT:VALUE",
        help="add VALUE (the DBC signal's unit, e.g. deg/s) to INPUT (--bias is "
        "the simulator's constant sensor bias)",
    )
    g.add_argument(
        "--bad-crc",
        type=float,
        default=0.0,
        metavar="RATE",
        help="corrupt the CRC of each input frame with probability RATE",
    )
    g.add_argument(
        "--bad-counter",
        type=float,
        default=0.0,
        metavar="RATE",
        help="repeat or skip the alive counter with probability RATE",
    )
    g.add_argument(
        "--burst",
        type=float,
        default=0.0,
        metavar="RATE",
        help="also send RATE random frames per second (random ID, DLC 0-8)",
    )
    g.add_argument(
        "--fault-window",
        default=None,
        metavar="T0:T1",
        help="faults only from T0 to T1 s of scenario time (default: always)",
    )
    g.add_argument(
        "--fault-seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of the fault generator (default: --seed)",
    )


def fault_spec(args: argparse.Namespace) -> FaultSpec:
    """The `FaultSpec` of the command line (ValueError with the option's name if bad)."""
    from canest.faults import (
        DEFAULT_SPIKE_RATE,
        FaultSpec,
        parse_bias,
        parse_input_rate,
        parse_window,
    )

    spike, spike_rate = (None, DEFAULT_SPIKE_RATE)
    if args.spike is not None:
        spike, spike_rate = parse_input_rate(args.spike, DEFAULT_SPIKE_RATE)
    return FaultSpec(
        drop=args.drop,
        delay=args.delay,
        spike=spike,
        spike_rate=spike_rate,
        stuck=args.stuck,
        bias=None if args.fault_bias is None else parse_bias(args.fault_bias),
        bad_crc=args.bad_crc,
        bad_counter=args.bad_counter,
        burst=args.burst,
        window=(0.0, math.inf) if args.fault_window is None else parse_window(args.fault_window),
        seed=args.seed if args.fault_seed is None else args.fault_seed,
    )


def run(args: argparse.Namespace) -> int:

    from canest.commands._bus import default_speed
    from canest.emulator import Emulator, run_emulator
    from canest.faults import FaultInjector
    from canest.frames.codec import Codec, load_dbc
    from canest.live import install_stop_signals
    from canest.sim.scenarios import get_scenario

    speed = default_speed(args.speed)
    spec = fault_spec(args)
    plant = plant_spec(args)
    config = with_plant(load(args), plant)
    params = sim_params(config, args.noise, args.bias)
    scenario = get_scenario(args.scenario, params.vehicle, plant, short=args.short)
    codec = Codec(load_dbc(config.dbc.path))
    if plant.kind == "mb":
        log.info("running the MB plant through %s first (cached afterwards)", scenario.name)
    emu = Emulator(
        codec,
        scenario,
        params,
        args.seed,
        truth=not args.no_truth,
        plant=plant,
        mounting=mounting(args, plant),
    )
    if emu.car.ended:
        log.warning("the plant run ends early: %s", emu.car.ended)
    faults = FaultInjector(codec, spec) if spec.active else None
    if args.duration is not None:
        emu.car.n = min(emu.car.n, max(1, round(args.duration / emu.dt)))
    if args.log is not None:
        if args.interface or args.channel:
            raise ValueError(
                "--log writes the frames to a file instead of a bus: give -i/-c or --log, not both"
            )
        return _write_log(emu, faults, args.log)
    kw = bus_kwargs(args, config)
    stop = threading.Event()
    install_stop_signals(stop)
    bus = open_bus(kw)
    log.info(
        "emulating %s (%g s) at %gx on %s %s",
        scenario.name,
        emu.duration,
        speed,
        kw["interface"],
        kw["channel"],
    )
    if faults is not None:
        log.info("injecting faults: %s", spec)
    try:
        failed = run_emulator(emu, bus, stop, speed, faults=faults)
    finally:
        bus.shutdown()
    log.info("sent %d frames, %d failed", emu.frames_tx - failed, failed)
    if faults is not None:
        log.info("faults injected: %s", json.dumps(faults.injected.counts))
    return 0


def _write_log(emu: Emulator, faults: FaultInjector | None, path: Path) -> int:
    """The emulator's frames, tick by tick at their scenario times, to a candump log."""
    from canest.io.candump import CandumpWriter

    with CandumpWriter(path) as out:
        while not emu.done:
            t, frames = emu.tick()
            if faults is not None:
                frames = [f for _, f in faults.apply(t, frames)]
            for frame_id, data in frames:
                out(t, frame_id, data)
    print(
        f"log        {path}: {out.frames} frames over {emu.duration:.1f} s of "
        f"{emu.scenario.name} (candump -L; canest replay {path})"
    )
    if faults is not None:
        print(f"faults     {json.dumps(faults.injected.counts)}")
    return 0
