"""A small dependency-free progress bar for the terminal (stderr by default).

    with ProgressBar("test1", unit="steps") as bar:
        simulate(..., progress=bar)          # bar(done, total) is a `canest.sim.run.Progress`

It draws only when its stream is a terminal; elsewhere (a pipe, a file, CI) every call returns at
the first test. When it does draw, each call costs one comparison until enough work has passed
for the next redraw: the stride between redraws is re-estimated from the measured rate so that
the line is redrawn about every `interval` seconds, whatever the caller's granularity (a
simulator step, a replayed frame, a demo tick). `total` may be unknown (None or 0): the bar then
shows the count and the rate only.

    test1   42% |██████████▌              | 25.2k/60.0k steps  31.5k steps/s  ETA 0:01
"""

from __future__ import annotations

import shutil
import sys
import time
from types import TracebackType
from typing import TextIO

_BLOCKS = " ▏▎▍▌▋▊▉█"


def _si(x: float) -> str:
    """3-significant-digit count with a k/M/G suffix: 999, 1.23k, 45.6M."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}" if x != int(x) else f"{int(x)}"


def _clock(seconds: float) -> str:
    """m:ss, or h:mm:ss past an hour."""
    s = int(seconds + 0.5)
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressBar:
    """Callable `(done, total)` progress display with percentage, rate and ETA.

    label     text in front of the bar
    unit      what is counted ("steps", "frames", "runs")
    stream    where to draw (default: sys.stderr at construction)
    enabled   None: draw only if `stream.isatty()`; True/False forces it (tests)
    interval  s, target time between redraws
    leave     on close, keep the final line (True) or erase it (False)
    """

    def __init__(
        self,
        label: str = "",
        *,
        unit: str = "steps",
        stream: TextIO | None = None,
        enabled: bool | None = None,
        interval: float = 0.1,
        leave: bool = True,
    ) -> None:
        self.label = label
        self.unit = unit
        self.stream: TextIO = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty is not None and isatty())
        self.enabled = enabled
        self.interval = interval
        self.leave = leave
        encoding = (getattr(self.stream, "encoding", None) or "").lower()
        self._unicode = encoding.replace("-", "").startswith("utf")
        self._start = 0.0  # monotonic time of the first call (the rate is measured from it)
        self._done0 = 0  # `done` at the first call
        self._started = False
        self._next = 0  # the next `done` count at which to redraw
        self._done = 0
        self._total: int | None = None
        self._rate = 0.0
        self._drawn = False
        self._width = 0

    # The hot path: one attribute test and one comparison when there is nothing to draw
    # (and a second one, done == total, so that the last call always shows 100 %).
    def __call__(self, done: int, total: int | None = None) -> None:
        if not self.enabled or (done < self._next and done != total):
            return
        now = time.monotonic()
        if not self._started:
            self._started, self._start, self._done0 = True, now, done
        self._done = done
        self._total = total
        elapsed = now - self._start
        # Redraw stride: about `interval` seconds of work at the rate seen so far.
        self._rate = (done - self._done0) / elapsed if elapsed > 0.0 else 0.0
        stride = int(self._rate * self.interval)
        self._next = done + max(1, stride)
        self._draw(done, total, elapsed)

    def update(self, done: int, total: int | None = None) -> None:
        """Same as calling the bar."""
        self(done, total)

    def close(self) -> None:
        """Draw the final state (or erase the line, `leave=False`) and end the line."""
        if not self.enabled or not self._drawn:
            return
        if self.leave:
            self._draw(self._done, self._total, time.monotonic() - self._start)
            self.stream.write("\n")
        else:
            self.stream.write("\r" + " " * self._width + "\r")
        self.stream.flush()
        self._drawn = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def render(
        self,
        done: int,
        total: int | None,
        elapsed: float,
        columns: int = 80,
        rate: float | None = None,
    ) -> str:
        """The line for this state (no carriage return); exposed for tests.

        `rate` [unit/s] defaults to done / elapsed; 0 means not known yet.
        """
        if rate is None:
            rate = done / elapsed if elapsed > 0.0 else 0.0
        rate_s = f"{_si(rate) if rate > 0.0 else '?':>5} {self.unit}/s"
        label = f"{self.label} " if self.label else ""
        if not total:
            return f"{label}{_si(done)} {self.unit}  {rate_s}  {_clock(elapsed)}"
        frac = min(max(done / total, 0.0), 1.0)
        if done >= total:
            tail = f"in {_clock(elapsed)}"
        elif rate > 0.0:
            tail = f"ETA {_clock((total - done) / rate)}"
        else:
            tail = "ETA ?"
        # Fixed widths, so that the bar does not move as the numbers grow.
        counts = f"{_si(done):>{max(5, len(_si(total)))}}/{_si(total)} {self.unit}"
        head = f"{label}{frac * 100:3.0f}% |"
        rest = f"| {counts}  {rate_s}  {tail}"
        bar_w = max(0, min(40, columns - len(head) - len(rest) - 1))
        return head + self._bar(frac, bar_w) + rest

    def _bar(self, frac: float, width: int) -> str:
        if self._unicode:
            eighths = int(frac * width * 8)
            full, part = divmod(eighths, 8)
            bar = "█" * full + (_BLOCKS[part] if full < width and part else "")
        else:
            bar = "#" * int(frac * width)
        return bar.ljust(width)

    def _draw(self, done: int, total: int | None, elapsed: float) -> None:
        columns = shutil.get_terminal_size((80, 24)).columns
        line = self.render(done, total, elapsed, columns, self._rate)[: max(columns - 1, 10)]
        pad = max(0, self._width - len(line))
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()
        self._width = len(line)
        self._drawn = True
