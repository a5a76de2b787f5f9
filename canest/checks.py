"""The input checks, one owner: every rule a received input frame meets, per frame and over arrays.

    frame (id, data, t) ──> time ──> length + decode (InputMapper) ──> integrity (per message)
        ──> quality flags ──> range ──> spike ──> low-pass, stuck bookkeeping ──> held sample
    step t ──> health(t): stale, sender-flagged, spike and stuck FAULT holds, stuck detection

`InputChecker.feed(frame_id, data, t)` takes one frame of a mapped message and says what came of
it (an int: the inputs whose sample it holds now, a `Reject` reason, CLOCK_JUMP); it owns the
held samples (`value`, `stamp`: zero-order hold, what a step uses) and every piece of the checks'
bookkeeping. `health(t)` is the InputHealth word of a step at t, with STUCK_NOW and STUCK_FOUND
besides (`Service` holds or resets the estimator on them).

The same rules over a block of frames as arrays (a recorded log, `canest.replay`): `plan(block)`
finds the clean part of the block, frames [0, end): every mapped frame accepted, no check raised,
no flag, nothing that could make the stuck check fire; `at_steps` gives the held samples and the
health word of each step in it, and `take(plan)` leaves the checker as `feed` of those frames
would. The per-frame path then takes the frame at `end`; the block path may start again once
`quiet()`. Tests replay random logs with random faults and thresholds both ways and compare
every step (tests/unit/test_checks_equivalence.py).

A message's integrity check plugs in through `Integrity`: `check` per frame, `check_array` and
`take_array` over arrays. AUTOSAR E2E profile 2 declared in the DBC is
`canest.frames.e2e.Profile2Checker`; the schemes a configuration gives per message
(``integrity:``: vendor checksums, AUTOSAR profiles 1, 2, 5, counters) are
`canest.frames.integrity.MessageIntegrity` (`build_integrity`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any, Protocol

from canest.config import InputChecks
from canest.core.params import Guards
from canest.errors import ConfigError
from canest.frames.e2e import ACCEPT_MAX, DEFAULT_MAX_DELTA, E2EStatus
from canest.frames.integrity import IntegritySpec, build
from canest.frames.mapping import INPUTS, N_INPUTS, InputMapper

if TYPE_CHECKING:
    import numpy as np

    from canest.io.frames import FrameArrays


class Reject(IntEnum):
    """Why a frame was rejected (`feed`'s result >> REASON_SHIFT); the names are the keys of
    `canest.service.Counters.rejected_by`."""

    NONE = 0
    DLC = 1  # a length other than the DBC's
    CRC = 2  # integrity: a bad CRC
    REPEATED = 3  # integrity: the alive counter repeated (stale data)
    WRONG_SEQUENCE = 4  # integrity: the alive counter jumped
    OUT_OF_RANGE = 5  # a sample outside the guards' range (the frame's other inputs are taken)
    NON_FINITE = 6  # a sample that is no finite number (likewise)
    TIME_BACKWARDS = 7  # earlier than the last frame taken (beyond TIME_TOLERANCE_S)
    BAD_TIME = 8  # a time stamp that is no finite number within ±MAX_TIME_S


REASON_NAMES: dict[int, str] = {int(r): r.name.lower() for r in Reject if r}
INPUT_BITS = 0x0F
"""`feed`'s result, bit i: the frame's sample of input i is the held one now."""
REASON_SHIFT = 8
"""`feed`'s result >> REASON_SHIFT & 0x0F: the `Reject` reason (0: none)."""
CLOCK_JUMP = 1 << 12
"""`feed`'s result: the frames' clock jumped back for good; the frame was not taken. The caller
moves its time line (`reanchor`) and feeds the frame again."""
HEALTH_BITS = 0xFF
"""`health`'s InputHealth bits (STALE bits 0..3, FAULT bits 4..7)."""
STUCK_NOW = 1 << 8
"""`health`: an input is stuck now (the estimator is held)."""
STUCK_FOUND = 1 << 9
"""`health`: an input was found stuck at this step (the learned stiffness goes back)."""

MAX_TIME_S = 1e10
"""s, the largest time stamp magnitude taken (317 years: any epoch or monotonic time). Beyond
it t + dt rounds to t (1e308) or is no number (inf, NaN): such a frame is rejected (bad_time)
and never moves the step schedule."""
TIME_TOLERANCE_S = 0.001
"""A frame up to this much earlier than the last one is taken at the last one's time (the
kernel's time stamps mapped onto the monotonic clock jitter by microseconds)."""
CLOCK_JUMP_FRAMES = 10
"""Input frames in a row, each earlier than the last one taken by more than TIME_TOLERANCE_S,
after which (with CLOCK_JUMP_S) the frames' clock is taken to have jumped back for good (a
replayed log restarting, a clock step) and the caller re-anchors on the new time line. Fewer,
or any frame on the old time line in between, are out-of-order frames (a late sender, a merged
log): rejected as time_backwards, as a single one always is."""
CLOCK_JUMP_S = 0.1
"""s of their own (new) time line the backwards frames must span too, so that a burst of late
frames arriving at once is not taken for a new clock."""
JUMP_DT = 0.01
"""s: the interval `InputChecks.jump` is given for."""
STUCK_MARGIN_S = 1e-6
"""s (plus 1e-12 of the times' magnitude): how much sooner than `stuck_s` the block path
assumes the stuck check might fire (the rounding of the step times)."""

_ALL_INPUTS = (1 << N_INPUTS) - 1
_SET_BITS = tuple(tuple(i for i in range(N_INPUTS) if m >> i & 1) for m in range(1 << N_INPUTS))
"""The input indices whose bits are set, per bit mask."""
_E2E_REJECT = {
    E2EStatus.CRC_ERROR: Reject.CRC,
    E2EStatus.REPEATED: Reject.REPEATED,
    E2EStatus.WRONG_SEQUENCE: Reject.WRONG_SEQUENCE,
}
_E2E_WHY = {
    E2EStatus.CRC_ERROR: "a bad checksum or CRC",
    E2EStatus.REPEATED: "a repeated or jumping alive counter",
    E2EStatus.WRONG_SEQUENCE: "a repeated or jumping alive counter",
}


class Integrity(Protocol):
    """A message's integrity check (CRC, alive counter), the same rules per frame and over
    arrays. `check` is the per-frame check (it updates the state); `check_array` gives the
    status `check` would give each row of a payload matrix (the message's frames in order,
    each of its length) from the state now, without changing it; `take_array` leaves the
    state as `check` of those rows would."""

    def check(self, data: bytes | bytearray) -> E2EStatus: ...

    def check_array(self, data: np.ndarray) -> np.ndarray: ...

    def take_array(self, data: np.ndarray) -> None: ...

    def state(self) -> object:
        """A comparable view of the state (what the next frame's check depends on)."""
        ...


def build_integrity(
    mapper: InputMapper,
    specs: Mapping[str, IntegritySpec] | None = None,
    require: bool = False,
    check_e2e: bool = True,
    max_delta: int = DEFAULT_MAX_DELTA,
) -> tuple[dict[int, Integrity], dict[int, str]]:
    """The integrity check of each mapped message (bus ID -> check) and what protects each
    (bus ID -> "none", "AUTOSAR E2E profile 2 (DBC) + ...", "Toyota checksum", ...): the
    configuration's (``integrity.MESSAGE``) where it gives one, else the DBC's E2E profile 2
    attributes (unless not `check_e2e`). ConfigError for a message the inputs do not map, and,
    if `require` (``dbc.require_protection``), for a mapped message left unprotected."""
    from canest.frames.codec import did_you_mean

    specs = specs or {}
    by_name = {c.name: (fid, c) for fid, c in mapper.codecs.items()}
    for name in specs:
        if name not in by_name:
            raise ConfigError(
                f"integrity.{name}",
                f"expected a message the inputs map ({', '.join(by_name)}), got "
                f"{name!r}{did_you_mean(name, by_name)}",
            )
    checks: dict[int, Integrity] = {}
    what: dict[int, str] = {}
    for name, (fid, codec) in by_name.items():
        spec = specs.get(name)
        if spec is not None:
            m = build(spec, codec.message, f"integrity.{name}")
            checks[fid] = m
            what[fid] = m.describe()
        elif codec.e2e is not None and check_e2e:
            checks[fid] = codec.checker(max_delta)
            what[fid] = "AUTOSAR E2E profile 2 (DBC) + 4-bit alive counter"
        else:
            what[fid] = "none"
    if require:
        bare = [c.name for fid, c in mapper.codecs.items() if fid not in checks]
        if bare:
            raise ConfigError(
                f"integrity.{bare[0]}",
                f"expected a check of every mapped message (dbc.require_protection"
                f" is true), got none for {', '.join(bare)}: give each its kind "
                f"(e.g. integrity: {{{bare[0]}: {{kind: counter}}}}) or set "
                f"dbc.require_protection: false",
            )
    return checks, what


@dataclass
class Samples:
    """One input's samples in a block's clean part: frame indices, times (s), values (SI)."""

    frames: np.ndarray
    t: np.ndarray
    v: np.ndarray
    lp: list[float] | None = None  # the low-pass after each sample (`InputChecker._low_pass`)


def _before(si: Samples | None, end: int) -> Samples | None:
    """The samples of frames before `end` (None if none)."""
    if si is None:
        return None
    import numpy as np

    m = int(np.searchsorted(si.frames, end))
    if m == len(si.frames):
        return si
    return (
        None
        if not m
        else Samples(si.frames[:m], si.t[:m], si.v[:m], None if si.lp is None else si.lp[:m])
    )


@dataclass
class BlockPlan:
    """What `InputChecker.plan` found of a block: frames [0, end) are clean (`why` the frame at
    `end` is not; "" if the block ends there)."""

    end: int
    why: str = ""
    mapped: int = 0  # frames of mapped messages in [0, end)
    mapped_by_id: dict[int, int] = field(default_factory=dict)  # of each message, [0, end)
    samples: list[Samples | None] = field(default_factory=lambda: [None] * N_INPUTS)
    payloads: dict[int, np.ndarray] = field(default_factory=dict)  # per protected ID, [0, end)
    last_t: float = -math.inf  # the last mapped frame's time in [0, end)


class _Cut:
    """The first frame the block path cannot take, and why."""

    def __init__(self, n: int) -> None:
        self.at = n
        self.why = ""

    def frame(self, j: int, why: str) -> None:
        if j < self.at:
            self.at, self.why = j, why

    def first(self, bad: np.ndarray, frames: np.ndarray, why: str) -> None:
        """Cut at the first frame of `frames` (frame indices) where `bad` is True."""
        import numpy as np

        k = np.flatnonzero(bad)
        if len(k):
            self.frame(int(frames[k[0]]), why)


class InputChecker:
    """The checks of the four inputs and the samples they hold (see the module docstring).

    Public, read by others, written only here: `value[i]` the held sample of input i (SI, NaN
    before the first), `stamp[i]` its time (−inf before the first), `spikes[i]` samples
    dropped as spikes, `stuck[i]` stuck episodes found.
    """

    def __init__(
        self,
        mapper: InputMapper,
        checks: InputChecks,
        guards: Guards,
        check_e2e: bool = True,
        max_delta: int = DEFAULT_MAX_DELTA,
        integrity: Mapping[str, IntegritySpec] | None = None,
        require_protection: bool = False,
    ) -> None:
        self.mapper = mapper
        self.checks = ch = checks
        self.timeouts = mapper.timeouts
        self._lo = (-guards.r_in_max, -guards.ay_max, -guards.vx_max, -guards.delta_max)
        self._hi = (guards.r_in_max, guards.ay_max, guards.vx_max, guards.delta_max)
        self._rate = tuple(j / JUMP_DT for j in ch.jump)  # largest rate of change, unit/s
        self._refd_by = tuple(
            tuple(j for j in range(N_INPUTS) if ch.stuck_ref[j] == i) for i in range(N_INPUTS)
        )
        self._stuck_inputs = tuple(
            i for i in range(N_INPUTS) if ch.stuck_ref[i] >= 0 and math.isfinite(ch.stuck_s[i])
        )
        self._integrity, self.protection = build_integrity(
            mapper, integrity, require_protection, check_e2e, max_delta
        )
        """`protection[bus ID]`: what checks each mapped message ("none" if nothing)."""
        # --- state (all allocated here; `feed` and `health` allocate nothing)
        self.value = [math.nan] * N_INPUTS  # held sample per input, SI
        self.stamp = [-math.inf] * N_INPUTS  # its time, s
        self.spikes = [0] * N_INPUTS
        self.stuck = [0] * N_INPUTS
        self._spike_t = [-math.inf] * N_INPUTS  # time the spike check measures from (−inf:
        #                                         none, also after a re-anchor)
        self._spike_run = [0] * N_INPUTS  # spikes in a row
        self._lp = [math.nan] * N_INPUTS  # low-passed held value per input (stuck_ref_tau)
        self._const_val = [math.nan] * N_INPUTS  # value held since _const_since
        self._const_since = [math.inf] * N_INPUTS
        self._ref_lo = [math.inf] * N_INPUTS  # range of the reference's low-pass since then
        self._ref_hi = [-math.inf] * N_INPUTS
        self._fault_until = [-math.inf] * N_INPUTS  # FAULT bit i held up to this time
        self._flagged = 0  # FAULT bits of inputs whose last frame their sender flagged invalid
        self._stuck_mask = 0  # FAULT bits of inputs stuck now
        self._last_rx = -math.inf  # time of the last frame taken
        self._back_n = 0  # frames in a row earlier than _last_rx (a clock jump?)
        self._back_t0 = self._back_last = -math.inf  # first and latest time of that run

    # --- per frame ----------------------------------------------------------------------------

    @property
    def last_time(self) -> float:
        """s, the time of the last frame taken (−inf: none)."""
        return self._last_rx

    @property
    def flagged(self) -> int:
        """InputHealth FAULT bits of the inputs whose last sample their sender flagged invalid
        (until a valid one comes)."""
        return self._flagged

    @property
    def backwards_run(self) -> tuple[int, float]:
        """Frames in the current run of frames earlier than the last one taken, and the first
        one's time."""
        return self._back_n, self._back_t0

    def feed(self, frame_id: int, data: bytes | bytearray, t: float) -> int:
        """Take a frame of a mapped message received at time t (s). Never raises.

        Returns the inputs whose held sample it is now (bits 0..3), the `Reject` reason if it
        was rejected (<< REASON_SHIFT: the whole frame, or one of its samples; 0: accepted),
        or CLOCK_JUMP (not taken: the caller re-anchors its time line and feeds it again).
        0: accepted, and nothing taken (every input it carries flagged invalid)."""
        if not -MAX_TIME_S <= t <= MAX_TIME_S:  # NaN fails too
            return Reject.BAD_TIME << REASON_SHIFT
        if t < self._last_rx:
            if t >= self._last_rx - TIME_TOLERANCE_S:
                t = self._last_rx  # clock jitter of two time sources, not time going back
            elif self._clock_jumped(t):
                return CLOCK_JUMP
            else:
                return Reject.TIME_BACKWARDS << REASON_SHIFT
        self._back_n = 0
        self._last_rx = t
        carried = self.mapper.decode(frame_id, data)
        if carried < 0:
            return Reject.DLC << REASON_SHIFT
        integrity = self._integrity.get(frame_id)
        if integrity is not None:
            status = integrity.check(data)
            if status > ACCEPT_MAX:
                return _E2E_REJECT[status] << REASON_SHIFT
        taken = carried & _ALL_INPUTS
        # a sample flagged invalid by its sender: FAULT until a valid one comes
        self._flagged = (self._flagged & ~(taken << 4)) | (carried & 0xF0)
        if not taken:
            return 0
        return self._check_samples(taken, t)

    def _clock_jumped(self, t: float) -> bool:
        """Count a frame earlier than the last one taken; True once such frames have persisted
        (CLOCK_JUMP_FRAMES in a row over CLOCK_JUMP_S s of their own time line)."""
        if self._back_n and t >= self._back_last - TIME_TOLERANCE_S:
            self._back_n += 1
            if t > self._back_last:
                self._back_last = t
        else:  # the first of a run, or the new time line itself went back: start over
            self._back_n = 1
            self._back_t0 = self._back_last = t
        return self._back_n >= CLOCK_JUMP_FRAMES and t - self._back_t0 >= CLOCK_JUMP_S - 1e-9

    def reanchor(self, d: float) -> None:
        """The caller's time line moved by d s (a clock jump, `Service`): the held samples'
        stamps and the FAULT and stuck timers keep their distance to the present; the next
        sample of each input is not compared with the one before the jump (no spike check
        across it: a restarted log is a new drive); the next frame is taken at any time."""
        for i in range(N_INPUTS):
            self.stamp[i] += d  # (-inf stays -inf: no sample yet)
            self._spike_t[i] = -math.inf
            self._const_since[i] += d
            self._fault_until[i] += d
        self._last_rx = -math.inf
        self._back_n = 0

    def _check_samples(self, taken: int, t: float) -> int:
        """Range, spike and stuck bookkeeping of the samples a frame carries (the mapper's
        `sample`); returns the inputs held now and the first sample's reject reason."""
        sample = self.mapper.sample
        value, stamp, spike_t = self.value, self.stamp, self._spike_t
        ch = self.checks
        lo, hi, rate, timeouts = self._lo, self._hi, self._rate, self.timeouts
        held = 0
        reason = 0
        for i in _SET_BITS[taken]:
            v = sample[i]
            if not lo[i] <= v <= hi[i]:  # NaN fails too
                reason = reason or (Reject.OUT_OF_RANGE if v - v == 0.0 else Reject.NON_FINITE)
                continue
            age = t - spike_t[i]
            # |x_k − x_held| > jump · max(Δt, 10 ms): no car moves (or measures) that fast
            if age <= timeouts[i] and abs(v - value[i]) > rate[i] * max(age, JUMP_DT):
                self.spikes[i] += 1
                self._fault_until[i] = t + ch.fault_hold_s
                self._spike_run[i] += 1
                if self._spike_run[i] < ch.spike_accept:
                    continue
            self._spike_run[i] = 0
            lp = self._lp[i]
            a = min(1.0, age / ch.stuck_ref_tau)  # age is inf for the first sample
            lp = v if lp != lp else lp + a * (v - lp)  # lp != lp: NaN, no sample yet
            self._lp[i] = lp
            value[i] = v
            stamp[i] = t
            spike_t[i] = t
            held |= 1 << i
            # stuck bookkeeping: when the value changes, restart the reference's range
            if v != self._const_val[i]:
                self._const_val[i] = v
                self._const_since[i] = t
                ref = ch.stuck_ref[i]
                if ref >= 0:
                    self._ref_lo[i] = self._ref_hi[i] = self._lp[ref]
            for j in self._refd_by[i]:
                if lp < self._ref_lo[j]:
                    self._ref_lo[j] = lp
                if lp > self._ref_hi[j]:
                    self._ref_hi[j] = lp
        return held | reason << REASON_SHIFT

    # --- per step -------------------------------------------------------------------------------

    def health(self, t: float) -> int:
        """The InputHealth word of a step at t: STALE (no sample within the input's timeout),
        FAULT (flagged by its sender; a spike or stuck episode, held `fault_hold_s`), with
        STUCK_NOW and STUCK_FOUND besides. Finds stuck inputs: the same value for `stuck_s`
        while the reference input's low-pass moved by more than `stuck_move`."""
        ch = self.checks
        word = self._flagged
        stamp, timeouts = self.stamp, self.timeouts
        for i in range(N_INPUTS):
            if t - stamp[i] > timeouts[i]:
                word |= 1 << i
        stuck = 0
        for i in self._stuck_inputs:
            if (
                t - self._const_since[i] >= ch.stuck_s[i]
                and self._ref_hi[i] - self._ref_lo[i] > ch.stuck_move[i]
            ):
                stuck |= 16 << i
                self._fault_until[i] = t + ch.fault_hold_s
        new = stuck & ~self._stuck_mask
        if new:
            word |= STUCK_FOUND
            for i in range(N_INPUTS):
                if new & (16 << i):
                    self.stuck[i] += 1
        self._stuck_mask = stuck
        if stuck:
            word |= STUCK_NOW
        fu = self._fault_until
        for i in range(N_INPUTS):
            if t < fu[i]:
                word |= 16 << i
        return word

    # --- over arrays ------------------------------------------------------------------------------

    def quiet(self) -> str:
        """ "" if the block path may start now, else why not: an input stuck or flagged
        invalid now, or frames in a row earlier than the last one taken."""
        if self._stuck_mask:
            return "an input is stuck"
        if self._flagged:
            return "an input is flagged invalid"
        if self._back_n:
            return "frames earlier than the last one taken"
        return ""

    def plan(self, block: FrameArrays) -> BlockPlan:
        """The clean part of `block` (frames in log order, mapped or not) from the state now:
        frames [0, end) of which every mapped one `feed` would accept with every sample taken,
        no check raised, none flagged, and no stuck check able to fire at a step up to the last
        of them; `why` the frame at `end` is not (the first the per-frame path must take).
        Does not change the checker."""
        import numpy as np

        n = len(block)
        why = self.quiet()
        if why or not n:
            return BlockPlan(0, why or "no frames")
        t = block.t
        cut = _Cut(n)
        every = np.arange(n)
        cut.first(
            ~(np.abs(t) <= MAX_TIME_S),
            every,
            "a time stamp that is no finite number within ±MAX_TIME_S",
        )
        if n > 1:
            cut.first(t[1:] < t[:-1], every[1:], "a frame earlier than the one before it")
        src: list[tuple[np.ndarray, np.ndarray] | None] = [None] * N_INPUTS
        payloads: dict[int, np.ndarray] = {}
        sels: dict[int, np.ndarray] = {}
        for fid, codec in self.mapper.codecs.items():
            sel = np.flatnonzero(block.ids == fid)
            if not len(sel):
                continue
            cut.first(
                t[sel[:1]] < self._last_rx, sel[:1], "a frame earlier than the last one taken"
            )
            length = codec.length
            bad = np.flatnonzero(block.lengths[sel] != length)
            if len(bad):
                cut.frame(int(sel[bad[0]]), f"{codec.name}: a frame of the wrong length")
                sel = sel[: bad[0]]  # the frames before it (the rest are not taken)
                if not len(sel):
                    continue
            if block.data.shape[1] < length:
                cut.frame(int(sel[0]), f"{codec.name}: a frame of the wrong length")
                continue
            data = block.data[sel, :length]
            integrity = self._integrity.get(fid)
            if integrity is not None:
                status = integrity.check_array(data)
                k = np.flatnonzero(status > ACCEPT_MAX)
                if len(k):
                    cut.frame(
                        int(sel[k[0]]), f"{codec.name}: {_E2E_WHY[E2EStatus(int(status[k[0]]))]}"
                    )
                payloads[fid] = data
            decoded = self.mapper.decode_array(fid, data)
            if decoded is None:
                cut.frame(
                    int(sel[0]),
                    f"{codec.name}: a payload over 8 bytes or a signal over "
                    f"62 bits (decoded per frame only)",
                )
                continue
            sels[fid] = sel
            for i, v, flagged in decoded:
                cut.first(flagged, sel, f"{codec.name}: a sample flagged invalid")
                src[i] = (sel, v)
        for i in range(N_INPUTS):
            s = src[i]
            if s is not None:
                self._sample_problems(i, s[0], t[s[0]], s[1], cut)
        samples: list[Samples | None] = [None] * N_INPUTS
        for i in range(N_INPUTS):
            s = src[i]
            if s is not None:
                samples[i] = Samples(s[0], t[s[0]], s[1])
        end = cut.at
        if end and self._stuck_inputs:
            # on the samples before the cut only: one past it (a clock jumping back, say) is
            # not taken, and must not end a run of one value the per-frame path sees go on
            samples = [_before(si, end) for si in samples]
            t_end = float(t[end - 1])
            for i in self._stuck_inputs:
                self._stuck_problem(i, samples, t_end, cut)
        end = cut.at
        mapped = 0
        last_t = -math.inf
        samples = [_before(si, end) for si in samples]
        by_id: dict[int, int] = {}
        for fid, sel in sels.items():
            m = int(np.searchsorted(sel, end))
            mapped += m
            by_id[fid] = m
            if m:
                last_t = max(last_t, float(t[sel[m - 1]]))
            if fid in payloads:
                payloads[fid] = payloads[fid][:m]
        for fid in list(payloads):
            if fid not in sels:
                del payloads[fid]
        return BlockPlan(
            end=end,
            why=cut.why,
            mapped=mapped,
            mapped_by_id=by_id,
            samples=samples,
            payloads=payloads,
            last_t=last_t,
        )

    def _sample_problems(
        self, i: int, frames: np.ndarray, t: np.ndarray, v: np.ndarray, cut: _Cut
    ) -> None:
        """Cut where `_check_samples` would reject, or drop as a spike, a sample of input i:
        outside the guards' range (NaN too), or a jump by the spike rule (from the held
        sample on)."""
        import numpy as np

        name = INPUTS[i]
        cut.first(
            ~((self._lo[i] <= v) & (v <= self._hi[i])),
            frames,
            f"{name}: a sample outside the guards' range",
        )
        prev_v = np.r_[self.value[i], v[:-1]]
        prev_t = np.r_[self._spike_t[i], t[:-1]]
        with np.errstate(over="ignore", invalid="ignore"):  # (times past a cut: no numbers)
            age = t - prev_t
            jump = np.abs(v - prev_v) > self._rate[i] * np.maximum(age, JUMP_DT)
        cut.first((age <= self.timeouts[i]) & jump, frames, f"{name}: a spike (the jump rule)")

    def _low_pass(self, i: int, s: Samples) -> list[float]:
        """`_check_samples`' low-pass of input i after each of its samples `s` (from the state
        now), kept in `s.lp`."""
        if s.lp is None:
            tau = self.checks.stuck_ref_tau
            out = []
            lp = self._lp[i]
            last = self._spike_t[i]
            for tk, vk in zip(s.t.tolist(), s.v.tolist(), strict=True):
                a = min(1.0, (tk - last) / tau)  # inf for the first sample
                lp = vk if lp != lp else lp + a * (vk - lp)
                last = tk
                out.append(lp)
            s.lp = out
        return s.lp

    def _stuck_problem(
        self, i: int, samples: Sequence[Samples | None], t_end: float, cut: _Cut
    ) -> None:
        """Cut where the stuck check of input i might fire at a step up to t_end: at the frame
        starting the first run of one value that might be found stuck (frame 0 for the run
        going on when the block starts).

        It fires at a step `stuck_s` or more after the input's value last changed, if by then
        its reference input's low-pass has moved over more than `stuck_move` since that
        change. Each run of one value that lasts that long (to the next change, or to t_end;
        less a margin for the rounding of the step times) must see its reference move less:
        the range is taken over the reference's low-pass from its last sample before the
        change to its first after the run, and the range held when the block starts for the
        run going on then (a superset of what the check sees, so never less safe)."""
        import numpy as np

        ch = self.checks
        ref = ch.stuck_ref[i]
        si, sr = samples[i], samples[ref]
        margin = STUCK_MARGIN_S + 1e-12 * abs(t_end)
        if si is not None:
            v, ti = si.v, si.t
            change = np.flatnonzero(v != np.r_[self._const_val[i], v[:-1]])
            starts = ti[change]
            ends = np.r_[ti[change[1:]], t_end] if len(change) else np.zeros(0)
            first_frames = si.frames[change]
            carried_end = float(ti[change[0]]) if len(change) else t_end
        else:
            starts = ends = first_frames = np.zeros(0)
            carried_end = t_end
        lp = np.array(self._low_pass(ref, sr)) if sr is not None else np.zeros(0)
        # the run going on at the block's start (none before the input's first sample)
        if (
            self._const_since[i] != math.inf
            and carried_end - self._const_since[i] + margin >= ch.stuck_s[i]
        ):
            hi_k = (
                len(lp)
                if si is None or not len(change) or sr is None
                else int(np.searchsorted(sr.frames, first_frames[0], side="right"))
            )
            seen = [
                x for x in (self._ref_lo[i], self._ref_hi[i], self._lp[ref]) if math.isfinite(x)
            ] + lp[:hi_k].tolist()
            if seen and max(seen) - min(seen) > ch.stuck_move[i]:
                cut.frame(
                    0,
                    f"{INPUTS[i]}: one value held since before the block while "
                    f"{INPUTS[ref]} moved (the stuck check)",
                )
                return
        if si is None:
            return
        long_runs = np.flatnonzero(ends - starts + margin >= ch.stuck_s[i])
        for k in long_runs.tolist():
            f0 = int(first_frames[k])
            if f0 >= cut.at:
                return
            if sr is None:
                seen_list = [self._lp[ref]] if math.isfinite(self._lp[ref]) else []
            else:
                lo = int(np.searchsorted(sr.frames, f0, side="left")) - 1
                hi = (
                    int(np.searchsorted(sr.frames, first_frames[k + 1], side="right"))
                    if k + 1 < len(first_frames)
                    else len(sr.frames)
                )
                seen_list = lp[max(lo, 0) : max(hi, lo + 1, 1)].tolist()
                if lo < 0 and math.isfinite(self._lp[ref]):
                    seen_list.append(self._lp[ref])
            if seen_list and max(seen_list) - min(seen_list) > ch.stuck_move[i]:
                cut.frame(
                    f0,
                    f"{INPUTS[i]}: one value held {float(ends[k] - starts[k]):.3g} s "
                    f"while {INPUTS[ref]} moved (the stuck check)",
                )
                return

    def at_steps(
        self, p: BlockPlan, steps: np.ndarray, before: np.ndarray
    ) -> tuple[list[list[float]], list[int]]:
        """The held sample of each input and the health word at each step of a block's clean
        part: `steps` their times (s), `before[k]` how many of the block's frames come before
        step k. The health has no STUCK_* bits (`plan` saw none could fire) and nothing
        flagged (`quiet`)."""
        import numpy as np

        health = np.zeros(len(steps), dtype=np.int64)
        inputs: list[list[float]] = []
        for i in range(N_INPUTS):
            s = p.samples[i]
            if s is None:
                value = np.full(len(steps), self.value[i])
                stamp = np.full(len(steps), self.stamp[i])
            else:
                k = np.searchsorted(s.frames, before, side="left") - 1  # its last sample
                have = k >= 0
                kk = np.maximum(k, 0)
                value = np.where(have, s.v[kk], self.value[i])
                stamp = np.where(have, s.t[kk], self.stamp[i])
            inputs.append(value.tolist())
            health |= np.where(steps - stamp > self.timeouts[i], 1 << i, 0)
            health |= np.where(steps < self._fault_until[i], 16 << i, 0)
        return inputs, health.tolist()

    def take(self, p: BlockPlan) -> None:
        """Leave the checker as `feed` of the frames [0, p.end) of its block would: the held
        samples, the integrity checks' counters, the low-pass and stuck bookkeeping."""
        import numpy as np

        for fid, rows in p.payloads.items():
            if len(rows):
                self._integrity[fid].take_array(rows)
        ch = self.checks
        changed_at: list[int] = [-1] * N_INPUTS  # frame of each input's last change, -1: none
        for i in range(N_INPUTS):
            s = p.samples[i]
            if s is None:
                continue
            lp = self._low_pass(i, s)
            v = s.v
            change = np.flatnonzero(v != np.r_[self._const_val[i], v[:-1]])
            if len(change):
                changed_at[i] = int(s.frames[change[-1]])
                self._const_since[i] = float(s.t[change[-1]])
                self._const_val[i] = float(v[-1])
            self.value[i] = float(v[-1])
            self.stamp[i] = self._spike_t[i] = float(s.t[-1])
            self._spike_run[i] = 0
            s.lp = lp
        lps = [None if s is None else s.lp for s in p.samples]
        for i in range(N_INPUTS):
            ref = ch.stuck_ref[i]
            if ref < 0:
                continue
            sr, lr = p.samples[ref], lps[ref]
            if changed_at[i] >= 0:
                # reset when input i last changed, to the reference's low-pass then (a
                # reference sample in the same frame counts if its input comes first)
                if sr is None:
                    start = self._lp[ref]
                    updates: list[float] = []
                else:
                    k0 = int(
                        np.searchsorted(
                            sr.frames, changed_at[i], side="right" if ref < i else "left"
                        )
                    )
                    start = lr[k0 - 1] if k0 else self._lp[ref]  # type: ignore[index]
                    updates = lr[k0:]  # type: ignore[index]
                lo = hi = start
            else:
                lo, hi = self._ref_lo[i], self._ref_hi[i]
                updates = lr if lr is not None else []
            for x in updates:
                if x < lo:
                    lo = x
                if x > hi:
                    hi = x
            self._ref_lo[i], self._ref_hi[i] = lo, hi
        for i in range(N_INPUTS):
            lp_i = lps[i]
            if lp_i:
                self._lp[i] = lp_i[-1]
        if p.last_t > self._last_rx:
            self._last_rx = p.last_t
        self._back_n = 0

    def state(self) -> dict[str, Any]:
        """Every piece of the checker's state, by name (to compare two checkers)."""
        out: dict[str, Any] = {
            k: (list(v) if isinstance(v, list) else v)
            for k, v in vars(self).items()
            if isinstance(v, int | float | list)
        }
        out["integrity"] = {fid: c.state() for fid, c in self._integrity.items()}
        return out
