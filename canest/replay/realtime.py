"""Real-time playback: a log at its recorded pace onto a bus, like canplayer, through the service.

Each recorded frame is sent at its recorded time (`speed` times faster; a pause of more than
GAP_S between two frames is cut to GAP_S), and the estimate frames with it; the recorded frames
of canest's own output IDs are dropped (a log recorded beside a running canest holds its
estimates: sent again beside the new ones, a monitor would see both), unless `keep_own`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from canest.io.frames import LogDamage
from canest.io.logs import read_log
from canest.replay.feed import FrameFeed
from canest.service import GAP_S

SEND_TIMEOUT_S = 0.05  # s a real-time send may wait for room in the bus's queue
PROGRESS_EVERY = 512  # frames between progress reports


class BusPut:
    """Send to the bus like canplayer: wait a little for room in the queue, count (never
    raise) the failures (`errors`)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.errors = 0

    def message(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, OSError):
            self.errors += 1

    def frame(self, t: float, frame_id: int, data: bytes) -> None:
        """An estimate frame (a `canest.replay.trace.Sink`)."""
        self.message(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))


def play(
    feed: FrameFeed,
    path: Path,
    put: BusPut,
    speed: float,
    keep_own: bool,
    progress: Callable[[int, int], None] | None,
) -> tuple[int, int, LogDamage]:
    """Replay the log at `path` through `feed` at the recorded pace, the recorded frames to
    `put` (the estimate frames go there through the feed's recorder). Returns (frames
    skipped as error or remote frames, own frames dropped, what of the log could not be read
    after its first frame). OSError and ValueError (an
    unreadable log) propagate."""
    reader: Any = read_log(path, messages=True)
    own_ids = frozenset() if keep_own else feed.svc.output_ids
    own_dropped = 0
    size = path.stat().st_size
    paused = 0.0  # s of recorded pauses cut short
    wall0 = time.perf_counter()
    try:
        for t, fid, data, msg in reader:
            t_last = feed.t_last
            if feed.count(t, fid):
                if t_last == t_last and t - t_last > GAP_S:
                    paused += t - t_last - GAP_S
                delay = wall0 + (t - feed.t0 - paused) / speed - time.perf_counter()
                if delay > 0.0:
                    time.sleep(delay)
                if fid in own_ids:
                    own_dropped += 1
                else:
                    put.message(msg)
            feed.take(t, fid, data)
            if progress is not None and feed.read % PROGRESS_EVERY == 0:
                pos = reader.tell()
                progress(pos, size) if pos is not None else progress(feed.read, 0)
    finally:
        reader.stop()
    return reader.skipped, own_dropped, reader.damage
