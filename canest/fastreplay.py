"""The vectorised offline replay: a clean candump log through the service without a per-frame loop.

    whole log ──> parse_candump (numpy: times, IDs, a byte matrix)
              ──> plan: per mapped ID decode + E2E + length (numpy), per input range, spike,
                  stuck and time checks; the step times (as `Service.advance` makes them) and
                  each step's zero-order-hold samples and input-health word (np.searchsorted)
              ──> Service.run_steps: only the step loop in Python (`Service._step_health`,
                  the output frames as `advance` sends them)

`canest.replay.replay` takes this path for a candump ``.log``/``.log.gz`` as far as `plan`
finds that the per-frame path (`Service.advance` then `Service.receive` per frame) would accept
every mapped frame, update every input it carries and never raise a check: there each step
sees the samples, stamps and health the per-frame path gives it, and the trace, the output
frames and the counters are the same (tests/unit/test_fastreplay.py replays logs both ways).
If that holds up to a frame `Plan.end` short of the end, `hand_over` then gives the service
the per-frame state those frames leave (samples, E2E counters, the checks' bookkeeping) and the
per-frame path goes on from that frame; if it fails at the first frame, `plan` returns the
reason and the per-frame path replays the whole log.

What `plan` requires of each frame it takes (else it ends there, saying why):

    frames           a finite time within ±MAX_TIME_S, none earlier than the one before (a
                     gap of over GAP_S restarts the steps, as `Service.advance` does)
    IDs              no mapped input ID is one of the service's output IDs (spoofed: none)
    per mapped frame the DBC's length (≤ 8 bytes), a good E2E CRC, an alive-counter step of
                     1..max_delta after the first frame, no quality flag saying invalid
    per input        every sample inside the guards' range (finite), no spike by the service's
                     jump rule, and no stuck detection: no value held for `stuck_s` (less a
                     margin) while the reference input's low-passed value moves by more than
                     `stuck_move` (taken over a superset of the samples the check sees; the
                     part ends where such a run starts)

The parser reads the whole file at once (up to MAX_FILE_BYTES; the per-frame path streams)
and takes the lines of the usual shape ``(digits.digits) IFACE HEXID#HEX`` (with an optional
`` R``/`` T``) with numpy, column by column; any other line (CAN FD, remote, blank, odd spacing)
goes through `canest.replay.CandumpLines`, the per-frame reader's own rules, in order. A file
with anything those rules could read differently from a byte scan (non-ASCII bytes, control
characters, ``\r``) is not parsed here: `parse_candump` returns None.
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canest.frames.codec import CAN_EFF_FLAG, CAN_EFF_MASK
from canest.frames.e2e import CRC8H2F_TABLE
from canest.frames.mapping import INPUTS, N_INPUTS
from canest.service import (
    ADVANCE_EPS,
    CAN_ERR_BUSERROR,
    CAN_ERR_FLAG,
    GAP_S,
    JUMP_DT,
    MAX_TIME_S,
    Service,
)

MAX_LINE_CHARS = 512
"""Longest candump line (a CAN FD frame of 64 bytes is under 200 characters); a longer one is
not a frame (`canest.replay.CandumpLines`)."""
MAX_TEMPLATES = 4  # line shapes tried per line length before the rest go line by line
MAX_EXACT_INT = 1 << 53  # a timestamp's digits as an integer below this convert exactly
MAX_FILE_BYTES = 256 << 20
"""Larger log files (a .gz: compressed) are streamed by the per-frame path, not read at once."""
STUCK_MARGIN_S = 1e-6  # s, plus 1e-12 of the times' magnitude: float rounding of step times

_HEX = np.full(256, 255, dtype=np.uint8)
for _k, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _k
for _k, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _k
_DIGIT = np.full(256, 255, dtype=np.uint8)
_DIGIT[48:58] = np.arange(10, dtype=np.uint8)
_CRC8 = np.array(CRC8H2F_TABLE, dtype=np.uint8)
_pairs = np.arange(1 << 16)
_HEX2 = np.where((_HEX[_pairs & 0xFF] < 16) & (_HEX[_pairs >> 8] < 16),
                 _HEX[_pairs & 0xFF].astype(np.uint16) * 16 + _HEX[_pairs >> 8],
                 0xFFFF).astype(np.uint16)
"""Two hex digits read as a little-endian uint16 (first digit low) -> their byte; 0xFFFF if
either is not a hex digit."""


@dataclass
class LogArrays:
    """The data frames of a log as arrays, in log order (error and remote frames left out)."""

    t: np.ndarray  # float64, s (the recording's time stamps)
    ids: np.ndarray  # int64, arbitration ID (`bus_id`: extended with CAN_EFF_FLAG)
    lengths: np.ndarray  # int64, payload bytes
    data: np.ndarray  # uint8 (frames, widest payload), zero-padded
    skipped: int = 0  # error and remote frames

    def __len__(self) -> int:
        return len(self.t)


# --- parsing ------------------------------------------------------------------------------------


def read_candump_arrays(path: Path) -> LogArrays | None:
    """A candump ``.log`` / ``.log.gz`` read at once and parsed by `parse_candump` (None: a
    file the line-by-line reader must read, or one over MAX_FILE_BYTES). OSError and gzip
    errors propagate."""
    if path.stat().st_size > MAX_FILE_BYTES:
        return None
    if "".join(path.suffixes[-2:]).lower() == ".log.gz":
        with gzip.open(path, "rb") as f:
            raw = f.read()
    else:
        raw = path.read_bytes()
    return parse_candump(raw)


def parse_candump(raw: bytes) -> LogArrays | None:
    """The frames `canest.replay.CandumpReader` would yield from this text, as arrays.

    None if the text has anything its line rules (Python text-mode lines, ``str.split``) might
    read differently from a byte scan, or a line they reject (the per-frame path then gives
    the error).
    """
    if not raw.endswith(b"\n"):
        raw += b"\n"  # the last line without its newline reads the same
    buf = np.frombuffer(raw, dtype=np.uint8)
    size = raw.find(b"\n") + 1
    if size > MAX_LINE_CHARS + 1:
        return None  # not a candump line: the per-frame reader says so, with its number
    if len(raw) % size == 0:
        # Every line of the first one's size (a log of one frame shape): a view, no copy. A
        # row matching the first line's shape column by column is printable ASCII with its
        # only newline at the end, so the rows are the lines.
        lines = buf.reshape(-1, size)
        if np.all(lines[:, -1] == 10):
            done = _parse_shape(lines, raw[:size])
            if done is not None and done[0] is None:
                _, t, ident, payload, extended = done
                err = ((ident & CAN_ERR_FLAG) != 0) & ((ident & CAN_ERR_BUSERROR) != 0)
                if not np.any(err):
                    return LogArrays(t=t, ids=_bus_ids(ident, extended),
                                     lengths=np.full(len(t), payload.shape[1]), data=payload)
    return _parse_lines(raw, buf)


def _parse_lines(raw: bytes, buf: np.ndarray) -> LogArrays | None:
    """`parse_candump` of lines of any sizes and shapes (grouped by size, then by shape)."""
    from canest.replay import CandumpLines

    nl = np.flatnonzero(buf == 10)
    # printable ASCII and newlines only (no \r, tabs, other controls, non-ASCII)
    if np.count_nonzero((buf - np.uint8(32)) > 94) != len(nl):
        return None
    n_lines = len(nl)
    starts = np.empty(n_lines, dtype=np.int64)
    starts[0] = 0
    starts[1:] = nl[:-1] + 1
    sizes = nl + 1 - starts  # bytes per line, newline included
    if sizes.max() > MAX_LINE_CHARS + 1:  # (a payload matrix as wide would not fit in memory)
        return None  # not a candump line: the per-frame reader says so, with its number
    kind = np.zeros(n_lines, dtype=np.int8)  # 0 nothing (blank), 1 frame, 2 skipped
    t_all = np.zeros(n_lines, dtype=np.float64)
    id_all = np.zeros(n_lines, dtype=np.int64)
    len_all = np.zeros(n_lines, dtype=np.int64)
    parts: list[tuple[np.ndarray, np.ndarray]] = []  # (line indices, payload bytes)
    odd: list[np.ndarray] = []
    for size in np.flatnonzero(np.bincount(sizes)).tolist():
        rows = np.flatnonzero(sizes == size)
        lines = buf[starts[rows, None] + np.arange(size)]
        for _ in range(MAX_TEMPLATES):
            done = _parse_shape(lines, bytes(lines[0]))
            if done is None:
                break
            ok, t, ident, payload, extended = done
            idx = rows if ok is None else rows[ok]
            err = ((ident & CAN_ERR_FLAG) != 0) & ((ident & CAN_ERR_BUSERROR) != 0)
            kind[idx] = np.where(err, 2, 1)
            t_all[idx] = t
            id_all[idx] = _bus_ids(ident, extended)
            len_all[idx] = payload.shape[1]
            parts.append((idx, payload))
            if ok is None:
                rows = rows[:0]
                break
            rows = rows[~ok]
            lines = lines[~ok]
            if not len(rows):
                break
        if len(rows):
            odd.append(rows)
    odd_frames: list[tuple[int, bytes]] = []
    if odd:
        reader = CandumpLines()
        text = raw.decode("ascii")
        starts_l, ends_l = starts.tolist(), (nl + 1).tolist()
        for r in np.sort(np.concatenate(odd)).tolist():
            before = reader.skipped
            try:
                got = list(reader.frames((text[starts_l[r]:ends_l[r]],)))
            except ValueError:
                return None  # the per-frame path raises it, with its frame count
            if got:
                when, fid, data, _ = got[0]
                kind[r], t_all[r], id_all[r], len_all[r] = 1, when, fid, len(data)
                odd_frames.append((r, bytes(data)))
            elif reader.skipped != before:
                kind[r] = 2
    width = max([p.shape[1] for _, p in parts] + [len(d) for _, d in odd_frames] + [0])
    keep = np.flatnonzero(kind == 1)
    full = np.zeros((n_lines, width), dtype=np.uint8)
    for idx, payload in parts:
        full[idx, :payload.shape[1]] = payload
    for r, d in odd_frames:
        full[r, :len(d)] = np.frombuffer(d, dtype=np.uint8)
    return LogArrays(t=t_all[keep], ids=id_all[keep], lengths=len_all[keep], data=full[keep],
                     skipped=int(np.count_nonzero(kind == 2)))


def _bus_ids(ident: np.ndarray, extended: bool) -> np.ndarray:
    """`canest.frames.codec.bus_id` of the IDs as written (an extended one: CAN_EFF_FLAG)."""
    return (ident & CAN_EFF_MASK) | CAN_EFF_FLAG if extended else ident


def _parse_shape(lines: np.ndarray, first: bytes
                 ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray, bool] | None:
    """Parse the lines (rows of equal size) shaped like `first`, ``(TS) IFACE ID#DATA[ F]``.

    Returns (the rows that match, None if all do; their times, IDs as written, payload bytes;
    whether the IDs are extended: more than 3 digits, candump's and `can.LogReader`'s rule),
    or None if `first` is not of that shape. A row matches when every column has the class
    `first` has there (digit, dot, hex digit, the separators, a printable non-space), so that
    its tokens sit where `first`'s do.
    """
    tokens = first[:-1].split(b" ")
    if len(tokens) not in (3, 4) or not all(tokens) or first[-1:] != b"\n":
        return None
    ts, iface, frame = tokens[:3]
    if ts[:1] != b"(" or ts[-1:] != b")":
        return None
    digits = ts[1:-1]
    dot = digits.find(b".")
    n_digits = len(digits) - (dot >= 0)
    if not 1 <= n_digits <= 16 or not digits.replace(b".", b"", 1).isdigit():
        return None
    ident, sep, payload = frame.partition(b"#")
    if not sep or not 1 <= len(ident) <= 8 or len(payload) % 2 or len(payload) > 128:
        return None
    if not all(c in b"0123456789abcdefABCDEF" for c in ident + payload):
        return None
    if len(tokens) == 4 and (len(tokens[3]) != 1 or tokens[3] not in b"rRtT"):
        return None
    s1 = len(ts)  # the first space
    s2 = s1 + 1 + len(iface)
    h = s2 + 1 + len(ident)  # '#'
    d0, d1 = h + 1, h + 1 + len(payload)
    checks = [lines[:, 0] == 40, lines[:, s1 - 1] == 41, lines[:, s1] == 32,
              lines[:, s2] == 32, lines[:, h] == 35]
    if len(tokens) == 4:
        f = lines[:, d1 + 1]
        checks += [lines[:, d1] == 32, (f == 82) | (f == 84) | (f == 114) | (f == 116)]
    # the interface: printable, no space (33..126)
    blocks = [(lines[:, s1 + 1:s2] - np.uint8(33)) <= 93]
    # the time stamp: its digits as one integer (a float product: exact, every partial sum
    # an integer below 2^53), then one correctly rounded division: float()'s value
    dig = lines[:, 1:s1 - 1] - np.uint8(48)
    if dot >= 0:
        checks.append(lines[:, dot + 1] == 46)
        blocks += [dig[:, :dot] < 10, dig[:, dot + 1:] < 10]
    else:
        blocks.append(dig < 10)
    weights = np.array([0.0 if k == dot else 10.0 ** (n_digits - 1 - k + (dot >= 0 and k > dot))
                        for k in range(len(digits))])
    num = np.einsum("ij,j->i", dig, weights)
    checks.append(num < MAX_EXACT_INT)
    frac = 0 if dot < 0 else len(digits) - dot - 1
    t = num / (10.0 ** frac) if frac else num
    nib = _HEX.take(lines[:, s2 + 1:h])
    pairs = _HEX2.take(np.ascontiguousarray(lines[:, d0:d1]).view("<u2"))
    blocks += [nib < 16, pairs < 256]
    ok: np.ndarray | None = None
    if not (all(np.all(c) for c in checks) and all(np.all(b) for b in blocks)):
        ok = np.logical_and.reduce(checks)
        for b in blocks:
            if b.shape[1]:
                ok &= np.all(b, axis=1)
    ident_v = (nib.astype(np.float64) @ (16.0 ** np.arange(nib.shape[1] - 1, -1, -1))
               ).astype(np.int64)
    payload_b = pairs.astype(np.uint8)
    extended = len(ident) > 3
    if ok is None:
        return None, t, ident_v, payload_b, extended
    return ok, t[ok], ident_v[ok], payload_b[ok], extended


# --- the plan -----------------------------------------------------------------------------------


@dataclass
class _Input:
    """One input's samples in the log: its message's frame indices, times (s), values (SI)."""

    frames: np.ndarray
    t: np.ndarray
    v: np.ndarray
    before: np.ndarray  # [j]: how many of its frames come before frame j (j = 0..n)


@dataclass
class Plan:
    """What `Service.run_steps` needs, and what the replay reports, of the clean part of a log:
    frames [0, end) (all of it if `end` is the log's length; else `why` the rest is not)."""

    times: list[float]  # s, the step times (t0, t0 + dt, ... by repeated addition)
    health: list[int]  # InputHealth word per step
    inputs: tuple[list[float], ...]  # per input, its zero-order-hold sample per step (SI)
    frames_rx: int  # mapped frames before `end` (all accepted)
    end: int  # frames covered
    why: str = ""  # why not further ("" if the whole log)
    mapped_by_id: dict[int, int] = field(default_factory=dict)
    sources: list[_Input | None] = field(default_factory=list)  # per input
    counters: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    # per mapped E2E-protected ID: its frame indices and alive counters


class _Cut:
    """The first frame the vectorised path cannot take, and why."""

    def __init__(self, n: int) -> None:
        self.at = n
        self.why = ""

    def frame(self, j: int, why: str) -> None:
        if j < self.at:
            self.at, self.why = j, why

    def first(self, bad: np.ndarray, frames: np.ndarray, why: str) -> None:
        """Cut at the first frame of `frames` (frame indices) where `bad` is True."""
        k = np.flatnonzero(bad)
        if len(k):
            self.frame(int(frames[k[0]]), why)


def plan(svc: Service, log: LogArrays) -> Plan | str:
    """The vectorised replay of `log` through a fresh `svc` (phase lock off) up to its first
    frame the per-frame path would reject or that would raise a check, or the reason if that
    is the first frame. Does not change `svc`."""
    mapper = svc.mapper
    n = len(log)
    if n == 0:
        return "no frames"
    if svc.next_step is not None or svc.counters.frames_rx or svc.phase_lock:
        return "the service has already run (or phase lock is on)"
    if svc.input_ids & svc.output_ids:
        return "an input ID is one of canest's output IDs (spoofed)"
    t = log.t
    cut = _Cut(n)
    every = np.arange(n)
    cut.first(~(np.abs(t) <= MAX_TIME_S), every, "a time stamp that is no finite number "
                                                 "within ±MAX_TIME_S")
    if n > 1:
        cut.first(t[1:] < t[:-1], every[1:], "a frame earlier than the one before it")
    src: list[_Input | None] = [None] * N_INPUTS
    counters: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    words = (log.data.view("<u8")[:, 0] if log.data.shape[1] == 8
             and log.data.flags.c_contiguous else None)  # each payload as one integer
    entries: dict[int, Any] = mapper._by_id  # frame ID -> _Entry (codec, checker, feeds)
    for fid, entry in entries.items():
        is_fid = log.ids == fid
        sel = np.flatnonzero(is_fid)
        if not len(sel):
            continue
        codec = entry.codec
        length = codec.length
        if length > 8 or any(s.length > 62 for s in codec.layouts):
            cut.frame(int(sel[0]), f"{codec.name}: payload over 8 bytes or a signal over 62 bits")
            continue
        bad = np.flatnonzero(log.lengths[sel] != length)
        if len(bad):
            cut.frame(int(sel[bad[0]]), f"{codec.name}: a frame of the wrong length")
            if not bad[0]:
                continue
            sel = sel[:bad[0]]  # the frames before it (the rest are not taken)
            is_fid = np.zeros(n, dtype=bool)
            is_fid[sel] = True
        little = None
        if words is not None:
            little = words[sel]
            data = little.view(np.uint8).reshape(-1, 8)[:, :length]
            if length != 8:
                little = None
        else:
            data = log.data[sel, :length]
        checker = entry.checker
        if checker is not None:
            if checker.last_counter >= 0 or checker.length != length:
                cut.frame(0, f"{codec.name}: E2E checker not fresh")
            counter = _e2e_check(data, checker, sel, cut, codec.name)
            counters[fid] = (sel, counter)
        buf = _decode(data, codec.layouts, length, little)
        before = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(is_fid, out=before[1:])
        for f in entry.feeds:
            for p, bad_values, tol in f.invalid:
                x = buf[p]
                flagged = (np.zeros(len(x), dtype=bool) if bad_values else x != 0.0)
                for b in bad_values:
                    flagged |= np.abs(x - b) <= tol
                cut.first(flagged, sel, f"{codec.name}: a sample flagged invalid")
            v = np.zeros(len(sel))  # 0.0 + first signal, as the per-frame sum (signed zeros)
            for p in f.positions:
                v = v + buf[p]
            if f.sign >= 0:
                v = np.where(buf[f.sign] != 0.0, -v, v)
            src[f.index] = _Input(sel, t[sel], v * f.factor, before)
    for i in range(N_INPUTS):
        si = src[i]
        if si is not None:
            _sample_problems(svc, i, si, cut)
    for i in svc._stuck_inputs:
        _stuck_problem(svc, i, src, float(t[-1]), cut)
    j = cut.at
    if j == 0:
        return cut.why
    times = step_times(t[:j], svc.dt)
    steps = np.array(times)
    # frames taken before step k: those before the first frame with t + eps >= its time
    taken = np.searchsorted(t[:j] + ADVANCE_EPS, steps, side="left")
    health = np.zeros(len(steps), dtype=np.int64)
    inputs: list[list[float]] = []
    timeouts = mapper.timeouts
    for i in range(N_INPUTS):
        si = src[i]
        if si is None:
            inputs.append([math.nan] * len(steps))
            health |= 1 << i  # never a sample: stale throughout
            continue
        k = si.before[taken] - 1  # its last frame taken before the step (-1: none yet)
        have = k >= 0
        kk = np.maximum(k, 0)
        stamp = np.where(have, si.t[kk], -math.inf)
        inputs.append(np.where(have, si.v[kk], math.nan).tolist())
        health |= np.where(steps - stamp > timeouts[i], 1 << i, 0)
    mapped_by_id = {}
    for fid in entries:
        m = int(np.count_nonzero(log.ids[:j] == fid))
        if m:
            mapped_by_id[fid] = m
    return Plan(times=times, health=health.tolist(), inputs=tuple(inputs),
                frames_rx=sum(mapped_by_id.values()), end=j, why=cut.why,
                mapped_by_id=mapped_by_id, sources=src, counters=counters)


def hand_over(svc: Service, p: Plan) -> None:
    """After `Service.run_steps` of `p`: give `svc` the per-frame state the per-frame path has
    after frames [0, p.end) (all accepted, no check raised): each input's last sample, stamp
    and the checks' bookkeeping (last good value, low-pass, unchanged-since, the reference's
    range), the E2E checkers' counters, the last frame's time (`frames_rx` is the caller's).
    Then the per-frame path can go on from frame p.end as if it had taken every frame before."""
    from canest.frames.e2e import E2EStatus

    j = p.end
    mapper = svc.mapper
    ch = svc.checks
    last_rx = -math.inf
    for fid, (sel, counter) in p.counters.items():
        m = int(np.searchsorted(sel, j))
        if not m:
            continue
        entry = mapper._by_id[fid]
        checker: Any = entry.checker
        checker._last = int(counter[m - 1])
        delta = (int(counter[m - 1]) - int(counter[m - 2])) & 0x0F if m > 1 else 0
        entry.last_e2e = (E2EStatus.INITIAL if m == 1 else
                          E2EStatus.OK if delta == 1 else E2EStatus.OK_SOME_LOST)
    taken: list[int] = []  # samples of each input before frame j
    lps: list[list[float]] = []
    for i in range(N_INPUTS):
        si = p.sources[i]
        m = 0 if si is None else int(np.searchsorted(si.frames, j))
        taken.append(m)
        if si is None or not m:
            lps.append([])
            continue
        tl, vl = si.t[:m].tolist(), si.v[:m].tolist()
        lps.append(_low_pass(tl, vl, ch.stuck_ref_tau))
        last_rx = max(last_rx, tl[-1])
        mapper.values[i] = svc._good[i] = svc._const_val[i] = vl[-1]
        mapper.stamps[i] = svc._good_t[i] = tl[-1]
        svc._lp[i] = lps[i][-1]
        changes = np.flatnonzero(si.v[1:m] != si.v[:m - 1])
        start = int(changes[-1]) + 1 if len(changes) else 0  # the current run's first sample
        svc._const_since[i] = tl[start]
    for i in range(N_INPUTS):
        r = ch.stuck_ref[i]
        si, sr = p.sources[i], p.sources[r] if r >= 0 else None
        if r < 0 or sr is None or not taken[r]:
            continue  # no reference sample yet: the range is as it started
        updates = lps[r]
        lo, hi = math.inf, -math.inf
        if si is not None and taken[i]:
            # reset when input i last changed, to the reference's low-pass then (a reference
            # sample in the same frame counts if its input is processed first: index <= i)
            changes = np.flatnonzero(si.v[1:taken[i]] != si.v[:taken[i] - 1])
            frame = int(si.frames[int(changes[-1]) + 1 if len(changes) else 0])
            k0 = int(np.searchsorted(sr.frames[:taken[r]], frame,
                                     side="right" if r <= i else "left"))
            lo = hi = updates[k0 - 1] if k0 else math.nan
            updates = updates[k0:]
        for x in updates:
            if x < lo:
                lo = x
            if x > hi:
                hi = x
        svc._ref_lo[i], svc._ref_hi[i] = lo, hi
    svc._last_rx = last_rx  # every mapped frame carries an input: its last sample's time


def step_times(t: np.ndarray, dt: float) -> list[float]:
    """The steps `Service.advance` runs over frames at times `t` (non-decreasing, valid):
    t[0], t[0] + dt, ... by repeated addition (the same rounding), up to the last frame's
    time + ADVANCE_EPS; where a frame comes more than GAP_S after the next step, the steps
    restart at its time (`Service._skip_gap`). Only a frame more than GAP_S after the one
    before can be such a gap: the next step is within dt after every frame's time."""
    eps = ADVANCE_EPS
    out: list[float] = []
    s = float(t[0])
    gaps = (np.flatnonzero(np.diff(t) > GAP_S) + 1).tolist()
    for k in [*gaps, len(t)]:
        end = float(t[k - 1]) + eps  # the segment's last frame
        while s <= end:
            out.append(s)
            s = s + dt
        if k < len(t) and float(t[k]) - s > GAP_S:
            s = float(t[k])
    return out


def _e2e_check(data: np.ndarray, checker: Any, sel: np.ndarray, cut: _Cut, name: str
               ) -> np.ndarray:
    """Cut where the profile 2 check would reject or flag a frame of this message (a CRC
    error, a repeated or jumping alive counter); returns the alive counters."""
    by_byte = np.ascontiguousarray(data.T)
    counter = by_byte[1] & 0x0F
    crc = np.full(len(data), 0xFF, dtype=np.uint8)
    for k in range(1, data.shape[1]):
        crc = _CRC8.take(crc ^ by_byte[k])
    ids = np.array(checker._ids, dtype=np.uint8)
    crc = _CRC8.take(crc ^ ids.take(counter)) ^ np.uint8(0xFF)
    cut.first(crc != by_byte[0], sel, f"{name}: an E2E CRC error")
    step = (counter[1:].astype(np.int64) - counter[:-1]) & 0x0F
    cut.first((step < 1) | (step > checker.max_delta), sel[1:],
              f"{name}: a repeated or jumping alive counter")
    return counter


def _decode(data: np.ndarray, layouts: Sequence[Any], length: int,
            little: np.ndarray | None = None) -> list[np.ndarray]:
    """The compiled decoder's values (raw·scale + offset, same float operations) per signal.
    `little`: the payloads as little-endian integers, if already at hand."""
    # int.from_bytes(data, "little" / "big"): the payload, zero-extended to 8 bytes at its
    # most significant end, viewed as a little- / big-endian uint64
    big = None
    out = []
    for s in layouts:
        if s.big_endian:
            if big is None:
                wide = np.zeros((len(data), 8), dtype=np.uint8)
                wide[:, 8 - length:] = data
                big = wide.view(">u8")[:, 0].astype(np.uint64)
            x = big
        else:
            if little is None:
                wide = np.zeros((len(data), 8), dtype=np.uint8)
                wide[:, :length] = data
                little = wide.view("<u8")[:, 0].astype(np.uint64)
            x = little
        r = (x >> np.uint64(s.shift)) & np.uint64(s.mask)
        if s.signed:
            sign = 1 << (s.length - 1)
            raw = (r.astype(np.int64) ^ sign) - sign
            v = raw.astype(np.float64) * s.scale
        else:
            v = r.astype(np.float64) * s.scale
        if s.offset != 0.0:
            v = v + s.offset
        out.append(v)
    return out


def _sample_problems(svc: Service, i: int, si: _Input, cut: _Cut) -> None:
    """Cut where `Service._check_samples` would reject, or drop as a spike, a sample of input
    i: outside the guards' range (NaN too), or a jump by the service's rule."""
    name = INPUTS[i]
    t, v = si.t, si.v
    cut.first(~((svc._lo[i] <= v) & (v <= svc._hi[i])), si.frames,
              f"{name}: a sample outside the guards' range")
    if len(v) > 1:
        with np.errstate(over="ignore", invalid="ignore"):  # (times past a cut: no numbers)
            age = t[1:] - t[:-1]
            jump = np.abs(v[1:] - v[:-1]) > svc._jump[i] * np.maximum(age, JUMP_DT)
        cut.first((age <= svc.mapper.timeouts[i]) & jump, si.frames[1:],
                  f"{name}: a spike (the service's jump rule)")


def _stuck_problem(svc: Service, i: int, src: Sequence[_Input | None], t_end: float,
                   cut: _Cut) -> None:
    """Cut where the stuck check of input i might fire: at the frame starting the first run of
    one value that might be found stuck.

    It fires at a step `stuck_s` or more after the input's value last changed, if by then its
    reference input's low-passed value has moved over more than `stuck_move` since that change.
    Each run of one value that lasts that long (to the next change, or to `t_end`; less a
    margin for the rounding of the step times) must see its reference move less: the range is
    taken over the low-passed reference from its last sample before the change to its first
    after the run (a superset of what the check sees, so never less safe).
    """
    si = src[i]
    ch = svc.checks
    if si is None:
        return
    t, v = si.t, si.v
    change = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])  # the first sample is a change
    ends = np.r_[t[change[1:]], t_end]
    margin = STUCK_MARGIN_S + 1e-12 * abs(t_end) + ADVANCE_EPS
    long_runs = np.flatnonzero(ends - t[change] + margin >= ch.stuck_s[i])
    if not len(long_runs):
        return
    ref = ch.stuck_ref[i]
    sr = src[ref]
    if sr is None:
        return  # no reference sample ever: its range stays NaN, the check never fires
    lp = np.array(_low_pass(sr.t.tolist(), sr.v.tolist(), ch.stuck_ref_tau))
    first = si.frames[change]  # the frame of each change
    lo = np.maximum(np.searchsorted(sr.frames, first, side="left") - 1, 0)
    hi = np.r_[np.searchsorted(sr.frames, first[1:], side="right"), len(sr.frames)]
    for k in long_runs.tolist():
        if int(first[k]) >= cut.at:
            return
        seen = lp[lo[k]:max(hi[k], lo[k] + 1)]
        if float(seen.max() - seen.min()) > ch.stuck_move[i]:
            cut.frame(int(first[k]), f"{INPUTS[i]}: one value held "
                                     f"{float(ends[k] - t[change[k]]):.3g} s while "
                                     f"{INPUTS[ref]} moved (the stuck check)")
            return


def _low_pass(t: Sequence[float], v: Sequence[float], tau: float) -> list[float]:
    """`Service._check_samples`' low-pass of an input after each of its (accepted) samples."""
    out = []
    lp = math.nan
    last = -math.inf
    for tk, vk in zip(t, v, strict=True):
        a = min(1.0, (tk - last) / tau)  # inf for the first sample
        lp = vk if lp != lp else lp + a * (vk - lp)
        last = tk
        out.append(lp)
    return out
