"""The DBCs a service reads, as plain data, kept in the user's cache directory.

A service reads of a DBC only what its frames are: each message's name, ID, length, cycle
time, comment, senders and attributes (the E2E ones), and each signal's layout, scaling,
range, unit and value table. `load` parses the file with cantools once and writes that, as
JSON, to the cache directory, in a file named by the digest of the DBC's bytes, the
strictness of the load and the installed cantools (another version may read a DBC
otherwise). A later start (a `canest replay`, a fleet worker) reads the JSON instead: neither
cantools nor python-can is imported, and nothing is parsed (on the RAV4 replay about a fifth
of the whole process, BENCHMARKS.md).

Safe against a changed file: the key is the content, so an edited DBC (whatever its time
stamps) is parsed afresh. A cache file that cannot be read, or is not what this version
writes, is ignored and rewritten; one that cannot be written is left (the load still works).
Nothing but data is read back (JSON, no pickle). The result is the same `Database` whether
it came from the cache or from cantools: both paths build it from the same plain data, so a
service behaves alike on a first and a later start. A DBC that cantools refuses (strictly) is
kept too, as its one-line reason, so that `dbc.strict` unset warns alike each time.

The folder (`cache_dir()`, as the plant cache's, `canest.sim.truth`): $CANEST_DBC_CACHE, else
$XDG_CACHE_HOME/canest/dbc, else ~/.cache/canest/dbc; `CANEST_DBC_CACHE=off` (or empty) turns
it off. In the process, the last DBC_KEPT databases are kept as well.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canest.frames.codec import DbcParseError, dbc_digest, parse_dbc, read_dbc_bytes

CACHE_ENV = "CANEST_DBC_CACHE"
"""The cache folder ("off", "0", "none" or empty: none on disk)."""
FORMAT = 1
"""The version of the cache files' layout: a file of another is ignored."""
DBC_KEPT = 8
"""Databases kept in the process, the least recently used dropped first."""
_kept: OrderedDict[tuple[str, bool], Database] = OrderedDict()


@dataclass(frozen=True, slots=True)
class Signal:
    """What canest reads of a DBC signal (cantools' names and meanings)."""

    name: str
    start: int
    length: int
    byte_order: str  # "little_endian" (Intel) or "big_endian" (Motorola)
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str | None
    choices: dict[int, str] | None
    is_multiplexer: bool
    multiplexer_ids: list[int] | None


@dataclass(frozen=True, slots=True)
class Attribute:
    """A DBC attribute's value (as cantools', `.value`)."""

    value: Any


@dataclass(frozen=True, slots=True)
class DbcSpecifics:
    """A message's DBC attributes by name (as cantools' `message.dbc`)."""

    attributes: dict[str, Attribute]


@dataclass(frozen=True, slots=True)
class Message:
    """What canest reads of a DBC message (cantools' names and meanings)."""

    name: str
    frame_id: int
    is_extended_frame: bool
    length: int
    cycle_time: int | None
    comment: str | None
    senders: list[str]
    signals: list[Signal]
    dbc: DbcSpecifics
    _by_name: dict[str, Signal] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._by_name.update((s.name, s) for s in self.signals)

    def get_signal_by_name(self, name: str) -> Signal:
        return self._by_name[name]


@dataclass(frozen=True, slots=True)
class Database:
    """A DBC's messages, as canest reads them (the part of cantools' `Database` it uses)."""

    messages: list[Message]
    _by_name: dict[str, Message] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._by_name.update((m.name, m) for m in self.messages)

    def get_message_by_name(self, name: str) -> Message:
        return self._by_name[name]

    def __iter__(self) -> Iterator[Message]:
        return iter(self.messages)


def load(path: str | Path, strict: bool = True) -> Database:
    """The DBC at `path` as a `Database` (module docstring); DbcError if it cannot be loaded
    (`strict`: as cantools' strict loading)."""
    p, raw = read_dbc_bytes(path)
    key = (dbc_digest(raw), strict)
    db = _kept.get(key)
    if db is None:
        db = _from_cache_or_dbc(p, raw, key)
        _kept[key] = db
        if len(_kept) > DBC_KEPT:
            _kept.popitem(last=False)
    else:
        _kept.move_to_end(key)
    return db


def cache_dir() -> Path | None:
    """Where the DBCs are kept on disk (module docstring), or None."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "canest" / "dbc"


def _from_cache_or_dbc(path: Path, raw: bytes, key: tuple[str, bool]) -> Database:
    folder = cache_dir()
    file = None
    if folder is not None:
        file = folder / f"{key[0]}-{'strict' if key[1] else 'lax'}-{_cantools_stamp()}.json"
    data = _read(file)
    if data is not None:
        try:
            return _result(path, data)
        except (KeyError, TypeError, ValueError, AttributeError):
            pass  # a damaged cache file: parsed again, and rewritten
    try:
        data = {"messages": [_plain_message(m) for m in parse_dbc(path, raw, key[1]).messages]}
    except DbcParseError as err:
        data = {"error": err.problem}
    _write(file, data)
    return _result(path, data)


def _result(path: Path, data: dict[str, Any]) -> Database:
    """The database of a cache file's data, or the DbcParseError it keeps."""
    if "error" in data:
        raise DbcParseError(path, str(data["error"]))
    return _database(data)


def _cantools_stamp() -> str:
    """What tells the installed cantools from another (its module file's size and time), found
    without importing it."""
    from importlib.util import find_spec

    spec = find_spec("cantools")
    try:
        st = os.stat(spec.origin) if spec is not None and spec.origin else None
    except OSError:
        st = None
    text = "none" if st is None else f"{st.st_size}:{st.st_mtime_ns}"
    return dbc_digest(text.encode())[:8]


def _read(file: Path | None) -> dict[str, Any] | None:
    """A cache file's data, or None (none, unreadable, or of another format)."""
    if file is None:
        return None
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        return None
    if not (isinstance(data.get("messages"), list) or isinstance(data.get("error"), str)):
        return None
    return data


def _write(file: Path | None, data: dict[str, Any]) -> None:
    """Write a cache file whole (a temporary file renamed onto it), or leave it."""
    if file is None:
        return
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=file.parent, prefix=".", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump({"format": FORMAT, **data}, f, separators=(",", ":"))
            os.replace(tmp, file)
        except BaseException:
            os.unlink(tmp)
            raise
    except (OSError, TypeError, ValueError):
        pass  # a cache that cannot be written: the DBC is parsed again next time


def _plain_message(m: Any) -> dict[str, Any]:
    """The part of a cantools message canest reads, as JSON-able data."""
    attrs = {}
    dbc = getattr(m, "dbc", None)
    for name, attr in dbc.attributes.items() if dbc is not None else ():
        if isinstance(attr.value, str | int | float):
            attrs[name] = attr.value
    return {
        "name": m.name,
        "frame_id": int(m.frame_id),
        "is_extended_frame": bool(m.is_extended_frame),
        "length": int(m.length),
        "cycle_time": m.cycle_time,
        "comment": m.comment if isinstance(m.comment, str) else None,
        "senders": [str(s) for s in (m.senders or [])],
        "attributes": attrs,
        "signals": [_plain_signal(s) for s in m.signals],
    }


def _plain_signal(s: Any) -> dict[str, Any]:
    return {
        "name": s.name,
        "start": int(s.start),
        "length": int(s.length),
        "byte_order": s.byte_order,
        "is_signed": bool(s.is_signed),
        "is_float": bool(s.is_float),
        "scale": s.scale,
        "offset": s.offset,
        "minimum": s.minimum,
        "maximum": s.maximum,
        "unit": s.unit,
        "choices": None if s.choices is None else [[int(k), str(v)] for k, v in s.choices.items()],
        "is_multiplexer": bool(s.is_multiplexer),
        "multiplexer_ids": None if s.multiplexer_ids is None else list(s.multiplexer_ids),
    }


def _database(data: dict[str, Any]) -> Database:
    return Database(
        [
            Message(
                name=m["name"],
                frame_id=m["frame_id"],
                is_extended_frame=m["is_extended_frame"],
                length=m["length"],
                cycle_time=m["cycle_time"],
                comment=m["comment"],
                senders=m["senders"],
                signals=[_signal(s) for s in m["signals"]],
                dbc=DbcSpecifics({k: Attribute(v) for k, v in m["attributes"].items()}),
            )
            for m in data["messages"]
        ]
    )


def _signal(s: dict[str, Any]) -> Signal:
    choices = s["choices"]
    return Signal(
        name=s["name"],
        start=s["start"],
        length=s["length"],
        byte_order=s["byte_order"],
        is_signed=s["is_signed"],
        is_float=s["is_float"],
        scale=s["scale"],
        offset=s["offset"],
        minimum=s["minimum"],
        maximum=s["maximum"],
        unit=s["unit"],
        choices=None if choices is None else {int(k): str(v) for k, v in choices},
        is_multiplexer=s["is_multiplexer"],
        multiplexer_ids=s["multiplexer_ids"],
    )
