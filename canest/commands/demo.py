"""`canest demo`: emulator and service against each other on a bus, then an accuracy table."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canest.commands._bus import (
    NOMINAL_CHOICES,
    add_bus_arguments,
    add_sim_arguments,
    bus_kwargs,
    default_speed,
    load,
    mounting,
    plant_spec,
    sim_params,
    with_nominal,
    with_plant,
)

if TYPE_CHECKING:  # (imported where used: `canest --help` loads none of them)
    from canest.config import Config
    from canest.core.params import Params
    from canest.demo import BusRecording, DemoResult
    from canest.sim.plants import PlantSpec
    from canest.sim.scenarios import Scenario
    from canest.sim.sensors import Mounting

log = logging.getLogger("canest.demo")

EPILOG = """\
Without -i, the emulator and the service meet on python-can's in-process 'virtual' bus and run
in lock-step, as fast as the machine allows: the estimator gets exactly the samples of
'canest simulate SCENARIO --dt 0.01' with the same seed and settings, plus the DBC's
quantization. With -i socketcan -c vcan0 (or --realtime) they run in real time in their own
threads. The table and the plot are computed from the frames recorded on the bus, decoded
with cantools.

examples:
  canest demo                                    test1, 60 s, virtual bus, plot canest-demo.png
  canest demo --scenario test2 --nominal exact --report out/demo.json
  canest demo -i socketcan -c vcan0 --duration 20
"""


HELP = "emulator and service against each other; accuracy table and plot"
"""The one-line help of `canest demo` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    from canest.sim.scenarios import scenario_names  # (not for the others' parsers)

    p = subparsers.add_parser(
        "demo",
        help=HELP,
        description="Run the plant-emulator ECU and the estimator service against each other "
        "on a CAN bus and report the estimates against the truth, both as decoded "
        "from the bus.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_arguments(p, default_interface="virtual")
    p.add_argument(
        "--scenario",
        choices=scenario_names(),
        default="test1",
        metavar="NAME",
        help="one of: " + ", ".join(scenario_names()) + " (default: test1)",
    )
    p.add_argument(
        "--estimator",
        default=None,
        metavar="NAME",
        help="paper, paper-literal or ekf (default: the configuration's, ekf)",
    )
    p.add_argument(
        "--nominal",
        choices=NOMINAL_CHOICES,
        default="paper",
        help="estimator's m0, Iz0: paper or exact (default: paper)",
    )
    add_sim_arguments(p)
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds (default: the scenario's)",
    )
    p.add_argument(
        "--realtime", action="store_true", help="real time with threads even on the virtual bus"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="in real time, run X times faster (default: 1)",
    )
    p.add_argument("--report", type=Path, metavar="FILE.json", help="write the JSON report")
    p.add_argument(
        "--plot",
        type=Path,
        default=Path("canest-demo.png"),
        metavar="FILE.png",
        help="the figure (default: canest-demo.png; needs matplotlib)",
    )
    p.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE.log",
        help="also write every frame of the bus (inputs, truth, estimates) to "
        "FILE.log (candump -L format), for `canest replay FILE.log`",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canest.frames.codec import Codec, load_dbc
    from canest.sim.scenarios import get_scenario

    spec = plant_spec(args)
    config = with_nominal(with_plant(load(args), spec), args.nominal)
    params = sim_params(config, args.noise, args.bias)
    scenario = get_scenario(args.scenario, params.vehicle, spec, short=args.short)
    mount = mounting(args, spec)
    kw = bus_kwargs(args, config, default_interface="virtual")
    lockstep = kw["interface"] == "virtual" and not args.realtime
    res = _run_on_bus(args, config, scenario, params, spec, mount, kw, lockstep)
    if res.emulator.car.ended:
        print(f"plant      {spec.label()}: the run ends early: {res.emulator.car.ended}")
    db = load_dbc(config.dbc.path)
    res.recording.decode(db, Codec(db))
    extra = _run_facts(args, res, kw, lockstep)
    rep = _report(args, res, config, scenario, extra)
    if args.log is not None:
        _write_log(args.log, res.recording)
    if args.report is not None:
        _write_report(args.report, rep)
    if not args.no_plot:
        _plot(args, res, config, scenario, extra)
    return 0


def _run_on_bus(
    args: argparse.Namespace,
    config: Config,
    scenario: Scenario,
    params: Params,
    spec: PlantSpec,
    mount: Mounting | None,
    kw: dict[str, Any],
    lockstep: bool,
) -> DemoResult:
    """Emulator and service against each other: in lock-step on the virtual bus, else in real
    time in their own threads; returns the run's result (recording, service, emulator)."""
    from canest.demo import run_lockstep, run_realtime
    from canest.progress import ProgressBar

    with ProgressBar(f"demo {scenario.name}", unit="ticks" if lockstep else "") as bar:
        if lockstep:
            return run_lockstep(
                config,
                scenario,
                params,
                args.seed,
                channel=str(kw["channel"]),
                duration=args.duration,
                progress=bar,
                plant=spec,
                mounting=mount,
            )
        return run_realtime(
            config,
            scenario,
            params,
            args.seed,
            kw,
            args.duration,
            default_speed(args.speed),
            progress=bar,
            plant=spec,
            mounting=mount,
        )


def _run_facts(
    args: argparse.Namespace, res: DemoResult, kw: dict[str, Any], lockstep: bool
) -> dict[str, Any]:
    """The run's settings and bus counters, for the report's `extra`."""
    c = res.service.counters
    rec = res.recording
    return {
        "bias": args.bias,
        "seed": args.seed,
        "dt": res.service.dt,
        "bus": f"{kw['interface']}:{kw['channel']}",
        "mode": "lockstep" if lockstep else "realtime",
        "frames_rx": c.frames_rx,
        "frames_tx": c.frames_tx,
        "frames_rejected": c.frames_rejected,
        "frames_recorded": len(rec.frames),
        "e2e_errors": sum(rec.e2e_errors.values()),
        "wall_s": res.wall_s,
    }


def _report(
    args: argparse.Namespace,
    res: DemoResult,
    config: Config,
    scenario: Scenario,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """The accuracy report from the decoded recording; prints its table and the bus line."""
    from canest.commands.simulate import format_table
    from canest.demo import report_from_recording

    rec = res.recording
    svc = res.service
    c = svc.counters
    step_us = c.step_s / c.steps * 1e6 if c.steps else None
    rep = report_from_recording(
        rec,
        scenario,
        svc.estimator.name,
        args.noise,
        args.nominal,
        config.params,
        step_us,
        c.steps,
        extra,
    )
    ident = config.params.nominal.m0 / config.params.vehicle.m
    print(format_table(rep, scenario.description + " — decoded from the bus", ident))
    print(
        f"bus        {extra['bus']} ({extra['mode']}): {c.frames_rx} input frames received, "
        f"{c.frames_rejected} rejected, {c.frames_tx} estimate frames sent, "
        f"{extra['e2e_errors']} counter/CRC errors in {len(rec.frames)} recorded frames; "
        f"{res.wall_s:.1f} s wall"
    )
    return rep


def _write_log(path: Path, rec: BusRecording) -> None:
    """Every recorded frame of the bus to `path`, in candump -L format."""
    from canest.io.candump import CandumpWriter

    with CandumpWriter(path) as out:
        for t, frame_id, data in rec.frames:
            out(t, frame_id, data)
    print(f"log        {path}: {out.frames} frames (candump -L; canest replay {path})")


def _write_report(path: Path, rep: dict[str, Any]) -> None:
    """The JSON report to `path`; a one-line error if it cannot be written."""
    from canest.errors import CanestError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rep, indent=2, allow_nan=False) + "\n")
    except OSError as err:
        raise CanestError(f"cannot write the report {str(path)!r}: {err}") from err


def _plot(
    args: argparse.Namespace,
    res: DemoResult,
    config: Config,
    scenario: Scenario,
    extra: dict[str, Any],
) -> None:
    """The figure of the recording; a warning, not an error, if it cannot be drawn."""
    from canest.demo import plot_recording
    from canest.errors import CanestError

    try:
        title = (
            f"canest demo {scenario.name} ({extra['mode']} on {extra['bus']}): "
            f"estimator {res.service.estimator.name}, noise {args.noise}, "
            f"nominal {args.nominal}, seed {args.seed}"
        )
        path = plot_recording(res.recording, args.plot, scenario, config.params, title)
        print(f"plot       {path}")
    except CanestError as err:
        log.warning("no plot: %s", err)
