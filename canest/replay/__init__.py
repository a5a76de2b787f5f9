"""Replay a recorded CAN log through the service, as fast as the machine allows.

    log file ──> blocks of frames ──> Service.take_block (clean parts, as arrays) ─┐
                 (canest.io.candump)   or per frame: advance(t), receive(id, data, t) ─┼─> estimate
                                                                                     │   frames,
    trace rows ──> summary, CSV, the trace kept (all, or decimated for the plot) <──┘   rows

Any format python-can reads (`can.LogReader`: candump ``.log``, ``.asc``, ``.blf``, ``.trc``,
each also ``.gz``). A candump ``.log``/``.log.gz`` is read a block of CHUNK_BYTES at a time
(`canest.io.candump.CandumpBlocks`), and each block goes through `Service.take_block` as far as
it is clean (every mapped frame accepted, no input check raised): the same rules run over
arrays by their owner (`canest.checks.InputChecker`). From the first frame that is not, the
frames go one by one (the per-frame path), EXACT_MIN of them, then the block path is tried
again (after a stretch it cannot start, twice as many, up to EXACT_MAX). The results are the
per-frame path's throughout (`exact=True`, ``--exact`` or $CANEST_REPLAY_EXACT: every frame
per frame). The recorded timestamps are the service's clock: the schedule is anchored at the
first frame, steps at t0, t0 + dt, ...; phase lock is off.

Memory is bounded by a block, whatever the length of the log: the rows go out as they are
made (`canest.replay.trace`), to the summary's counts, a CSV (`row_sinks`), and the trace kept
in memory (all of it with `keep_trace`, else decimated to at most PLOT_ROWS rows). `sink`
gets every estimate frame (e.g. `canest.io.logs.FrameLog`). With `realtime_bus`, the replay
is paced by the recorded times onto that bus (`canest.replay.realtime`).
"""

from __future__ import annotations

import os
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canest.config import Config
from canest.errors import CanestError
from canest.io.candump import CHUNK_BYTES, CandumpBlocks, is_candump_log
from canest.io.frames import LogDamage
from canest.io.logs import read_log
from canest.replay.feed import FrameFeed
from canest.replay.result import ReplayResult, format_summary
from canest.replay.trace import Recorder, ReplayTrace, RowSink, Sink, TraceKeeper, TraceStats
from canest.service import Service

if TYPE_CHECKING:
    import can

__all__ = ["EXACT_ENV", "ReplayResult", "ReplayTrace", "format_summary", "replay"]

Progress = Callable[[int, int], None]

EXACT_ENV = "CANEST_REPLAY_EXACT"
"""Set (not "0"): `replay` always takes the per-frame path (as `exact=True`, `--exact`)."""
EXACT_MIN = 256
"""Frames taken per frame after the block path stopped, before it is tried again."""
EXACT_MAX = 1 << 16
"""The most frames per frame between two tries of the block path (after tries that took none,
the stretch doubles up to this)."""
PROGRESS_EVERY = 512  # frames between progress reports on the per-frame path of other formats


def replay(
    config: Config,
    log_path: str | Path,
    sink: Sink | None = None,
    progress: Progress | None = None,
    realtime_bus: can.BusABC | None = None,
    speed: float = 1.0,
    exact: bool = False,
    keep_own: bool = False,
    keep_trace: bool = True,
    row_sinks: Sequence[RowSink] = (),
    chunk_bytes: int = CHUNK_BYTES,
    service: Service | None = None,
    **service_kwargs: Any,
) -> ReplayResult:
    """Drive a `Service` with the frames of a log, at their recorded times (module docstring).

    `row_sinks` get the trace rows as they are made (e.g. `canest.replay.table.CsvTrace`);
    `keep_trace` keeps every row in `ReplayResult.trace` (else a decimated trace, bounded
    memory). `service_kwargs` go to `Service` (e.g. its input checks); or `service`, one
    already built from `config` and not yet stepped, is driven instead of a new one (a caller
    that built it for its own checks hands it over: nothing is built twice). A frame whose
    time stamp is not a finite number within ±MAX_TIME_S is counted (`bad_time`; if mapped,
    the service rejects it) and moves no clock. `ReplayResult.method` says which path ran,
    `fallback` why not (all) vectorised.
    """
    path = Path(log_path)
    if not path.is_file():
        got = (
            "a folder"
            if path.is_dir()
            else "no such file"
            if not path.exists()
            else "something that is no regular file"
        )
        raise CanestError(f"log {str(path)!r}: expected an existing file, got {got}")
    if service is None:
        svc = Service.from_config(config, **service_kwargs)
    elif service_kwargs or service.next_step is not None:
        raise ValueError(
            "replay: expected a Service not yet stepped and no Service arguments beside it"
        )
    else:
        svc = service
    svc.phase_lock = False  # the recorded clock: no live phase to lock to
    state_id = svc.codec[config.outputs.state].frame_id
    stats, keeper = TraceStats(), TraceKeeper(full=keep_trace)
    put = None
    if realtime_bus is not None:
        from canest.replay.realtime import BusPut

        put = BusPut(realtime_bus)

        def on_bus(t: float, frame_id: int, data: bytes) -> None:
            if sink is not None:
                sink(t, frame_id, data)
            put.frame(t, frame_id, data)

        rec = Recorder(svc, state_id, on_bus, [stats, keeper, *row_sinks])
    else:
        rec = Recorder(svc, state_id, sink, [stats, keeper, *row_sinks])
    feed = FrameFeed(svc, rec)
    started = time.perf_counter()
    run = _Run()
    if put is not None:
        run.fallback = "real time"
    elif exact or os.environ.get(EXACT_ENV, "") not in ("", "0"):
        run.fallback = "exact path asked for"
    elif not is_candump_log(path):
        run.fallback = "not a candump .log"
    try:
        if put is not None:
            from canest.replay.realtime import play

            run.skipped, run.own_dropped, run.damage = play(
                feed, path, put, speed, keep_own, progress
            )
        elif is_candump_log(path):
            _candump(feed, path, not run.fallback, progress, chunk_bytes, run)
        else:
            _other(feed, path, progress, run)
    except (ValueError, OSError, EOFError, zlib.error) as err:
        detail = err.strerror if isinstance(err, OSError) and err.strerror else err
        if not feed.read:
            raise CanestError(f"log {str(path)!r}: cannot be read: {detail}") from err
        raise CanestError(
            f"log {str(path)!r}: unreadable after {feed.read} frames: {detail}"
        ) from err
    finally:
        rec.close()
    wall = time.perf_counter() - started
    if progress is not None:
        size = path.stat().st_size
        progress(size, size)
    if feed.read == 0:
        raise CanestError(f"log {str(path)!r}: expected CAN frames, got none")
    if feed.t0 != feed.t0:
        from canest.checks import MAX_TIME_S

        raise CanestError(
            f"log {str(path)!r}: expected frames with a time stamp (a finite "
            f"number within ±{MAX_TIME_S:g} s), got {feed.read} without"
        )
    c = svc.counters
    by = c.rejected_by
    exact_frames = feed.read - run.vectorised
    if run.vectorised == feed.read:
        method = "vectorised"
    elif run.vectorised:
        method = "vectorised+exact"
    else:
        method = "exact"
    fallback = run.fallback
    if not fallback and exact_frames:
        fallback = (
            f"{run.why} (frame {run.why_at}): per frame for {exact_frames} of "
            f"{feed.read} frames, {run.stops} times"
        )
    trace = keeper.trace(feed.t0)
    return ReplayResult(
        path=path,
        trace=trace,
        t0=feed.t0,
        span_s=feed.t_last - feed.t0,
        wall_s=wall,
        stats=stats,
        trace_stride=keeper.stride,
        frames_read=feed.read,
        frames_skipped=run.skipped,
        frames_mapped=c.frames_rx,
        frames_rejected=c.frames_rejected,
        rejected_length=by["dlc"],
        rejected_e2e=by["crc"] + by["repeated"] + by["wrong_sequence"],
        frames_tx=c.frames_tx,
        tx_errors=put.errors if put is not None else 0,
        steps=c.steps,
        estimator=svc.estimator.name,
        dt=svc.dt,
        mapped_by_id=dict(feed.mapped_by_id),
        input_checks={"spikes": list(c.spikes), "stuck": list(c.stuck)},
        rejected_by=dict(by),
        bad_time=feed.bad_time,
        own_dropped=run.own_dropped,
        gaps=c.gaps,
        gap_s=c.gap_s,
        method=method,
        fallback=fallback,
        frames_exact=exact_frames,
        blocks_by_line=run.line_blocks,
        log_left_out=run.damage.left_out,
        log_damage=run.damage.first,
        messages=svc.message_report(),
        mapping_findings=_mapping_findings(config, trace),
    )


def _mapping_findings(config: Config, trace: ReplayTrace) -> list[str]:
    """What the mapping check (`canest.mapcheck`) finds in the inputs the steps used: a sign
    or unit that looks wrong (the summary then points to `canest check`)."""
    from canest.mapcheck import check_trace

    return [f.text() for f in check_trace(config, trace).findings]


class _Run:
    """What a replay found on its way: the frames vectorised, the first reason not, ..."""

    def __init__(self) -> None:
        self.vectorised = 0  # frames taken by Service.take_block
        self.why = ""  # the first reason a block stopped
        self.why_at = 0  # at which frame of the log
        self.stops = 0  # times a block stopped short of its end
        self.skipped = 0  # error and remote frames
        self.own_dropped = 0
        self.fallback = ""  # why no frame is tried vectorised ("" if they are)
        self.line_blocks = 0  # blocks of text the array parser left to the line rules
        self.damage = LogDamage()  # what of the log could not be read (after its first frame)


def _candump(
    feed: FrameFeed,
    path: Path,
    vectorise: bool,
    progress: Progress | None,
    chunk_bytes: int,
    run: _Run,
) -> None:
    """A candump log, block by block: each as far as it is clean through
    `Service.take_block`, the rest per frame (all per frame unless `vectorise`)."""
    svc, rec = feed.svc, feed.rec
    blocks = CandumpBlocks(path, chunk_bytes)
    size = path.stat().st_size
    stretch = EXACT_MIN
    try:
        for block in blocks:
            before = feed.read
            feed.count_block(block)
            n = len(block)
            k = 0
            retry = 0 if vectorise else n
            while k < n:
                if k >= retry:
                    end, why = svc.take_block(block.part(k), rec)
                    feed.sync()
                    run.vectorised += end
                    k += end
                    if k >= n:
                        stretch = EXACT_MIN
                        break
                    if not run.why:
                        run.why, run.why_at = why, before + k
                    run.stops += 1
                    stretch = EXACT_MIN if end else min(2 * stretch, EXACT_MAX)
                    retry = k + stretch
                stop = min(n, retry)
                feed.take_frames(block, k, stop)
                k = stop
            if progress is not None:
                progress(blocks.tell(), size)
    finally:
        blocks.close()
        run.skipped = blocks.skipped
        run.line_blocks = blocks.line_blocks
        run.damage = blocks.damage


def _other(feed: FrameFeed, path: Path, progress: Progress | None, run: _Run) -> None:
    """Any other log format, frame by frame (`can.LogReader`)."""
    reader: Any = read_log(path)
    size = path.stat().st_size
    try:
        for t, fid, data, _ in reader:
            feed.count(t, fid)
            feed.take(t, fid, data)
            if progress is not None and feed.read % PROGRESS_EVERY == 0:
                pos = reader.tell()
                progress(pos, size) if pos is not None else progress(feed.read, 0)
    finally:
        reader.stop()
        run.skipped = reader.skipped
        run.damage = reader.damage
