"""The frame source and sink of a raw SocketCAN socket: the fast path of `-i socketcan`.

The source waits in one select(), then reads what the socket holds without blocking
(`recvmsg`, no python-can Message), each frame timed by its SO_TIMESTAMPNS control message
(python-can's SocketCAN bus turns that option on). The sink sends a prebuilt `struct
can_frame` header plus the data in one non-blocking `send`. The socket is python-can's own
(`SocketcanBus.socket`): the bus still owns it (filters, shutdown).
"""

from __future__ import annotations

import math
import select
import socket
import struct
from collections.abc import Callable

import can

from canest.frames.codec import CAN_EFF_FLAG, CAN_EFF_MASK
from canest.io.frames import CAN_ERR_FLAG
from canest.live.ports import CAN_SFF_MASK, DRAIN_LIMIT, FrameHandler, RxClock
from canest.service import RESYNC_S

_CAN_HEADER = struct.Struct("=IB3x")
"""struct can_frame's header: can_id, len (DLC), padding; the data follow at offset 8."""
_PAD = tuple(bytes(8 - n) for n in range(9))
_CAN_TIMESPEC = struct.Struct("@ll")
"""The SO_TIMESTAMPNS control message: struct timespec (seconds, nanoseconds)."""
_ANC_SIZE = socket.CMSG_SPACE(_CAN_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0
_CAN_MTU_FD = 72
"""Bytes read per frame: a CAN FD frame if the bus has FD on, else the kernel gives 16."""
CAN_RTR_FLAG = 0x40000000
RX_BATCH = 16
"""Frames drained between two clock reads (sooner if a frame's kernel time stamp says a step
fell due meanwhile)."""
OFFSET_REFRESH_S = 1.0
"""s between two measurements of the wall-to-monotonic clock offset that maps the kernel's
receive time stamps (a wall clock step shifts them for at most this long; they are clamped
to [previous frame, now] meanwhile)."""
RECEIVE_BUFFER = 8 << 20
"""Bytes of kernel receive buffer asked for: a burst of frames must wait, not be dropped."""


def raw_socket(bus: can.BusABC) -> socket.socket | None:
    """The raw AF_CAN socket of a python-can SocketCAN bus, or None (any other bus)."""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # pragma: no cover (no SocketCAN on this platform)
        return None
    if not isinstance(bus, SocketcanBus):
        return None
    sock = bus.socket
    af_can = getattr(socket, "AF_CAN", None)
    if (
        not isinstance(sock, socket.socket)
        or af_can is None
        or sock.family != af_can
        or sock.type != socket.SOCK_RAW
    ):
        return None  # (a stand-in around another kind of socket: python-can's own path)
    return sock


def enlarge_receive_buffer(bus: can.BusABC, size: int = RECEIVE_BUFFER) -> int:
    """Ask the kernel for a larger receive buffer on a SocketCAN bus; return what it granted.

    SO_RCVBUFFORCE (root, CAP_NET_ADMIN) ignores net.core.rmem_max; SO_RCVBUF is capped by it.
    Other interfaces have no socket: 0.
    """
    sock = raw_socket(bus)
    if sock is None:
        return 0
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


def clock_offset(clock: Callable[[], float], wall: Callable[[], float]) -> float:
    """clock() − wall(), from the tightest of three paired reads (a pair split by a preemption
    would shift every kernel time stamp mapped with it)."""
    gap, offset = math.inf, 0.0
    for _ in range(3):
        c0 = clock()
        w = wall()
        c1 = clock()
        if c1 - c0 < gap:
            gap, offset = c1 - c0, 0.5 * (c0 + c1) - w
    return offset


class RawSource:
    """Frames read from a raw AF_CAN socket.

    The clock is read once per RX_BATCH frames, and again as soon as a frame's kernel time
    stamp is past the last read and a step is due by it: a due step waits for the frames that
    came before its time, never for the rest of a batch; the drain stops at `deadline`
    (checked per batch and after each frame)."""

    def __init__(self, sock: socket.socket, rx: RxClock) -> None:
        self.sock = sock
        self.rx = rx
        self._offset = 0.0  # clock() − wall(), for the kernel time stamps
        self._offset_until = -math.inf  # measure it again from then on

    def drain(self, handler: FrameHandler, timeout: float, deadline: float) -> None:
        sock = self.sock
        if timeout > 0.0 and not select.select((sock,), (), (), timeout)[0]:
            return
        rx = self.rx
        now = rx.clock()
        if now >= self._offset_until:
            self._offset = clock_offset(rx.clock, rx.wall)
            self._offset_until = now + OFFSET_REFRESH_S
        self._read(handler, now, deadline)

    def _read(self, handler: FrameHandler, now: float, deadline: float) -> None:
        rx = self.rx
        clock, recvmsg, kernel_time = rx.clock, self.sock.recvmsg, rx.kernel_time
        header, timespec = _CAN_HEADER.unpack_from, _CAN_TIMESPEC.unpack_from
        offset, last = self._offset, rx.last
        batch_end = RX_BATCH
        try:
            for n in range(DRAIN_LIMIT):
                if n == batch_end:
                    now = clock()
                    batch_end = n + RX_BATCH
                    if now >= deadline:
                        return
                try:
                    cf, anc, _flags, _addr = recvmsg(_CAN_MTU_FD, _ANC_SIZE, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    return
                if n == 0:
                    handler.rx_ok()
                t = now
                if kernel_time and anc:
                    sec, nsec = timespec(anc[0][2])
                    t_k = sec + nsec * 1e-9 + offset
                    if t_k > now and t_k >= handler.due():
                        # it came after the last clock read, at or after the next step's
                        # time: read the clock again, so that the step runs now, before it
                        now = clock()
                        batch_end = n + RX_BATCH
                    if t_k >= now - RESYNC_S:
                        t = max(min(t_k, now), last)
                last = t
                _hand_over(handler, cf, header, t)
                if now >= deadline:
                    return
        finally:
            rx.last = last


def _hand_over(
    handler: FrameHandler, cf: bytes, header: Callable[[bytes], tuple[int, int]], t: float
) -> None:
    can_id, dlc = header(cf)
    if can_id & CAN_ERR_FLAG:
        handler.error_frame(can_id)
        return
    fid = can_id & (CAN_EFF_MASK | CAN_EFF_FLAG if can_id & CAN_EFF_FLAG else CAN_SFF_MASK)
    if can_id & CAN_RTR_FLAG:  # a remote frame: a request, its bytes are no data
        handler.remote(fid, t)
    else:
        handler.frame(fid, cf[8 : 8 + dlc], t)


class RawSink:
    """Frames sent on a raw AF_CAN socket: one non-blocking `send` of a header prebuilt per
    (ID, length) + the data, padded to 8 bytes."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._headers: dict[tuple[int, int], bytes] = {}

    def send(self, frame_id: int, data: bytes) -> None:
        n = len(data)
        key = (frame_id, n)
        header = self._headers.get(key)
        if header is None:
            if n > 8 or frame_id > CAN_SFF_MASK:
                raise ValueError(f"not a classic standard CAN frame: {frame_id:#x}/{n}")
            header = self._headers[key] = _CAN_HEADER.pack(frame_id, n)
        self.sock.send(header + data + _PAD[n], socket.MSG_DONTWAIT)
