"""Learned state that survives a restart: an atomic JSON file with a fingerprint.

The file (``state.path`` of the configuration) holds the last good learned C_f, C_r and their
variances, the learned yaw inertia over the mass I_z/m [m²] and its variance [m⁴] (null when
it was not learned: `learn_inertia` off, or not yet), the steering sensor's zero offset [rad,
front-wheel angle] and its variance [rad²] (null until it is known), and the fingerprint of
what they were learned with::

    {"format": "canest-state", "version": 4,
     "fingerprint": "sha256 of the vehicle parameters, the estimator name and the DBC paths",
     "saved_unix": 1765532345.2,
     "m0": 1155.0,
     "learned": {"cf": 1012.5, "cr": 987.1, "var_cf": 52.3, "var_cr": 48.9,
                 "iz_m": 1.31, "var_iz_m": 0.026,
                 "steer_offset": 0.0021, "var_steer_offset": 4e-08}}

The stiffness is the estimator's for the configured nominal mass m0 (with the true mass m it
learns (m0/m)·C), so the file records the m0 it was learned with [kg] (null: unknown). Restored
under another m0, it is rescaled to the new one, C·m0_now/m0_then (its variance by the square),
rather than taken as it is (wrong by that ratio) or dropped (learned state lost). I_z/m is kept
in m², not as the estimator's scale of I_z0/m0, so that it stays right if the configured
nominal mass or inertia changes.

A version 1 file (written before I_z/m was kept) has the stiffness alone, a version 2 file no
steering offset, a version 3 file no m0: each is restored, with a note that what it lacks
learns again (version 3: that a change of m0 since it was written cannot be accounted for).

Writing is atomic (POSIX): the JSON goes to a temporary file in the same folder, is flushed to
disk (fsync), renamed over the old file (an atomic replace within one file system), then the
folder is fsync'd so the rename itself is durable. A crash, a SIGKILL or a power cut at any
moment leaves either the previous file or the new one, never a mixture.

Reading never raises for a bad file: a missing, unreadable, truncated, corrupt or foreign file,
a fingerprint of another vehicle/estimator/DBC, or values that are not finite or not within
the stiffness bounds (I_z/m: positive, its variance too; the steering offset within
±`MAX_STEER`) are all ignored (`load_state` says
why); the estimator then starts from its defaults.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import math
import os
import re
import stat
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple

from canest.config import Config
from canest.core.estimator import Learned
from canest.errors import ConfigError

log = logging.getLogger(__name__)

FORMAT = "canest-state"
VERSION = 4
VERSIONS = {1: Learned._fields[:4], 2: Learned._fields[:6], 3: Learned._fields, 4: Learned._fields}
"""The learned values of each version this reads (1: the stiffness alone)."""
NOTE_OLD = {
    1: "restored (a version 1 file: no I_z/m nor steering offset in it, which learn again)",
    2: "restored (a version 2 file: no steering offset in it, which learns again)",
    3: "restored (a version 3 file: the nominal mass m0 it was learned with is not in it)",
}
MAX_STEER = 0.2
"""rad, the largest steering offset (front-wheel angle) read back; the estimator bounds its own."""
MAX_BYTES = 64 * 1024
"""A state file is ~300 bytes; anything much larger is not ours (and is not read whole)."""
HEADER = b'{\n "format": "canest-state"'
"""How `encode_state` starts every file (`is_ours`)."""
MAX_VARIANCE = 1e12
"""(N/deg)², a variance above this is not a learned value."""


def fingerprint(config: Config) -> str:
    """What the learned values belong to: vehicle parameters, estimator name, DBC paths."""
    what = {
        "vehicle": asdict(config.params.vehicle),
        "estimator": config.estimator.name,
        "dbc": str(Path(config.dbc.path).resolve()),
        "dbc_vehicle": str(Path(config.dbc.vehicle).resolve()),
    }
    text = json.dumps(what, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def stiffness_bounds(config: Config) -> tuple[float, float]:
    """N/deg: the range a restored stiffness must lie in (the EKF's clamp bounds)."""
    return config.params.ekf.c_lower, config.params.ekf.c_upper


def encode_state(
    learned: Learned, fp: str, saved_unix: float | None = None, m0: float | None = None
) -> bytes:
    """The file's bytes; `m0` [kg] the nominal mass the stiffness was learned with (None:
    unknown)."""
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "fingerprint": fp,
        "saved_unix": time.time() if saved_unix is None else saved_unix,
        "m0": m0,
        "learned": learned._asdict(),
    }
    return (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode()


def write_atomic(path: Path, data: bytes) -> None:
    """Replace `path` by `data` atomically and durably (temp file, fsync, rename, fsync dir).

    Raises OSError (the temporary file is removed); `path` is then left as it was.
    """
    path = Path(path)
    folder = path.parent
    tmp = _temporary(path, os.getpid())
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    try:
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def _temporary(path: Path, pid: int) -> Path:
    return path.parent / f".{path.name}.{pid}.tmp"


def remove_stale_temporaries(path: Path) -> int:
    """Remove the temporary files `write_atomic` left beside `path` when a writer was killed
    mid-save (``.NAME.PID.tmp`` of a process that no longer runs); returns how many."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(\d+)\.tmp")
    removed = 0
    try:
        names = os.listdir(path.parent)
    except OSError:
        return 0
    for name in names:
        m = pattern.fullmatch(name)
        if m is None or int(m.group(1)) == os.getpid() or _running(int(m.group(1))):
            continue
        tmp = path.parent / name
        try:
            if stat.S_ISREG(os.lstat(tmp).st_mode):
                os.unlink(tmp)
                removed += 1
        except OSError:
            continue
    return removed


def _running(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError) as err:
        return isinstance(err, PermissionError)  # it exists, as another user
    return True


def save_state(path: Path, learned: Learned, fp: str, m0: float | None = None) -> None:
    """Write the learned values (raises OSError, ValueError for non-finite values)."""
    write_atomic(path, encode_state(learned, fp, m0=m0))


class Loaded(NamedTuple):
    learned: Learned | None  # None: nothing usable, start from the defaults
    reason: str  # why not (or "restored")


def read_head(path: Path) -> bytes | None:
    """The first MAX_BYTES + 1 bytes of a regular file; None if there is none. Never blocks:
    a FIFO or a device is an OSError (it is opened non-blocking and checked before reading)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except FileNotFoundError:
        return None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise OSError(errno.EINVAL, f"expected a regular file, got {_kind(mode)}")
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read(MAX_BYTES + 1)
    finally:
        os.close(fd)


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ):
        if test(mode):
            return name
    return "no regular file"


def is_ours(raw: bytes) -> bool:
    """True if these bytes (a file's head) may be overwritten by a save: empty, or a canest
    state document (also one cut short: it starts as `encode_state` writes it)."""
    if not raw or raw.startswith(HEADER):
        return True
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def load_state(path: Path, fp: str, bounds: tuple[float, float], m0: float | None = None) -> Loaded:
    """Read and check a state file. Never raises; `learned` None if unusable, with the reason.
    `m0` [kg]: the nominal mass configured now, to which the stiffness is rescaled (None: as
    it is)."""
    try:
        raw = read_head(path)
    except OSError as err:
        return Loaded(None, f"cannot read it: {err.strerror or err}")
    if raw is None:
        return Loaded(None, "no state file yet")
    if len(raw) > MAX_BYTES:
        return Loaded(None, f"expected at most {MAX_BYTES} bytes, got more")
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        why = "nested too deep" if isinstance(err, RecursionError) else str(err)[:100]
        return Loaded(None, f"expected JSON, got a corrupt or truncated file ({why})")
    return check_state(doc, fp, bounds, m0)


def _no_constant(name: str) -> Any:
    raise ValueError(f"expected finite numbers, got {name}")


def check_state(doc: Any, fp: str, bounds: tuple[float, float], m0: float | None = None) -> Loaded:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        return Loaded(None, f"expected a {FORMAT} document, got something else")
    version = doc.get("version")
    if not isinstance(version, int) or version not in VERSIONS:
        return Loaded(None, f"expected version {' or '.join(map(str, VERSIONS))}, got {version!r}")
    fields = VERSIONS[version]
    if doc.get("fingerprint") != fp:
        return Loaded(None, "learned with another vehicle, estimator or DBC (fingerprint differs)")
    values = doc.get("learned")
    if not isinstance(values, dict) or set(values) != set(fields):
        return Loaded(None, f"expected learned values {', '.join(fields)}")
    scale = _mass_scale(doc.get("m0") if version >= 4 else None, m0)
    if isinstance(scale, str):
        return Loaded(None, scale)
    learned = _stiffness(values, bounds, scale)
    if isinstance(learned, str):
        return Loaded(None, learned)
    why = NOTE_OLD.get(version, "restored")
    if scale != 1.0:
        why = (
            f"restored, the stiffness rescaled to the configured nominal mass "
            f"(learned for m0 {doc['m0']:g} kg, now {m0:g} kg: × {scale:.4g})"
        )
    learned = _optional(values, learned)
    if isinstance(learned, str):
        return Loaded(None, learned)
    return Loaded(learned, why)


def _optional(values: dict[str, Any], learned: Learned) -> Learned | str:
    """`learned` with the file's I_z/m and steering offset (each null where not learned), or
    why not."""
    iz: Any = values.get("iz_m")
    var: Any = values.get("var_iz_m")
    if not (iz is None and var is None):
        if not (_finite(iz) and _finite(var) and iz > 0.0 and 0.0 < var < MAX_VARIANCE):
            return (
                f"expected I_z/m and its variance positive finite numbers (or both null), "
                f"got {iz!r}, {var!r}"
            )
        learned = learned._replace(iz_m=float(iz), var_iz_m=float(var))
    d0: Any = values.get("steer_offset")
    var = values.get("var_steer_offset")
    if not (d0 is None and var is None):
        if not (_finite(d0) and _finite(var) and abs(d0) <= MAX_STEER and 0.0 < var < 1.0):
            return (
                f"expected the steering offset within ±{MAX_STEER:g} rad and its variance in "
                f"(0, 1) rad² (or both null), got {d0!r}, {var!r}"
            )
        learned = learned._replace(steer_offset=float(d0), var_steer_offset=float(var))
    return learned


def _mass_scale(then: Any, now: float | None) -> float | str:
    """m0_now/m0_then, the factor that takes a stiffness learned for m0_then to m0_now
    (C_model = (m0/m)·C, `canest.core.ekf.learner` (L9)); 1 where either is unknown; or why
    the file's m0 is not usable."""
    if then is None or now is None:
        return 1.0
    if not (_finite(then) and then > 0.0):
        return f"expected m0 a positive number of kg (or null), got {then!r}"
    return 1.0 if abs(now - then) <= 1e-9 * then else now / float(then)


def _stiffness(
    values: dict[str, Any], bounds: tuple[float, float], scale: float = 1.0
) -> Learned | str:
    """The stiffness of the learned values (times `scale`, its variance times scale²), or why
    not."""
    nums = [values[k] for k in Learned._fields[:4]]
    if not all(_finite(v) for v in nums):
        return f"expected finite numbers, got {nums}"
    s2 = scale * scale
    learned = Learned(
        float(nums[0]) * scale, float(nums[1]) * scale, float(nums[2]) * s2, float(nums[3]) * s2
    )
    lo, hi = bounds
    if not (lo <= learned.cf <= hi and lo <= learned.cr <= hi):
        return (
            f"expected C_f, C_r within [{lo:g}, {hi:g}] N/deg, got {learned.cf:g}, {learned.cr:g}"
        )
    if not (0.0 < learned.var_cf < MAX_VARIANCE and 0.0 < learned.var_cr < MAX_VARIANCE):
        return (
            f"expected variances in (0, {MAX_VARIANCE:g}), "
            f"got {learned.var_cf:g}, {learned.var_cr:g}"
        )
    return learned


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


class StateStore:
    """The service's persistence: restore at start, save every `interval` s and at the end.

    `save` never raises: a failed write is counted and logged once per episode (the service
    must not stop because a disk is full or read-only).
    """

    def __init__(self, config: Config) -> None:
        if config.state.path is None:
            raise ConfigError("state.path", "expected a file, got none")
        self.path = Path(config.state.path)
        if not self.path.parent.is_dir():
            raise ConfigError(
                "state.path",
                f"expected a file in an existing folder, got "
                f"{str(self.path)!r} ({self.path.parent} is no folder)",
            )
        try:
            head = read_head(self.path)
        except OSError as err:  # a folder, a FIFO (whose open() would block), a device
            raise ConfigError(
                "state.path",
                f"expected a canest state file, got {str(self.path)!r}: {err.strerror or err}",
            ) from None
        if head is not None and not is_ours(head):
            # a mistaken path must not replace someone else's file (as root: a system file)
            raise ConfigError(
                "state.path",
                f"expected a canest state file or none, got "
                f"{str(self.path)!r}, a file that is not one (refusing to "
                f"overwrite it: remove it or choose another state.path)",
            )
        self.stale_removed = remove_stale_temporaries(self.path)
        if self.stale_removed:
            log.info(
                "removed %d temporary file(s) of interrupted saves next to %s",
                self.stale_removed,
                self.path,
            )
        self.interval = config.state.interval
        self.fp = fingerprint(config)
        self.bounds = stiffness_bounds(config)
        self.m0 = config.params.nominal.m0
        self.next_save = math.inf
        self.saves = 0
        self.errors = 0
        self._failing = False
        self._last: Learned | None = None

    def load(self) -> Learned | None:
        res = load_state(self.path, self.fp, self.bounds, self.m0)
        if res.learned is not None:
            iz = res.learned.iz_m
            log.info(
                "restored learned stiffness from %s: C_f %.1f, C_r %.1f N/deg; %s",
                self.path,
                res.learned.cf,
                res.learned.cr,
                "I_z/m not learned" if iz is None else f"I_z/m {iz:.3f} m²",
            )
            if res.reason != "restored":
                log.info("the state file %s: %s", self.path, res.reason)
        elif res.reason == "no state file yet":
            log.info("no learned state in %s yet: starting from the defaults", self.path)
        else:
            log.warning("ignoring the state file %s: %s", self.path, res.reason)
        return res.learned

    def start(self, now: float) -> None:
        self.next_save = now + self.interval

    def due(self, now: float) -> bool:
        return now >= self.next_save

    def save(self, learned: Learned | None, now: float | None = None, final: bool = False) -> bool:
        """Write `learned` (None: nothing learned yet, nothing written); a periodic save skips
        an unchanged state, the `final` one at the stop writes it anyway (its time stamp says
        it was still current then). True if written."""
        if now is not None:
            self.next_save = now + self.interval
        if learned is None or (learned == self._last and not final):
            return False
        try:
            save_state(self.path, learned, self.fp, self.m0)
        except (OSError, ValueError) as err:
            self.errors += 1
            if not self._failing:
                self._failing = True
                log.warning("cannot save the learned state to %s: %s", self.path, err)
            return False
        if self._failing:
            self._failing = False
            log.info("saving the learned state works again")
        self.saves += 1
        self._last = learned
        return True
