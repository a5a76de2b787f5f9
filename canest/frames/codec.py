"""A frame codec compiled once from the DBC: bytes <-> physical values without cantools per frame.

At start-up each message is resolved by name and its signals' layouts (bit position, length,
signedness, scale, offset, [min, max]) are read from cantools once. From them, one straight-line
Python function per message and direction is generated (no loops, no dicts, no per-frame
lookups): decoding is ``int.from_bytes`` then, per signal, a shift, a mask, a sign extension and
``raw·scale + offset``; encoding is the reverse with ``round((v − offset)/scale)``, exactly
cantools' arithmetic, so both agree bit for bit (tests/unit/test_codec.py). The generated source is
kept in `MessageCodec.source` for reading; only numbers taken from the DBC are formatted into it.

Encoding never raises for a number: a finite value outside the DBC's [min, max] is clamped to
it, ±inf goes to max/min, NaN to the in-range value nearest 0, and the signal's bit is set in
the returned clamp mask (bit i = ``signal_names[i]``). If the DBC's range is wider than the raw
field, the rounded raw value is also saturated (and flagged).

E2E profile 2 (see `canest.frames.e2e`) is declared in the DBC per message by the attributes
``E2E_Profile = "P02"`` and ``E2E_DataIDList`` (16 bytes); such a message must have ``CRC``
(bits 0..7) and ``COUNTER`` (bits 8..11), which are not in `signal_names`: `encode` leaves
them 0 and `protect` / `pack` fill them.
"""

from __future__ import annotations

import difflib
import hashlib
import io
import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from canest.errors import DbcError
from canest.frames.e2e import (
    DEFAULT_MAX_DELTA,
    Profile2Checker,
    parse_data_ids,
    profile2_crc,
)

E2E_PROFILE_ATTRIBUTE = "E2E_Profile"
E2E_DATA_IDS_ATTRIBUTE = "E2E_DataIDList"
CRC_NAMES = ("CRC",)  # also accepted: "<MESSAGE>_CRC"
COUNTER_NAMES = ("COUNTER",)  # also accepted: "<MESSAGE>_COUNTER"

CAN_EFF_FLAG = 0x80000000
"""SocketCAN's flag of an extended (29-bit) ID. canest's frame paths carry an extended frame's
ID with it set (`bus_id`): an extended frame is never taken for the standard frame of the
same low bits."""
CAN_EFF_MASK = 0x1FFFFFFF


def bus_id(frame_id: int, extended: bool) -> int:
    """The ID a frame has in canest's frame paths: a standard ID as it is, an extended one
    with CAN_EFF_FLAG set."""
    return (frame_id & CAN_EFF_MASK) | CAN_EFF_FLAG if extended else frame_id


DecodeFn = Callable[[bytes | bytearray, list[float]], bool]
EncodeFn = Callable[[Sequence[float]], tuple[bytes, int]]


DBC_CACHE_SIZE = 8
"""Parsed DBCs `load_dbc` keeps in the process, the least recently used dropped first."""
_loaded: OrderedDict[tuple[str, bool], Any] = OrderedDict()


def load_dbc(path: str | Path, strict: bool = True) -> Any:
    """Load a DBC with cantools (a `cantools.database.can.Database`); DbcError if it cannot.

    The file is read whole and parsed as `cantools.database.load_file` would (cp1252, bad
    bytes replaced, universal newlines). A parsed DBC is kept in this process, keyed by a
    digest of the file's bytes and `strict`: loading the same file again (a `Service` per
    replay, many logs in one fleet worker) takes the same database without parsing, while a
    changed file is parsed afresh. Callers only read the database."""
    p, raw = read_dbc_bytes(path)
    key = (dbc_digest(raw), strict)
    db = _loaded.get(key)
    if db is not None:
        _loaded.move_to_end(key)
        return db
    db = parse_dbc(p, raw, strict)
    _loaded[key] = db
    if len(_loaded) > DBC_CACHE_SIZE:
        _loaded.popitem(last=False)
    return db


def read_dbc_bytes(path: str | Path) -> tuple[Path, bytes]:
    """The path and the bytes of a DBC file; DbcError if there is none or it cannot be read."""
    p = Path(path)
    if not p.is_file():
        raise DbcError(f"DBC file {str(p)!r}: expected an existing file, got none")
    try:
        return p, p.read_bytes()
    except OSError as err:
        raise DbcError(f"DBC file {str(p)!r}: cannot be loaded: {_load_problem(err)}") from err


def dbc_digest(raw: bytes) -> str:
    """What names a DBC's content (the in-process and the on-disk caches' key)."""
    return hashlib.blake2b(raw, digest_size=16).hexdigest()


class DbcParseError(DbcError):
    """A DBC that cantools cannot load; `problem` says why, without the path."""

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"DBC file {str(path)!r}: cannot be loaded: {problem}")
        self.problem = problem


def parse_dbc(path: Path, raw: bytes, strict: bool) -> Any:
    """Parse the bytes `raw` of the DBC file `path` with cantools (imported here: a start
    that finds its DBCs in the cache, `canest.frames.dbcache`, needs neither cantools nor
    python-can); DbcParseError if cantools cannot."""
    import cantools

    try:
        text = io.TextIOWrapper(io.BytesIO(raw), encoding="cp1252", errors="replace")
        return cantools.database.load(text, database_format="dbc", strict=strict)
    except Exception as err:  # cantools raises many types (ParseError, UnsupportedDatabaseFormat)
        raise DbcParseError(path, _load_problem(err)) from err


def _load_problem(err: Exception) -> str:
    """What went wrong loading a DBC, without quoting the file: a parse error says where
    (cantools' message quotes the line, and a mistaken path may name a password file)."""
    parse = getattr(err, "e_dbc", None) or err  # UnsupportedDatabaseFormatError wraps it
    line, column = getattr(parse, "line", None), getattr(parse, "column", None)
    if isinstance(line, int) and isinstance(column, int):
        return f"expected DBC syntax, got something else at line {line}, column {column}"
    if isinstance(err, UnicodeDecodeError):
        return f"expected text, got the byte {err.object[err.start]:#04x} at offset {err.start}"
    if isinstance(err, RecursionError | MemoryError | OverflowError):
        return f"expected a DBC file, got one cantools cannot load ({type(err).__name__})"
    text = str(err)
    return text if len(text) <= 200 else f"{text[:200]}..."


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'X'?)`` for the closest of `choices`, or ''."""
    options = list(choices)
    close = difflib.get_close_matches(name, options, n=1, cutoff=0.6)
    if not close and len(name) >= 2:  # an abbreviation: 'yaw' for 'yaw_rate'
        low = name.lower()
        close = [c for c in options if c.lower().startswith(low)][:1]
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where a signal sits in a payload and how its raw integer maps to a physical value.

    ``shift`` is the bit index of the signal's least significant bit in the integer
    ``int.from_bytes(payload, "little")`` for Intel signals, ``int.from_bytes(payload, "big")``
    for Motorola ones. physical = raw·scale + offset.
    """

    name: str
    shift: int
    length: int
    big_endian: bool
    signed: bool
    scale: float
    offset: float
    minimum: float  # physical; the DBC's [min|max], or the raw field's range when it gives none
    maximum: float
    raw_min: int
    raw_max: int
    unit: str
    choices: Mapping[int, str] = field(default_factory=dict)

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def lsb(self) -> float:
        """Quantization step |scale| (physical units); the RMS rounding error is lsb/√12."""
        return abs(self.scale)

    @classmethod
    def from_cantools(cls, sig: Any, message_length: int, message_name: str) -> SignalLayout:
        where = f"signal {message_name}.{sig.name}"
        if sig.is_float:
            raise DbcError(f"{where}: expected an integer signal, got an IEEE float one")
        if sig.is_multiplexer:
            raise DbcError(
                f"{where}: expected a plain signal (not multiplexed), got the message's "
                f"multiplexer switch"
            )
        if sig.multiplexer_ids:
            ids = ", ".join(str(k) for k in sig.multiplexer_ids)
            raise DbcError(
                f"{where}: expected a plain signal (not multiplexed), got one sent only in "
                f"the frames whose multiplexer value is {ids}"
            )
        length = int(sig.length)
        if sig.byte_order == "little_endian":
            big, shift = False, int(sig.start)
        else:
            # cantools' start is the DBC's (sawtooth) MSB bit; as a sequential index from the
            # first byte's MSB it is 8·(start//8) + 7 − start%8; the LSB then sits `length − 1`
            # further on, i.e. at bit 8n − (msb + length) of the big-endian integer.
            big = True
            msb = 8 * (sig.start // 8) + (7 - sig.start % 8)
            shift = 8 * message_length - (msb + length)
        if shift < 0 or shift + length > 8 * message_length:
            raise DbcError(f"{where}: expected inside the {message_length}-byte payload")
        if sig.is_signed:
            raw_min, raw_max = -(1 << (length - 1)), (1 << (length - 1)) - 1
        else:
            raw_min, raw_max = 0, (1 << length) - 1
        scale = float(sig.scale)
        offset = float(sig.offset)
        if scale == 0.0 or not math.isfinite(scale) or not math.isfinite(offset):
            raise DbcError(f"{where}: expected a finite non-zero scale, got {sig.scale!r}")
        p1, p2 = raw_min * scale + offset, raw_max * scale + offset
        lo = float(sig.minimum) if sig.minimum is not None else min(p1, p2)
        hi = float(sig.maximum) if sig.maximum is not None else max(p1, p2)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise DbcError(f"{where}: expected a finite [minimum|maximum], got [{lo}|{hi}]")
        if not lo <= hi:
            raise DbcError(f"{where}: expected minimum <= maximum, got [{lo}|{hi}]")
        return cls(
            name=sig.name,
            shift=shift,
            length=length,
            big_endian=big,
            signed=bool(sig.is_signed),
            scale=scale,
            offset=offset,
            minimum=lo,
            maximum=hi,
            raw_min=raw_min,
            raw_max=raw_max,
            unit=sig.unit or "",
            choices=dict(sig.choices or {}),
        )

    def nan_value(self) -> float:
        """What NaN encodes as: the in-range value nearest 0."""
        return min(max(0.0, self.minimum), self.maximum)

    def needs_raw_saturation(self) -> bool:
        """True if a value inside [minimum, maximum] can round outside the raw field."""
        ends = (
            round((self.minimum - self.offset) / self.scale),
            round((self.maximum - self.offset) / self.scale),
        )
        return not all(self.raw_min <= r <= self.raw_max for r in ends)


def _saturate(v: float, lo: float, hi: float, nan_value: float) -> float:
    """The slow path of an out-of-range value (only called when `lo <= v <= hi` failed)."""
    if v != v:  # NaN
        return nan_value
    return hi if v > hi else lo


def _gen_decode(layouts: Sequence[SignalLayout], length: int) -> str:
    lines = [
        "def decode_into(data, out):",
        f"    if len(data) != {length}:",
        "        return False",
    ]
    if any(not s.big_endian for s in layouts):
        lines.append('    xl = _from_bytes(data, "little")')
    if any(s.big_endian for s in layouts):
        lines.append('    xb = _from_bytes(data, "big")')
    for i, s in enumerate(layouts):
        x = "xb" if s.big_endian else "xl"
        lines.append(f"    r = ({x} >> {s.shift}) & {s.mask:#x}")
        if s.signed:
            sign = 1 << (s.length - 1)
            lines.append(f"    r = (r ^ {sign:#x}) - {sign:#x}")
        expr = f"r * {s.scale!r}"
        if s.offset != 0.0:
            expr += f" + {s.offset!r}"
        lines.append(f"    out[{i}] = {expr}")
    lines.append("    return True")
    return "\n".join(lines) + "\n"


def _gen_encode(layouts: Sequence[SignalLayout], length: int) -> str:
    little = any(not s.big_endian for s in layouts)
    big = any(s.big_endian for s in layouts)
    lines = ["def encode(values):", "    m = 0"]
    if little or not big:
        lines.append("    xl = 0")
    if big:
        lines.append("    xb = 0")
    for i, s in enumerate(layouts):
        bit = 1 << i
        lo, hi, nan = s.minimum, s.maximum, s.nan_value()
        x = "xb" if s.big_endian else "xl"
        lines += [
            f"    v = values[{i}]",
            f"    if not ({lo!r} <= v <= {hi!r}):",
            f"        v = _saturate(v, {lo!r}, {hi!r}, {nan!r})",
            f"        m |= {bit:#x}",
        ]
        num = "v" if s.offset == 0.0 else f"(v - {s.offset!r})"
        # cantools: raw = round((v − offset) / scale), Python's round (half to even)
        quotient = num if s.scale == 1.0 else f"{num} / {s.scale!r}"
        lines.append(f"    r = round({quotient})")
        if s.needs_raw_saturation():
            lines += [
                f"    if r > {s.raw_max}:",
                f"        r = {s.raw_max}",
                f"        m |= {bit:#x}",
                f"    elif r < {s.raw_min}:",
                f"        r = {s.raw_min}",
                f"        m |= {bit:#x}",
            ]
        lines.append(f"    {x} |= (r & {s.mask:#x}) << {s.shift}")
    if big and little:
        lines.append(
            f'    return (xl | _from_bytes(xb.to_bytes({length}, "big"), "little"))'
            f'.to_bytes({length}, "little"), m'
        )
    elif big:
        lines.append(f'    return xb.to_bytes({length}, "big"), m')
    else:
        lines.append(f'    return xl.to_bytes({length}, "little"), m')
    return "\n".join(lines) + "\n"


def _compile(source: str, fn_name: str, label: str) -> Callable[..., Any]:
    namespace: dict[str, Any] = {"_from_bytes": int.from_bytes, "_saturate": _saturate}
    exec(compile(source, f"<canest codec {label}>", "exec"), namespace)
    return cast(Callable[..., Any], namespace[fn_name])


@dataclass(frozen=True, slots=True)
class E2ESpec:
    """A message's E2E profile 2 protection, from its DBC attributes."""

    data_ids: tuple[int, ...]  # DataIDList, indexed by counter
    crc_signal: str
    counter_signal: str


def _attribute(message: Any, name: str) -> Any:
    dbc = getattr(message, "dbc", None)
    if dbc is None:
        return None
    attr = dbc.attributes.get(name)
    return None if attr is None else attr.value


def _e2e_spec(message: Any) -> E2ESpec | None:
    profile = _attribute(message, E2E_PROFILE_ATTRIBUTE)
    if not profile:
        return None
    where = f"message {message.name}"
    if profile != "P02":
        raise DbcError(f"{where}: expected {E2E_PROFILE_ATTRIBUTE} 'P02' or none, got {profile!r}")
    text = _attribute(message, E2E_DATA_IDS_ATTRIBUTE)
    if not text:
        raise DbcError(f"{where}: E2E profile P02 expects an {E2E_DATA_IDS_ATTRIBUTE} attribute")
    try:
        ids = parse_data_ids(str(text))
    except ValueError as err:
        raise DbcError(f"{where}: {E2E_DATA_IDS_ATTRIBUTE}: {err}") from None
    names = {s.name: s for s in message.signals}

    def find(candidates: tuple[str, ...], start: int, length: int) -> str:
        wanted = (*candidates, *(f"{message.name}_{c}" for c in candidates))
        for n in wanted:
            s = names.get(n)
            if s is not None:
                if (s.start, s.length, s.byte_order, s.is_signed) != (
                    start,
                    length,
                    "little_endian",
                    False,
                ):
                    raise DbcError(
                        f"{where}: E2E signal {n}: expected unsigned Intel bits "
                        f"{start}..{start + length - 1}, got start {s.start} length {s.length}"
                    )
                return n
        raise DbcError(f"{where}: E2E profile P02 expects a signal named {' or '.join(wanted)}")

    return E2ESpec(ids, find(CRC_NAMES, 0, 8), find(COUNTER_NAMES, 8, 4))


class MessageCodec:
    """Encoder/decoder of one message, compiled at construction.

    `signal_names` are the data signals (all but the E2E CRC and COUNTER), or the subset asked
    for; `decode_into` writes them in that order, `encode` reads them in that order (signals not
    in the subset, CRC and COUNTER are encoded as raw 0).
    """

    def __init__(self, message: Any, signals: Sequence[str] | None = None) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = int(message.frame_id)
        self.is_extended_id: bool = bool(message.is_extended_frame)
        self.bus_id: int = bus_id(self.frame_id, self.is_extended_id)  # as frames carry it
        self.length: int = int(message.length)
        cycle = message.cycle_time
        self.cycle_time_s: float | None = cycle / 1000.0 if cycle else None
        self.comment: str = message.comment or ""
        self.e2e: E2ESpec | None = _e2e_spec(message)
        by_name = {s.name: s for s in message.signals}
        e2e_names = () if self.e2e is None else (self.e2e.crc_signal, self.e2e.counter_signal)
        if signals is None:
            chosen = [s for s in message.signals if s.name not in e2e_names]
        else:
            chosen = []
            for n in signals:
                if n not in by_name:
                    raise DbcError(
                        f"message {self.name}: expected a signal {n!r}, got none"
                        f"{did_you_mean(n, by_name)}; signals: {', '.join(by_name)}"
                    )
                chosen.append(by_name[n])
        self.layouts: tuple[SignalLayout, ...] = tuple(
            SignalLayout.from_cantools(s, self.length, self.name) for s in chosen
        )
        self.signal_names: tuple[str, ...] = tuple(s.name for s in self.layouts)
        self._index = {n: i for i, n in enumerate(self.signal_names)}
        dec_src = _gen_decode(self.layouts, self.length)
        enc_src = _gen_encode(self.layouts, self.length)
        self.source: str = dec_src + "\n\n" + enc_src
        self.decode_into: DecodeFn = cast(DecodeFn, _compile(dec_src, "decode_into", self.name))
        """`decode_into(data, out) -> bool`: write the physical values into out[0..n-1];
        False (out untouched) if len(data) is not the message's length."""
        self.encode: EncodeFn = cast(EncodeFn, _compile(enc_src, "encode", self.name))
        """`encode(values) -> (payload, clamp_mask)`: values in `signal_names` order."""
        self._data_ids: tuple[int, ...] = () if self.e2e is None else self.e2e.data_ids

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, {self.frame_id:#x}, {self.signal_names})"

    def index(self, name: str) -> int:
        """Position of signal `name` in `signal_names` (start-up use); DbcError if absent."""
        try:
            return self._index[name]
        except KeyError:
            raise DbcError(
                f"message {self.name}: expected one of {', '.join(self.signal_names)}, "
                f"got {name!r}{did_you_mean(name, self.signal_names)}"
            ) from None

    def signal(self, name: str) -> SignalLayout:
        return self.layouts[self.index(name)]

    def new_buffer(self) -> list[float]:
        """A list the size of `signal_names`, for `decode_into`."""
        return [0.0] * len(self.signal_names)

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Convenience (not for the hot path): name -> value, plus the E2E CRC and COUNTER."""
        out = self.new_buffer()
        if not self.decode_into(data, out):
            raise ValueError(f"message {self.name}: expected {self.length} bytes, got {len(data)}")
        values = dict(zip(self.signal_names, out, strict=True))
        if self.e2e is not None:
            values[self.e2e.crc_signal] = float(data[0])
            values[self.e2e.counter_signal] = float(data[1] & 0x0F)
        return values

    def encode_dict(self, values: Mapping[str, float]) -> tuple[bytes, int]:
        """Convenience: `encode` from a name -> value mapping (missing names: KeyError)."""
        return self.encode([values[n] for n in self.signal_names])

    def protect(self, payload: bytes | bytearray, counter: int) -> bytes:
        """Set COUNTER (low nibble of byte 1) to counter mod 16, then the profile 2 CRC."""
        if self.e2e is None:
            raise DbcError(f"message {self.name}: not E2E protected (no {E2E_PROFILE_ATTRIBUTE})")
        buf = bytearray(payload)
        c = counter & 0x0F
        buf[1] = (buf[1] & 0xF0) | c
        buf[0] = profile2_crc(buf, self._data_ids[c])
        return bytes(buf)

    def pack(self, values: Sequence[float], counter: int) -> tuple[bytes, int]:
        """`encode` then `protect`: the payload to send and the clamp mask."""
        payload, clamped = self.encode(values)
        return self.protect(payload, counter), clamped

    def checker(self, max_delta: int = DEFAULT_MAX_DELTA) -> Profile2Checker:
        """A receiver-side E2E checker for this message."""
        if self.e2e is None:
            raise DbcError(f"message {self.name}: not E2E protected (no {E2E_PROFILE_ATTRIBUTE})")
        return Profile2Checker(self._data_ids, self.length, max_delta)


class Codec:
    """The messages of a DBC that canest uses, compiled once; look them up by name or frame ID."""

    def __init__(self, db: Any, names: Iterable[str] | None = None) -> None:
        self.db = db
        by_name = {m.name: m for m in db.messages}
        wanted = list(by_name) if names is None else list(names)
        self._by_name: dict[str, MessageCodec] = {}
        for n in wanted:
            msg = by_name.get(n)
            if msg is None:
                raise DbcError(
                    f"expected a message named {n!r} in the DBC, got none{did_you_mean(n, by_name)}"
                )
            self._by_name[n] = MessageCodec(msg)
        self.by_frame_id: dict[int, MessageCodec] = {c.frame_id: c for c in self._by_name.values()}

    @classmethod
    def load(cls, path: str | Path, names: Iterable[str] | None = None) -> Codec:
        return cls(load_dbc(path), names)

    def __getitem__(self, name: str) -> MessageCodec:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(
                f"expected one of the compiled messages {', '.join(self._by_name)}, got {name!r}"
                f"{did_you_mean(name, self._by_name)}"
            ) from None

    def __iter__(self) -> Iterator[MessageCodec]:
        return iter(self._by_name.values())

    def __len__(self) -> int:
        return len(self._by_name)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name
