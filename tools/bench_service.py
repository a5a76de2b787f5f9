#!/usr/bin/env python3
"""Helpers of `tools/bench` for the live measurements on a SocketCAN vcan (one process each).

    bench_service.py serve -c vcan0 --out FILE.json [--ready FILE] [--config Y] [--dt S]
        `canest.service.Service` + `run_live` exactly as `canest run` drives them, with
        probes on the Service's measurement hooks that add no system call nor any work per
        frame: the monotonic lateness of every step (actual start − scheduled time,
        `Service.on_step`) and, per CANEST_STATE frame sent, the receive time of the yaw-rate
        sample its step used (the mapper's stamp: the frame's kernel time stamp as run_live
        mapped it onto the monotonic clock) and the monotonic time the frame was handed to
        the socket (`Service.on_sent`). `--loop proposed` runs the prototype receive
        loop of BENCHMARKS.md's proposed fix instead of run_live (its yaw frame is found by
        alive counter in candump's recording).
        Runs until SIGTERM (or --duration), then writes the counters, the probes and
        VmRSS/VmHWM as JSON.

    bench_service.py flood -c vcan0 --log FILE.log --rate HZ --seconds S [--filler HZ]
        Sends the input frames of a candump log (their payloads, counters and CRCs, in order;
        not their timestamps) at HZ frames/s, paced in 1 ms slices through a raw CAN socket;
        optionally `--filler HZ` more frames/s of IDs canest does not map, as a loaded bus
        would carry. Prints one JSON line: frames sent, ENOBUFS retries, achieved rate.

    bench_service.py hostloop --log FILE.log [--loop run_live|proposed] [--seconds S]
        The receive path with a Unix socketpair standing in for the CAN socket (machines
        without CAN): CPU per frame with native system calls.

    bench_service.py phaselock --log FILE.log [--rates HZ,...]
        Steps per second with the phase lock on when the inputs come at each rate (a
        simulated clock, no bus): the phase lock's starvation under fast yaw-rate frames.

    bench_service.py ticker --period S --out FILE.json [--fifo PRIO]
        The jitter baseline: a bare periodic sleep loop's wake-up lateness, until SIGTERM
        (with --fifo under SCHED_FIFO, the floor of a service run so).

Nothing here changes the service: the probes are its public hooks (`on_step`, `on_sent`).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import gzip
import json
import math
import os
import signal
import socket
import struct
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

CAN_FRAME = struct.Struct("=IB3x8s")
INPUT_IDS = (0xA0, 0xA1, 0xA2, 0xA3)  # canest.dbc's IMU_YAW_RATE ... STEERING_ANGLE
FILLER_IDS = (0x0B4, 0x224, 0x260, 0x2C1, 0x3BC, 0x610)  # IDs canest does not map


def proc_status(pid: int | str = "self") -> dict[str, int]:
    """VmRSS and VmHWM in kB from /proc/<pid>/status."""
    out: dict[str, int] = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(rest.split()[0])
    return out


CAN_ERR_FLAG = 0x20000000
CAN_EFF_FLAG = 0x80000000
CAN_SFF_MASK = 0x7FF
DRAIN_MAX = 64  # frames read per wake-up before the step schedule is looked at again


def proposed_loop(svc: Any, bus: Any, stop: threading.Event, on_state: Any) -> None:
    """The receive loop proposed for `canest.service.run_live` (BENCHMARKS.md), for measuring.

    Differences from run_live: the raw SocketCAN socket is read directly; one select() per
    wake-up, then the queued frames are drained non-blocking with recv() (no msg_name: CPython
    turns a CAN recvmsg/recvfrom address into a name with an ioctl(SIOCGIFNAME) per frame), one
    clock read per wake-up (not two per frame), no python-can Message per frame; frames are
    sent with one send() of a prebuilt header (python-can's send does a select, a time() and
    two logger look-ups per frame). Error frames and reopening are left out of the prototype.
    """
    import select

    from canest.live import prepare_bus

    prepare_bus(bus, svc.input_ids | svc.output_ids)
    sock = bus.socket
    sock.setblocking(False)
    recv, sock_send = sock.recv, sock.send
    unpack = CAN_FRAME.unpack_from
    headers: dict[int, bytes] = {}
    yaw_id = svc.phase_id
    state_id = on_state.state_id
    c = svc.counters

    def send(frame_id: int, data: bytes) -> None:
        h = headers.get(frame_id)
        if h is None:
            h = headers[frame_id] = struct.pack("=IB3x", frame_id, len(data))
        try:
            sock_send(h + data.ljust(8, b"\0"))
        except OSError:
            c.tx_errors += 1
            return
        if frame_id == state_id:
            on_state.sent(data)

    receive = svc.receive
    clock = time.monotonic
    sel = select.select
    rlist = [sock]
    svc.advance(clock(), send)
    while not stop.is_set():
        now = clock()
        nxt = svc.next_step
        if now >= nxt:
            svc.advance(now, send)
            continue
        if not sel(rlist, [], [], min(nxt - now, 0.1))[0]:
            continue
        t = clock()
        for _ in range(DRAIN_MAX):
            try:
                cf = recv(16)
            except BlockingIOError:
                break
            can_id, dlc, data = unpack(cf)
            if can_id & CAN_ERR_FLAG:
                c.error_frames += 1
                continue
            fid = can_id & (0x1FFFFFFF if can_id & CAN_EFF_FLAG else CAN_SFF_MASK)
            if fid == yaw_id:
                on_state.yaw_counter = data[1] & 0x0F
            receive(fid, data[:dlc], t)


class _StateProbe:
    """For the proposed loop: the yaw-rate counter used by each state frame sent."""

    def __init__(self, state_id: int) -> None:
        self.state_id = state_id
        self.yaw_counter = -1
        self.used: list[tuple[float, int, int]] = []

    def sent(self, data: bytes) -> None:
        self.used.append((0.0, self.yaw_counter, data[1] & 0x0F))


def _wall_offset() -> float:
    """time.time() − time.monotonic(), from the closest of a few paired reads (s)."""
    best = (math.inf, 0.0)
    for _ in range(20):
        m0 = time.monotonic()
        w = time.time()
        m1 = time.monotonic()
        best = min(best, (m1 - m0, w - 0.5 * (m0 + m1)))
    return best[1]


def serve(args: argparse.Namespace) -> int:
    import can

    from canest.config import load_config
    from canest.frames.mapping import YAW_RATE
    from canest.live import install_stop_signals, run_live
    from canest.service import Service

    config = load_config(args.config)
    if args.dt is not None:
        config = replace(config, estimator=replace(config.estimator, dt=args.dt))
    if args.estimator is not None:
        config = replace(config, estimator=replace(config.estimator, name=args.estimator))
    svc = Service.from_config(config)
    stop = threading.Event()
    install_stop_signals(stop)
    raw = can.Bus(interface="socketcan", channel=args.channel, receive_own_messages=False)
    state_id = svc.codec[config.outputs.state].frame_id

    late: list[tuple[float, float]] = []  # (scheduled t, actual start − t) per step
    # per CANEST_STATE frame sent: (the yaw-rate stamp its step used as wall time, -1, its
    # alive counter) for tools/bench's matching with candump, and (that stamp, time handed
    # to the socket) on the monotonic clock
    used: list[tuple[float, int, int]] = []
    sent_at: list[tuple[float, float]] = []
    clock = time.monotonic
    wall_offset = _wall_offset()
    stamps = svc.inputs.stamp
    step_stamp = [math.nan]

    cpu: list[float] = []  # --cpu-trace: the process's CPU time at each step's start
    gc_pauses: list[tuple[float, float]] = []  # --cpu-trace: (start, duration) per collection

    def probed_step(t: float) -> None:
        late.append((t, clock() - t))
        if args.cpu_trace:
            cpu.append(time.process_time())
        step_stamp[0] = stamps[YAW_RATE]  # the yaw-rate sample this step uses

    if args.cpu_trace:
        import gc

        gc_start = [0.0]

        def on_gc(phase: str, info: dict[str, int]) -> None:
            if phase == "start":
                gc_start[0] = clock()
            else:
                gc_pauses.append((gc_start[0], clock() - gc_start[0]))

        gc.callbacks.append(on_gc)

    def probed_sent(frame_id: int, data: bytes) -> None:
        if frame_id == state_id:
            stamp = step_stamp[0]
            sent_at.append((stamp, clock()))
            used.append((stamp + wall_offset, -1, data[1] & 0x0F))

    svc.on_step = probed_step
    svc.on_sent = probed_sent
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    if args.ready:
        Path(args.ready).write_text(str(os.getpid()))
    t0 = time.perf_counter()
    prof: Any = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    probe = _StateProbe(state_id)
    try:
        if args.loop == "proposed":
            if args.duration is not None:
                threading.Timer(args.duration, stop.set).start()
            proposed_loop(svc, raw, stop, probe)
        else:
            run_live(svc, raw, stop, duration=args.duration)
    finally:
        raw.shutdown()
        if prof is not None:
            import io
            import pstats

            prof.disable()
            text = io.StringIO()
            pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(30)
            Path(args.profile).write_text(text.getvalue())
    c = svc.counters
    result = {
        "estimator": svc.estimator.name,
        "dt": svc.dt,
        "wall_s": time.perf_counter() - t0,
        "frames_rx": c.frames_rx,
        "frames_rejected": c.frames_rejected,
        "rejected_by": c.rejected_by,
        "frames_tx": c.frames_tx,
        "tx_errors": c.tx_errors,
        "steps": c.steps,
        "overruns": c.overruns,
        "estimator_step_s": c.step_s,
        "lateness_s": late,
        "loop": args.loop,
        "state_frames": probe.used if args.loop == "proposed" else used,
        "state_sent_s": sent_at if args.loop != "proposed" else [],
        "step_cpu_s": cpu,
        "gc_pauses_s": gc_pauses,
        "memory_kb": proc_status(),
    }
    Path(args.out).write_text(json.dumps(result))
    return 0


def _read_inputs(path: Path) -> list[tuple[int, bytes]]:
    """(id, payload) of the input frames of a candump -L log, in log order."""
    opener: Any = gzip.open if path.suffix == ".gz" else open
    frames = []
    with opener(path, "rt") as f:
        for line in f:
            _, _, frame = line.split()
            ident, _, data = frame.partition("#")
            fid = int(ident, 16)
            if fid in INPUT_IDS:
                frames.append((fid, bytes.fromhex(data)))
    return frames


def flood(args: argparse.Namespace) -> int:
    inputs = _read_inputs(Path(args.log))
    n_in = int(args.rate * args.seconds)
    if n_in > len(inputs):
        raise SystemExit(f"flood: the log has {len(inputs)} input frames, {n_in} are needed")
    # Merge the input stream (rate) and the filler stream (filler) by their send times.
    sched: list[tuple[float, bytes]] = [
        (k / args.rate, CAN_FRAME.pack(fid, len(d), d)) for k, (fid, d) in enumerate(inputs[:n_in])
    ]
    if args.filler > 0:
        n_f = int(args.filler * args.seconds)
        fill = [
            (
                (k + 0.5) / args.filler,
                CAN_FRAME.pack(FILLER_IDS[k % len(FILLER_IDS)], 8, k.to_bytes(8, "little")),
            )
            for k in range(n_f)
        ]
        sched = sorted(sched + fill, key=lambda x: x[0])
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sock.bind((args.channel,))
    send = sock.send
    clock = time.monotonic
    sent = retries = 0
    n = len(sched)
    start = clock()
    while sent < n:
        now = clock() - start
        while sent < n and sched[sent][0] <= now:
            try:
                send(sched[sent][1])
            except OSError as err:
                if err.errno != errno.ENOBUFS:
                    raise
                retries += 1  # the vcan queue is full: let the receivers run, then retry
                time.sleep(0.0002)
                continue
            sent += 1
        if sent < n:
            wait = sched[sent][0] - (clock() - start)
            if wait > 0:
                time.sleep(min(wait, 0.001))
    elapsed = clock() - start
    sock.close()
    print(
        json.dumps(
            {
                "sent": sent,
                "retries": retries,
                "elapsed_s": elapsed,
                "rate": sent / elapsed if elapsed > 0 else 0.0,
            }
        )
    )
    return 0


def hostloop(args: argparse.Namespace) -> int:
    """The receive path on a machine without CAN: a Unix datagram socketpair stands in for the
    SocketCAN socket (same 16-byte frames, SO_TIMESTAMPNS, select + recvmsg as python-can
    does), a child process fills it as fast as the receiver takes frames (Unix datagram
    queues hold 10 frames: the sender is paced by the receiver). Measures the receiver's CPU
    per frame with native system calls; no CAN kernel work (no filters, no SIOCGIFNAME)."""
    import resource

    import can

    from canest.config import load_config
    from canest.live import run_live
    from canest.service import Service

    inputs = [CAN_FRAME.pack(fid, len(d), d) for fid, d in _read_inputs(Path(args.log))]
    svc_sock, feed_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    svc_sock.setsockopt(socket.SOL_SOCKET, 35, 1)  # SO_TIMESTAMPNS, as python-can sets it
    pid = _producer(inputs, feed_sock, svc_sock)
    bus = _socketpair_bus(svc_sock)

    svc = Service.from_config(load_config())
    # A yaw-rate flood far above the step rate would let the phase lock postpone the steps
    # (see BENCHMARKS.md); off here so that both loops step at 100 Hz.
    svc.phase_lock = False
    stop = threading.Event()
    probe = _StateProbe(svc.codec[svc.config.outputs.state].frame_id)

    def drain() -> None:  # the frames the service sends come back on feed_sock: drop them
        while not stop.wait(0.05):
            with contextlib.suppress(BlockingIOError):
                while True:
                    feed_sock.recv(64, socket.MSG_DONTWAIT)  # O_NONBLOCK is shared with the child

    threading.Thread(target=drain, daemon=True).start()
    r0, w0 = resource.getrusage(resource.RUSAGE_THREAD), time.perf_counter()
    if args.loop == "proposed":
        threading.Timer(args.seconds, stop.set).start()
        proposed_loop(svc, bus, stop, probe)
    else:
        run_live(svc, bus, stop, duration=args.seconds)
    r1, w1 = resource.getrusage(resource.RUSAGE_THREAD), time.perf_counter()
    stop.set()
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    n = svc.counters.frames_rx
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    print(
        json.dumps(
            {
                "loop": args.loop,
                "frames": n,
                "wall_s": w1 - w0,
                "cpu_s": cpu,
                "us_per_frame": cpu / max(n, 1) * 1e6,
                "frames_per_s": n / (w1 - w0),
                "rejected": svc.counters.frames_rejected,
                "steps": svc.counters.steps,
                "spikes": svc.counters.spikes,
                "stuck": svc.counters.stuck,
                "health": svc.health,
                "python_can": can.__version__,
            }
        )
    )
    return 0


def _producer(frames: list[bytes], feed_sock: socket.socket, svc_sock: socket.socket) -> int:
    """Fork a child that sends `frames` round and round into `feed_sock` until the other end
    closes; returns its pid."""
    pid = os.fork()
    if pid == 0:  # the producer
        svc_sock.close()
        try:
            k = 0
            while True:
                feed_sock.send(frames[k])
                k = (k + 1) % len(frames)
        except OSError:
            os._exit(0)
    return pid


def _socketpair_bus(sock: socket.socket) -> Any:
    """A python-can SocketCAN bus around one end of a Unix socketpair. python-can has no
    constructor for a socket it did not open, so the bus's own fields are set here (its
    private ones too: the one place outside canest's own objects where that is done)."""
    from can.interfaces.socketcan.socketcan import SocketcanBus

    bus: Any = object.__new__(SocketcanBus)
    bus.socket = sock
    bus.channel = "vcan0"
    bus._is_filtered = True
    bus._filters = None
    bus._is_shutdown = True
    bus.set_filters = lambda filters=None: None  # Unix sockets have no CAN_RAW_FILTER
    return bus


def ticker(args: argparse.Namespace) -> int:
    """The jitter baseline: a bare loop sleeping to a fixed period on the monotonic clock,
    recording how late each wake-up is (what the machine alone does to a periodic task)."""
    stopped = []
    # A plain flag: Event.set() in a signal handler can deadlock against Event.wait() in the
    # same (main) thread when the signal lands while wait() holds the condition's lock.
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    if args.fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    clock = time.monotonic
    period = args.period
    late: list[tuple[float, float]] = []
    nxt = clock() + period
    while not stopped:
        wait = nxt - clock()
        if wait > 0:
            time.sleep(wait)
        now = clock()
        late.append((nxt, now - nxt))
        nxt += period
        if now - nxt > 0.5:  # far behind: skip ahead, as the service does
            nxt = now + period
    Path(args.out).write_text(json.dumps({"period": period, "lateness_s": late}))
    return 0


def phaselock(args: argparse.Namespace) -> int:
    """Steps per second of `Service` (default config, phase lock on) when each of the four
    inputs arrives at RATE Hz, on a simulated clock: does the phase lock keep the step rate?"""
    from canest.config import load_config
    from canest.service import Service

    frames = [(fid, d) for fid, d in _read_inputs(Path(args.log))]
    for rate in args.rates:
        svc = Service.from_config(load_config())
        per = 1.0 / rate
        t, k = 0.0, 0
        svc.advance(0.0, lambda i, d: None)
        while t < args.seconds:
            for j in range(4):  # the four inputs of one period, in log order
                fid, data = frames[k % len(frames)]
                k += 1
                svc.receive(fid, data, t + j * per / 4)
            t += per
            svc.advance(t, lambda i, d: None)
        print(
            json.dumps(
                {
                    "input_rate_hz": rate,
                    "steps_per_s": svc.counters.steps / args.seconds,
                    "expected": 1.0 / svc.dt,
                }
            )
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve")
    s.add_argument("-c", "--channel", default="vcan0")
    s.add_argument("--config", type=Path, default=None)
    s.add_argument("--dt", type=float, default=None)
    s.add_argument("--estimator", default=None)
    s.add_argument("--duration", type=float, default=None)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--ready", type=Path, default=None)
    s.add_argument(
        "--loop",
        choices=("run_live", "proposed"),
        default="run_live",
        help="canest.service.run_live (default) or the prototype of the proposed fix",
    )
    s.add_argument("--profile", type=Path, default=None, help="cProfile table (tottime) to FILE")
    s.add_argument(
        "--fifo",
        type=int,
        default=0,
        metavar="PRIO",
        help="run with SCHED_FIFO priority PRIO (root): the scheduling floor",
    )
    s.add_argument(
        "--cpu-trace",
        action="store_true",
        help="record the CPU time at each step (a clock read per step) and GC pauses",
    )
    s.set_defaults(func=serve)
    f = sub.add_parser("flood")
    f.add_argument("-c", "--channel", default="vcan0")
    f.add_argument("--log", type=Path, required=True)
    f.add_argument("--rate", type=float, required=True, help="input frames/s")
    f.add_argument("--seconds", type=float, required=True)
    f.add_argument("--filler", type=float, default=0.0, help="unmapped frames/s in addition")
    f.set_defaults(func=flood)
    h = sub.add_parser("hostloop")
    h.add_argument("--log", type=Path, required=True)
    h.add_argument("--seconds", type=float, default=3.0)
    h.add_argument("--loop", choices=("run_live", "proposed"), default="run_live")
    h.set_defaults(func=hostloop)
    k = sub.add_parser("ticker")
    k.add_argument("--period", type=float, default=0.01)
    k.add_argument("--out", type=Path, required=True)
    k.add_argument(
        "--fifo",
        type=int,
        default=0,
        metavar="PRIO",
        help="run with SCHED_FIFO priority PRIO (root), as the service beside it",
    )
    k.set_defaults(func=ticker)
    q = sub.add_parser("phaselock")
    q.add_argument("--log", type=Path, required=True)
    q.add_argument("--seconds", type=float, default=2.0)
    q.add_argument(
        "--rates",
        type=lambda x: [float(v) for v in x.split(",")],
        default=[100, 200, 500, 1000, 2000, 5000, 10000],
    )
    q.set_defaults(func=phaselock)
    args = p.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    sys.exit(main())
