"""`canest run -i socketcan -c vcan0 [--config FILE.yaml | --vehicle NAME] [--vehicle-dbc PATH]
[--rt-priority N]`: the estimator service."""

from __future__ import annotations

import argparse
import logging
import math
import os
import threading
from typing import TYPE_CHECKING, Any

from canest.commands._bus import (
    add_bus_arguments,
    add_vehicle_arguments,
    bus_kwargs,
    load,
    open_bus,
)

if TYPE_CHECKING:  # (imported where used: `canest --help` loads none of them)
    from canest.config import Config
    from canest.persist import StateStore
    from canest.service import Service

log = logging.getLogger("canest.run")

SUMMARY_S = 60.0
"""s between the service's periodic summary lines."""


HELP = "the estimator service: read input frames, send estimate frames"
"""The one-line help of `canest run` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help=HELP,
        description="Read yaw rate, a_y, speed and steering frames from a CAN bus, step the "
        "estimator at its fixed rate and send the estimate and status frames at "
        "their DBC cycle times. Logs a line at start, a summary every minute and "
        "a line at the end to stderr. Stops cleanly (saving the learned state) on "
        "SIGINT, SIGTERM and SIGHUP.",
        epilog="examples: canest run -i socketcan -c vcan0; canest run -i socketcan -c can0 "
        "--vehicle toyota-rav4-2018 --vehicle-dbc toyota_2017.dbc (a packaged vehicle "
        "profile; its DBC from --vehicle-dbc or a folder of CANEST_DBC_PATH)",
    )
    add_bus_arguments(p)
    add_vehicle_arguments(p)
    p.add_argument(
        "--estimator",
        default=None,
        metavar="NAME",
        help="override the configuration's estimator (paper, paper-literal, ekf)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: run until stopped)",
    )
    p.add_argument(
        "--summary",
        type=float,
        default=SUMMARY_S,
        metavar="S",
        help=f"log a one-line summary every S seconds (default: {SUMMARY_S:g}; "
        "0: none); the start and stop lines are logged in any case",
    )
    p.add_argument(
        "--rt-priority",
        type=_priority,
        default=None,
        metavar="N",
        help="run at real-time priority N (SCHED_FIFO, 1-99; needs root or "
        "CAP_SYS_NICE, as systemd's CPUSchedulingPolicy=fifo): the steps stay "
        "on time while other processes load the CPU (BENCHMARKS.md, run G); "
        "refused by the system: a warning, and the service runs at normal "
        "priority",
    )
    p.set_defaults(func=run)


def _priority(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    lo, hi = _priority_range()
    if not lo <= n <= hi:
        raise argparse.ArgumentTypeError(f"expected a SCHED_FIFO priority {lo}..{hi}, got {text!r}")
    return n


def _priority_range() -> tuple[int, int]:
    if not hasattr(os, "sched_get_priority_min"):
        return 1, 99
    return (os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO))


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at `priority` for this process; None on success, else why not.

    Safe for the live loop: it never spins, it waits in select() between steps.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "this platform has no sched_setscheduler"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:  # PermissionError without CAP_SYS_NICE / RLIMIT_RTPRIO
        return f"{err.strerror or err} (grant CAP_SYS_NICE, or LimitRTPRIO= in a systemd unit)"
    return None


def run(args: argparse.Namespace) -> int:
    import can

    from canest.live import install_stop_signals, run_live

    if not getattr(args, "verbose", 0):
        log.setLevel(logging.INFO)  # its own lines (start, summaries, stop) even without -v
    if not (args.summary >= 0.0 and math.isfinite(args.summary)):
        raise ValueError(f"--summary: expected a number of seconds >= 0, got {args.summary}")
    config = load(args)
    if args.rt_priority is not None:
        _realtime(args.rt_priority)
    service, store = _restored_service(config)
    kw = bus_kwargs(args, config)
    stop = threading.Event()
    install_stop_signals(stop)
    bus = open_bus(kw)
    _log_start(service, kw)
    c = service.counters

    def save(now: float | None = None) -> None:
        assert store is not None
        store.save(service.good_learned(), now, final=now is None)
        c.state_saves, c.state_save_errors = store.saves, store.errors

    summary = Summary(service, args.summary)

    def on_tick(now: float) -> None:
        summary.tick(now)
        if store is None:
            return
        if store.next_save == math.inf:
            store.start(now)
        elif store.due(now):
            save(now)

    def reopen() -> can.BusABC:
        return can.Bus(**kw)

    last: can.BusABC | None = bus
    try:
        last = run_live(service, bus, stop, duration=args.duration, reopen=reopen, on_tick=on_tick)
    finally:
        if last is not None:
            last.shutdown()  # (a bus the loop replaced was shut down by the loop)
        if store is not None:
            save()  # on SIGTERM/SIGINT (stop set) and at the end of --duration
    _log_messages(service)
    _log_exit(c)
    if store is not None:
        log.info(
            "learned state saved %d times to %s (%d failures)",
            store.saves,
            store.path,
            store.errors,
        )
    return 0


def _restored_service(config: Config) -> tuple[Service, StateStore | None]:
    """The service of `config`, with its learned state restored from the state file if the
    configuration names one (and the store that keeps it; None: no state file)."""
    from canest.persist import StateStore
    from canest.service import Service

    service = Service.from_config(config)
    store = StateStore(config) if config.state.path is not None else None
    if store is not None:
        learned = store.load()
        if learned is not None:
            service.restore(learned)
    return service, store


def _log_start(service: Service, kw: dict[str, Any]) -> None:
    """The start line: the estimator, its rate, the bus, the frames in and out."""
    log.info(
        "running %s at dt %g s on %s %s; inputs %s; outputs %s; input protection: %s",
        service.estimator.name,
        service.dt,
        kw["interface"],
        kw["channel"],
        ", ".join(f"{i:#x}" for i in sorted(service.input_ids)),
        ", ".join(f"{i:#x}" for i in sorted(service.output_ids)),
        ", ".join(
            f"{i:#x} {service.inputs.protection.get(i, 'none')}" for i in sorted(service.input_ids)
        ),
    )


def _log_messages(service: Service) -> None:
    """At the stop, per input message: accepted and rejected frames, by reason."""
    from canest.replay.result import rejected_text

    log.info(
        "input messages: %s",
        "; ".join(
            f"{m['message']} ({m['id']:#x}) {m['protection']}: {m['accepted']} accepted, "
            f"{sum(m['rejected'].values())} rejected ({rejected_text(m['rejected'])})"
            for m in service.message_report()
        ),
    )


def _realtime(priority: int) -> None:
    """Run at SCHED_FIFO `priority`, or say why not and run on at normal priority."""
    why = set_realtime_priority(priority)
    if why is None:
        log.info("real-time priority: SCHED_FIFO %d", priority)
    else:
        log.warning(
            "cannot run at real-time priority %d: %s; running at normal priority", priority, why
        )


def _log_exit(c: Any) -> None:
    """The service's counters at its stop (`canest.service.Counters`): what it did, and the
    faults it saw if there were any."""
    log.info(
        "stopped: %d steps, %d frames received, %d rejected, %d sent, %d send errors, %d overruns",
        c.steps,
        c.frames_rx,
        c.frames_rejected,
        c.frames_tx,
        c.tx_errors,
        c.overruns,
    )
    rejected = {k: v for k, v in c.rejected_by.items() if v}
    if (
        rejected
        or any(c.spikes)
        or any(c.stuck)
        or c.estimator_resets
        or c.rx_errors
        or c.clock_jumps
    ):
        log.info(
            "faults: rejected %s, spikes %s, stuck %s, estimator resets %d, receive errors "
            "%d, error frames %d, bus reopens %d, clock jumps %d",
            rejected,
            c.spikes,
            c.stuck,
            c.estimator_resets,
            c.rx_errors,
            c.error_frames,
            c.bus_reopens,
            c.clock_jumps,
        )


class Summary:
    """The periodic one-line summary of the live service: what came, went and was rejected
    since the last line, and what the status frame says now."""

    def __init__(self, service: Any, every: float) -> None:
        self.service = service
        self.every = every
        self.next = math.inf
        self.last = (0, 0, 0, 0)
        self.lines = 0

    def tick(self, now: float) -> None:
        if self.every <= 0.0:
            return
        if self.next == math.inf:
            self.next = now + self.every
            return
        if now < self.next:
            return
        from canest.core.status import InputHealth, Status

        self.next = now + self.every
        svc = self.service
        c = svc.counters
        counts = (c.steps, c.frames_rx, c.frames_rejected, c.frames_tx)
        d = [a - b for a, b in zip(counts, self.last, strict=True)]
        self.last = counts
        valid = [
            n[:-6].lower()
            for n in ("VY_VALID", "R_VALID", "CF_VALID", "CR_VALID")
            if svc.status & Status[n]
        ]
        health = [n.lower() for n, m in InputHealth.__members__.items() if svc.health & m]
        self.lines += 1
        log.info(
            "last %g s: %d steps, %d input frames (%d rejected), %d sent; now valid: %s;"
            " inputs: %s; C_f %.0f, C_r %.0f N/deg",
            self.every,
            d[0],
            d[1],
            d[2],
            d[3],
            ", ".join(valid) or "none",
            ", ".join(health) or "ok",
            svc.estimator.cf,
            svc.estimator.cr,
        )
