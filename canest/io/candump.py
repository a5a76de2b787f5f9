"""candump text (``candump -L``), the one place canest reads and writes it.

    (1533201287.000013) can0 2C1#0014DF14BBCA3A91        a line: (TIME) IFACE ID#DATA [R|T]

`CandumpLines` holds the line rules, as `can.LogReader` reads candump logs: an ID of more than 3
digits is an extended one (carried with CAN_EFF_FLAG set, `canest.frames.codec.bus_id`); CAN FD
``ID##FDATA`` frames are taken; remote frames (``ID#R``) and error frames are skipped and
counted; any other line is a ValueError naming its line number, never quoting it.

`CandumpBlocks` reads a log (``.log``, ``.log.gz``) CHUNK_BYTES of text at a time and gives
each block of whole lines as `FrameArrays`: parsed with numpy column by column where every line
has the usual shape (`parse_candump`), else line by line by `CandumpLines` (a block with
anything a byte scan could read differently from Python's text-mode lines: ``\r``, tabs,
non-ASCII). Memory is bounded by the block, whatever the length of the log. `CandumpReader`
gives the same frames one by one. `CandumpWriter` writes frames as candump lines.
"""

from __future__ import annotations

import gzip
import logging
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from canest.errors import CanestError
from canest.frames.codec import CAN_EFF_FLAG, CAN_EFF_MASK, bus_id
from canest.io.frames import (
    CAN_ERR_BUSERROR,
    CAN_ERR_FLAG,
    Frame,
    FrameArrays,
    LogDamage,
    frames_to_arrays,
)

log = logging.getLogger(__name__)

MAX_LINE_CHARS = 512
"""Longest candump line (a CAN FD frame of 64 bytes is under 200 characters); a longer one is
not a frame."""
MAX_PAYLOAD = 64
"""Bytes: a CAN FD frame's most; a longer payload in a log is not a frame."""
CHUNK_BYTES = 1 << 20
"""Bytes of text read per block (a block ends at the last whole line in it): the parse takes
about 10 times as much memory for a moment, the steps of a block a few MiB."""
MAX_TEMPLATES = 4  # line shapes tried per line length before the rest go line by line
MAX_EXACT_INT = 1 << 53  # a timestamp's digits as an integer below this convert exactly


_HEX = np.full(256, 255, dtype=np.uint8)
for _k, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _k
for _k, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _k
_pairs = np.arange(1 << 16)
_HEX2 = np.where(
    (_HEX[_pairs & 0xFF] < 16) & (_HEX[_pairs >> 8] < 16),
    _HEX[_pairs & 0xFF].astype(np.uint16) * 16 + _HEX[_pairs >> 8],
    0xFFFF,
).astype(np.uint16)
del _pairs, _k, _c
"""Two hex digits read as a little-endian uint16 (first digit low) -> their byte; 0xFFFF if
either is not a hex digit."""


# --- a block of text as arrays ------------------------------------------------------------------


def parse_candump(raw: bytes) -> FrameArrays | None:
    """The frames `CandumpLines` reads from this text (lines of Python's text mode), as arrays.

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
                    return FrameArrays(
                        t=t,
                        ids=_bus_ids(ident, extended),
                        lengths=np.full(len(t), payload.shape[1]),
                        data=payload,
                    )
    return _parse_lines(raw, buf)


def _parse_lines(raw: bytes, buf: np.ndarray) -> FrameArrays | None:
    """`parse_candump` of lines of any sizes and shapes (grouped by size, then by shape)."""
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
        # (an int32 index per byte: a block is far below 2 GiB)
        lines = buf[starts[rows, None].astype(np.int32) + np.arange(size, dtype=np.int32)]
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
                got = list(reader.frames((text[starts_l[r] : ends_l[r]],)))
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
        full[idx, : payload.shape[1]] = payload
    for r, d in odd_frames:
        full[r, : len(d)] = np.frombuffer(d, dtype=np.uint8)
    return FrameArrays(
        t=t_all[keep],
        ids=id_all[keep],
        lengths=len_all[keep],
        data=full[keep],
        skipped=int(np.count_nonzero(kind == 2)),
    )


def _bus_ids(ident: np.ndarray, extended: bool) -> np.ndarray:
    """`canest.frames.codec.bus_id` of the IDs as written (an extended one: CAN_EFF_FLAG)."""
    return (ident & CAN_EFF_MASK) | CAN_EFF_FLAG if extended else ident


def _parse_shape(
    lines: np.ndarray, first: bytes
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
    checks = [
        lines[:, 0] == 40,
        lines[:, s1 - 1] == 41,
        lines[:, s1] == 32,
        lines[:, s2] == 32,
        lines[:, h] == 35,
    ]
    if len(tokens) == 4:
        f = lines[:, d1 + 1]
        checks += [lines[:, d1] == 32, (f == 82) | (f == 84) | (f == 114) | (f == 116)]
    # the interface: printable, no space (33..126)
    blocks = [(lines[:, s1 + 1 : s2] - np.uint8(33)) <= 93]
    # the time stamp: its digits as one integer (a float product: exact, every partial sum
    # an integer below 2^53), then one correctly rounded division: float()'s value
    dig = lines[:, 1 : s1 - 1] - np.uint8(48)
    if dot >= 0:
        checks.append(lines[:, dot + 1] == 46)
        blocks += [dig[:, :dot] < 10, dig[:, dot + 1 :] < 10]
    else:
        blocks.append(dig < 10)
    weights = np.array(
        [
            0.0 if k == dot else 10.0 ** (n_digits - 1 - k + (dot >= 0 and k > dot))
            for k in range(len(digits))
        ]
    )
    num = np.einsum("ij,j->i", dig, weights)
    checks.append(num < MAX_EXACT_INT)
    frac = 0 if dot < 0 else len(digits) - dot - 1
    t = num / (10.0**frac) if frac else num
    nib = _HEX.take(lines[:, s2 + 1 : h])
    pairs = _HEX2.take(np.ascontiguousarray(lines[:, d0:d1]).view("<u2"))
    blocks += [nib < 16, pairs < 256]
    ok: np.ndarray | None = None
    if not (all(np.all(c) for c in checks) and all(np.all(b) for b in blocks)):
        ok = np.logical_and.reduce(checks)
        for b in blocks:
            if b.shape[1]:
                ok &= np.all(b, axis=1)
    ident_v = (nib.astype(np.float64) @ (16.0 ** np.arange(nib.shape[1] - 1, -1, -1))).astype(
        np.int64
    )
    payload_b = pairs.astype(np.uint8)
    extended = len(ident) > 3
    if ok is None:
        return None, t, ident_v, payload_b, extended
    return ok, t[ok], ident_v[ok], payload_b[ok], extended


# --- the line rules -----------------------------------------------------------------------------


def is_candump_log(path: Path) -> bool:
    """A candump (`candump -L`) log by its name: ``.log`` or ``.log.gz``."""
    suffixes = [x.lower() for x in path.suffixes[-2:]]
    return suffixes[-1:] == [".log"] or suffixes == [".log", ".gz"]


class CandumpLines:
    """The candump line rules, as `can.LogReader` reads them (`frames`; `skipped` counts).

    Lines ``(ts) iface ID#DATA`` (optionally `` R``/`` T`` at the end); an ID of more than 3
    digits is an extended one (candump's and LogReader's rule), carried with CAN_EFF_FLAG set
    (`canest.frames.codec.bus_id`: never the standard frame of the same low bits); CAN FD
    ``ID##FDATA`` frames are taken; remote frames (``ID#R``) and error frames (CAN_ERR_FLAG with
    CAN_ERR_BUSERROR, LogReader's rule) are skipped and counted in `skipped`. Yields `Frame`
    tuples (Message None). A line of another shape, or longer than MAX_LINE_CHARS, is a
    ValueError naming its line number (`line`) and what was expected, never quoting it.
    """

    def __init__(self, lenient: bool = False) -> None:
        self.skipped = 0
        self.line = 0  # lines read
        self.good = 0  # lines read as frames (data frames and the skipped ones)
        self.lenient = lenient
        self.damage = LogDamage()

    def frames(self, lines: Iterable[str]) -> Iterator[Frame]:
        """The data frames of these lines. A line no candump line is a ValueError; if
        `lenient`, only before the first frame: after it, it is left out and counted in
        `damage` (a log cut mid-line, a damaged stretch), the rest read on."""
        for line in lines:
            self.line += 1
            try:
                frame = self._frame(line)
            except ValueError as err:
                if not (self.lenient and self.good):
                    raise
                self.damage.add(str(err))
                continue
            if frame is not None:
                yield frame

    def bad_line(self, why: str) -> None:
        """A line read elsewhere that is no candump line (`why`: "line N: expected ..."):
        a ValueError before the first frame, else counted in `damage` (as `frames`)."""
        if not (self.lenient and self.good):
            raise ValueError(why)
        self.damage.add(why)

    def _frame(self, line: str) -> Frame | None:
        """The frame of one line (None: a blank line, or an error or remote frame skipped)."""
        if len(line.rstrip("\r\n")) > MAX_LINE_CHARS:
            raise ValueError(
                f"line {self.line}: expected a candump line of at most "
                f"{MAX_LINE_CHARS} characters, got a longer one"
            )
        parts = line.split()
        n = len(parts)
        if n != 3:
            if n == 0:
                return None
            if n != 4 or parts[3].lower() not in ("r", "t"):
                raise ValueError(
                    f"line {self.line}: expected a candump line "
                    f"'(TIME) IFACE ID#DATA', got {n} fields"
                )
        ident, sep, data = parts[2].partition("#")
        if not sep:
            raise ValueError(f"line {self.line}: expected a frame ID#DATA, got no '#'")
        can_id = _number(ident, 16) if 1 <= len(ident) <= 8 else None
        if can_id is None:
            raise ValueError(f"line {self.line}: expected a frame ID of 1 to 8 hex digits")
        stamp = parts[0]
        t = _number(stamp[1:-1]) if stamp[:1] == "(" and stamp[-1:] == ")" else None
        if t is None:
            raise ValueError(f"line {self.line}: expected a time stamp '(SECONDS)'")
        if data[:1] == "#":  # CAN FD: ##<flags><data>
            data = data[2:]
        if data[:1] in ("R", "r") or (can_id & CAN_ERR_FLAG and can_id & CAN_ERR_BUSERROR):
            self.skipped += 1
            self.good += 1
            return None
        if len(data) > 2 * MAX_PAYLOAD:
            raise ValueError(
                f"line {self.line}: expected at most {MAX_PAYLOAD} data bytes, got {len(data) // 2}"
            )
        try:
            payload = bytes.fromhex(data)
        except ValueError:
            raise ValueError(
                f"line {self.line}: expected the data as pairs of hex digits"
            ) from None
        self.good += 1
        return t, bus_id(can_id, len(ident) > 3), payload, None


def _number(text: str, base: int = 0) -> Any:
    """int(text, base) (base > 0) or float(text); None if it is not one."""
    try:
        return int(text, base) if base else float(text)
    except ValueError:
        return None


# --- a log, block by block -----------------------------------------------------------------------


class CandumpBlocks:
    """A candump ``.log`` / ``.log.gz`` as `FrameArrays` blocks of at most `chunk_bytes` of text
    (each ends at a line's end), in order: the frames `CandumpLines` reads, with its line
    numbers in any error. Iterate it once; `skipped` counts the error and remote frames left
    out, `lines` the lines read, `tell()` the position in the file (compressed, for a .gz);
    `close()` closes the file (done at the end of the iteration).

    A line no candump line, or a compressed stream that ends early or is corrupt (a recorder
    killed mid-write), before the first frame: a ValueError (the line's), the gzip error
    (EOFError, zlib.error, gzip.BadGzipFile) or OSError propagates. After it: the frames read
    are given, the rest read on (past a bad line) or given up (the stream), and the damage
    counted in `damage`, with a warning naming the file and the line at the end."""

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES) -> None:
        self.path = Path(path)
        self.chunk_bytes = max(int(chunk_bytes), 2 * (MAX_LINE_CHARS + 2))
        self.rules = CandumpLines(lenient=True)
        self.parsed_blocks = 0  # blocks read by the array parser
        self.line_blocks = 0  # blocks read line by line (`CandumpLines`)
        self._raw: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 (closed by close())
        self._gz = "".join(self.path.suffixes[-2:]).lower() == ".log.gz"
        self._file: Any = gzip.GzipFile(fileobj=self._raw, mode="rb") if self._gz else self._raw
        self._broken: Exception | None = None  # the compressed stream's error, once met

    @property
    def skipped(self) -> int:
        return self.rules.skipped

    @property
    def lines(self) -> int:
        return self.rules.line

    @property
    def damage(self) -> LogDamage:
        """The lines left out (after the first frame: `CandumpLines`), and a broken stream."""
        return self.rules.damage

    def tell(self) -> int:
        return self._raw.tell()

    def close(self) -> None:
        self._file.close()
        self._raw.close()

    def _read(self) -> bytes:
        """Up to chunk_bytes of text; of a .gz, what decompresses before an error (kept in
        `_broken`) too."""
        if not self._gz:
            return bytes(self._file.read(self.chunk_bytes))
        parts: list[bytes] = []
        n = 0
        while n < self.chunk_bytes and self._broken is None:
            try:
                got = self._file.read1(self.chunk_bytes - n)
            except (EOFError, zlib.error, gzip.BadGzipFile) as err:
                self._broken = err
                break
            if not got:
                break
            parts.append(got)
            n += len(got)
        return b"".join(parts)

    def __iter__(self) -> Iterator[FrameArrays]:
        try:
            pending = b""
            skip_line = False  # in an over-long line left out: up to its newline
            while data := self._read():
                if skip_line:
                    nl = data.find(b"\n")
                    if nl < 0:
                        continue
                    data, skip_line = data[nl + 1 :], False
                buf = pending + data if pending else data
                cut = buf.rfind(b"\n") + 1
                if not cut:
                    if len(buf) > MAX_LINE_CHARS + 1:  # longer than any candump line
                        self.rules.line += 1
                        self.rules.bad_line(
                            f"line {self.rules.line}: expected a candump line of at most "
                            f"{MAX_LINE_CHARS} characters, got a longer one"
                        )
                        pending, skip_line = b"", True
                        continue
                    pending = buf
                    continue
                pending = buf[cut:]
                yield self._block(buf[:cut])
            if self._broken is not None:
                if not self.rules.good:
                    raise self._broken
                what = "ends early" if isinstance(self._broken, EOFError) else "is corrupt"
                if pending and not skip_line:  # the line the stream's end cut: no frame
                    self.rules.line += 1
                    self.rules.damage.add(
                        f"line {self.rules.line}: expected a whole line, got one cut short "
                        f"(the compressed log {what})"
                    )
                else:
                    self.rules.damage.add(
                        f"after line {self.rules.line}: expected the rest of the compressed "
                        f"log, got none (it {what})"
                    )
            elif pending and not skip_line:
                yield self._block(pending)  # the last line, without its newline
            if self.rules.damage.left_out:
                log.warning("%s", self.rules.damage.text(self.path))
        finally:
            self.close()

    def _block(self, raw: bytes) -> FrameArrays:
        got = parse_candump(raw)
        if got is None:
            self.line_blocks += 1
            return self._by_line(raw)
        self.parsed_blocks += 1
        self.rules.line += raw.count(b"\n") + (not raw.endswith(b"\n"))
        self.rules.skipped += got.skipped
        self.rules.good += len(got) + got.skipped
        return got

    def _by_line(self, raw: bytes) -> FrameArrays:
        before = self.rules.skipped
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            text = None
        if text is not None:
            frames = list(self.rules.frames(_text_lines(text)))
        else:  # line by line: a line of bytes no UTF-8 is that line's damage
            frames = []
            for line in _text_lines(raw.decode("latin-1")):
                try:
                    one = line.encode("latin-1").decode("utf-8")
                except UnicodeDecodeError:
                    self.rules.line += 1
                    self.rules.bad_line(
                        f"line {self.rules.line}: expected text (UTF-8), got other bytes"
                    )
                    continue
                frames.extend(self.rules.frames((one,)))
        return frames_to_arrays(frames, self.rules.skipped - before)


def _text_lines(text: str) -> list[str]:
    """The lines Python's text mode reads (universal newlines: \\n, \\r, \\r\\n, each read
    as \\n)."""
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    last = lines.pop()
    out = [line + "\n" for line in lines]
    if last:
        out.append(last)
    return out


class CandumpReader:
    """A candump log frame by frame (`Frame` tuples, Message None): `CandumpBlocks` unpacked.
    `skipped`, `line` and `stop()` as `can.LogReader`-style readers have them."""

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES) -> None:
        self.blocks = CandumpBlocks(path, chunk_bytes)

    @property
    def skipped(self) -> int:
        return self.blocks.skipped

    @property
    def line(self) -> int:
        return self.blocks.lines

    @property
    def damage(self) -> LogDamage:
        return self.blocks.damage

    def tell(self) -> int:
        return self.blocks.tell()

    def __iter__(self) -> Iterator[Frame]:
        for b in self.blocks:
            data = b.data
            for k, (t, fid, n) in enumerate(
                zip(b.t.tolist(), b.ids.tolist(), b.lengths.tolist(), strict=True)
            ):
                yield t, fid, data[k, :n].tobytes(), None

    def stop(self) -> None:
        self.blocks.close()


# --- writing --------------------------------------------------------------------------------------


class CandumpWriter:
    """Frames to a candump ``-L`` log (``(t) CHANNEL ID#DATA`` lines; ``.gz``: gzipped), the
    format `replay` reads fastest: a `Sink`, and what ``canest emulate --log`` and
    ``canest demo --log`` write without any CAN."""

    def __init__(self, path: str | Path, channel: str = "can0") -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if "".join(self.path.suffixes[-2:]).lower().endswith(".gz"):
                self.file: IO[str] = gzip.open(self.path, "wt", encoding="ascii")  # noqa: SIM115
            else:
                self.file = open(self.path, "w", encoding="ascii")  # noqa: SIM115 (close())
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err.strerror or err}") from err
        self.channel = channel
        self.frames = 0

    def __call__(self, t: float, frame_id: int, data: bytes) -> None:
        ident = f"{frame_id & 0x1FFFFFFF:08X}" if frame_id & 0x80000000 else f"{frame_id:03X}"
        try:
            self.file.write(f"({t:.6f}) {self.channel} {ident}#{data.hex().upper()}\n")
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err.strerror or err}") from err
        self.frames += 1

    def close(self) -> None:
        try:
            self.file.close()
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err.strerror or err}") from err

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
