"""A frame of a log as a tuple, and a block of frames as arrays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

Frame = tuple[float, int, "bytes | bytearray", Any]
"""A data frame of a log: time (s), arbitration ID (`canest.frames.codec.bus_id`: an extended
one with CAN_EFF_FLAG), data, and python-can's Message if there is one (else None)."""


@dataclass
class FrameArrays:
    """Data frames as arrays, in log order (error and remote frames left out, counted)."""

    t: np.ndarray  # float64, s (the recording's time stamps)
    ids: np.ndarray  # int64, arbitration ID (`bus_id`: extended with CAN_EFF_FLAG)
    lengths: np.ndarray  # int64, payload bytes
    data: np.ndarray  # uint8 (frames, widest payload), zero-padded
    skipped: int = 0  # error and remote frames left out

    def __len__(self) -> int:
        return len(self.t)

    def part(self, start: int, stop: int | None = None) -> FrameArrays:
        """Frames [start, stop) (views, no copy; `skipped` 0)."""
        return FrameArrays(
            self.t[start:stop],
            self.ids[start:stop],
            self.lengths[start:stop],
            self.data[start:stop],
        )

    def payload(self, k: int) -> bytes:
        """Frame k's data bytes."""
        return self.data[k, : int(self.lengths[k])].tobytes()


def frames_to_arrays(
    frames: list[tuple[float, int, bytes | bytearray, Any]], skipped: int = 0
) -> FrameArrays:
    """`FrameArrays` of `Frame` tuples."""
    import numpy as np

    n = len(frames)
    width = max((len(f[2]) for f in frames), default=0)
    data = np.zeros((n, width), dtype=np.uint8)
    for k, f in enumerate(frames):
        if f[2]:
            data[k, : len(f[2])] = np.frombuffer(bytes(f[2]), dtype=np.uint8)
    return FrameArrays(
        t=np.array([f[0] for f in frames], dtype=np.float64).reshape(n),
        ids=np.array([f[1] for f in frames], dtype=np.int64).reshape(n),
        lengths=np.array([len(f[2]) for f in frames], dtype=np.int64).reshape(n),
        data=data,
        skipped=skipped,
    )


CAN_ERR_FLAG = 0x20000000
"""SocketCAN's flag of an error frame (in the ID)."""
CAN_ERR_BUSERROR = 0x00000080
"""Error class bit: with CAN_ERR_FLAG, a logged frame is an error frame (LogReader's rule)."""


@dataclass
class LogDamage:
    """What of a log could not be read and was left out: the count of its lines (or records)
    and the first one's place and reason ("line 5012: expected ..."). Only after the log's
    first frame: a log unreadable from its start is an error, not damage."""

    left_out: int = 0
    first: str = ""

    def add(self, what: str, n: int = 1) -> None:
        if not self.first:
            self.first = what
        self.left_out += n

    def counted(self) -> str:
        """ "3 unreadable lines/records left out" (any count)."""
        return counted(self.left_out)

    def text(self, path: object) -> str:
        """One line naming the log: "log 'x.log': line 5012: expected ...; 1 unreadable
        line/record left out, the frames read used"."""
        return f"log {str(path)!r}: {self.first}; {self.counted()}, the frames read used"


def counted(n: int) -> str:
    """ "3 unreadable lines/records left out": `LogDamage.left_out` in words."""
    s = "" if n == 1 else "s"
    return f"{n} unreadable line{s}/record{s} left out"
