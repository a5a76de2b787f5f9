"""From a vehicle DBC's signals to the estimator's four inputs, compiled once at start-up.

Each input is one signal (or several, summed or averaged) of one message, in a declared unit,
with a sign and, for the steering input, a steering ratio:

    value_SI = sign · unit_factor · combine(signal_1, …, signal_n) / steering_ratio

    input     SI unit   units accepted              example source
    yaw_rate  rad/s     deg/s, rad/s                IMU_YAW_RATE.YAW_RATE
    ay        m/s²      m/s2, g                     IMU_ACCEL_Y.ACCEL_Y
    vx        m/s       m/s, km/h                   VEHICLE_SPEED.SPEED
    steer     rad       deg, rad                    STEERING_ANGLE.STEER_WHEEL_ANGLE
                        (front-wheel angle δ = steering-wheel angle / steering_ratio;
                         steering_ratio 1 means the signal already is a front-wheel angle)

An optional `invalid_signal` (a quality flag in the same message) invalidates the sample when
non-zero: the value is not updated and the input's InputHealth FAULT bit is set until a valid
sample arrives. A message that is E2E protected in its DBC is checked (profile 2): frames with a
bad CRC or length, a repeated counter or a wrong sequence are rejected and counted.

`InputMapper.feed(frame_id, data, t)` is the per-frame path: one dict lookup, one compiled decode
of just the signals used, the E2E check, a few multiplications. Inputs are indexed
YAW_RATE, AY, VX, STEER = 0..3, the order of `canest.core.status.InputHealth`'s STALE bits
(bit i) and FAULT bits (bit 4 + i).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, Literal

from canest.core.params import DEG, Vehicle
from canest.errors import ConfigError, DbcError
from canest.frames.codec import MessageCodec, did_you_mean
from canest.frames.e2e import ACCEPT_MAX, DEFAULT_MAX_DELTA, E2EStatus, Profile2Checker

INPUTS: tuple[str, ...] = ("yaw_rate", "ay", "vx", "steer")
YAW_RATE, AY, VX, STEER = range(4)
N_INPUTS = len(INPUTS)

G0 = 9.80665  # m/s², standard gravity
UNITS: dict[str, dict[str, float]] = {
    # input -> unit -> factor to the SI unit the estimator takes
    "yaw_rate": {"deg/s": DEG, "rad/s": 1.0},
    "ay": {"m/s2": 1.0, "g": G0},
    "vx": {"m/s": 1.0, "km/h": 1.0 / 3.6},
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
    invalid_signal: str | None = None  # non-zero value = the sender flags the sample invalid
    combine: Literal["sum", "mean"] = "sum"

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

    __slots__ = ("factor", "index", "invalid", "positions")

    def __init__(self, index: int, positions: tuple[int, ...], factor: float, invalid: int):
        self.index = index
        self.positions = positions
        self.factor = factor
        self.invalid = invalid  # position of the invalid flag, −1 if none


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
            for key, sig in [("signal", s) for s in spec.signals] + (
                [("invalid_signal", spec.invalid_signal)] if spec.invalid_signal else []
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
                s = spec_list[i]
                for sig in (*s.signals, *((s.invalid_signal,) if s.invalid_signal else ())):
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
                inv = pos[s.invalid_signal] if s.invalid_signal else -1
                feeds.append(
                    _Feed(i, tuple(pos[n] for n in s.signals), s.factor(INPUTS[i]), inv)
                )
                cycle = codec.cycle_time_s
                timeout_list[i] = TIMEOUT_CYCLES * cycle if cycle else DEFAULT_TIMEOUT_S
            checker = codec.checker(max_delta) if check_e2e and codec.e2e is not None else None
            if codec.frame_id in self._by_id:
                raise DbcError(f"message {msg_name}: frame ID {codec.frame_id:#x} used twice")
            self._by_id[codec.frame_id] = _Entry(codec, checker, feeds)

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

    def feed(self, frame_id: int, data: bytes | bytearray, t: float) -> int:
        """Take one received frame at time t; return the bit mask of inputs it updated."""
        entry = self._by_id.get(frame_id)
        if entry is None:
            return 0
        buf = entry.buf
        if not entry.codec.decode_into(data, buf):
            self.rejected += 1
            return 0
        checker = entry.checker
        if checker is not None:
            status = checker.check(data)
            entry.last_e2e = status
            if status > ACCEPT_MAX:
                self.rejected += 1
                return 0
        updated = 0
        values = self.values
        for f in entry.feeds:
            i = f.index
            if f.invalid >= 0 and buf[f.invalid] != 0.0:
                self.faults |= 16 << i
                continue
            self.faults &= ~(16 << i)
            v = 0.0
            for p in f.positions:
                v += buf[p]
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
