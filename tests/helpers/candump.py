"""Recording a SocketCAN bus with can-utils' `candump -L` and reading what it wrote, and the
kernel's interface counters (shared by the vcan tests and their fixtures in
tests/vcan/conftest.py; `import helpers.candump`, tests/ being on pytest's path)."""

from __future__ import annotations

import contextlib
import json
import re
import signal
import subprocess
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path


def read_link_stats(channel: str) -> dict[str, dict[str, int]]:
    out = subprocess.run(
        ["ip", "-s", "-j", "link", "show", "dev", channel],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    (info,) = json.loads(out)
    stats = info.get("stats64") or info["stats"]
    return {d: {k: int(v) for k, v in stats[d].items() if isinstance(v, int)} for d in ("rx", "tx")}


# ------------------------------------------------------------- candump ----


@dataclass(frozen=True)
class DumpedFrame:
    """One line of ``candump -L``: ``(1700000000.123456) vcan0 123#DEADBEEF``."""

    timestamp: float
    channel: str
    arbitration_id: int
    data: bytes
    is_extended_id: bool
    is_remote_frame: bool = False
    is_fd: bool = False


_LOG_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\)\s+(?P<ch>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<rest>\S*)$")


def parse_candump_line(line: str) -> DumpedFrame:
    """Parse one ``candump -L`` log line (classic, RTR and CAN FD frames)."""
    m = _LOG_LINE.match(line.strip())
    if not m:
        raise ValueError(f"not a candump -L line: {line!r}")
    ident, rest = m["id"], m["rest"]
    remote = fd = False
    if rest.startswith("#"):  # CAN FD: 123##<flags><data>
        fd, rest = True, rest[2:]
    elif rest.upper().startswith("R"):  # remote frame: 123#R or 123#R<len>
        remote, rest = True, ""
    return DumpedFrame(
        timestamp=float(m["ts"]),
        channel=m["ch"],
        arbitration_id=int(ident, 16),
        data=bytes.fromhex(rest),
        is_extended_id=len(ident) == 8,
        is_remote_frame=remote,
        is_fd=fd,
    )


def _can_receivers() -> Counter[str]:
    """All CAN receiver registrations the kernel lists (one line per socket filter)."""
    lines: Counter[str] = Counter()
    for f in Path("/proc/net/can").glob("rcvlist_*"):
        with contextlib.suppress(OSError):
            lines.update(ln for ln in f.read_text().splitlines() if ln.startswith("  "))
    return lines


class CandumpRecording:
    """``candump -L`` running in the background, writing to a file.

    The constructor returns once candump's socket is registered in the kernel,
    so nothing sent afterwards is missed.  ``stop()`` first waits (up to
    ``drain_timeout`` s) until candump has written out every frame queued on
    its socket, then stops it (SIGINT: it exits cleanly, flushing its output).

    ``rcvbuf``: candump's socket receive buffer (``candump -r``); 8 MiB, so that
    bursts are not dropped while candump, slow in the VM, catches up.
    ``line_buffered``: each frame is in the file at once (``stdbuf -oL``), for
    tests that watch the file while recording; False writes in 4 KiB blocks,
    about twice as fast for floods of frames.
    """

    def __init__(
        self,
        path: Path,
        channels: tuple[str, ...],
        args: tuple[str, ...] = (),
        *,
        rcvbuf: int = 8 << 20,
        line_buffered: bool = True,
    ):
        self.path = path
        self.channels = channels
        before = _can_receivers()
        cmd = ["candump", "-L", *(["-r", str(rcvbuf)] if rcvbuf else []), *args, *channels]
        if line_buffered:  # stdout is a file, which stdio would buffer in blocks
            cmd = ["stdbuf", "-oL", *cmd]
        self._fh = path.open("wb")
        self._proc = subprocess.Popen(cmd, stdout=self._fh, stderr=subprocess.PIPE)
        self._wait_ready(before)

    def _wait_ready(self, before: Counter[str]) -> None:
        """Wait until the kernel lists candump's receive filter (no probe frame needed)."""
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"candump exited at once: {self._stderr()}")
            if not Path("/proc/net/can").is_dir():  # no receive list to look at: be patient
                time.sleep(0.5)
                return
            if _can_receivers() - before:
                return
            time.sleep(0.01)
        raise RuntimeError("candump did not open its CAN socket within 10 s")

    def _wait_drained(self, timeout: float) -> None:
        """Wait until candump is asleep (in select(): nothing left queued on its socket)
        at 3 samples in a row; while it works through a backlog it never sleeps."""
        stat = Path(f"/proc/{self._proc.pid}/stat")
        deadline = time.monotonic() + timeout
        asleep = 0
        while asleep < 3 and time.monotonic() < deadline and self._proc.poll() is None:
            try:
                state = stat.read_text().rsplit(")", 1)[1].split()[0]
            except (OSError, IndexError):
                return
            asleep = asleep + 1 if state == "S" else 0
            time.sleep(0.01)

    def _stderr(self) -> str:
        assert self._proc.stderr is not None
        return self._proc.stderr.read().decode(errors="replace").strip()

    def stop(self, drain_timeout: float = 10.0) -> Path:
        """Stop candump once it has written out what it received; return the log file."""
        if self._proc.poll() is None:
            self._wait_drained(drain_timeout)
            self._proc.send_signal(signal.SIGINT)  # candump exits cleanly and flushes
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if not self._fh.closed:
            self._fh.close()
            if self._proc.returncode not in (0, -signal.SIGINT, 130):
                raise RuntimeError(f"candump failed ({self._proc.returncode}): {self._stderr()}")
            assert self._proc.stderr is not None
            self._proc.stderr.close()
        return self.path

    def lines(self) -> list[str]:
        """The log lines written so far (complete after ``stop()``)."""
        return [ln for ln in self.path.read_text().splitlines() if ln.strip()]

    def frames(self) -> list[DumpedFrame]:
        """The frames recorded so far, parsed (complete after ``stop()``)."""
        return [parse_candump_line(ln) for ln in self.lines()]
