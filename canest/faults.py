"""Fault injection for the emulator: what a bad sensor, a bad ECU or a bad bus does to frames.

`FaultInjector.apply(t, frames)` takes the frames the emulator would send at tick t and returns
what goes on the bus instead, each with its send time. Only the four input messages are
faulted (the truth frames stay clean, to judge the service by); every fault acts inside the
window ``[t0, t1)`` of scenario time (default: always) and every random decision comes from one
seeded generator, so a seed and a spec give the same frames every run.

    fault        option                  per input frame in the window
    drop         --drop RATE             not sent, with probability RATE
    delay        --delay S               sent S seconds late (latency; order kept)
    spike        --spike INPUT[:RATE]    the value jumps by SPIKE[INPUT] (random sign), prob. RATE
    stuck        --stuck INPUT           the value is frozen at its first value in the window
    bias         --fault-bias INPUT:VALUE  VALUE added (the DBC signal's unit: deg/s, m/s2, ...)
    bad CRC      --bad-crc RATE          the CRC byte is wrong, with probability RATE
    bad counter  --bad-counter RATE      the alive counter repeats or jumps (CRC recomputed)
    burst        --burst RATE            RATE random frames per second: random standard ID
                                         (canest's own IDs included), DLC 0..8, random bytes

Spike, stuck and bias re-encode the frame with its own counter and a correct CRC: the E2E check
passes and only the service's plausibility checks can catch them.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field

from canest.frames.codec import Codec
from canest.frames.mapping import INPUTS

Frame = tuple[int, bytes]

INPUT_SIGNALS: dict[str, tuple[str, str]] = {
    # input -> (message, signal) in canest's DBC (what the emulator sends)
    "yaw_rate": ("IMU_YAW_RATE", "YAW_RATE"),
    "ay": ("IMU_ACCEL_Y", "ACCEL_Y"),
    "vx": ("VEHICLE_SPEED", "SPEED"),
    "steer": ("STEERING_ANGLE", "STEER_WHEEL_ANGLE"),
}
SPIKE: dict[str, float] = {
    # size of an injected spike, in the signal's DBC unit: well beyond any real change in 10 ms
    # (the service's InputChecks.jump: 1 rad/s, 15 m/s², 3 m/s, 0.1 rad at the wheel)
    "yaw_rate": 100.0,  # deg/s (1.75 rad/s)
    "ay": 18.0,  # m/s²
    "vx": 10.0,  # m/s
    "steer": 300.0,  # deg at the steering wheel (0.33 rad at the wheels with ratio 16)
}
KINDS = ("drop", "delay", "spike", "stuck", "bias", "bad_crc", "bad_counter", "burst")
DEFAULT_SPIKE_RATE = 0.02


@dataclass(frozen=True)
class FaultSpec:
    """Which faults, how often, when. Rates are probabilities per input frame, except burst."""

    drop: float = 0.0  # probability per input frame
    delay: float = 0.0  # s of extra latency
    spike: str | None = None  # input name
    spike_rate: float = DEFAULT_SPIKE_RATE  # probability per frame of that input
    stuck: str | None = None  # input name
    bias: tuple[str, float] | None = None  # (input name, value in the signal's unit)
    bad_crc: float = 0.0  # probability per input frame
    bad_counter: float = 0.0  # probability per input frame
    burst: float = 0.0  # random frames per second
    window: tuple[float, float] = (0.0, math.inf)  # s of scenario time, [t0, t1)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "spike_rate", "bad_crc", "bad_counter"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {v}")
        if not (0.0 <= self.delay < 10.0):
            raise ValueError(f"delay: expected 0 <= S < 10 s, got {self.delay}")
        if not (0.0 <= self.burst <= 1e6):
            raise ValueError(f"burst: expected 0..1e6 frames/s, got {self.burst}")
        for name in ("spike", "stuck"):
            v = getattr(self, name)
            if v is not None and v not in INPUTS:
                raise ValueError(f"{name}: expected one of {', '.join(INPUTS)}, got {v!r}")
        if self.bias is not None and (
            self.bias[0] not in INPUTS or not math.isfinite(self.bias[1])
        ):
            raise ValueError(
                f"bias: expected INPUT:VALUE with INPUT one of {', '.join(INPUTS)}"
                f" and a finite VALUE, got {self.bias!r}"
            )
        t0, t1 = self.window
        if not (0.0 <= t0 < t1):
            raise ValueError(f"fault window: expected 0 <= T0 < T1, got {t0}:{t1}")

    @property
    def active(self) -> bool:
        return bool(
            self.drop
            or self.delay
            or self.spike
            or self.stuck
            or self.bias
            or self.bad_crc
            or self.bad_counter
            or self.burst
        )


def parse_window(text: str) -> tuple[float, float]:
    """``T0:T1`` (s; either may be empty: ``:5``, ``10:``) -> (t0, t1)."""
    a, sep, b = text.partition(":")
    if not sep:
        raise ValueError(f"--fault-window: expected T0:T1, got {text!r}")
    try:
        t0 = float(a) if a else 0.0
        t1 = float(b) if b else math.inf
    except ValueError:
        raise ValueError(f"--fault-window: expected numbers T0:T1, got {text!r}") from None
    return t0, t1


def parse_input_rate(text: str, default: float) -> tuple[str, float]:
    """``INPUT`` or ``INPUT:RATE`` -> (input, rate)."""
    name, sep, rate = text.partition(":")
    try:
        return name, float(rate) if sep else default
    except ValueError:
        raise ValueError(f"expected INPUT[:RATE], got {text!r}") from None


def parse_bias(text: str) -> tuple[str, float]:
    name, sep, value = text.partition(":")
    if not sep:
        raise ValueError(f"--fault-bias: expected INPUT:VALUE, got {text!r}")
    try:
        return name, float(value)
    except ValueError:
        raise ValueError(f"--fault-bias: expected INPUT:VALUE, got {text!r}") from None


@dataclass
class Injected:
    """How many of each fault were injected (compare with the service's counters)."""

    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))


class FaultInjector:
    """Applies a `FaultSpec` to the emulator's frames (see the module docstring)."""

    def __init__(self, codec: Codec, spec: FaultSpec) -> None:
        self.spec = spec
        self.codec = codec
        self.rng = random.Random(spec.seed)
        self.injected = Injected()
        self._inputs = {codec[m].frame_id: name for name, (m, _) in INPUT_SIGNALS.items()}
        self._value_index = {
            codec[m].frame_id: codec[m].index(s) for m, s in INPUT_SIGNALS.values()
        }
        self._stuck_value: float | None = None
        self._pending: list[tuple[float, int, int, bytes]] = []  # heap (t_send, seq, id, data)
        self._seq = 0
        self._burst_due = 0.0  # fractional random frames carried to the next tick
        self._last_t: float | None = None

    def apply(self, t: float, frames: list[Frame]) -> list[tuple[float, Frame]]:
        """The frames to send now (tick t) or later, as (send time, frame), in send order."""
        spec = self.spec
        n = self.injected.counts
        t0, t1 = spec.window
        inside = t0 <= t < t1
        rng = self.rng
        out: list[tuple[float, Frame]] = []
        for frame_id, data in frames:
            name = self._inputs.get(frame_id)
            if name is None or not inside:
                out.append((t, (frame_id, data)))
                continue
            if spec.drop and rng.random() < spec.drop:
                n["drop"] += 1
                continue
            data = self._values(name, frame_id, data, rng)
            if spec.bad_counter and rng.random() < spec.bad_counter:
                data = self._bad_counter(frame_id, data, rng)
                n["bad_counter"] += 1
            if spec.bad_crc and rng.random() < spec.bad_crc:
                data = bytes([data[0] ^ rng.randrange(1, 256)]) + data[1:]
                n["bad_crc"] += 1
            if spec.delay:
                n["delay"] += 1
            out.append((t + spec.delay, (frame_id, data)))
        if spec.burst and inside:
            self._burst_due += spec.burst * self._tick(t)
            while self._burst_due >= 1.0:
                self._burst_due -= 1.0
                dlc = rng.randrange(0, 9)
                out.append((t, (rng.randrange(0, 0x800), rng.randbytes(dlc))))
                n["burst"] += 1
        if not inside:
            self._stuck_value = None
        # Delayed frames wait in a heap; everything due by t goes out now, in time order.
        for ts, frame in out:
            heapq.heappush(self._pending, (ts, self._seq, frame[0], frame[1]))
            self._seq += 1
        ready: list[tuple[float, Frame]] = []
        while self._pending and self._pending[0][0] <= t + 1e-9:
            ts, _, fid, d = heapq.heappop(self._pending)
            ready.append((ts, (fid, d)))
        self._last_t = t
        return ready

    def _tick(self, t: float) -> float:
        last = self._last_t
        return 0.01 if last is None or t <= last else t - last

    def _values(self, name: str, frame_id: int, data: bytes, rng: random.Random) -> bytes:
        """Spike, stuck, bias: re-encode with the frame's own counter (the CRC stays right)."""
        spec = self.spec
        spike = spec.spike == name and rng.random() < spec.spike_rate
        stuck = spec.stuck == name
        bias = spec.bias is not None and spec.bias[0] == name
        if not (spike or stuck or bias):
            return data
        codec = self.codec.by_frame_id[frame_id]
        values = codec.new_buffer()
        codec.decode_into(data, values)
        i = self._value_index[frame_id]
        n = self.injected.counts
        if stuck:
            if self._stuck_value is None:
                self._stuck_value = values[i]
            values[i] = self._stuck_value
            n["stuck"] += 1
        if bias and spec.bias is not None:
            values[i] += spec.bias[1]
            n["bias"] += 1
        if spike:
            values[i] += SPIKE[name] * (1.0 if rng.random() < 0.5 else -1.0)
            n["spike"] += 1
        payload, _ = codec.encode(values)
        return codec.protect(payload, data[1] & 0x0F)

    def _bad_counter(self, frame_id: int, data: bytes, rng: random.Random) -> bytes:
        """Repeat the previous counter (REPEATED) or jump by 5..12 (WRONG_SEQUENCE)."""
        codec = self.codec.by_frame_id[frame_id]
        c = data[1] & 0x0F
        bad = (c - 1) & 0x0F if rng.random() < 0.5 else (c + rng.randrange(4, 12)) & 0x0F
        return codec.protect(data, bad)

    def flush(self) -> list[tuple[float, Frame]]:
        """Frames still delayed at the end of the run."""
        ready = [(ts, (fid, d)) for ts, _, fid, d in sorted(self._pending)]
        self._pending.clear()
        return ready
