"""The frame source and sink of any python-can bus (`bus.recv`, `bus.send`)."""

from __future__ import annotations

import can

from canest.frames.codec import bus_id
from canest.live.ports import DRAIN_LIMIT, FrameHandler, RxClock


class PythonCanSource:
    """Frames from `bus.recv`, each timed by its `Message.timestamp` (the kernel's receive
    time stamp on SocketCAN, on the wall clock)."""

    def __init__(self, bus: can.BusABC, rx: RxClock) -> None:
        self.bus = bus
        self.rx = rx

    def drain(self, handler: FrameHandler, timeout: float, deadline: float) -> None:
        clock, wall, rx = self.rx.clock, self.rx.wall, self.rx
        for n in range(DRAIN_LIMIT):
            msg = self.bus.recv(timeout=timeout)
            if n == 0:
                handler.rx_ok()
            if msg is None:
                return
            now = clock()
            t = rx.stamp(msg.timestamp + (now - wall()), now)
            fid = bus_id(msg.arbitration_id, msg.is_extended_id)
            if msg.is_error_frame:
                handler.error_frame(msg.arbitration_id)
            elif msg.is_remote_frame:
                handler.remote(fid, t)
            else:
                handler.frame(fid, msg.data, t)
            if now >= deadline:
                return
            timeout = 0.0


class PythonCanSink:
    """Frames to `bus.send` as `can.Message`s (no wait: a full queue is a failed send)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(
            can.Message(arbitration_id=frame_id, data=data, is_extended_id=False), timeout=0.0
        )
