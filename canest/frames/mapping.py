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

An invalidated sample is not used: the value is not updated and the input's InputHealth FAULT
bit is set until a valid sample arrives. Inputs on different messages may come at different
rates: each keeps its latest accepted sample and its own timeout. A message that is E2E
protected in its DBC is checked (profile 2): frames with a bad CRC or length, a repeated
counter or a wrong sequence are rejected and counted (`rejected_length`, `rejected_e2e`).

`InputMapper.feed(frame_id, data, t)` is the per-frame path: one dict lookup, one compiled decode
of just the signals used, the E2E check, a few multiplications. Inputs are indexed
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
from canest.frames.codec import MessageCodec, did_you_mean, load_dbc
from canest.frames.e2e import ACCEPT_MAX, DEFAULT_MAX_DELTA, E2EStatus, Profile2Checker

log = logging.getLogger(__name__)

INPUTS: tuple[str, ...] = ("yaw_rate", "ay", "vx", "steer")
YAW_RATE, AY, VX, STEER = range(4)
N_INPUTS = len(INPUTS)

G0 = 9.80665  # m/s², standard gravity
UNITS: dict[str, dict[str, float]] = {
    # input -> unit -> factor to the SI unit the estimator takes
    "yaw_rate": {"deg/s": DEG, "rad/s": 1.0},
    "ay": {"m/s2": 1.0, "g": G0},
    "vx": {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704},
    "steer": {"deg": DEG, "rad": 1.0},
}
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

    yaw_rate: InputSpec = InputSpec("IMU_YAW_RATE", ("YAW_RATE",), "deg/s",
                                    invalid_signal="YAW_RATE_QF")
    ay: InputSpec = InputSpec("IMU_ACCEL_Y", ("ACCEL_Y",), "m/s2", invalid_signal="ACCEL_Y_QF")
    vx: InputSpec = InputSpec("VEHICLE_SPEED", ("SPEED",), "m/s", invalid_signal="SPEED_QF")
    steer: InputSpec = InputSpec("STEERING_ANGLE", ("STEER_WHEEL_ANGLE",), "deg",
                                 steering_ratio=Vehicle().steering_ratio,
                                 invalid_signal="STEER_WHEEL_ANGLE_QF")

    def as_tuple(self) -> tuple[InputSpec, ...]:
        """In input-index order (YAW_RATE, AY, VX, STEER)."""
        return tuple(getattr(self, f.name) for f in fields(self))


assert tuple(f.name for f in fields(InputSpecs)) == INPUTS


class _Feed:
    """One input fed by a message: positions of its signals in the message's decode buffer."""

    __slots__ = ("factor", "index", "invalid", "positions", "sign")

    def __init__(self, index: int, positions: tuple[int, ...], factor: float,
                 invalid: tuple[tuple[int, tuple[float, ...], float], ...], sign: int) -> None:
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
    """Per frame ID: the compiled decoder, its buffer, the E2E checker and the inputs it feeds."""

    __slots__ = ("buf", "checker", "codec", "feeds", "last_e2e")

    def __init__(self, codec: MessageCodec, checker: Profile2Checker | None, feeds: list[_Feed]):
        self.codec = codec
        self.buf = codec.new_buffer()
        self.checker = checker
        self.feeds = tuple(feeds)
        self.last_e2e: E2EStatus | None = None


class InputMapper:
    """Latest value of each input, in SI units, updated from the frames that carry them.

    After `feed`: ``values[i]`` the last accepted sample (NaN before the first), ``stamps[i]``
    its time (−inf before the first), ``faults`` the InputHealth FAULT bits of inputs whose
    last frame was flagged invalid, ``rejected`` the count of rejected frames (wrong length,
    E2E failure). Never raises per frame.
    """

    def __init__(
        self,
        db: Any,
        specs: InputSpecs,
        timeouts: Sequence[float | None] | None = None,
        check_e2e: bool = True,
        max_delta: int = DEFAULT_MAX_DELTA,
    ) -> None:
        by_name = {m.name: m for m in db.messages}
        groups: dict[str, list[int]] = {}
        for i, (name, spec) in enumerate(zip(INPUTS, specs.as_tuple(), strict=True)):
            if spec.message not in by_name:
                raise ConfigError(
                    f"inputs.{name}.message",
                    f"expected a message of the DBC, got {spec.message!r}"
                    f"{did_you_mean(spec.message, by_name)}",
                )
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
            checker = codec.checker(max_delta) if check_e2e and codec.e2e is not None else None
            if codec.bus_id in self._by_id:
                raise DbcError(f"message {msg_name}: frame ID {codec.frame_id:#x} used twice")
            self._by_id[codec.bus_id] = _Entry(codec, checker, feeds)  # extended: flagged

        if timeouts is not None:
            for i, t in enumerate(timeouts):
                if t is not None:
                    timeout_list[i] = float(t)
        self.timeouts = tuple(timeout_list)
        self.frame_ids: frozenset[int] = frozenset(self._by_id)
        self.values: list[float] = [math.nan] * N_INPUTS
        self.stamps: list[float] = [-math.inf] * N_INPUTS
        self.faults = 0
        self.rejected = 0
        self.rejected_length = 0  # of `rejected`: payload length not the DBC's
        self.rejected_e2e = 0  # of `rejected`: E2E failure (CRC, counter)

    def feed(self, frame_id: int, data: bytes | bytearray, t: float) -> int:
        """Take one received frame at time t; return the bit mask of inputs it updated."""
        entry = self._by_id.get(frame_id)
        if entry is None:
            return 0
        buf = entry.buf
        if not entry.codec.decode_into(data, buf):
            self.rejected += 1
            self.rejected_length += 1
            return 0
        checker = entry.checker
        if checker is not None:
            status = checker.check(data)
            entry.last_e2e = status
            if status > ACCEPT_MAX:
                self.rejected += 1
                self.rejected_e2e += 1
                return 0
        updated = 0
        values = self.values
        for f in entry.feeds:
            i = f.index
            if f.invalid and _flagged(f.invalid, buf):
                self.faults |= 16 << i
                continue
            self.faults &= ~(16 << i)
            v = 0.0
            for p in f.positions:
                v += buf[p]
            if f.sign >= 0 and buf[f.sign] != 0.0:
                v = -v
            values[i] = v * f.factor
            self.stamps[i] = t
            updated |= 1 << i
        return updated

    def stale(self, t: float) -> int:
        """InputHealth STALE bits (bit i) of inputs with no accepted sample within their timeout."""
        mask = 0
        stamps = self.stamps
        timeouts = self.timeouts
        for i in range(N_INPUTS):
            if t - stamps[i] > timeouts[i]:
                mask |= 1 << i
        return mask

    def health(self, t: float) -> int:
        """The InputHealth word: STALE bits | FAULT bits (sender-flagged samples)."""
        return self.stale(t) | self.faults

    def e2e_status(self, frame_id: int) -> E2EStatus | None:
        """Status of the last E2E check of a message (None if not mapped or not protected)."""
        entry = self._by_id.get(frame_id)
        if entry is None or entry.checker is None:
            return None
        return entry.last_e2e


def load_vehicle_dbc(path: Any, strict: bool | None = None) -> Any:
    """Load the vehicle's DBC. `strict` None (the default, `dbc.strict` unset): strictly if it
    can, else non-strictly with a warning naming the problem (real DBCs often have overlapping
    signals in messages canest never reads); True: strictly or DbcError; False: non-strictly.
    """
    if strict is not None:
        return load_dbc(path, strict=strict)
    try:
        return load_dbc(path, strict=True)
    except DbcError as err:
        db = load_dbc(path, strict=False)  # DbcError again if it does not load at all
        log.warning("%s; loaded with strict=False instead (set dbc.strict: false to accept "
                    "this silently, true to make it an error)", err)
        return db
