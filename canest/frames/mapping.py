"""From a vehicle DBC's signals to the estimator's four inputs, compiled once at start-up.

Each input is one signal (or several, summed or averaged) of one message, in a declared unit,
with a sign and, for the steering input, a steering ratio:

    value_SI = sign · unit_factor · combine(signal_1, …, signal_n) / steering_ratio
               (negated while a sign-magnitude `sign_signal` is non-zero)

    input     SI unit   units accepted              example source
    yaw_rate  rad/s     deg/s, rad/s                IMU_YAW_RATE.YAW_RATE
    ay        m/s²      m/s2, g                     IMU_ACCEL_Y.ACCEL_Y
    vx        m/s       m/s, km/h, mph              VEHICLE_SPEED.SPEED
    steer     rad       deg, rad                    STEERING_ANGLE.STEER_WHEEL_ANGLE
                        (front-wheel angle δ = steering-wheel angle / steering_ratio;
                         steering_ratio 1 means the signal already is a front-wheel angle)

Conventions of other cars' DBCs, each a configuration key (docs/vehicles.md):

    sum of signals       signal: [COARSE, FINE]   (Toyota's STEER_ANGLE + STEER_FRACTION)
    mean of signals      signal: [FL, FR, RL, RR], combine: mean   (speed from wheel speeds)
    sign-magnitude       sign_signal: NAME: the value is negated while NAME is non-zero
    opposite convention  sign: -1 (a negative DBC scale factor needs nothing: the codec decodes it)
    quality/fault bits   invalid_signal: NAME or a list; with invalid_values: [v, ...] a flag
                         invalidates when it equals one of the values (physical, within half an
                         LSB), without it when non-zero. The value signal itself may be listed:
                         invalid_signal: SPEED, invalid_values: [655.35] is a "not available" code.

`InputMapper` only decodes: `decode(frame_id, data)` is one dict lookup, one compiled decode of
just the signals used and a few multiplications, the sample of each input the frame carries in
`sample` (or, for a flagged one, its flag bit); `decode_array` is the same over a matrix of
payloads (numpy, the same float operations). It holds no samples and checks nothing but the
length: what the samples are worth (E2E, range, spikes, stuck inputs, staleness) is
`canest.checks.InputChecker`'s, which holds the samples a step uses. Inputs are indexed
YAW_RATE, AY, VX, STEER = 0..3, the order of `canest.core.status.InputHealth`'s STALE bits
(bit i) and FAULT bits (bit 4 + i).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal

from canest.core.params import DEG, Vehicle
from canest.errors import ConfigError, DbcError
from canest.frames import dbcache
from canest.frames.codec import MessageCodec, did_you_mean
from canest.frames.inputs import AY, INPUTS, N_INPUTS, STEER, VX, YAW_RATE  # noqa: F401 (here too)

log = logging.getLogger(__name__)


G0 = 9.80665  # m/s², standard gravity
UNITS: dict[str, dict[str, float]] = {
    # input -> unit -> factor to the SI unit the estimator takes
    "yaw_rate": {"deg/s": DEG, "rad/s": 1.0},
    "ay": {"m/s2": 1.0, "g": G0},
    "vx": {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704},
    "steer": {"deg": DEG, "rad": 1.0},
}
UNIT_ALIASES: dict[str, str] = {"kph": "km/h", "m/s^2": "m/s2"}
"""Other spellings of a unit, as DBCs write them (opendbc's "kph", "m/s^2"): read as the unit."""
COMBINE = ("sum", "mean")

TIMEOUT_CYCLES = 5
"""Default timeout of an input: this many cycle times (GenMsgCycleTime) of its message."""
DEFAULT_TIMEOUT_S = 0.1
"""Default timeout (s) when the message has no cycle time in its DBC."""


@dataclass(frozen=True)
class InputSpec:
    """Where one input comes from. `signals` are summed (or averaged, `combine: mean`)."""

    message: str
    signals: tuple[str, ...]
    unit: str
    sign: float = 1.0  # +1 or −1: −1 flips a signal defined with the opposite convention
    steering_ratio: float = 1.0  # steering-wheel / front-wheel angle (steer only)
    invalid_signal: str | tuple[str, ...] | None = None  # flag(s) of an invalid sample
    combine: Literal["sum", "mean"] = "sum"
    sign_signal: str | None = None  # sign-magnitude: negative while this signal is non-zero
    invalid_values: tuple[float, ...] = ()  # flag values meaning invalid; () = any non-zero

    @property
    def invalid_signals(self) -> tuple[str, ...]:
        """The quality/fault signals, as a tuple (empty if none)."""
        inv = self.invalid_signal
        if inv is None:
            return ()
        return (inv,) if isinstance(inv, str) else tuple(inv)

    def used_signals(self) -> tuple[str, ...]:
        """Every signal of the message this input reads, each once, in a fixed order."""
        out: list[str] = []
        extra = (self.sign_signal,) if self.sign_signal else ()
        for sig in (*self.signals, *extra, *self.invalid_signals):
            if sig not in out:
                out.append(sig)
        return tuple(out)

    def factor(self, name: str) -> float:
        """SI value = factor · sum(signals): sign, unit, ratio and the mean folded together."""
        f = self.sign * UNITS[name][self.unit] / self.steering_ratio
        return f / len(self.signals) if self.combine == "mean" else f


@dataclass(frozen=True)
class InputSpecs:
    """The four inputs' sources; defaults are canest's own DBC (`dbc/canest.dbc`)."""

    yaw_rate: InputSpec = InputSpec(
        "IMU_YAW_RATE", ("YAW_RATE",), "deg/s", invalid_signal="YAW_RATE_QF"
    )
    ay: InputSpec = InputSpec("IMU_ACCEL_Y", ("ACCEL_Y",), "m/s2", invalid_signal="ACCEL_Y_QF")
    vx: InputSpec = InputSpec("VEHICLE_SPEED", ("SPEED",), "m/s", invalid_signal="SPEED_QF")
    steer: InputSpec = InputSpec(
        "STEERING_ANGLE",
        ("STEER_WHEEL_ANGLE",),
        "deg",
        steering_ratio=Vehicle().steering_ratio,
        invalid_signal="STEER_WHEEL_ANGLE_QF",
    )

    def as_tuple(self) -> tuple[InputSpec, ...]:
        """In input-index order (YAW_RATE, AY, VX, STEER)."""
        return tuple(getattr(self, f.name) for f in fields(self))


assert tuple(f.name for f in fields(InputSpecs)) == INPUTS


class _Feed:
    """One input fed by a message: positions of its signals in the message's decode buffer."""

    __slots__ = ("factor", "index", "invalid", "positions", "sign")

    def __init__(
        self,
        index: int,
        positions: tuple[int, ...],
        factor: float,
        invalid: tuple[tuple[int, tuple[float, ...], float], ...],
        sign: int,
    ) -> None:
        self.index = index
        self.positions = positions
        self.factor = factor
        # (position, values meaning invalid (empty: any non-zero), tolerance) per flag
        self.invalid = invalid
        self.sign = sign  # position of the sign-magnitude sign signal, −1 if none


def _flagged(flags: tuple[tuple[int, tuple[float, ...], float], ...], buf: list[float]) -> bool:
    """True if any quality flag says invalid: equal to one of its values, or non-zero."""
    for p, bad_values, tol in flags:
        x = buf[p]
        if bad_values:
            for b in bad_values:
                if abs(x - b) <= tol:
                    return True
        elif x != 0.0:
            return True
    return False


class _Entry:
    """Per frame ID: the compiled decoder, its buffer and the inputs it feeds."""

    __slots__ = ("buf", "codec", "feeds")

    def __init__(self, codec: MessageCodec, feeds: list[_Feed]):
        self.codec = codec
        self.buf = codec.new_buffer()
        self.feeds = tuple(feeds)


WRONG_LENGTH = -1
"""`InputMapper.decode`: the payload is not the DBC's length (nothing decoded)."""


def _no_message(name: str, spec: InputSpec, by_name: dict[str, Any]) -> ConfigError:
    """The error of an input whose message is not in the DBC: one left out of the YAML (its
    default, canest's own message) says so."""
    if spec.message == getattr(InputSpecs(), name).message:
        return ConfigError(
            f"inputs.{name}",
            f"expected a mapping of {name} to a message of the vehicle DBC, got none (its "
            f"default, canest's own {spec.message}, is not in this DBC)",
        )
    return ConfigError(
        f"inputs.{name}.message",
        f"expected a message of the DBC, got {spec.message!r}{did_you_mean(spec.message, by_name)}",
    )


class InputMapper:
    """The vehicle's frames decoded into the four inputs, in SI units (see the module docstring).

    `codecs` (bus ID -> `MessageCodec`) are the mapped messages, `frame_ids` their IDs,
    `timeouts[i]` input i's timeout (s). `decode` writes `sample[i]` for each input a frame
    carries; nothing else changes. Never raises per frame.
    """

    def __init__(
        self,
        db: Any,
        specs: InputSpecs,
        timeouts: Sequence[float | None] | None = None,
    ) -> None:
        by_name = {m.name: m for m in db.messages}
        groups: dict[str, list[int]] = {}
        for i, (name, spec) in enumerate(zip(INPUTS, specs.as_tuple(), strict=True)):
            if spec.message not in by_name:
                raise _no_message(name, spec, by_name)
            msg_signals = [s.name for s in by_name[spec.message].signals]
            for key, sig in (
                [("signal", s) for s in spec.signals]
                + [("invalid_signal", s) for s in spec.invalid_signals]
                + ([("sign_signal", spec.sign_signal)] if spec.sign_signal else [])
            ):
                if sig not in msg_signals:
                    raise ConfigError(
                        f"inputs.{name}.{key}",
                        f"expected a signal of message {spec.message} "
                        f"({', '.join(msg_signals)}), got {sig!r}{did_you_mean(sig, msg_signals)}",
                    )
            groups.setdefault(spec.message, []).append(i)

        spec_list = specs.as_tuple()
        self._by_id: dict[int, _Entry] = {}
        self.timeouts: tuple[float, ...] = (DEFAULT_TIMEOUT_S,) * N_INPUTS
        timeout_list = list(self.timeouts)
        for msg_name, indices in groups.items():
            needed: list[str] = []
            for i in indices:
                for sig in spec_list[i].used_signals():
                    if sig not in needed:
                        needed.append(sig)
            try:
                codec = MessageCodec(by_name[msg_name], needed)
            except DbcError as err:
                raise ConfigError(f"inputs.{INPUTS[indices[0]]}.message", str(err)) from err
            pos = {n: k for k, n in enumerate(codec.signal_names)}
            feeds = []
            for i in indices:
                s = spec_list[i]
                inv = tuple(
                    # a flag value matches within half its LSB (physical values are floats)
                    (pos[n], s.invalid_values, 0.5 * codec.layouts[pos[n]].lsb)
                    for n in s.invalid_signals
                )
                sgn = pos[s.sign_signal] if s.sign_signal else -1
                feeds.append(
                    _Feed(i, tuple(pos[n] for n in s.signals), s.factor(INPUTS[i]), inv, sgn)
                )
                cycle = codec.cycle_time_s
                timeout_list[i] = TIMEOUT_CYCLES * cycle if cycle else DEFAULT_TIMEOUT_S
            if codec.bus_id in self._by_id:
                raise DbcError(f"message {msg_name}: frame ID {codec.frame_id:#x} used twice")
            self._by_id[codec.bus_id] = _Entry(codec, feeds)  # extended: flagged

        if timeouts is not None:
            for i, t in enumerate(timeouts):
                if t is not None:
                    timeout_list[i] = float(t)
        self.timeouts = tuple(timeout_list)
        self.frame_ids: frozenset[int] = frozenset(self._by_id)
        self.codecs: dict[int, MessageCodec] = {fid: e.codec for fid, e in self._by_id.items()}
        self.sample: list[float] = [math.nan] * N_INPUTS  # the last decoded frame's samples

    def decode(self, frame_id: int, data: bytes | bytearray) -> int:
        """Decode one frame: WRONG_LENGTH, or the bit mask of the inputs whose sample it carries
        (bit i, the value in ``sample[i]``) | those whose sample its sender flags invalid
        (bit 4 + i, the InputHealth FAULT bit; not decoded). 0: a frame of no mapped message."""
        entry = self._by_id.get(frame_id)
        if entry is None:
            return 0
        buf = entry.buf
        if not entry.codec.decode_into(data, buf):
            return WRONG_LENGTH
        carried = 0
        sample = self.sample
        for f in entry.feeds:
            i = f.index
            if f.invalid and _flagged(f.invalid, buf):
                carried |= 16 << i
                continue
            v = 0.0
            for p in f.positions:
                v += buf[p]
            if f.sign >= 0 and buf[f.sign] != 0.0:
                v = -v
            sample[i] = v * f.factor
            carried |= 1 << i
        return carried

    def decode_array(self, frame_id: int, data: Any) -> list[tuple[int, Any, Any]] | None:
        """`decode` of every row of a payload matrix (numpy uint8, the message's frames, each of
        the DBC's length): per input the message carries, (its index, its values (SI, float64;
        a flagged row's is meaningless), which rows its sender flags invalid). None if the
        message is beyond the array decoder (over 8 bytes, or a signal over 62 bits)."""
        import numpy as np

        entry = self._by_id[frame_id]
        codec = entry.codec
        if codec.length > 8 or any(s.length > 62 for s in codec.layouts):
            return None
        buf = _decode_array(np.asarray(data, dtype=np.uint8), codec.layouts, codec.length)
        out = []
        for f in entry.feeds:
            flagged = np.zeros(len(data), dtype=bool)
            for p, bad_values, tol in f.invalid:
                x = buf[p]
                if bad_values:
                    for b in bad_values:
                        flagged |= np.abs(x - b) <= tol
                else:
                    flagged |= x != 0.0
            v = np.zeros(len(data))  # 0.0 + first signal, as the per-frame sum (signed zeros)
            for p in f.positions:
                v = v + buf[p]
            if f.sign >= 0:
                v = np.where(buf[f.sign] != 0.0, -v, v)
            out.append((f.index, v * f.factor, flagged))
        return out


def _decode_array(data: Any, layouts: Sequence[Any], length: int) -> list[Any]:
    """The compiled decoder's values (raw·scale + offset, the same float operations) of each
    signal, over the rows of `data` (uint8, `length` columns)."""
    import numpy as np

    # int.from_bytes(data, "little" / "big"): the payload, zero-extended to 8 bytes at its
    # most significant end, viewed as a little- / big-endian uint64
    little = big = None
    out = []
    for s in layouts:
        if s.big_endian:
            if big is None:
                wide = np.zeros((len(data), 8), dtype=np.uint8)
                wide[:, 8 - length :] = data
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


def load_vehicle_dbc(path: Any, strict: bool | None = None) -> Any:
    """Load the vehicle's DBC (`canest.frames.dbcache.load`). `strict` None (the default,
    `dbc.strict` unset): strictly if it can, else non-strictly with a warning naming the
    problem (real DBCs often have overlapping signals in messages canest never reads); True:
    strictly or DbcError; False: non-strictly.
    """
    if strict is not None:
        return dbcache.load(path, strict=strict)
    try:
        return dbcache.load(path, strict=True)
    except DbcError as err:
        db = dbcache.load(path, strict=False)  # DbcError again if it does not load at all
        log.warning(
            "%s; loaded with strict=False instead (set dbc.strict: false to accept "
            "this silently, true to make it an error)",
            err,
        )
        return db
