"""The fixed-step loop between a CAN bus and the estimator core.

    bus frames ──> InputMapper.feed (decode, E2E, units) ──> latest samples ──┐
                                                                             │ every dt
    bus frames <── OutputScheduler (encode, counter, CRC) <── Estimator.step ─┘

`Service` itself does no I/O: `receive(frame_id, data, t)` takes a frame, `advance(t, send)`
runs every step due up to time t and hands the output frames that fell due to `send`. The
live loop (`run_live`) feeds it from a python-can bus and a monotonic clock; the demo drives it
in lock-step with the emulator on a virtual bus; a log replay drives it from recorded times.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import can
from can.typechecking import CanFilter

from canest.config import Config
from canest.core import status as st
from canest.core.estimator import Estimator, make_estimator
from canest.core.status import InputHealth, Status
from canest.errors import DbcError
from canest.frames.codec import Codec, MessageCodec, load_dbc
from canest.frames.e2e import AliveCounter
from canest.frames.mapping import InputMapper

log = logging.getLogger(__name__)

SendFn = Callable[[int, bytes], None]

RESYNC_S = 0.5
"""If the loop falls this far behind its step schedule it skips ahead instead of catching up."""

PHASE_LAG_S = 0.002
"""Target delay from the arrival of the yaw-rate frame to the step that uses it."""
PHASE_GAIN = 0.05
"""Fraction of the phase error corrected per yaw-rate frame (a slow first-order lock)."""

STATE_INVALID_ON = 0xFF
"""Any stale or faulty input makes v_y and r invalid (InputHealth bits)."""


@dataclass
class Counters:
    """What the service has seen and done; exported in the status frame and the report."""

    frames_rx: int = 0  # frames received that canest maps (inputs)
    frames_tx: int = 0  # frames sent
    frames_rejected: int = 0  # mapped frames rejected (length, CRC, counter)
    tx_errors: int = 0  # sends that failed (bus down, queue full)
    steps: int = 0  # estimator steps
    overruns: int = 0  # times the loop fell behind by more than RESYNC_S and skipped ahead
    step_s: float = 0.0  # wall time spent in Estimator.step, s
    rejected_by: dict[str, int] = field(default_factory=dict)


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


class Service:
    """The estimator service, independent of where frames come from and go to."""

    def __init__(self, config: Config, estimator: Estimator | None = None) -> None:
        self.config = config
        vehicle_db = load_dbc(config.dbc.vehicle, strict=config.dbc.strict)
        own_db = (vehicle_db if config.dbc.vehicle == config.dbc.path
                  else load_dbc(config.dbc.path, strict=True))
        params = replace(config.params, dt=config.estimator.dt)
        self.dt = params.dt
        self.estimator = estimator or make_estimator(config.estimator.name, params)
        self.mapper = InputMapper(vehicle_db, config.inputs, config.timeouts.as_tuple())
        out = config.outputs
        self.codec = Codec(own_db, [out.state, out.stiffness, out.status])
        self.estimator_id = _enum_value(self.codec[out.status], "ESTIMATOR",
                                        self.estimator.name)
        self.counters = Counters()
        self.health = 0  # InputHealth word of the last step
        self.status = 0  # Status word as sent (estimator's, masked by input health)
        self._next_step: float | None = None
        self._outputs = [
            _Output(self.codec[out.state], self._fill_state),
            _Output(self.codec[out.stiffness], self._fill_stiffness),
            _Output(self.codec[out.status], self._status_filler(self.codec[out.status])),
        ]
        self.output_ids = frozenset(o.codec.frame_id for o in self._outputs)
        self.input_ids = self.mapper.frame_ids
        # The yaw-rate message paces the step phase (see `receive`).
        self._phase_id = vehicle_db.get_message_by_name(config.inputs.yaw_rate.message).frame_id
        self.phase_lock = True

    # --- frames in -------------------------------------------------------------------------

    def receive(self, frame_id: int, data: bytes | bytearray, t: float) -> None:
        """Take one frame received at time t (s, the same clock as `advance`)."""
        mapper = self.mapper
        before = mapper.rejected
        mapper.feed(frame_id, data, t)
        c = self.counters
        if frame_id in mapper.frame_ids:
            c.frames_rx += 1
            if mapper.rejected != before:
                c.frames_rejected += 1
            elif frame_id == self._phase_id and self.phase_lock and self._next_step is not None:
                # Phase lock: the steps keep their fixed rate dt on the monotonic clock, but
                # their phase is trimmed slowly so that a step comes PHASE_LAG_S after the
                # inputs arrive: each sample is used once, with the least latency.
                dt = self.dt
                err = (self._next_step - t - PHASE_LAG_S + 0.5 * dt) % dt - 0.5 * dt
                self._next_step -= PHASE_GAIN * err

    # --- steps and frames out --------------------------------------------------------------

    def advance(self, now: float, send: SendFn) -> int:
        """Run every step due at or before `now` (s) and send the outputs that fell due.

        The first call anchors the schedule: steps at t0, t0 + dt, ... Returns steps run.
        """
        if self._next_step is None:
            self._next_step = now
            for o in self._outputs:
                o.due = now
        n = 0
        dt = self.dt
        eps = 1e-9
        while self._next_step <= now + eps:
            t = self._next_step
            self._step(t)
            n += 1
            self._next_step = t + dt
            self._send_due(t, send)
        if now - self._next_step > RESYNC_S:
            self.counters.overruns += 1
            self._next_step = now + dt
        return n

    @property
    def next_step(self) -> float | None:
        return self._next_step

    def _step(self, t: float) -> None:
        mapper = self.mapper
        health = mapper.health(t)
        est = self.estimator
        est.frozen = health != 0
        v = mapper.values
        c = self.counters
        if health & 0x0F:
            # A stale input: integrating the model with a held, old sample would be worse than
            # holding the estimate; learning is frozen and v_y, r are reported invalid.
            word = est.status | st.FROZEN
        else:
            t0 = time.perf_counter()
            word = est.step(t, v[0], v[1], v[2], v[3])
            c.step_s += time.perf_counter() - t0
            c.steps += 1
        if health & STATE_INVALID_ON:
            word &= ~(st.VY_VALID | st.R_VALID)
        self.health = health
        self.status = word

    def _send_due(self, t: float, send: SendFn) -> None:
        c = self.counters
        for o in self._outputs:
            if t + 1e-9 >= o.due:
                o.due += o.cycle
                if o.due <= t:  # fell behind (e.g. after a resync): realign
                    o.due = t + o.cycle
                o.fill(o.values)
                data, clamped = o.codec.pack(o.values, o.counter.next())
                if clamped:
                    o.clamped += 1
                send(o.codec.frame_id, data)
                c.frames_tx += 1

    def _fill_state(self, out: list[float]) -> None:
        est = self.estimator
        out[0] = est.vy
        out[1] = est.r

    def _fill_stiffness(self, out: list[float]) -> None:
        est = self.estimator
        out[0] = est.cf
        out[1] = est.cr
        out[2] = math.sqrt(est.var_cf) if est.var_cf > 0.0 else 0.0
        out[3] = math.sqrt(est.var_cr) if est.var_cr > 0.0 else 0.0

    def _status_filler(self, codec: MessageCodec) -> Callable[[list[float]], None]:
        """Build, once, the filler of the status frame from its DBC signal names."""
        status_, health_, estimator_, rejected_, nis_ = range(5)
        plan: list[tuple[int, int]] = []  # (what, bit) per signal, in the frame's order
        for name in codec.signal_names:
            if name in Status.__members__:
                plan.append((status_, int(Status[name])))
            elif name in InputHealth.__members__:
                plan.append((health_, int(InputHealth[name])))
            elif name == "ESTIMATOR":
                plan.append((estimator_, 0))
            elif name == "FRAMES_REJECTED":
                plan.append((rejected_, 0))
            elif name == "NIS_AY":
                plan.append((nis_, 0))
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
                    out[i] = float(min(self.counters.frames_rejected, 65535))
                else:
                    out[i] = self.estimator.nis_ay

        return fill


def _enum_value(codec: MessageCodec, signal_name: str, choice: str) -> int:
    """The raw value of `choice` in a signal's DBC value table (the DBC is the truth)."""
    sig = codec.message.get_signal_by_name(signal_name)
    for value, name in (sig.choices or {}).items():
        if str(name) == choice:
            return int(value)
    raise DbcError(f"message {codec.name}: signal {signal_name} has no value named {choice!r}")


# --- the live loop ------------------------------------------------------------------------------


class BusSender:
    """`send` for a python-can bus: never raises; counts failures and logs once per episode."""

    def __init__(self, bus: can.BusABC, counters: Counters) -> None:
        self.bus = bus
        self.counters = counters
        self._failing = False

    def __call__(self, frame_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as err:
            self.counters.tx_errors += 1
            if not self._failing:
                self._failing = True
                log.warning("send failed (%s); counting further failures silently", err)
            return
        if self._failing:
            self._failing = False
            log.info("sending works again after %d failed frames", self.counters.tx_errors)


RECEIVE_BUFFER = 8 << 20
"""Bytes of kernel receive buffer asked for: a burst of frames must wait, not be dropped."""


def enlarge_receive_buffer(bus: can.BusABC, size: int = RECEIVE_BUFFER) -> int:
    """Ask the kernel for a larger receive buffer on a SocketCAN bus; return what it granted.

    SO_RCVBUFFORCE (root, CAP_NET_ADMIN) ignores net.core.rmem_max; SO_RCVBUF is capped by it.
    Other interfaces have no socket: 0.
    """
    import socket as so

    sock = getattr(bus, "socket", None)
    if not isinstance(sock, so.socket):
        return 0
    for opt in (getattr(so, "SO_RCVBUFFORCE", None), so.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(so.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    return int(sock.getsockopt(so.SOL_SOCKET, so.SO_RCVBUF))


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set `stop` (main thread only) for a clean exit."""

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def kernel_filters(ids: frozenset[int]) -> list[CanFilter]:
    """python-can filters for exactly these standard IDs (SocketCAN applies them in the kernel)."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]


def run_live(service: Service, bus: can.BusABC, stop: threading.Event,
             clock: Callable[[], float] = time.monotonic, duration: float | None = None) -> None:
    """Receive frames and step at the fixed rate until `stop` is set (or `duration` s pass)."""
    bus.set_filters(kernel_filters(service.input_ids | service.output_ids))
    granted = enlarge_receive_buffer(bus)
    if granted:
        log.debug("socket receive buffer: %d bytes", granted)
    send = BusSender(bus, service.counters)
    receive = service.receive
    own = service.output_ids
    start = clock()
    service.advance(start, send)
    end = math.inf if duration is None else start + duration
    spoofed = 0
    while not stop.is_set():
        now = clock()
        if now >= end:
            break
        nxt = service.next_step
        assert nxt is not None
        if now >= nxt:
            service.advance(now, send)
            continue
        try:
            msg = bus.recv(timeout=min(nxt - now, 0.1))
        except (can.CanError, OSError) as err:
            log.warning("receive failed: %s", err)
            stop.wait(0.1)
            continue
        if msg is None or msg.is_error_frame:
            continue
        if msg.arbitration_id in own:
            spoofed += 1  # someone else sends our IDs (ours are not looped back to us)
            service.counters.rejected_by["spoofed"] = spoofed
            continue
        receive(msg.arbitration_id, msg.data, clock())
