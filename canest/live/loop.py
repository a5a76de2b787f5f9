"""The live loop: a `Service` between a bus and a monotonic clock, stepping at its fixed rate.

`LiveLoop` owns what the loop knows of the bus's health: whether receiving fails (and since
when), whether the interface is down, a bus-off episode (`BusOff`) and the reopen back-off.
It reads frames from the current `Port`'s source and hands them to the service (steps due
before a frame run first), and the service's output frames go to the port's sink through a
`Sender`. Nothing here raises on bus trouble (docs/faults.md).
"""

from __future__ import annotations

import errno
import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from canest.frames.codec import CAN_EFF_MASK
from canest.live.ports import (
    GONE_ERRNOS,
    RX_ERRORS,
    Port,
    RxClock,
    Sender,
    errno_of,
    port_for,
    prepare_bus,
)
from canest.service import Counters, Service

log = logging.getLogger(__name__)

REOPEN_AFTER_S = 1.0
"""Receive failing for this long (any error) makes the loop close and reopen the bus."""
BACKOFF_S = (0.1, 0.2, 0.5, 1.0, 2.0)
"""Waits between attempts to reopen the bus (the last one repeats)."""
CAN_ERR_BUSOFF = 0x40
"""SocketCAN error class bit (in the error frame's ID): the controller went bus-off."""
CAN_ERR_RESTARTED = 0x100
"""SocketCAN error class bit: the controller restarted after bus-off (the kernel's restart-ms
or `ip link set canX type can restart`)."""
BUSOFF_REOPEN_S = (1.0, 2.0, 5.0, 10.0, 30.0)
"""A bus-off with no frame received since (and no controller restart reported) for this long
makes the loop close and reopen the bus; again after each next wait (the last one repeats)."""


def _logged(episode: int) -> bool:
    """Log the first episode and every 100th."""
    return episode == 1 or episode % 100 == 0


class BusOff:
    """A bus-off episode: from the error frame that reports it to the next frame received."""

    def __init__(self, counters: Counters) -> None:
        self.counters = counters
        self.since = math.inf  # reported at, no frame received since (inf: not in bus-off)
        self.reopen_at = math.inf  # reopen the bus then if it lasts
        self.reopens = 0  # reopens in this episode
        self.episodes = 0
        self._rx_mark = 0  # frames_rx when the last bus-off was reported

    def error_frame(self, can_id: int, now: float, can_reopen: bool) -> None:
        """A bus-off starts an episode (logged once), a restart of the controller postpones
        the reopen (the kernel is recovering it)."""
        c = self.counters
        if can_id & CAN_ERR_BUSOFF:
            c.bus_off += 1
            self._rx_mark = c.frames_rx
            if self.since != math.inf:
                return
            self.since = now
            self.reopen_at = now + BUSOFF_REOPEN_S[0]
            self.reopens = 0
            self.episodes += 1
            if _logged(self.episodes):
                log.warning(
                    "the CAN controller reports bus-off (error frame %#x, episode "
                    "%d); stepping on%s",
                    can_id & CAN_EFF_MASK,
                    self.episodes,
                    f", reopening the bus if it lasts {BUSOFF_REOPEN_S[0]:g} s"
                    if can_reopen
                    else "",
                )
        elif can_id & CAN_ERR_RESTARTED and self.since != math.inf:
            self.reopen_at = now + BUSOFF_REOPEN_S[0]

    def check_end(self, now: float) -> None:
        """A frame came after the bus-off was reported: the controller is back on the bus."""
        if self.since == math.inf or self.counters.frames_rx == self._rx_mark:
            return
        if _logged(self.episodes):
            log.info(
                "frames received again %.1f s after the bus-off (%d reopens)",
                now - self.since,
                self.reopens,
            )
        self.since = self.reopen_at = math.inf

    def reopening(self, now: float) -> None:
        """The bus is reopened for this episode: the next reopen after the next wait."""
        self.reopens += 1
        self.reopen_at = now + BUSOFF_REOPEN_S[min(self.reopens, len(BUSOFF_REOPEN_S) - 1)]


class LiveLoop:
    """Receive frames and step at the fixed rate until `stop` is set (or `duration` s pass).

    Never raises on bus trouble: a failing receive is counted (`rx_errors`) and logged once per
    episode; the steps go on (the inputs go stale, the status frames say so). With `reopen` (a
    function opening the bus again), a bus whose interface vanished, or whose receive fails for
    REOPEN_AFTER_S, is shut down and reopened with the BACKOFF_S waits, then the loop resumes.
    A bus-off (an error frame with CAN_ERR_BUSOFF) is logged once per episode and ends with the
    next frame received; if it lasts BUSOFF_REOPEN_S with no restart of the controller
    reported (CAN_ERR_RESTARTED), the bus is reopened the same way (with `reopen`).
    `on_tick(now)` is called after every step batch (e.g. to save the learned state). `rx`
    holds the loop's clock and how a frame's time is taken (`RxClock`: its kernel receive time
    stamp on the monotonic clock, by default). `ports(bus, rx)` gives a bus's source and sink
    (default: `port_for`).
    """

    def __init__(
        self,
        service: Service,
        bus: can.BusABC,
        stop: threading.Event,
        *,
        rx: RxClock | None = None,
        reopen: Callable[[], can.BusABC] | None = None,
        on_tick: Callable[[float], None] | None = None,
        ports: Callable[[can.BusABC, RxClock], Port] = port_for,
    ) -> None:
        self.service = service
        self.stop = stop
        self._rx = rx if rx is not None else RxClock(time.monotonic, time.time)
        self.clock = self._rx.clock
        self.reopen_bus = reopen
        self.on_tick = on_tick
        self._ports = ports
        self.counters = service.counters
        self.busoff = BusOff(self.counters)
        self.failing_since = math.inf  # receive failing since (inf: it works)
        self.link_down = False  # a receive said the interface is down, none worked since
        self._retry_at = 0.0
        self._attempt = 0
        prepare_bus(bus, service.input_ids | service.output_ids)
        self.port: Port | None = ports(bus, self._rx)
        self.send = Sender(self.counters, self.port.sink)

    # --- the handler of the sources' frames (canest.live.ports.FrameHandler) ----------------

    def due(self) -> float:
        nxt = self.service.next_step
        return math.inf if nxt is None else nxt

    def rx_ok(self) -> None:
        if self.failing_since != math.inf or self.link_down:
            log.info("receiving works again after %d failed receives", self.counters.rx_errors)
            self.failing_since = math.inf
            self.link_down = False

    def frame(self, frame_id: int, data: bytes | bytearray, t: float) -> None:
        # Steps due before the frame arrived run first, with the samples of their time: after
        # a stall the backlog and the late steps interleave as they would have, instead of
        # late steps all using the newest sample.
        svc = self.service
        due = svc.next_step
        if due is not None and t >= due:
            svc.advance(t, self.send)
        svc.receive(frame_id, data, t)

    def remote(self, frame_id: int, t: float) -> None:
        svc = self.service
        due = svc.next_step
        if due is not None and t >= due:
            svc.advance(t, self.send)
        svc.remote(frame_id)

    def error_frame(self, can_id: int) -> None:
        self.counters.error_frames += 1
        self.busoff.error_frame(can_id, self.clock(), self.reopen_bus is not None)

    # --- the loop ---------------------------------------------------------------------------

    def run(self, duration: float | None = None) -> can.BusABC | None:
        """Run until stopped; return the bus in use at the end (it may not be the one passed
        in), or None."""
        clock, svc = self.clock, self.service
        start = clock()
        svc.advance(start, self.send)
        end = math.inf if duration is None else start + duration
        while not self.stop.is_set():
            now = clock()
            if now >= end:
                break
            nxt = svc.next_step
            assert nxt is not None
            if now >= nxt:
                self._step(now)
                continue
            self.busoff.check_end(now)
            if self._should_reopen(now):
                self._close(now)
            if self.port is None:
                self._try_reopen(now, nxt)
                continue
            self._drain(min(nxt - now, 0.1), nxt)
        return None if self.port is None else self.port.bus

    def _step(self, now: float) -> None:
        # Frames that arrived before this step first: a loop that is late (a loaded machine)
        # must not starve the inputs by stepping back to back.
        if self.port is not None:
            self._drain(0.0, math.inf)
        now = self.clock()
        self.service.advance(now, self.send)
        if self.on_tick is not None:
            self.on_tick(now)

    def _drain(self, timeout: float, deadline: float) -> None:
        assert self.port is not None
        try:
            self.port.source.drain(self, timeout, deadline)
        except RX_ERRORS as err:
            self._failed(err, deadline)

    def _failed(self, err: BaseException, deadline: float) -> None:
        self.counters.rx_errors += 1
        code = errno_of(err)
        if code in GONE_ERRNOS:
            self.send.gone = True
        if code == errno.ENETDOWN:
            # The interface is down: the socket stays bound to it and works again once it is
            # up. No reopen: a new socket would receive this one's last frames, still in the
            # kernel's queues, as another sender's (spoofed).
            if not self.link_down and self.failing_since == math.inf:
                log.warning(
                    "receive failed (%s): the interface is down; waiting for it to "
                    "come up, counting further failures silently",
                    err,
                )
            self.link_down = True
        elif self.failing_since == math.inf:
            self.failing_since = self.clock()
            if not self.link_down:
                log.warning("receive failed (%s); counting further failures silently", err)
        self.stop.wait(min(0.01, max(0.0, deadline - self.clock())))  # no busy loop when dead

    def _should_reopen(self, now: float) -> bool:
        return (
            self.port is not None
            and self.reopen_bus is not None
            and (
                self.send.gone
                or now - self.failing_since > REOPEN_AFTER_S
                or now >= self.busoff.reopen_at
            )
        )

    def _close(self, now: float) -> None:
        assert self.port is not None
        busoff_due = now >= self.busoff.reopen_at
        log.warning(
            "closing the bus to reopen it (%s)",
            "interface gone"
            if self.send.gone
            else "receive failing"
            if now - self.failing_since > REOPEN_AFTER_S
            else f"bus-off for {now - self.busoff.since:.1f} s",
        )
        if busoff_due:
            self.busoff.reopening(now)
        shutdown(self.port.bus)
        self.port = self.send.sink = None
        self._retry_at = now
        self._attempt = 0

    def _try_reopen(self, now: float, nxt: float) -> None:
        if now < self._retry_at:
            self.stop.wait(min(nxt, self._retry_at) - now)
            return
        assert self.reopen_bus is not None
        bus: can.BusABC | None = None
        try:
            bus = self.reopen_bus()
            prepare_bus(bus, self.service.input_ids | self.service.output_ids)
        except RX_ERRORS as err:
            if bus is not None:
                shutdown(bus)
            if self._attempt == 0:
                log.warning("cannot reopen the bus (%s); retrying with back-off", err)
            self._retry_at = now + BACKOFF_S[min(self._attempt, len(BACKOFF_S) - 1)]
            self._attempt += 1
            return
        self.counters.bus_reopens += 1
        self.port = self._ports(bus, self._rx)
        self.send.sink = self.port.sink
        self.send.gone = False
        self.failing_since = math.inf
        self.link_down = False
        log.info("bus reopened after %d attempts", self._attempt + 1)


def run_live(
    service: Service,
    bus: can.BusABC,
    stop: threading.Event,
    duration: float | None = None,
    **options: Any,
) -> can.BusABC | None:
    """`LiveLoop(service, bus, stop, **options).run(duration)`: see `LiveLoop`."""
    return LiveLoop(service, bus, stop, **options).run(duration)


def shutdown(bus: can.BusABC) -> None:
    """`bus.shutdown()`, a failure logged (debug), never raised."""
    try:
        bus.shutdown()
    except (can.CanError, OSError) as err:
        log.debug("bus shutdown failed: %s", err)


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT, SIGTERM and SIGHUP (a closed terminal) set `stop` (main thread only) for a
    clean exit: the learned state is saved, the bus shut down."""

    def handler(signum: int, frame: Any) -> None:
        # Not stop.set() here: the handler runs in the main thread between two bytecodes,
        # possibly while that thread holds the Event's lock (inside stop.wait()), and the
        # lock is not reentrant. A short-lived thread sets it once the lock is free.
        threading.Thread(target=stop.set, name="canest-stop", daemon=True).start()

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, handler)
