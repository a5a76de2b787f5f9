"""Logs of any format python-can knows: read frame by frame (`read_log`), written by suffix
(`FrameLog`: the estimate frames of a replay).

A candump log (``.log``, ``.log.gz``) is read by `canest.io.candump` (unless python-can's
Messages are wanted, as for a real-time replay onto a bus); ``.asc``, ``.blf``, ``.trc`` (each
also ``.gz``) by `can.LogReader`. python-can is imported only where it reads or writes: a
replay of a candump log needs none of it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from canest.errors import CanestError
from canest.frames.codec import bus_id
from canest.io.candump import CandumpReader, is_candump_log
from canest.io.frames import Frame, LogDamage

log = logging.getLogger(__name__)


class MessageFrames:
    """`can.LogReader` as `Frame` tuples (error and remote frames skipped, counted). Whatever
    python-can's reader raises (BLFParseError, struct.error, EOFError of a cut .gz, ...)
    before the first frame is a ValueError naming the format and the error's type, not its
    text (which may quote the file). After it, the frames read are given and the rest of the
    log is left out, counted in `damage` with a warning naming the file, as is a log whose
    end shows it cut: a .blf shorter (or longer) than its header says, an .asc begun with
    "Begin Triggerblock" that has no "End TriggerBlock"."""

    def __init__(self, reader: Any, kind: str, path: Path | None = None) -> None:
        self.reader = reader
        self.kind = kind
        self.path = path
        self.skipped = 0
        self.read = 0  # messages read (data frames and the skipped ones)
        self.damage = LogDamage()

    def tell(self) -> int | None:
        """The byte position in the file being read, if it can be found."""
        import gzip
        import io

        f = getattr(self.reader, "file", None)
        for _ in range(4):
            if isinstance(f, io.TextIOWrapper):
                f = f.buffer
            elif isinstance(f, gzip.GzipFile):
                f = f.fileobj
            elif isinstance(f, io.BufferedReader | io.FileIO):
                return f.tell()
            else:
                return None
        return None

    def __iter__(self) -> Iterator[Frame]:
        messages = iter(self.reader)
        while True:
            try:
                msg = next(messages)
            except StopIteration:
                self._check_end()
                break
            except Exception as err:  # python-can's readers raise many types
                if not self.read:
                    raise ValueError(
                        f"expected a {self.kind} log, got one python-can's reader "
                        f"cannot read ({type(err).__name__})"
                    ) from err
                at = self.tell()
                self.damage.add(
                    f"after frame {self.read}"
                    + (f" (byte {at})" if at is not None else "")
                    + f": expected the rest of the {self.kind} log, got what python-can's "
                    f"reader cannot read ({type(err).__name__})"
                )
                break
            self.read += 1
            if msg.is_error_frame or msg.is_remote_frame:
                self.skipped += 1
                continue
            yield msg.timestamp, bus_id(msg.arbitration_id, msg.is_extended_id), msg.data, msg
        if self.damage.left_out:
            log.warning("%s", self.damage.text(self.path))

    def _check_end(self) -> None:
        """Damage the reader passes over in silence: a cut .blf or .asc (not compressed: a
        cut .gz ends in an error)."""
        if self.path is None or not self.read:
            return
        size = self.path.stat().st_size
        header = getattr(self.reader, "file_size", None)  # a .blf's, from its header
        if self.kind == ".blf" and isinstance(header, int) and header != size:
            self.damage.add(
                f"after frame {self.read}: expected {header} bytes (the .blf header's file "
                f"size), got {size}: "
                + ("the log is cut" if size < header else "its writer never closed it")
            )
        elif self.kind == ".asc":
            with self.path.open("rb") as f:
                begun = b"begin triggerblock" in f.read(4096).lower()
                f.seek(max(0, size - 256))
                end = f.read().rstrip().rsplit(b"\n", 1)[-1].strip().lower()
                if begun and end != b"end triggerblock":
                    f.seek(0)
                    lines = sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))
                    self.damage.add(
                        f"line {lines + 1} (after frame {self.read}): expected 'End TriggerBlock' "
                        f"at the end of an .asc log, got none: the log is cut"
                    )

    def stop(self) -> None:
        stop = getattr(self.reader, "stop", None)
        if stop is not None:
            stop()


def read_log(path: str | Path, messages: bool = False) -> CandumpReader | MessageFrames:
    """The data frames of a log as `Frame` tuples: candump logs with `CandumpReader` (unless
    `messages`: python-can Messages wanted), any other format with `can.LogReader`. Iterate it
    once; `.skipped` counts the error and remote frames left out; `.stop()` closes."""
    path = Path(path)
    if not messages and is_candump_log(path):
        return CandumpReader(path)
    kind = "".join(path.suffixes[-2:]) or "log"
    import can

    try:
        reader = can.LogReader(path)
    except (ValueError, OSError):
        raise
    except Exception as err:  # e.g. BLFParseError: not the format its suffix says
        raise ValueError(
            f"expected a {kind} log, got one python-can's reader cannot read ({type(err).__name__})"
        ) from err
    return MessageFrames(reader, kind, path)


class FrameLog:
    """A sink writing the estimate frames to a log file by suffix (python-can's `can.Logger`:
    ``.log`` candump, ``.asc``, ``.blf``, ``.trc``, each also ``.gz``), as they are made; times
    are absolute (the recording's)."""

    def __init__(self, path: str | Path, t0: float = 0.0, channel: str = "can0") -> None:
        import can

        self._message = can.Message
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = can.Logger(self.path)
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err}") from err
        self.channel = channel
        self.frames = 0

    def __call__(self, t: float, frame_id: int, data: bytes) -> None:
        self.writer.on_message_received(
            self._message(
                timestamp=t,
                arbitration_id=frame_id,
                data=data,
                is_extended_id=False,
                channel=self.channel,
                is_rx=False,
            )
        )  # candump's " T": canest transmits these
        self.frames += 1

    def close(self) -> None:
        self.writer.stop()
