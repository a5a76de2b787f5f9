"""The fixed-step loop between a CAN bus and the estimator core.

    bus frames ──> InputChecker.feed (time, decode, E2E, range, spike) ──> held samples ─┐
                                                                                    │ every dt
    bus frames <── outputs (encode, counter, CRC) <── Estimator.step or hold <── health ┘

`Service` itself does no I/O: `receive(frame_id, data, t)` takes a frame, `advance(t, send)`
runs every step due up to time t and hands the output frames that fell due to `send`;
`take_block(frames, send)` does both over a block of recorded frames as arrays, as far as they
are clean (the offline replay, `canest.replay`). The input checks and the samples they hold
are `canest.checks.InputChecker`'s (`Service.inputs`). The DBCs come in compiled
(`Service.from_config` loads them). The live loop (`canest.live.LiveLoop`) feeds it from a
bus and a monotonic clock; the demo drives it in lock-step with the emulator
on a virtual bus; a log replay drives it from recorded times.

Nothing in the loop raises (docs/faults.md): a bad frame is rejected and counted by reason
(`Counters.rejected_by`, the status frame's REJECT_REASON), an implausible, spiking or stuck
input sets its FAULT bit and holds or freezes the estimator, v_y and r are valid again only
after `InputChecks.recover_s` of healthy inputs, a non-finite estimate is reset to the last
good learned stiffness (RESET), and the live loop survives a failing or vanished bus.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from canest.checks import (
    CLOCK_JUMP,
    HEALTH_BITS,
    MAX_TIME_S,
    REASON_NAMES,
    REASON_SHIFT,
    STUCK_FOUND,
    STUCK_NOW,
    InputChecker,
    Reject,
)
from canest.config import Config, InputChecks, naming_the_file  # (InputChecks: `checks`)
from canest.core import status as st
from canest.core.estimator import Estimator, Learned, make_estimator
from canest.core.status import InputHealth, Status
from canest.errors import ConfigError, DbcError
from canest.frames import dbcache
from canest.frames.codec import (
    Codec,
    MessageCodec,
    bus_id,
    did_you_mean,
)
from canest.frames.e2e import AliveCounter
from canest.frames.integrity import IntegritySpec
from canest.frames.mapping import INPUTS, N_INPUTS, InputMapper, load_vehicle_dbc
from canest.io.frames import FrameArrays

log = logging.getLogger(__name__)

SendFn = Callable[[int, bytes], None]

RESYNC_S = 0.5
"""If the loop falls this far behind its step schedule it skips ahead instead of catching up."""
ADVANCE_EPS = 1e-9
"""s, the tolerance on a due time: of a step (`Service.advance`) and of an output frame
(`_send_due`); the replay and its vectorised path schedule with the same one."""

PHASE_LAG = 0.5
"""Target delay, in steps, from the arrival of the yaw-rate frame to the step that uses it.
Half a step is the most margin both ways: the other inputs of the same cycle may come up to
dt/2 later (a busy gateway, a one-CPU VM) and still be used with it, and the next cycle's
frames may come up to dt/2 early without being mixed in."""
PHASE_GAIN = 0.05
"""Fraction of the phase error corrected per yaw-rate frame (a slow first-order lock)."""

STATE_INVALID_ON = 0xFF
"""Any stale or faulty input makes v_y and r invalid (InputHealth bits)."""
STALE_BITS = 0x0F
"""InputHealth STALE bits (bit i = input i)."""

REJECT_REASONS: tuple[str, ...] = (
    "dlc",
    "crc",
    "repeated",
    "wrong_sequence",
    "out_of_range",
    "non_finite",
    "time_backwards",
    "spoofed",
    "remote",
    "bad_time",
    "other",
)
"""Why a frame was rejected: the keys of `Counters.rejected_by` (remote: a remote frame
(RTR) of an input's ID, which carries no data; bad_time: a time stamp that is not a finite
number within ±MAX_TIME_S)."""
REJECT_CODES: dict[str, int] = {
    # reason -> the status frame's REJECT_REASON value (the DBC's value table)
    "dlc": 1,
    "crc": 2,
    "repeated": 3,
    "wrong_sequence": 4,
    "out_of_range": 5,
    "non_finite": 5,
    "time_backwards": 6,
    "spoofed": 7,
    "remote": 1,
    "bad_time": 6,
    "other": 1,
}
GAP_S = 1.0
"""s: when the clock is this far past the step schedule (a silent bus or a stalled loop live,
a gap in a log's time stamps), the steps of the gap are not run one by one (the inputs are
stale meanwhile: the estimator would be held through all of them): the schedule restarts at
the new time (`Counters.gaps`), with the estimator's states and learned stiffness as they were."""
_SAMPLE_REASONS = frozenset({Reject.OUT_OF_RANGE, Reject.NON_FINITE})
"""`Reject` reasons of one sample of a frame: the frame's other samples are taken."""
_CF_CR_VALID = st.CF_VALID | st.CR_VALID
_IZ_M_VALID = st.IZ_M_VALID
_VY_R_VALID = st.VY_VALID | st.R_VALID
_RESET = st.RESET
_perf_counter = time.perf_counter  # Counters.step_s


def _reject_counts() -> dict[str, int]:
    return dict.fromkeys(REJECT_REASONS, 0)


@dataclass
class Counters:
    """What the service has seen and done; exported in the status frame and the report."""

    frames_rx: int = 0  # frames received that canest maps (inputs)
    frames_tx: int = 0  # frames sent
    frames_rejected: int = 0  # frames rejected, every reason (see rejected_by)
    tx_errors: int = 0  # sends that failed (bus down, queue full)
    steps: int = 0  # estimator steps
    overruns: int = 0  # times the loop fell behind by more than RESYNC_S and skipped ahead
    gaps: int = 0  # times the clock was more than GAP_S past the schedule: steps skipped
    gap_s: float = 0.0  # s of steps skipped over those gaps
    step_s: float = 0.0  # wall time spent in Estimator.step, s
    rejected_by: dict[str, int] = field(default_factory=_reject_counts)
    spikes: list[int] = field(default_factory=lambda: [0] * N_INPUTS)  # samples dropped
    stuck: list[int] = field(default_factory=lambda: [0] * N_INPUTS)  # stuck episodes
    estimator_resets: int = 0  # estimator resets by the service (non-finite output, stuck input)
    rx_errors: int = 0  # receive calls that failed (interface down or gone)
    error_frames: int = 0  # CAN error frames received
    bus_off: int = 0  # error frames reporting bus-off
    bus_reopens: int = 0  # times the bus was closed and opened again
    state_saves: int = 0  # learned state written
    state_save_errors: int = 0  # learned state writes that failed
    clock_jumps: int = 0  # times the frames' clock jumped back for good and was re-anchored
    by_message: dict[int, dict[str, int]] = field(default_factory=dict)
    """Per mapped message (bus ID): its frames "accepted" and rejected by reason (each frame
    counted once: accepted plus the reasons add up to the message's frames received)."""


class _Output:
    """One output message: its codec, cycle, next due time, alive counter and value filler."""

    def __init__(self, codec: MessageCodec, fill: Callable[[list[float]], None]) -> None:
        if codec.cycle_time_s is None:
            raise DbcError(f"message {codec.name}: expected a GenMsgCycleTime, got none")
        self.codec = codec
        self.cycle = codec.cycle_time_s
        self.due = -math.inf
        self.counter = AliveCounter()
        self.values = codec.new_buffer()
        self.fill = fill
        self.clamped = 0  # frames sent with at least one value clamped to its DBC range


OUTPUT_SENDER = "CANEST"
"""The DBC node of canest: an output message must be sent by it."""
OUTPUT_SIGNALS: dict[str, tuple[str, ...]] = {
    "state": ("VY", "YAW_RATE", "VY_STD", "YAW_RATE_STD"),
    "stiffness": ("CF", "CR", "CF_STD", "CR_STD"),
    "grip": ("MU", "MU_STD"),
    "handling": ("K_US", "K_US_STD", "V_CHAR", "V_CHAR_STD", "IZ_M", "IZ_M_STD"),
}
"""The data signals of the state, stiffness, grip and handling messages, exactly (any order; the E2E
CRC and COUNTER besides). A σ is sent saturated at its signal's maximum, which also stands
for "unknown" (an estimator that gives none). The status message's signals are the `Status`
and `InputHealth` bits and ESTIMATOR, FRAMES_REJECTED, NIS_AY, REJECT_REASON
(`Service._status_filler`), VY_VALID and ESTIMATOR among them."""
_STATUS_OTHER = ("ESTIMATOR", "FRAMES_REJECTED", "NIS_AY", "REJECT_REASON")
OUTPUT_KINDS = ("state", "stiffness", "grip", "handling", "status")
CAN_SFF_MASK = 0x7FF


@dataclass(frozen=True)
class Dbcs:
    """The service's compiled DBCs: the vehicle's (its inputs) and canest's own (its outputs;
    the same database when the configuration names one file for both)."""

    vehicle: Any
    own: Any


def load_dbcs(config: Config) -> Dbcs:
    """Read and compile the DBCs `config.dbc` names (DbcError, one line, if one is bad)."""
    vehicle = load_vehicle_dbc(config.dbc.vehicle, config.dbc.strict)
    own = (
        vehicle
        if config.dbc.vehicle == config.dbc.path
        else dbcache.load(config.dbc.path, strict=True)
    )
    return Dbcs(vehicle, own)


def check_outputs(config: Config, own_db: Any, input_ids: dict[int, str]) -> None:
    """ConfigError unless each of `outputs` (state, stiffness, grip, handling, status) names a
    message of canest's DBC that canest sends (sender CANEST) of its kind (`OUTPUT_SIGNALS`),
    standard, at most 8 bytes, with a cycle time, all distinct, and none on an input's ID
    (`input_ids`: bus ID -> input name; an input mapped onto an output message is dead: every
    frame of it would be taken for a spoofed one)."""
    by_name = {m.name: m for m in own_db.messages}
    seen: dict[int, str] = {}
    for kind in OUTPUT_KINDS:
        key = f"outputs.{kind}"
        name = getattr(config.outputs, kind)
        msg = by_name.get(name)
        where = Path(config.dbc.path).name
        if msg is None:
            raise ConfigError(
                key, f"expected a message of {where}, got {name!r}{did_you_mean(name, by_name)}"
            )
        senders = list(msg.senders or [])
        if OUTPUT_SENDER not in senders:
            raise ConfigError(
                key,
                f"expected a message canest sends (sender {OUTPUT_SENDER} "
                f"in {where}), got {name} (sent by "
                f"{', '.join(senders) or 'nobody'})",
            )
        signals = {sg.name for sg in msg.signals} - {"CRC", "COUNTER"}
        if kind in OUTPUT_SIGNALS:
            want = set(OUTPUT_SIGNALS[kind])
            ok = signals == want
            expected = f"the signals {', '.join(OUTPUT_SIGNALS[kind])}"
        else:
            known = {*Status.__members__, *InputHealth.__members__, *_STATUS_OTHER}
            ok = signals <= known and {"VY_VALID", "ESTIMATOR"} <= signals
            expected = "status bits, input health bits and ESTIMATOR (as CANEST_STATUS)"
        if not ok:
            raise ConfigError(
                key,
                f"expected a {kind} message with {expected}, got {name} "
                f"with {', '.join(sorted(signals)) or 'none'}",
            )
        if msg.is_extended_frame or msg.frame_id > CAN_SFF_MASK or msg.length > 8:
            raise ConfigError(
                key,
                f"expected a classic standard frame of at most 8 bytes, got "
                f"{name} ({msg.frame_id:#x}, {msg.length} bytes)",
            )
        if msg.frame_id in seen:
            raise ConfigError(
                key,
                f"expected a message of its own, got {name}, already outputs.{seen[msg.frame_id]}",
            )
        seen[msg.frame_id] = kind
        if msg.frame_id in input_ids:
            inp = input_ids[msg.frame_id]
            raise ConfigError(
                f"inputs.{inp}.message",
                f"expected a message canest does not send, got "
                f"{getattr(config.inputs, inp).message} ({msg.frame_id:#x}), "
                f"the ID of outputs.{kind} {name}",
            )


def mapped_integrity(config: Config, db: Any, mapper: InputMapper) -> dict[str, IntegritySpec]:
    """`config.integrity` for the messages the inputs map: a message of the DBC the inputs do
    not map (a profile's check of a message an input was moved off) is left out; a name that is
    no message of the DBC is a ConfigError (a typo would leave a message unchecked)."""
    names = {m.name for m in db.messages}
    mapped = {c.name for c in mapper.codecs.values()}
    for name in config.integrity:
        if name not in names:
            raise ConfigError(
                f"integrity.{name}",
                f"expected a message of {Path(config.dbc.vehicle).name}, got "
                f"{name!r}{did_you_mean(name, mapped)}",
            )
    return {k: v for k, v in config.integrity.items() if k in mapped}


def _input_ids(config: Config, vehicle_db: Any) -> dict[int, str]:
    """Bus ID -> the (first) input mapped onto that message."""
    by_input: dict[int, str] = {}
    for inp in INPUTS:
        m = vehicle_db.get_message_by_name(getattr(config.inputs, inp).message)
        by_input.setdefault(bus_id(m.frame_id, m.is_extended_frame), inp)
    return by_input


class Service:
    """The estimator service, independent of where frames come from and go to (no I/O:
    `dbcs` are the compiled DBCs; `from_config` reads them)."""

    @classmethod
    def from_config(
        cls, config: Config, estimator: Estimator | None = None, checks: InputChecks | None = None
    ) -> Service:
        """The service of `config`, its DBCs read from the files it names."""
        return cls(config, load_dbcs(config), estimator, checks)

    def __init__(
        self,
        config: Config,
        dbcs: Dbcs,
        estimator: Estimator | None = None,
        checks: InputChecks | None = None,
    ) -> None:
        self.config = config
        vehicle_db, own_db = dbcs.vehicle, dbcs.own
        params = replace(config.params, dt=config.estimator.dt)
        self.dt = params.dt
        self.estimator = estimator or make_estimator(config.estimator.name, params)
        with naming_the_file(config):
            self.mapper = InputMapper(vehicle_db, config.inputs, config.timeouts.as_tuple())
            check_outputs(config, own_db, _input_ids(config, vehicle_db))
        out = config.outputs
        self.codec = Codec(own_db, [out.state, out.stiffness, out.grip, out.handling, out.status])
        self.estimator_id = _enum_value(self.codec[out.status], "ESTIMATOR", self.estimator.name)
        ch = self.checks = checks if checks is not None else config.checks
        with naming_the_file(config):
            self.inputs = InputChecker(
                self.mapper,
                ch,
                params.guards,
                integrity=mapped_integrity(config, vehicle_db, self.mapper),
                require_protection=config.dbc.require_protection,
            )
        # spikes and stuck: the checker's own counts (it alone writes them), shown here too
        self.counters = Counters(spikes=self.inputs.spikes, stuck=self.inputs.stuck)
        self._by_message = self.counters.by_message
        for fid in self.mapper.codecs:
            self._by_message[fid] = {"accepted": 0, **dict.fromkeys(REJECT_REASONS, 0)}
        self.samples = [math.nan] * N_INPUTS  # the inputs the last step used (SI)
        self.health = 0  # InputHealth word of the last step
        self.status = 0  # Status word as sent (estimator's, masked by input health)
        self._next_step: float | None = None
        self._steps_run = 0  # steps since start (the phase lock corrects once per step)
        self._phase_mark = -1  # the step count at the last phase correction
        self._outputs = self._make_outputs()
        self.output_ids = frozenset(o.codec.frame_id for o in self._outputs)
        self.input_ids = self.mapper.frame_ids
        self._lengths = {
            i: int(m.length)
            for m in vehicle_db.messages
            if (i := bus_id(m.frame_id, m.is_extended_frame)) in self.input_ids
        }
        # The yaw-rate message paces the step phase (see `receive`).
        yaw = vehicle_db.get_message_by_name(config.inputs.yaw_rate.message)
        self._phase_id = bus_id(yaw.frame_id, yaw.is_extended_frame)
        self.phase_lock = True
        self.on_step: Callable[[float], None] | None = None
        """Called with t (s) at the start of every step, before it reads the held samples;
        `on_sent` with each output frame once `send` has taken it. For measurements from
        outside (tools/bench_service.py's probes of step lateness and latency); None: none."""
        self.on_sent: SendFn | None = None

        self._last_reason = 0  # REJECT_REASON code since the last status frame
        self._good_since = math.inf  # since when every input is healthy (inf: not now)
        self._reset_until = -math.inf  # RESET shown in the status frame up to this time
        # Last good learned stiffness (both valid, finite): what a reset returns to; and the
        # last I_z/m that was valid (NaN: none), kept apart (it is learned on its own).
        self.last_good: Learned | None = None
        self._gcf = self._gcr = self._gvf = self._gvr = math.nan
        self._giz = self._gviz = math.nan

    def _make_outputs(self) -> list[_Output]:
        """The output messages, each with its filler; where each value goes in its message
        (by signal name: the DBC is the truth) and each σ's saturation."""
        out = self.config.outputs
        codec = self.codec
        self._state_at = tuple(codec[out.state].index(n) for n in OUTPUT_SIGNALS["state"])
        self._stiffness_at = tuple(
            codec[out.stiffness].index(n) for n in OUTPUT_SIGNALS["stiffness"]
        )
        self._grip_at = tuple(codec[out.grip].index(n) for n in OUTPUT_SIGNALS["grip"])
        self._handling_at = tuple(codec[out.handling].index(n) for n in OUTPUT_SIGNALS["handling"])
        self._v_char_max = codec[out.handling].signal("V_CHAR").maximum
        # a σ goes out saturated at its signal's maximum (the maximum also says "unknown")
        self._std_max = {
            n: codec[getattr(out, kind)].signal(n).maximum
            for kind, n in (
                ("state", "VY_STD"),
                ("state", "YAW_RATE_STD"),
                ("stiffness", "CF_STD"),
                ("stiffness", "CR_STD"),
                ("grip", "MU_STD"),
                ("handling", "K_US_STD"),
                ("handling", "V_CHAR_STD"),
                ("handling", "IZ_M_STD"),
            )
        }
        return [
            _Output(codec[out.state], self._fill_state),
            _Output(codec[out.stiffness], self._fill_stiffness),
            _Output(codec[out.grip], self._fill_grip),
            _Output(codec[out.handling], self._fill_handling),
            _Output(codec[out.status], self._status_filler(codec[out.status])),
        ]

    @property
    def phase_id(self) -> int:
        """The bus ID of the message that paces the step phase: the yaw rate's (`receive`)."""
        return self._phase_id

    # --- frames in -------------------------------------------------------------------------

    def receive(self, frame_id: int, data: bytes | bytearray, t: float) -> None:
        """Take one frame received at time t (s, the same clock as `advance`). Never raises.

        Rejected (counted in `Counters.rejected_by`, shown in the status frame): canest's own
        output IDs sent by someone else (spoofed), and what the input checks reject
        (`InputChecker.feed`: a bad time stamp, a time earlier than the last frame's, the
        length and E2E checks, a value outside the guards). When the frames' clock has jumped
        back for good (CLOCK_JUMP_FRAMES over CLOCK_JUMP_S) the service re-anchors on the new
        time line (`Counters.clock_jumps`).
        """
        if frame_id in self.output_ids:
            self._reject("spoofed")  # someone else sends our IDs (ours are not looped back)
            return
        if frame_id not in self.input_ids:
            return
        self.counters.frames_rx += 1
        got = self.inputs.feed(frame_id, data, t)
        if got & CLOCK_JUMP:
            self._reanchor(t)
            got = self.inputs.feed(frame_id, data, t)
        reason = got >> REASON_SHIFT & 0x0F
        if reason:
            name = REASON_NAMES[reason]
            self._reject(name)
            self._by_message[frame_id][name] += 1
            if reason not in _SAMPLE_REASONS:
                return  # the whole frame (else one of its samples)
        else:
            self._by_message[frame_id]["accepted"] += 1
        t = self.inputs.last_time  # (a frame just before the last one is taken at its time)
        if (
            frame_id == self._phase_id
            and self.phase_lock
            and self._next_step is not None
            and self._phase_mark != self._steps_run
        ):
            # At most one correction per step: a yaw sender faster than the step (or a
            # babbling one) must not drag the schedule along with it.
            self._phase_mark = self._steps_run
            # Phase lock: the steps keep their fixed rate dt on the monotonic clock, but
            # their phase is trimmed slowly so that a step comes PHASE_LAG·dt after the
            # inputs arrive: each sample is used once, and all inputs of a cycle together.
            dt = self.dt
            err = (self._next_step - t - PHASE_LAG * dt + 0.5 * dt) % dt - 0.5 * dt
            self._next_step -= PHASE_GAIN * err

    def remote(self, frame_id: int) -> None:
        """A remote frame (RTR) was received with this ID: one of an input's is rejected and
        counted (remote), whatever bytes it carries; canest answers no requests."""
        if frame_id in self.output_ids or frame_id in self.input_ids:
            self._reject("remote")
            if frame_id in self._by_message:
                self._by_message[frame_id]["remote"] += 1

    def _reanchor(self, t: float) -> None:
        """Move the service's time line so that its present is t (s, the new clock).

        Time stands still over the jump: the step schedule, the output due times, the input
        samples' stamps and every hold (FAULT, RESET, recovery, stuck timers) keep their
        distance to the present, so the next step comes within dt of t and the held samples
        are neither stale nor from the future. The next sample of each input is not compared
        with the one before the jump (no spike check across it: a restarted log is a new drive,
        not a spike). The estimator keeps its states and learned stiffness.
        """
        dt = self.dt
        old_now = self.inputs.last_time
        if self._next_step is not None:
            old_now = max(old_now, self._next_step - dt)  # the last step, if later
        d = t - old_now  # s, < 0: the jump (as far as the frames show it)
        c = self.counters
        c.clock_jumps += 1
        if c.clock_jumps == 1 or c.clock_jumps % 100 == 0:
            n, t0 = self.inputs.backwards_run
            log.warning(
                "the frames' clock went back by %.3f s (%d frames in a row): "
                "re-anchored on the new time line (%d clock jumps so far)",
                self.inputs.last_time - t0,
                n,
                c.clock_jumps,
            )
        if self._next_step is not None:
            self._next_step += d
            for o in self._outputs:
                o.due += d
        self.inputs.reanchor(d)
        self._good_since += d
        self._reset_until += d

    def _reject(self, reason: str) -> None:
        c = self.counters
        c.frames_rejected += 1
        c.rejected_by[reason] += 1
        self._last_reason = REJECT_CODES[reason]

    # --- steps and frames out --------------------------------------------------------------

    def advance(self, now: float, send: SendFn) -> int:
        """Run every step due at or before `now` (s) and send the outputs that fell due.

        The first call anchors the schedule: steps at t0, t0 + dt, ... Returns steps run.
        """
        if not -MAX_TIME_S <= now <= MAX_TIME_S:  # (NaN too) no time to step to
            return 0
        if self._next_step is None:
            self._next_step = now
            for o in self._outputs:
                o.due = now
        elif now - self._next_step > GAP_S:
            self._skip_gap(now)
        n = 0
        dt = self.dt
        eps = ADVANCE_EPS
        while self._next_step <= now + eps:
            t = self._next_step
            self._step(t)
            self._steps_run += 1
            n += 1
            self._next_step = t + dt
            self._send_due(t, send)
        if now - self._next_step > RESYNC_S:
            self.counters.overruns += 1
            self._next_step = now + dt
        return n

    def _skip_gap(self, now: float) -> None:
        """The clock is more than GAP_S past the next step: restart the schedule at `now`
        instead of running every step of the gap. The estimator is held over it (as through
        any stale stretch: its states and learned stiffness stay), each output is sent at the
        first step after it, and v_y, r are valid again only `recover_s` after fresh inputs."""
        assert self._next_step is not None
        c = self.counters
        c.gaps += 1
        c.gap_s += now - self._next_step
        if c.gaps == 1 or c.gaps % 100 == 0:
            log.warning(
                "the clock went %.3f s past the step schedule: those steps skipped, "
                "the estimator held over the gap (%d gaps so far)",
                now - self._next_step,
                c.gaps,
            )
        self._next_step = now
        self._good_since = math.inf  # v_y, r: valid again recover_s after the gap

    def take_block(self, frames: FrameArrays, send: SendFn) -> tuple[int, str]:
        """Take a block of recorded frames (all of them, mapped or not, in log order) as far as
        they are clean, as `advance` then `receive` of each would: returns how many (n; the
        caller goes on per frame from frame n) and why not further ("" if all). The steps
        due before each frame run with the samples and health the per-frame path gives them
        (`InputChecker.plan`, `at_steps`), the output frames go to `send`, and the input
        checker is left as those frames leave it (`InputChecker.take`). Only with the phase
        lock off (a recording's clock)."""
        if self.phase_lock:
            return 0, "phase lock on"
        p = self.inputs.plan(frames)
        if not p.end:
            return 0, p.why
        import numpy as np

        t = frames.t[: p.end]
        steps = self._block_steps(t)
        if steps:
            at = np.array(steps)
            # frames taken before step k: those before the first with t + eps >= its time
            before = np.searchsorted(t + ADVANCE_EPS, at, side="left")
            values, health = self.inputs.at_steps(p, at, before)
            self.run_steps(steps, health, values, send)
        self.counters.frames_rx += p.mapped
        for fid, m in p.mapped_by_id.items():
            self._by_message[fid]["accepted"] += m
        self.inputs.take(p)
        return p.end, p.why

    def _block_steps(self, t: Any) -> list[float]:
        """The steps `advance` runs over frames at times `t` (a numpy array, non-decreasing,
        valid) from the schedule now: from the next step (the first frame anchors it if none),
        by repeated addition of dt (the same rounding), up to the last frame's time +
        ADVANCE_EPS; where a frame comes more than GAP_S after the next step, the steps
        restart at its time (`_skip_gap`). Past the first frame, only a frame more than GAP_S
        after the one before can be such a gap: the next step is within dt of every frame."""
        import numpy as np

        eps, dt = ADVANCE_EPS, self.dt
        out: list[float] = []
        s = float(t[0]) if self._next_step is None else self._next_step
        gaps = (np.flatnonzero(np.diff(t) > GAP_S) + 1).tolist()
        starts = [0, *gaps] if float(t[0]) - s > GAP_S else gaps
        k0 = 0
        for k in [*starts, len(t)]:
            if k > k0:
                end = float(t[k - 1]) + eps  # the segment's last frame
                while s <= end:
                    out.append(s)
                    s = s + dt
            if k < len(t) and float(t[k]) - s > GAP_S:
                s = float(t[k])
            k0 = k
        return out

    def run_steps(
        self,
        times: Sequence[float],
        health: Sequence[int],
        inputs: Sequence[Sequence[float]],
        send: SendFn,
    ) -> int:
        """Run the steps at `times` (s) as `advance` would, each with the given input samples
        (SI, in input order, NaN before the first) and InputHealth word (no STUCK_* bits):
        `take_block`, which has checked that no frame between the steps would be rejected or
        raise a check. `times` must be what `advance` makes: the first one anchors the
        schedule (if not yet anchored), then each is the previous one + dt, or after a gap
        of over GAP_S a new start. Returns the steps run."""
        if not times:
            return 0
        if self._next_step is None:
            for o in self._outputs:
                o.due = times[0]
        step = self._step_health
        send_due = self._send_due
        outputs = self._outputs
        dt = self.dt
        due = min([o.due for o in outputs])
        nxt = self._next_step
        on_step = self.on_step
        for t, h, v0, v1, v2, v3 in zip(times, health, *inputs, strict=True):
            if nxt is not None and t - nxt > GAP_S:  # as advance: a gap skipped
                self._skip_gap(t)
            nxt = t + dt
            if on_step is not None:
                on_step(t)
            step(t, h, v0, v1, v2, v3)
            self._next_step = t + dt
            if t + ADVANCE_EPS >= due:  # what _send_due would find: some output is due
                send_due(t, send)
                due = min([o.due for o in outputs])
        self._steps_run += len(times)
        return len(times)

    def message_report(self) -> list[dict[str, Any]]:
        """Per mapped message: its name, bus ID, what protects it, and its frames accepted and
        rejected by reason (accepted + the reasons = its frames)."""
        out = []
        for fid, codec in sorted(self.mapper.codecs.items()):
            counts = self.counters.by_message.get(fid, {})
            rejected = {k: n for k, n in counts.items() if k != "accepted" and n}
            out.append(
                {
                    "message": codec.name,
                    "id": fid,
                    "protection": self.inputs.protection.get(fid, "none"),
                    "frames": sum(counts.values()),
                    "accepted": counts.get("accepted", 0),
                    "rejected": rejected,
                }
            )
        return out

    @property
    def next_step(self) -> float | None:
        return self._next_step

    def snapshot(self) -> dict[str, Any]:
        """Every plain value of the service's state, by name: its own, its outputs', its input
        checker's (`InputChecker.state`), the counters and the estimator's outputs (to compare
        two services: what the next frame and step would see)."""

        def plain(v: Any) -> bool:
            if isinstance(v, list | tuple):
                return all(plain(x) for x in v)
            return isinstance(v, bool | int | float | str | None)

        out: dict[str, Any] = {k: v for k, v in vars(self).items() if plain(v)}
        out["outputs"] = [
            (o.due, o.counter.value, o.clamped, list(o.values)) for o in self._outputs
        ]
        out["inputs"] = self.inputs.state()
        counters = asdict(self.counters)
        counters.pop("step_s")  # wall time
        out["counters"] = counters
        est = self.estimator
        out["estimator"] = {
            n: getattr(est, n)
            for n in ("vy", "r", "cf", "cr", "var_cf", "var_cr", "status", "nis_ay")
        }
        return out

    def _step(self, t: float) -> None:
        if self.on_step is not None:
            self.on_step(t)
        v = self.inputs.value
        self._step_health(t, self.inputs.health(t), v[0], v[1], v[2], v[3])

    def _step_health(
        self, t: float, health: int, v0: float, v1: float, v2: float, v3: float
    ) -> None:
        """One step at t (s) with its InputHealth word (`InputChecker.health`, STUCK_NOW and
        STUCK_FOUND besides) and the held samples."""
        est = self.estimator
        est.frozen = (health & HEALTH_BITS) != 0
        sv = self.samples
        sv[0] = v0
        sv[1] = v1
        sv[2] = v2
        sv[3] = v3
        c = self.counters
        if health & STUCK_FOUND:
            # The stiffness learned while the input was stuck (before it could be detected)
            # is not trusted: back to the last good learned values. The states are held
            # until the input moves, then resume as after a stale input.
            good = self.good_learned()
            if good is not None:
                est.restore(good)
            self.counters.estimator_resets += 1
            log.info("an input is stuck: learned stiffness back to the last good values")
            word = est.status | st.RESET | st.FROZEN
        elif health & STUCK_NOW:
            # A stuck input: the estimator holds this step and resumes from fresh states once
            # the input moves again (what it integrated from the frozen value before the
            # detection is not kept).
            word = est.hold(t) | st.FROZEN
        elif health & STALE_BITS:
            # A stale input: integrating the model with a held, old sample would be worse
            # than holding the estimate; learning is frozen and v_y, r reported invalid. The
            # estimator is not stepped: after a short gap it carries on where it was.
            word = est.status | st.FROZEN
        else:
            t0 = _perf_counter()
            word = est.step(t, v0, v1, v2, v3)
            c.step_s += _perf_counter() - t0
            c.steps += 1
            # Guard: any non-finite output is a divergence the estimator did not catch.
            vy, r, cf, cr, var_cf, var_cr = est.vy, est.r, est.cf, est.cr, est.var_cf, est.var_cr
            if not (
                vy - vy == 0.0
                and r - r == 0.0
                and cf - cf == 0.0
                and cr - cr == 0.0
                and var_cf - var_cf == 0.0
                and var_cr - var_cr == 0.0
            ):
                word = self._reset_estimator("estimator output not finite")
            elif word & _CF_CR_VALID == _CF_CR_VALID and not word & _RESET:
                self._gcf = cf
                self._gcr = cr
                self._gvf = var_cf
                self._gvr = var_cr
            if word & _IZ_M_VALID and not word & _RESET:
                self._giz = est.iz_m
                self._gviz = est.var_iz_m
        health &= HEALTH_BITS
        if word & _RESET:
            self._reset_until = t + self.checks.reset_hold_s
        elif t < self._reset_until:
            word |= _RESET
        # Valid bits with hysteresis: v_y, r valid only after recover_s of healthy inputs.
        if health & STATE_INVALID_ON:
            self._good_since = math.inf
            word &= ~_VY_R_VALID
        else:
            if self._good_since == math.inf:
                self._good_since = t
            if t - self._good_since < self.checks.recover_s - 1e-9:
                word &= ~_VY_R_VALID
        if health != self.health and log.isEnabledFor(logging.DEBUG):
            log.debug(
                "t %.3f: input health %s -> %s",
                t,
                InputHealth(self.health).name,
                InputHealth(health).name,
            )
        self.health = health
        self.status = word

    def good_learned(self) -> Learned | None:
        """The last learned stiffness that was valid and finite (what a reset returns to), with
        the last valid I_z/m (or the restored one: kept also while `learn_inertia` is off, so
        that turning it off for a while loses nothing)."""
        if self._gcf - self._gcf != 0.0:  # NaN: none yet
            good = self.last_good
        else:
            good = Learned(self._gcf, self._gcr, self._gvf, self._gvr)
        if good is None:
            return None
        # the steering offset: the estimator's once known, else the restored one
        now = self.estimator.learned()
        src = now if now.steer_offset is not None else self.last_good
        if src is not None and src.steer_offset is not None:
            good = good._replace(
                steer_offset=src.steer_offset, var_steer_offset=src.var_steer_offset
            )
        if self._giz - self._giz != 0.0 or self._gviz - self._gviz != 0.0:
            return good
        return good._replace(iz_m=self._giz, var_iz_m=self._gviz)

    def restore(self, learned: Learned) -> None:
        """Start from persisted learned state (already checked by `canest.persist`)."""
        self.estimator.restore(learned)
        self.last_good = learned
        if learned.iz_m is not None and learned.var_iz_m is not None:
            self._giz = learned.iz_m
            self._gviz = learned.var_iz_m

    def _reset_estimator(self, why: str) -> int:
        """Back to the initial state, then the last good learned stiffness (RESET)."""
        est = self.estimator
        self.counters.estimator_resets += 1
        n = self.counters.estimator_resets
        if n == 1 or n % 100 == 0:
            log.warning(
                "%s: estimator reset to the last good learned stiffness (%d resets so far)", why, n
            )
        good = self.good_learned()  # before the reset: the steering offset is the estimator's
        est.reset()
        if good is not None:
            est.restore(good)
        return st.RESET

    def _send_due(self, t: float, send: SendFn) -> None:
        c = self.counters
        for o in self._outputs:
            if t + ADVANCE_EPS >= o.due:
                o.due += o.cycle
                if o.due <= t:  # fell behind (e.g. after a resync): realign
                    o.due = t + o.cycle
                o.fill(o.values)
                data, clamped = o.codec.pack(o.values, o.counter.next())
                if clamped:
                    o.clamped += 1
                send(o.codec.frame_id, data)
                c.frames_tx += 1
                if self.on_sent is not None:
                    self.on_sent(o.codec.frame_id, data)

    def _std(self, var: float, signal: str) -> float:
        """σ of a variance, saturated at its signal's maximum, which a NaN (unknown) sends."""
        top = self._std_max[signal]
        if not var >= 0.0:  # NaN: the estimator gives none
            return top
        s = math.sqrt(var)
        return s if s < top else top

    def _fill_state(self, out: list[float]) -> None:
        est = self.estimator
        i_vy, i_r, i_svy, i_sr = self._state_at
        out[i_vy] = est.vy
        out[i_r] = est.r
        out[i_svy] = self._std(est.var_vy, "VY_STD")
        out[i_sr] = self._std(est.var_r, "YAW_RATE_STD")

    def _fill_stiffness(self, out: list[float]) -> None:
        est = self.estimator
        i_cf, i_cr, i_sf, i_sr = self._stiffness_at
        out[i_cf] = est.cf
        out[i_cr] = est.cr
        out[i_sf] = self._std(est.var_cf, "CF_STD")
        out[i_sr] = self._std(est.var_cr, "CR_STD")

    def _fill_grip(self, out: list[float]) -> None:
        est = self.estimator
        i_mu, i_smu = self._grip_at
        mu = est.mu
        out[i_mu] = mu if mu - mu == 0.0 else 0.0  # none: 0, and MU_VALID clear
        out[i_smu] = self._std(est.var_mu, "MU_STD")

    def _fill_handling(self, out: list[float]) -> None:
        """K_us, the characteristic speed and I_z/m: none (NaN) sends 0 with its σ at the
        maximum (KUS_VALID, IZ_M_VALID clear); no characteristic speed (a neutral car, ±inf)
        sends V_CHAR's maximum."""
        est = self.estimator
        i_k, i_sk, i_v, i_sv, i_i, i_si = self._handling_at
        k = est.k_us
        out[i_k] = k if k - k == 0.0 else 0.0
        out[i_sk] = self._std(est.var_k_us, "K_US_STD")
        v = est.v_char
        top = self._v_char_max
        out[i_v] = (v if v < top else top) if v >= 0.0 else 0.0  # NaN fails the test: 0
        out[i_sv] = self._std(est.var_v_char, "V_CHAR_STD")
        iz = est.iz_m
        out[i_i] = iz if iz - iz == 0.0 else 0.0
        out[i_si] = self._std(est.var_iz_m, "IZ_M_STD")

    def _status_filler(self, codec: MessageCodec) -> Callable[[list[float]], None]:
        """Build, once, the filler of the status frame from its DBC signal names."""
        status_, health_, estimator_, rejected_, nis_, reason_ = range(6)
        plan: list[tuple[int, int]] = []  # (what, bit) per signal, in the frame's order
        most = 0  # FRAMES_REJECTED saturates at its signal's maximum
        for name in codec.signal_names:
            if name in Status.__members__:
                plan.append((status_, int(Status[name])))
            elif name in InputHealth.__members__:
                plan.append((health_, int(InputHealth[name])))
            elif name == "ESTIMATOR":
                plan.append((estimator_, 0))
            elif name == "FRAMES_REJECTED":
                plan.append((rejected_, 0))
                most = int(codec.signal(name).maximum)
            elif name == "NIS_AY":
                plan.append((nis_, 0))
            elif name == "REJECT_REASON":
                plan.append((reason_, 0))
            else:
                raise DbcError(f"message {codec.name}: canest has no value for signal {name!r}")
        steps = tuple(plan)

        def fill(out: list[float]) -> None:
            word, health = self.status, self.health
            for i, (what, bit) in enumerate(steps):
                if what == status_:
                    out[i] = 1.0 if word & bit else 0.0
                elif what == health_:
                    out[i] = 1.0 if health & bit else 0.0
                elif what == estimator_:
                    out[i] = float(self.estimator_id)
                elif what == rejected_:
                    out[i] = float(min(self.counters.frames_rejected, most))
                elif what == reason_:
                    out[i] = float(self._last_reason)
                else:
                    nis = self.estimator.nis_ay
                    out[i] = nis if nis - nis == 0.0 else 0.0
            self._last_reason = 0  # REJECT_REASON: since the previous status frame

        return fill


def _enum_value(codec: MessageCodec, signal_name: str, choice: str) -> int:
    """The raw value of `choice` in a signal's DBC value table (the DBC is the truth)."""
    sig = codec.message.get_signal_by_name(signal_name)
    for value, name in (sig.choices or {}).items():
        if str(name) == choice:
            return int(value)
    raise DbcError(f"message {codec.name}: signal {signal_name} has no value named {choice!r}")
