"""What the live loop reads frames from and sends them to: a frame source and a frame sink.

    FrameSource.drain(handler, timeout, deadline)  ─> handler.frame / remote / error_frame
    Sender(frame_id, data)  ─> FrameSink.send (one bus's transport; raises on failure)

Two implementations of both: python-can's (`canest.live.pycan`, any interface) and the raw
SocketCAN socket's (`canest.live.socketcan`, the fast path of `-i socketcan`). `port_for(bus)`
picks one. A source maps each frame's kernel receive time stamp onto the loop's clock
(`RxClock`); a failing receive raises one of `RX_ERRORS`, which the loop counts. `Sender` is the
service's `send` over the current sink: it never raises, counts the failures and logs once per
episode, and notes when the interface is gone.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can
from can.typechecking import CanFilter

from canest.frames.codec import CAN_EFF_FLAG, CAN_EFF_MASK
from canest.service import RESYNC_S, Counters

log = logging.getLogger(__name__)

RX_ERRORS = (can.CanError, OSError, ValueError)
"""What a failing receive or send raises (python-can's errors, the socket's, a bad frame)."""
GONE_ERRNOS = frozenset({errno.ENODEV, errno.ENXIO, errno.EBADF})
"""errno values meaning the socket's interface is gone (or the socket closed): reopen it."""
DRAIN_LIMIT = 256
"""Frames taken from the socket at most before the loop looks at its step schedule again."""
CAN_SFF_MASK = 0x7FF


class FrameHandler(Protocol):
    """Where a source hands what it reads (the live loop)."""

    def due(self) -> float:
        """The time of the next step (s, the loop's clock; inf: none scheduled)."""
        ...

    def rx_ok(self) -> None:
        """A receive worked (called once per drain, at the first that did)."""
        ...

    def frame(self, frame_id: int, data: bytes | bytearray, t: float) -> None:
        """A data frame (`bus_id`) received at t: steps due before it run first."""
        ...

    def remote(self, frame_id: int, t: float) -> None:
        """A remote frame (RTR) received at t."""
        ...

    def error_frame(self, can_id: int) -> None:
        """An error frame (its ID holds the error class bits)."""
        ...


class FrameSource(Protocol):
    def drain(self, handler: FrameHandler, timeout: float, deadline: float) -> None:
        """Wait up to `timeout` s for a frame, then hand over what the socket holds, until
        `deadline` (the loop's clock) or DRAIN_LIMIT frames. Raises one of RX_ERRORS."""
        ...


class FrameSink(Protocol):
    def send(self, frame_id: int, data: bytes) -> None:
        """Send one classic standard frame now, without blocking. Raises one of RX_ERRORS."""
        ...


@dataclass
class Port:
    """One open bus: what the loop reads from and sends to."""

    bus: can.BusABC
    source: FrameSource
    sink: FrameSink


class RxClock:
    """The time given to a received frame: its kernel receive time stamp (`wall`'s clock)
    mapped onto `clock`, if it is within RESYNC_S before now, else the time it is read; never
    later than now, never before the previous frame's (the two clocks jitter). Shared by the
    sources of one loop, so that the order holds across a reopen."""

    def __init__(
        self, clock: Callable[[], float], wall: Callable[[], float], kernel_time: bool = True
    ) -> None:
        self.clock = clock
        self.wall = wall
        self.kernel_time = kernel_time
        self.last = -float("inf")  # time given to the last frame read

    def stamp(self, t_kernel: float, now: float) -> float:
        """The time of a frame read at `now` whose kernel time stamp is t_kernel (on `clock`)."""
        t = now
        if self.kernel_time and t_kernel >= now - RESYNC_S:
            t = max(min(t_kernel, now), self.last)
        self.last = t
        return t


def errno_of(err: BaseException) -> int | None:
    """The OS error number behind a python-can or OS error (python-can puts it in error_code)."""
    code = getattr(err, "errno", None) or getattr(err, "error_code", None)
    if code is None and err.__cause__ is not None:
        code = getattr(err.__cause__, "errno", None)
    return code if isinstance(code, int) else None


def kernel_filters(ids: frozenset[int]) -> list[CanFilter]:
    """python-can filters for exactly these IDs (SocketCAN applies them in the kernel): standard
    ones, and extended ones (`bus_id`: with CAN_EFF_FLAG set)."""
    return [
        {"can_id": i & CAN_EFF_MASK, "can_mask": CAN_EFF_MASK, "extended": True}
        if i & CAN_EFF_FLAG
        else {"can_id": i, "can_mask": CAN_SFF_MASK, "extended": False}
        for i in sorted(ids)
    ]


def port_for(bus: can.BusABC, rx: RxClock) -> Port:
    """The raw SocketCAN source and sink of a python-can SocketCAN bus, else python-can's."""
    from canest.live import pycan, socketcan

    sock = socketcan.raw_socket(bus)
    if sock is not None:
        return Port(bus, socketcan.RawSource(sock, rx), socketcan.RawSink(sock))
    return Port(bus, pycan.PythonCanSource(bus, rx), pycan.PythonCanSink(bus))


def prepare_bus(bus: can.BusABC, ids: frozenset[int]) -> None:
    """Let the kernel pass only these IDs, and give the socket a large receive buffer."""
    from canest.live.socketcan import enlarge_receive_buffer

    bus.set_filters(kernel_filters(ids))
    granted = enlarge_receive_buffer(bus)
    if granted:
        log.debug("socket receive buffer: %d bytes", granted)


class Sender:
    """The service's `send` over the current sink: never raises; counts failures
    (`tx_errors`) and logs once per episode. `sink` may be None (the bus is being reopened):
    every frame counts as failed. `gone` is set when a send says the interface no longer
    exists (ENODEV, ENXIO): reopen it."""

    def __init__(self, counters: Counters, sink: FrameSink | None = None) -> None:
        self.counters = counters
        self.sink = sink
        self.gone = False
        self._failing = False

    def __call__(self, frame_id: int, data: bytes) -> None:
        sink = self.sink
        if sink is None:
            self.counters.tx_errors += 1
            return
        try:
            sink.send(frame_id, data)
        except RX_ERRORS as err:
            self.counters.tx_errors += 1
            if errno_of(err) in GONE_ERRNOS:
                self.gone = True
            if not self._failing:
                self._failing = True
                log.warning("send failed (%s); counting further failures silently", err)
            return
        if self._failing:
            self._failing = False
            log.info("sending works again after %d failed frames", self.counters.tx_errors)
