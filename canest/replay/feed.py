"""The per-frame path of a replay, and what a replay counts of the frames it reads.

Before each frame at time t the steps due up to t run (`Service.advance(t)`), then the frame is
taken (`Service.receive`): a step uses the latest sample of each input recorded before it
(zero-order hold, as live).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from canest.checks import MAX_TIME_S
from canest.io.frames import FrameArrays
from canest.replay.trace import Recorder
from canest.service import ADVANCE_EPS, Service


class FrameFeed:
    """Frames to the service one by one (`take`), and the counts of every frame read
    (`count`, `count_block`): frames, bad time stamps, first and last time, mapped per ID."""

    def __init__(self, svc: Service, rec: Recorder) -> None:
        self.svc = svc
        self.rec = rec
        self.mapped_ids = svc.input_ids
        self.due = -math.inf  # the service's next step time (the first frame anchors it)
        self.jumps = svc.counters.clock_jumps
        self.read = 0
        self.bad_time = 0
        self.t0 = self.t_last = math.nan
        self.mapped_by_id: dict[int, int] = {}
        self._mapped = np.array(sorted(self.mapped_ids), dtype=np.int64)

    def sync(self) -> None:
        """After the service stepped on its own (`Service.take_block`)."""
        nxt = self.svc.next_step
        self.due = nxt if nxt is not None else -math.inf

    def take(self, t: float, fid: int, data: bytes | bytearray) -> None:
        """One frame: the steps due before it, then the frame (if the mapping reads its ID)."""
        if t + ADVANCE_EPS >= self.due:  # a step is due (advance would do nothing otherwise)
            self.svc.advance(t, self.rec)
            self.sync()
        if fid in self.mapped_ids:
            self.svc.receive(fid, data, t)
            if self.svc.counters.clock_jumps != self.jumps:  # the schedule was re-anchored
                self.jumps = self.svc.counters.clock_jumps
                self.sync()

    def count(self, t: float, fid: int) -> bool:
        """Count a frame read; False if its time stamp is no finite number within
        ±MAX_TIME_S (it moves no clock)."""
        self.read += 1
        if fid in self.mapped_ids:
            self.mapped_by_id[fid] = self.mapped_by_id.get(fid, 0) + 1
        if not -MAX_TIME_S <= t <= MAX_TIME_S:  # (NaN: False)
            self.bad_time += 1
            return False
        if self.t0 != self.t0:  # NaN: the first frame with a time
            self.t0 = t
            self.rec.t0 = t
        self.t_last = t
        return True

    def count_block(self, block: FrameArrays) -> None:
        """`count` of every frame of a block."""
        self.read += len(block)
        good = np.flatnonzero(np.abs(block.t) <= MAX_TIME_S)
        self.bad_time += len(block) - len(good)
        if len(good):
            if self.t0 != self.t0:
                self.t0 = float(block.t[good[0]])
                self.rec.t0 = self.t0
            self.t_last = float(block.t[good[-1]])
        ids, n = np.unique(block.ids[np.isin(block.ids, self._mapped)], return_counts=True)
        for fid, m in zip(ids.tolist(), n.tolist(), strict=True):
            self.mapped_by_id[fid] = self.mapped_by_id.get(fid, 0) + m

    def take_frames(self, block: FrameArrays, start: int, stop: int) -> None:
        """`take` of frames [start, stop) of a block."""
        t = block.t[start:stop].tolist()
        ids = block.ids[start:stop].tolist()
        lengths = block.lengths[start:stop].tolist()
        data: Any = block.data
        take = self.take
        for k, (tk, fid, n) in enumerate(zip(t, ids, lengths, strict=True)):
            take(tk, fid, data[start + k, :n].tobytes())
