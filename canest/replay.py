"""Replay a recorded CAN log through the service, as fast as the machine allows.

    log file ──> read_log ──> Service.receive(id, data, t) ──> estimate frames ──> sink
                              Service.advance(t) before each frame (the recorded clock)

Any format python-can reads (`can.LogReader`: candump ``.log``, ``.asc``, ``.blf``, ``.trc``,
each also ``.gz``; candump ``.log``/``.log.gz`` are read by canest's own `CandumpReader`: the
same frames, several times faster). A candump log is replayed by the vectorised path of
`canest.fastreplay` as far as it is clean (every mapped frame accepted, no input check raised),
then frame by frame from its first unclean frame on: the same results as frame by frame
throughout (`exact=True`, ``--exact`` or $CANEST_REPLAY_EXACT: always frame by frame). The
recorded timestamps are the service's clock: before
each frame at time t the steps due up to t run (``advance(t)``), then the frame is taken
(``receive``), so a step uses the latest sample of each input recorded before it (zero-order
hold, as live). The schedule is anchored at the first frame: steps at t0, t0 + dt, ...; phase
lock is off.

Outputs: a `ReplayTrace` (one row per estimate frame, i.e. per step when the state frame's cycle
is at most dt) with the estimates, the status and input-health words and the mapped inputs;
optionally every estimate frame to a sink (a `can.Logger`: candump ``.log``, ``.asc``, ``.blf``
by the suffix) and a CSV of the trace. `--realtime` paces the replay by the recorded times and
sends the recorded frames and the estimates onto a bus, like canplayer.

Vehicle profiles: ``canest/data/vehicles/NAME.yaml`` (`vehicle_names`); a profile names the
vehicle DBC it needs (``dbc.vehicle``) but canest does not ship it: it is found next to the
YAML, in a folder of ``CANEST_DBC_PATH``, or given explicitly (``--vehicle-dbc``).
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from canest import fastreplay
from canest.config import Config, default_config_path, parse_config, read_yaml
from canest.core.status import InputHealth, Status
from canest.errors import CanestError, ConfigError
from canest.fastreplay import MAX_LINE_CHARS
from canest.frames.codec import bus_id, did_you_mean
from canest.frames.mapping import INPUTS
from canest.service import (
    ADVANCE_EPS,
    CAN_ERR_BUSERROR,
    CAN_ERR_FLAG,
    GAP_S,
    MAX_TIME_S,
    Service,
)

DBC_PATH_ENV = "CANEST_DBC_PATH"
"""Folders (os.pathsep-separated) searched for a vehicle DBC that is not next to its YAML."""

Sink = Callable[[float, int, bytes], None]  # (t s, frame id, payload) of each estimate frame
Progress = Callable[[int, int], None]

MAX_PAYLOAD = 64
"""Bytes: a CAN FD frame's most; a longer payload in a log is not a frame."""
SEND_TIMEOUT_S = 0.05  # s a real-time send may wait for room in the bus's queue
PROGRESS_EVERY = 512  # frames between progress reports (a file position read each)
EXACT_ENV = "CANEST_REPLAY_EXACT"
"""Set (not "0"): `replay` always takes the per-frame path (as `exact=True`, `--exact`)."""


# --- vehicle profiles ---------------------------------------------------------------------------


def vehicles_dir() -> Path:
    """The packaged vehicle profiles, ``canest/data/vehicles``."""
    return Path(str(resources.files("canest").joinpath("data", "vehicles")))


def vehicle_names() -> list[str]:
    """Names of the packaged vehicle profiles (``--vehicle NAME``)."""
    return sorted(p.stem for p in vehicles_dir().glob("*.yaml"))


def vehicle_profile_path(name: str) -> Path:
    """The YAML of a packaged profile; ConfigError naming the choices if there is none."""
    p = vehicles_dir() / f"{name}.yaml"
    if not p.is_file():
        names = vehicle_names()
        raise ConfigError("", f"expected a vehicle profile, one of {', '.join(names)}, "
                              f"got {name!r}{did_you_mean(name, names)}")
    return p


def load_vehicle_config(config: str | Path | None = None, vehicle: str | None = None,
                        vehicle_dbc: str | Path | None = None) -> Config:
    """The configuration of a `--config FILE.yaml` or a packaged `--vehicle NAME` profile.

    `vehicle_dbc` replaces the YAML's ``dbc.vehicle``. A relative ``dbc.vehicle`` that is not
    next to the YAML is looked up by name in the folders of $CANEST_DBC_PATH. Neither config
    nor vehicle: the packaged default (canest's own DBC).
    """
    if config is not None and vehicle is not None:
        raise ConfigError("", "expected --config FILE.yaml or --vehicle NAME, got both")
    if vehicle is not None:
        path: Path | None = vehicle_profile_path(vehicle)
    else:
        path = None if config is None else Path(config)
    if path is None:
        path = default_config_path()
    source = str(path)
    data = read_yaml(path)
    base = path.resolve().parent
    if isinstance(data, dict) and isinstance(data.get("dbc"), dict | None):
        dbc = dict(data.get("dbc") or {})
        if vehicle_dbc is not None:
            dbc["vehicle"] = str(Path(vehicle_dbc).expanduser().resolve())
        elif isinstance(dbc.get("vehicle"), str):
            dbc["vehicle"] = _find_dbc(dbc["vehicle"], base, source)
        data = {**data, "dbc": dbc}
    elif vehicle_dbc is not None:
        data = {**(data or {}), "dbc": {"vehicle": str(Path(vehicle_dbc).resolve())}}
    try:
        return parse_config(data, base_dir=base, source=path)
    except ConfigError as err:
        raise ConfigError(err.key, err.detail, source) from None


def _find_dbc(name: str, base: Path, source: str) -> str:
    p = Path(name).expanduser()
    if p.is_absolute() or (base / p).is_file():
        return name
    folders = [Path(d).expanduser() for d in os.environ.get(DBC_PATH_ENV, "").split(os.pathsep)
               if d]
    for d in folders:
        if (d / p).is_file():
            return str((d / p).resolve())
    where = ", ".join(str(d) for d in [base, *folders])
    raise ConfigError("dbc.vehicle", f"expected the vehicle DBC {name!r} (not shipped with "
                                     f"canest), found it in none of: {where}; give "
                                     f"--vehicle-dbc PATH or add its folder to {DBC_PATH_ENV}",
                      source)


# --- the replay ---------------------------------------------------------------------------------


@dataclass
class ReplayTrace:
    """One row per estimate (state) frame: numpy arrays of equal length."""

    t: np.ndarray  # s since the log's first frame
    vy: np.ndarray  # m/s
    r: np.ndarray  # rad/s
    cf: np.ndarray  # N/deg per tire
    cr: np.ndarray
    cf_std: np.ndarray  # N/deg
    cr_std: np.ndarray
    status: np.ndarray  # int, Status word as sent (masked by the input health)
    health: np.ndarray  # int, InputHealth word
    yaw_rate: np.ndarray  # rad/s, the mapped input (latest sample)
    ay: np.ndarray  # m/s²
    vx: np.ndarray  # m/s
    delta: np.ndarray  # rad, front-wheel angle

    COLUMNS = ("t", "vy", "r", "cf", "cr", "cf_std", "cr_std", "status", "health", "yaw_rate",
               "ay", "vx", "delta")

    def __len__(self) -> int:
        return len(self.t)

    def fraction(self, bits: int) -> float:
        """Fraction of the rows with all of `bits` set in the status word."""
        return float(np.mean((self.status & bits) == bits)) if len(self) else 0.0


@dataclass
class ReplayResult:
    path: Path
    trace: ReplayTrace
    t0: float  # s, timestamp of the log's first frame
    span_s: float  # s, last − first frame time
    wall_s: float  # s, wall time of the replay loop
    frames_read: int = 0  # frames in the log (data frames)
    frames_skipped: int = 0  # error and remote frames (not data)
    frames_mapped: int = 0  # frames of the messages the mapping reads
    frames_rejected: int = 0  # of those, rejected (length, E2E)
    rejected_length: int = 0
    rejected_e2e: int = 0
    frames_tx: int = 0  # estimate frames produced
    tx_errors: int = 0  # real time: frames the bus did not take
    steps: int = 0  # estimator steps run (held steps with a stale input not counted)
    estimator: str = ""
    dt: float = 0.0
    mapped_by_id: dict[int, int] = field(default_factory=dict)
    input_checks: dict[str, list[int]] = field(default_factory=dict)  # spikes, stuck per input
    rejected_by: dict[str, int] = field(default_factory=dict)  # the service's reasons
    bad_time: int = 0  # frames whose time stamp is no finite number within ±MAX_TIME_S
    own_dropped: int = 0  # real time: recorded frames of canest's output IDs not sent again
    gaps: int = 0  # pauses of over GAP_S in the log: their steps skipped (Service._skip_gap)
    gap_s: float = 0.0  # s of steps skipped over them
    method: str = "exact"  # "vectorised" (canest.fastreplay), "exact" (per frame), or
    #                        "vectorised+exact" (the clean first part vectorised, then per frame)
    fallback: str = ""  # why not (all) vectorised ("" if all)

    @property
    def speed(self) -> float:
        """Replay speed as a multiple of real time (recorded span / wall time)."""
        return self.span_s / self.wall_s if self.wall_s > 0.0 else math.inf

    def summary(self) -> dict[str, Any]:
        """The numbers `canest replay` prints, as a JSON-able dict."""
        tr = self.trace
        ranges: dict[str, list[float] | None] = {}
        for name, scale in (("vy", 1.0), ("r", 1.0), ("cf", 1.0), ("cr", 1.0)):
            x = getattr(tr, name)
            finite = x[np.isfinite(x)]
            ranges[name] = ([float(finite.min() * scale), float(finite.max() * scale)]
                            if finite.size else None)
        validity = {name: tr.fraction(int(Status[name])) for name in
                    ("VY_VALID", "R_VALID", "CF_VALID", "CR_VALID", "EXCITED", "LEARNING",
                     "FROZEN")}
        healthy = float(np.mean(tr.health == 0)) if len(tr) else 0.0
        health_bits = {name: float(np.mean((tr.health & int(m)) != 0)) if len(tr) else 0.0
                       for name, m in InputHealth.__members__.items()}
        non_finite = int(sum(np.count_nonzero(~np.isfinite(getattr(tr, n)))
                             for n in ("vy", "r", "cf", "cr")))
        return {
            "log": str(self.path), "frames_read": self.frames_read,
            "frames_skipped": self.frames_skipped, "frames_mapped": self.frames_mapped,
            "frames_rejected": self.frames_rejected, "rejected_length": self.rejected_length,
            "rejected_e2e": self.rejected_e2e, "frames_tx": self.frames_tx,
            "tx_errors": self.tx_errors, "rows": len(tr),
            "steps": self.steps, "estimator": self.estimator, "dt": self.dt,
            "span_s": self.span_s, "wall_s": self.wall_s, "speed_x_realtime": self.speed,
            "ranges": ranges, "validity": validity, "inputs_healthy": healthy,
            "input_health": health_bits, "input_checks": self.input_checks,
            "rejected_by": {k: v for k, v in self.rejected_by.items() if v},
            "non_finite": non_finite, "bad_time": self.bad_time, "gaps": self.gaps,
            "gap_s": self.gap_s, "own_dropped": self.own_dropped, "method": self.method,
            "fallback": self.fallback,
        }


def _position(reader: Any) -> Callable[[], int] | None:
    """A function giving the byte position in the log file being read, if it can be found."""
    f = getattr(reader, "file", None)
    for _ in range(4):
        if isinstance(f, io.TextIOWrapper):
            f = f.buffer
        elif isinstance(f, gzip.GzipFile):
            f = f.fileobj
        elif isinstance(f, io.BufferedReader | io.FileIO):
            return f.tell
        else:
            return None
    return None


Frame = tuple[float, int, bytes | bytearray, can.Message | None]
"""A data frame of a log: time (s), arbitration ID, data, and python-can's Message if any."""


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

    def __init__(self) -> None:
        self.skipped = 0
        self.line = 0  # lines read

    def frames(self, lines: Iterable[str]) -> Iterator[Frame]:
        fromhex = bytes.fromhex
        for line in lines:
            self.line += 1
            if len(line.rstrip("\r\n")) > MAX_LINE_CHARS:
                raise ValueError(f"line {self.line}: expected a candump line of at most "
                                 f"{MAX_LINE_CHARS} characters, got a longer one")
            parts = line.split()
            n = len(parts)
            if n != 3:
                if n == 0:
                    continue
                if n != 4 or parts[3].lower() not in ("r", "t"):
                    raise ValueError(f"line {self.line}: expected a candump line "
                                     f"'(TIME) IFACE ID#DATA', got {n} fields")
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
                continue
            if len(data) > 2 * MAX_PAYLOAD:
                raise ValueError(f"line {self.line}: expected at most {MAX_PAYLOAD} data "
                                 f"bytes, got {len(data) // 2}")
            try:
                payload = fromhex(data)
            except ValueError:
                raise ValueError(f"line {self.line}: expected the data as pairs of hex digits"
                                 ) from None
            yield t, bus_id(can_id, len(ident) > 3), payload, None


def _number(text: str, base: int = 0) -> Any:
    """int(text, base) (base > 0) or float(text); None if it is not one."""
    try:
        return int(text, base) if base else float(text)
    except ValueError:
        return None


class CandumpReader(CandumpLines):
    """Reads a candump ``.log``/``.log.gz`` as `can.LogReader` does, without a `can.Message`
    (the rules of `CandumpLines`, line by line; a line is read up to MAX_LINE_CHARS + 1
    characters at most, so that one without an end takes no more memory than that)."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        if "".join(path.suffixes[-2:]).lower() == ".log.gz":
            self.file: IO[str] = gzip.open(path, "rt", encoding="utf-8")  # noqa: SIM115
        else:
            self.file = open(path, encoding="utf-8")  # noqa: SIM115 (closed by stop())

    def __iter__(self) -> Iterator[Frame]:
        yield from self.frames(self._lines())
        self.stop()

    def _lines(self) -> Iterator[str]:
        readline = self.file.readline
        limit = MAX_LINE_CHARS + 2  # the newline, and one more: too long
        while line := readline(limit):
            yield line

    def stop(self) -> None:
        self.file.close()


class _MessageFrames:
    """`can.LogReader` as `Frame` tuples (error and remote frames skipped, counted). Whatever
    python-can's reader raises (BLFParseError, struct.error, ...) is a ValueError naming the
    format and the error's type, not its text (which may quote the file)."""

    def __init__(self, reader: Any, kind: str) -> None:
        self.reader = reader
        self.kind = kind
        self.file = getattr(reader, "file", None)
        self.skipped = 0

    def __iter__(self) -> Iterator[Frame]:
        messages = iter(self.reader)
        while True:
            try:
                msg = next(messages)
            except StopIteration:
                return
            except Exception as err:  # python-can's readers raise many types
                raise ValueError(f"expected a {self.kind} log, got one python-can's reader "
                                 f"cannot read ({type(err).__name__})") from err
            if msg.is_error_frame or msg.is_remote_frame:
                self.skipped += 1
                continue
            yield msg.timestamp, bus_id(msg.arbitration_id, msg.is_extended_id), msg.data, msg

    def stop(self) -> None:
        stop = getattr(self.reader, "stop", None)
        if stop is not None:
            stop()


def read_log(path: str | Path, messages: bool = False) -> CandumpReader | _MessageFrames:
    """The data frames of a log as `Frame` tuples: candump logs with the fast `CandumpReader`
    (unless `messages`: python-can Messages wanted), any other format with `can.LogReader`.
    Iterate it once; `.skipped` counts the error and remote frames left out; `.stop()` closes."""
    path = Path(path)
    if not messages and is_candump_log(path):
        return CandumpReader(path)
    kind = "".join(path.suffixes[-2:]) or "log"
    try:
        reader = can.LogReader(path)
    except (ValueError, OSError):
        raise
    except Exception as err:  # e.g. BLFParseError: not the format its suffix says
        raise ValueError(f"expected a {kind} log, got one python-can's reader cannot read "
                         f"({type(err).__name__})") from err
    return _MessageFrames(reader, kind)


class _Recorder:
    """The service's `send`: keeps a row per state frame and hands every frame to the sink."""

    def __init__(self, svc: Service, state_id: int, sink: Sink | None) -> None:
        self.svc = svc
        self.state_id = state_id
        self.sink = sink
        self.rows: list[tuple[float, ...]] = []

    def __call__(self, frame_id: int, data: bytes) -> None:
        svc = self.svc
        # Service.advance sets next_step to t + dt before it sends the frames of step t.
        t = (svc.next_step or 0.0) - svc.dt
        if self.sink is not None:
            self.sink(t, frame_id, data)
        if frame_id == self.state_id:
            est = svc.estimator
            v = svc.mapper.values
            self.rows.append((
                t, est.vy, est.r, est.cf, est.cr,
                math.sqrt(est.var_cf) if est.var_cf > 0.0 else 0.0,
                math.sqrt(est.var_cr) if est.var_cr > 0.0 else 0.0,
                svc.status, svc.health, v[0], v[1], v[2], v[3]))


def replay(config: Config, log_path: str | Path, sink: Sink | None = None,
           progress: Progress | None = None, realtime_bus: can.BusABC | None = None,
           speed: float = 1.0, exact: bool = False, keep_own: bool = False,
           **service_kwargs: Any) -> ReplayResult:
    """Drive a `Service` with the frames of a log, at their recorded times.

    `sink` gets every estimate frame (t, id, payload). With `realtime_bus`, the replay is paced
    by the recorded times (`speed` times faster; a pause of more than GAP_S between two frames
    is cut to GAP_S) and the recorded frames and the estimate frames are sent onto that bus:
    the recorded frames of canest's own output IDs are dropped (`ReplayResult.own_dropped`: a
    log recorded beside a running canest holds its estimates; sent again beside the new ones,
    a monitor would see both), unless `keep_own`. `service_kwargs` go to `Service` (e.g. its
    input checks). A frame whose time stamp is not a finite number within ±MAX_TIME_S is
    counted (`bad_time`; if mapped, the service rejects it) and moves no clock.

    A candump log replayed offline takes the vectorised path (`canest.fastreplay`) as far as it
    is clean (every mapped frame accepted, no input check raised), then the per-frame path from
    its first unclean frame on, with the same results as the per-frame path throughout; with
    `exact`, with $CANEST_REPLAY_EXACT set (not "0") or in real time, the per-frame path.
    `ReplayResult.method` says which ran, `fallback` why not (all) vectorised.
    """
    path = Path(log_path)
    if not path.is_file():
        got = ("a folder" if path.is_dir() else "no such file" if not path.exists()
               else "something that is no regular file")
        raise CanestError(f"log {str(path)!r}: expected an existing file, got {got}")
    svc = Service(config, **service_kwargs)
    svc.phase_lock = False  # the recorded clock: no live phase to lock to
    state_id = svc.codec[config.outputs.state].frame_id
    tx_errors = 0

    def put(msg: can.Message) -> None:
        # like canplayer: wait a little for room in the queue, count (never raise) failures
        nonlocal tx_errors
        assert realtime_bus is not None
        try:
            realtime_bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, OSError):
            tx_errors += 1

    if realtime_bus is not None:
        def on_bus(t: float, frame_id: int, data: bytes) -> None:
            if sink is not None:
                sink(t, frame_id, data)
            put(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

        rec = _Recorder(svc, state_id, on_bus)
    else:
        rec = _Recorder(svc, state_id, sink)
    started = time.perf_counter()
    method = "exact"
    skip = 0  # frames the vectorised path took already
    due = -math.inf  # the service's next step time (the first frame anchors the schedule)
    mapped_by_id: dict[int, int] = {}
    if realtime_bus is not None:
        fallback = "real time"
    elif exact or os.environ.get(EXACT_ENV, "") not in ("", "0"):
        fallback = "exact path asked for"
    elif not is_candump_log(path):
        fallback = "not a candump .log"
    else:
        fast = _replay_vectorised(svc, rec, path, progress, started)
        if isinstance(fast, ReplayResult):
            return fast
        if isinstance(fast, str):
            fallback = fast
        else:  # the clean part is done: the per-frame path takes over at its end
            skip, method = fast.end, "vectorised+exact"
            fallback = f"{fast.why}: per frame from frame {skip}"
            mapped_by_id = dict(fast.mapped_by_id)
            due = svc.next_step if svc.next_step is not None else -math.inf
    try:
        reader = read_log(path, messages=realtime_bus is not None)
    except (ValueError, OSError) as err:
        raise CanestError(f"log {str(path)!r}: cannot be read: "
                          f"{err.strerror if isinstance(err, OSError) else err}") from err
    size = path.stat().st_size
    tell = _position(reader) if progress is not None else None
    receive = svc.receive
    advance = svc.advance
    mapped_ids = svc.input_ids
    own_ids = frozenset() if keep_own else svc.output_ids
    counters = svc.counters
    jumps = counters.clock_jumps
    read = bad_time = own_dropped = 0
    t0 = t_last = math.nan
    paused = 0.0  # s of recorded pauses cut short (real time)
    wall0 = time.perf_counter()
    try:
        for t, fid, data, msg in reader:
            read += 1
            good_time = -MAX_TIME_S <= t <= MAX_TIME_S  # (NaN: False)
            if good_time:
                if t0 != t0:  # NaN: the first frame with a time
                    t0 = t_last = t
                if realtime_bus is not None and t - t_last > GAP_S:
                    paused += t - t_last - GAP_S
                t_last = t
            else:
                bad_time += 1
            if read <= skip:
                continue
            if realtime_bus is not None and good_time:
                delay = wall0 + (t - t0 - paused) / speed - time.perf_counter()
                if delay > 0.0:
                    time.sleep(delay)
                assert msg is not None
                if fid in own_ids:
                    own_dropped += 1
                else:
                    put(msg)
            if t + ADVANCE_EPS >= due:  # a step is due (advance would do nothing otherwise)
                advance(t, rec)
                due = svc.next_step if svc.next_step is not None else -math.inf
            if fid in mapped_ids:
                mapped_by_id[fid] = mapped_by_id.get(fid, 0) + 1
                receive(fid, data, t)
                if counters.clock_jumps != jumps:  # the service re-anchored its schedule
                    jumps = counters.clock_jumps
                    due = svc.next_step if svc.next_step is not None else -math.inf
            if progress is not None and read % PROGRESS_EVERY == 0:
                if tell is not None:
                    progress(tell(), size)
                else:
                    progress(read, 0)
    except (ValueError, OSError, EOFError, zlib.error) as err:
        raise CanestError(f"log {str(path)!r}: unreadable after {read} frames: {err}") from err
    finally:
        reader.stop()
    skipped = reader.skipped
    wall = time.perf_counter() - started
    if progress is not None:
        if tell is not None:
            progress(size, size)
        else:
            progress(read, read)
    if read == 0:
        raise CanestError(f"log {str(path)!r}: expected CAN frames, got none")
    if t0 != t0:
        raise CanestError(f"log {str(path)!r}: expected frames with a time stamp (a finite "
                          f"number within ±{MAX_TIME_S:g} s), got {read} without")
    res = _result(svc, rec, path, t0, t_last, wall, read, skipped, mapped_by_id, tx_errors,
                  method, fallback)
    res.bad_time, res.own_dropped = bad_time, own_dropped
    return res


def _result(svc: Service, rec: _Recorder, path: Path, t0: float, t_last: float, wall: float,
            read: int, skipped: int, mapped_by_id: dict[int, int], tx_errors: int, method: str,
            fallback: str) -> ReplayResult:
    cols = np.array(rec.rows, dtype=float).reshape(-1, len(ReplayTrace.COLUMNS))
    arrays = {name: cols[:, i] for i, name in enumerate(ReplayTrace.COLUMNS)}
    arrays["t"] = arrays["t"] - t0
    arrays["status"] = arrays["status"].astype(np.int64)
    arrays["health"] = arrays["health"].astype(np.int64)
    c = svc.counters
    m = svc.mapper
    return ReplayResult(
        path=path, trace=ReplayTrace(**arrays), t0=t0, span_s=t_last - t0, wall_s=wall,
        frames_read=read, frames_skipped=skipped, frames_mapped=c.frames_rx,
        frames_rejected=c.frames_rejected, rejected_length=m.rejected_length,
        rejected_e2e=m.rejected_e2e, frames_tx=c.frames_tx, tx_errors=tx_errors, steps=c.steps,
        estimator=svc.estimator.name, dt=svc.dt, mapped_by_id=mapped_by_id,
        input_checks={k: list(getattr(c, k)) for k in ("spikes", "stuck") if hasattr(c, k)},
        rejected_by=dict(getattr(c, "rejected_by", {})), gaps=c.gaps, gap_s=c.gap_s,
        method=method, fallback=fallback)


def _replay_vectorised(svc: Service, rec: _Recorder, path: Path, progress: Progress | None,
                       started: float) -> ReplayResult | fastreplay.Plan | str:
    """The vectorised replay of a clean candump log (`canest.fastreplay`); of its clean first
    part, handing the service over to the per-frame path (the `fastreplay.Plan` returned: the
    per-frame path goes on at its `end`); or why not at all (the service is then untouched)."""
    try:
        log = fastreplay.read_candump_arrays(path)
    except (OSError, EOFError, ValueError) as err:
        return f"not read at once: {err}"
    if log is None:
        return "a line the vectorised reader leaves to the per-frame one"
    todo = fastreplay.plan(svc, log)
    if isinstance(todo, str):
        return todo
    svc.counters.frames_rx += todo.frames_rx
    svc.run_steps(todo.times, todo.health, todo.inputs, rec)
    if todo.end < len(log):
        fastreplay.hand_over(svc, todo)
        return todo
    wall = time.perf_counter() - started
    if progress is not None:
        size = path.stat().st_size
        progress(size, size)
    return _result(svc, rec, path, float(log.t[0]), float(log.t[-1]), wall, len(log),
                   log.skipped, todo.mapped_by_id, 0, "vectorised", "")


# --- outputs ------------------------------------------------------------------------------------


class FrameLog:
    """A `Sink` writing the estimate frames to a log file by suffix (python-can's `can.Logger`:
    ``.log`` candump, ``.asc``, ``.blf``, ``.trc``, each also ``.gz``); times are absolute
    (the recording's)."""

    def __init__(self, path: str | Path, t0: float = 0.0, channel: str = "can0") -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = can.Logger(self.path)
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err}") from err
        self.channel = channel
        self.frames = 0

    def __call__(self, t: float, frame_id: int, data: bytes) -> None:
        self.writer.on_message_received(can.Message(
            timestamp=t, arbitration_id=frame_id, data=data, is_extended_id=False,
            channel=self.channel, is_rx=False))  # candump's " T": canest transmits these
        self.frames += 1

    def close(self) -> None:
        self.writer.stop()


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
        ident = (f"{frame_id & 0x1FFFFFFF:08X}" if frame_id & 0x80000000
                 else f"{frame_id:03X}")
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


STATUS_COLUMNS = ("VY_VALID", "R_VALID", "CF_VALID", "CR_VALID", "LEARNING", "EXCITED",
                  "FROZEN", "INNOVATION_HIGH")


def write_csv(result: ReplayResult, path: str | Path) -> Path:
    """The trace as CSV: t (s since the first frame), timestamp (the recording's), the
    estimates, the status and input-health words and their main bits, the mapped inputs."""
    out = Path(path)
    tr = result.trace
    header = ["t", "timestamp", "vy", "r", "cf", "cr", "cf_std", "cr_std", "status", "health",
              *STATUS_COLUMNS, "inputs_ok", *(f"{n}_in" for n in INPUTS)]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(header)
            bits = [int(Status[n]) for n in STATUS_COLUMNS]
            for k in range(len(tr)):
                s, h = int(tr.status[k]), int(tr.health[k])
                w.writerow([
                    f"{tr.t[k]:.6f}", f"{tr.t[k] + result.t0:.6f}", f"{tr.vy[k]:.6g}",
                    f"{tr.r[k]:.6g}", f"{tr.cf[k]:.6g}", f"{tr.cr[k]:.6g}",
                    f"{tr.cf_std[k]:.4g}", f"{tr.cr_std[k]:.4g}", s, h,
                    *(1 if s & b else 0 for b in bits), 1 if h == 0 else 0,
                    f"{tr.yaw_rate[k]:.6g}", f"{tr.ay[k]:.6g}", f"{tr.vx[k]:.6g}",
                    f"{tr.delta[k]:.6g}"])
    except OSError as err:
        raise CanestError(f"cannot write {str(out)!r}: {err}") from err
    return out


def format_summary(result: ReplayResult) -> str:
    """The human summary `canest replay` prints."""
    s = result.summary()
    deg = 180.0 / math.pi

    def rng(name: str, scale: float, unit: str, fmt: str = ".3g") -> str:
        r = s["ranges"][name]
        return (f"{name} {r[0] * scale:{fmt}} .. {r[1] * scale:{fmt}} {unit}" if r
                else f"{name} none")

    ids = ", ".join(f"{i:#x}: {n}" for i, n in sorted(result.mapped_by_id.items()))
    v = s["validity"]
    lines = [
        f"log        {result.path}: {s['frames_read']} frames over {s['span_s']:.1f} s"
        + (f" ({s['frames_skipped']} error/remote frames skipped)" if s["frames_skipped"]
           else ""),
        f"mapped     {s['frames_mapped']} frames ({ids or 'none'}); {s['frames_rejected']} "
        f"rejected ({s['rejected_length']} wrong length, {s['rejected_e2e']} E2E"
        + "".join(f", {n} {k.replace('_', ' ')}" for k, n in s["rejected_by"].items()
                  if k in ("bad_time", "time_backwards", "spoofed"))
        + ")"
        + (f"; {s['bad_time']} frames with a time stamp that is no finite number within "
           f"±{MAX_TIME_S:g} s skipped" if s["bad_time"] else "")
        + (f"; {s['gaps']} pauses of over {GAP_S:g} s in the log ({s['gap_s']:.1f} s): the "
           f"estimator held over them, not stepped through" if s["gaps"] else ""),
        f"steps      {s['steps']} {s['estimator']} steps of {s['dt'] * 1e3:g} ms, "
        f"{s['rows']} estimate rows, {s['frames_tx']} estimate frames"
        + (f", {s['tx_errors']} frames the bus did not take" if s["tx_errors"] else "")
        + (f", {s['non_finite']} non-finite values" if s["non_finite"] else ""),
        f"estimates  {rng('vy', 1.0, 'm/s')};  {rng('r', deg, 'deg/s')};  "
        f"{rng('cf', 1.0, 'N/deg', '.0f')};  {rng('cr', 1.0, 'N/deg', '.0f')}",
        "validity   " + "  ".join(f"{k.lower()} {100 * x:.1f} %" for k, x in v.items()),
        f"inputs     healthy {100 * s['inputs_healthy']:.1f} % of the steps"
        + "".join(f"; {k.lower()} {_percent(x)} %" for k, x in s["input_health"].items()
                  if x > 0.0)
        + "".join(f"; {kind} {'/'.join(str(n) for n in counts)} (yaw/ay/vx/steer)"
                  for kind, counts in s["input_checks"].items() if any(counts)),
        f"speed      {result.wall_s:.2f} s wall for {s['span_s']:.1f} s of log: "
        f"{result.speed:.0f}× real time, {result.method} path"
        + (f" ({result.fallback})" if result.fallback else ""),
    ]
    if result.own_dropped:
        lines.append(f"own frames {result.own_dropped} frames of canest's own IDs in the log "
                     f"not sent again (--keep-own-frames sends them)")
    return "\n".join(lines)


def _percent(x: float) -> str:
    """A fraction as a percentage for the summary: 100, 12.5, 0.25, 0.0031."""
    p = 100.0 * x
    return f"{p:.1f}" if p >= 0.1 else f"{p:.2g}"


# --- the figure ---------------------------------------------------------------------------------

_HEALTH_ROWS = tuple((name.lower(), int(m)) for name, m in InputHealth.__members__.items())


def plot_replay(result: ReplayResult, path: str | Path, title: str = "",
                steering_ratio: float | None = None, dpi: int = 100) -> Path:
    """Inputs, estimates and a status / input-health strip over time, to `path` (PNG)."""
    try:
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CanestError("plotting needs matplotlib: pip install 'canest[plot]'") from err
    from canest.plot import STATUS_ROWS

    tr = result.trace
    t = tr.t
    deg = 180.0 / math.pi
    fig = Figure(figsize=(14, 13), layout="constrained")
    gs = fig.add_gridspec(4, 2, height_ratios=[1.0, 1.0, 1.1, 1.2])
    ax = [fig.add_subplot(gs[i // 2, i % 2]) for i in range(6)]
    for a in ax[1:]:
        a.sharex(ax[0])
    ax_s = fig.add_subplot(gs[3, :], sharex=ax[0])

    a = ax[0]
    a.plot(t, tr.yaw_rate * deg, color="0.4", lw=0.8, label="measured r (input)")
    a.plot(t, tr.r * deg, color="tab:blue", lw=1.5, label="estimated r")
    a.set_title("Yaw rate: measured (with its bias) and estimated")
    a.set_ylabel("r [deg/s]")
    a.legend(loc="best", fontsize=8)
    a = ax[1]
    a.plot(t, tr.ay, color="tab:green", lw=0.8, label="a_y (input)")
    a.plot(t, tr.vx * tr.r, color="tab:blue", lw=1.2, label="V_x·r̂ (steady-state a_y)")
    a.set_title("Lateral acceleration")
    a.set_ylabel("a_y [m/s²]")
    a.legend(loc="best", fontsize=8)
    a = ax[2]
    a.plot(t, tr.vx * 3.6, color="tab:green", lw=1.0)
    a.set_title("Speed V_x")
    a.set_ylabel("V_x [km/h]")
    a = ax[3]
    ratio = steering_ratio or 1.0
    a.plot(t, tr.delta * deg * ratio, color="tab:green", lw=1.0)
    a.set_title("Steering-wheel angle" + (f" (front wheel = / {ratio:g})" if ratio != 1 else ""))
    a.set_ylabel("steering wheel [deg]" if ratio != 1 else "δ [deg]")
    a = ax[4]
    a.plot(t, tr.vy, color="tab:blue", lw=1.2)
    a.axhline(0.0, color="0.6", lw=0.6)
    a.set_title("Lateral velocity v_y (estimated)")
    a.set_ylabel("v_y [m/s]")
    a = ax[5]
    for x, sd, name, colour in ((tr.cf, tr.cf_std, "C_f", "tab:blue"),
                                (tr.cr, tr.cr_std, "C_r", "tab:red")):
        a.fill_between(t, x - sd, x + sd, color=colour, alpha=0.15, lw=0)
        a.plot(t, x, color=colour, lw=1.2, label=f"{name} ± 1σ")
    a.set_title("Cornering stiffness per tire (valid only where the strip says so)")
    a.set_ylabel("C [N/deg]")
    a.set_ylim(bottom=0.0)
    a.legend(loc="best", fontsize=8)
    for a in ax:
        a.grid(True, color="0.9")
    for a in ax[:4]:
        a.tick_params(labelbottom=False)
    ax[4].set_xlabel("t [s]")
    ax[5].set_xlabel("t [s]")

    # Strip: the estimator's status rows that occur, then the input health bits that occur.
    rows: list[tuple[str, np.ndarray, str]] = []
    for i, (label, mask, colour) in enumerate(STATUS_ROWS):
        on = (tr.status & mask) != 0
        if i < 6 or on.any():
            rows.append((label, on, colour))
    for label, bit in _HEALTH_ROWS:
        on = (tr.health & bit) != 0
        if on[1:].any():  # the first step comes before any frame: every input is stale
            rows.append((f"input {label}", on, "tab:red"))
    if not any(label.startswith("input") for label, _, _ in rows):
        rows.append(("inputs all healthy", tr.health == 0, "tab:green"))
    from matplotlib.colors import to_rgb

    n = len(t)
    bins = max(1, min(1500, n))
    edges = np.linspace(0, n, bins + 1).astype(int)
    counts = np.maximum(np.diff(edges), 1)
    img = np.ones((len(rows), bins, 4))
    for i, (_, on, colour) in enumerate(rows):
        img[i, :, :3] = to_rgb(colour)
        img[i, :, 3] = np.add.reduceat(on.astype(float), edges[:-1]) / counts if n else 0.0
    t_end = float(t[-1]) if n else 1.0
    ax_s.imshow(img, aspect="auto", interpolation="nearest",
                extent=(0.0, max(t_end, 1e-9), len(rows) - 0.5, -0.5))
    ax_s.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=8)
    for i in range(len(rows) - 1):
        ax_s.axhline(i + 0.5, color="0.85", lw=0.5)
    ax_s.set_title("Status and input-health bits (shade = fraction of the time set)")
    ax_s.set_xlabel("t [s]")
    if n:
        ax[0].set_xlim(0.0, t_end)
    fig.suptitle(title or f"canest replay {result.path.name}", fontsize=13)
    from canest.plot import save_figure

    return save_figure(fig, path, dpi)
