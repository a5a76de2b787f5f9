"""A live view of canest's frames on a bus: `canest monitor -i socketcan -c vcan0`.

Like `cantools monitor`, but for canest's own messages, laid out from the DBC (the single source
of truth): CANEST_STATE, CANEST_STIFFNESS and CANEST_STATUS, and SIM_TRUTH_* when the emulator
sends them. For each message: frame rate, age of the last frame, counter/CRC errors (E2E
profile 2, checked with canest's checker) and the decoded values; the status frame's one-bit
signals are grouped into validity, status bits and per-input health; with the truth present,
the estimate errors.

`Monitor` is I/O-free (`feed(frame_id, data, t)`, `render(now)`, `line(now)`), so it is tested
with frames and numbers; `run_monitor` is the loop: a full-screen redraw in place (ANSI: home,
clear) on a terminal, one plain summary line per interval elsewhere (a pipe, a file, CI).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, TextIO

import can

from canest.core.status import InputHealth, Status
from canest.errors import DbcError
from canest.frames import default_dbc_path
from canest.frames.codec import MessageCodec, load_dbc
from canest.frames.e2e import ACCEPT_MAX

MESSAGES: tuple[str, ...] = (
    "CANEST_STATE",
    "CANEST_STIFFNESS",
    "CANEST_GRIP",
    "CANEST_HANDLING",
    "CANEST_STATUS",
    "SIM_TRUTH_STATE",
    "SIM_TRUTH_STIFFNESS",
)
"""The messages watched, those of them the DBC has, in display order."""

RATE_WINDOW_S = 1.0  # s of frames the rate is measured over
STALE_CYCLES = 5  # a message is STALE after this many cycle times without a frame
DEG = 180.0 / math.pi  # deg per rad (display)
_INPUT_NAMES = ("yaw", "ay", "vx", "steer")
_VALID = (
    ("v_y", "VY_VALID"),
    ("r", "R_VALID"),
    ("Cf", "CF_VALID"),
    ("Cr", "CR_VALID"),
    ("mu", "MU_VALID"),
    ("K_us", "KUS_VALID"),
    ("Iz/m", "IZ_M_VALID"),
)

CLEAR = "\x1b[H\x1b[2J"  # cursor home, clear screen


class _Watch:
    """One watched message: codec, E2E checker, last values, counts and recent frame times."""

    def __init__(self, codec: MessageCodec) -> None:
        self.codec = codec
        self.checker = codec.checker() if codec.e2e is not None else None
        self.buf = codec.new_buffer()
        self.values: list[float] | None = None  # last decoded values (None before the first)
        self.count = 0
        self.e2e_errors = 0
        self.length_errors = 0
        self.t_last = -math.inf
        self.stamps: deque[float] = deque()
        self.choices = [layout.choices for layout in codec.layouts]
        self.units = [layout.unit for layout in codec.layouts]

    def rate(self, now: float) -> float:
        """Frames per second over the last RATE_WINDOW_S."""
        stamps = self.stamps
        while stamps and stamps[0] < now - RATE_WINDOW_S:
            stamps.popleft()
        if len(stamps) < 2:
            return 0.0
        span = stamps[-1] - stamps[0]
        return (len(stamps) - 1) / span if span > 0.0 else 0.0

    def get(self, name: str) -> float | None:
        if self.values is None:
            return None
        try:
            return self.values[self.codec.index(name)]
        except DbcError:  # a signal this DBC's message does not have
            return None


class Monitor:
    """The latest state of canest's messages, from the frames fed to it."""

    def __init__(self, db: Any = None, names: Sequence[str] = MESSAGES) -> None:
        db = load_dbc(default_dbc_path()) if db is None else db
        present = {m.name for m in db.messages}
        self.watches: dict[int, _Watch] = {}
        self.by_name: dict[str, _Watch] = {}
        for name in names:
            if name in present:
                w = _Watch(MessageCodec(db.get_message_by_name(name)))
                self.watches[w.codec.frame_id] = w
                self.by_name[name] = w
        self.ids: frozenset[int] = frozenset(self.watches)
        self.frames = 0  # frames of watched messages
        self.t_start: float | None = None

    def feed(self, frame_id: int, data: bytes | bytearray, t: float) -> bool:
        """Take one frame received at time t; False if it is not a watched message."""
        w = self.watches.get(frame_id)
        if w is None:
            return False
        if self.t_start is None:
            self.t_start = t
        self.frames += 1
        w.count += 1
        w.t_last = t
        w.stamps.append(t)
        if not w.codec.decode_into(data, w.buf):
            w.length_errors += 1
            return True
        if w.checker is not None and w.checker.check(data) > ACCEPT_MAX:
            w.e2e_errors += 1
        w.values = list(w.buf)
        return True

    @property
    def seen_estimates(self) -> bool:
        """True once a CANEST_STATE frame has been decoded."""
        w = self.by_name.get("CANEST_STATE")
        return w is not None and w.values is not None

    def _stale(self, w: _Watch, now: float) -> bool:
        cycle = w.codec.cycle_time_s or 0.1
        return now - w.t_last > STALE_CYCLES * cycle

    # --- formatting -----------------------------------------------------------------------

    def _value(self, w: _Watch, i: int) -> str:
        assert w.values is not None
        v = w.values[i]
        choice = w.choices[i].get(int(v)) if w.choices[i] else None
        if choice is not None:
            return str(choice)
        unit = w.units[i]
        if unit == "rad/s":
            return f"{v:+.4f} rad/s ({v * DEG:+.2f} deg/s)"
        if unit == "m/s":
            return f"{v:+.4f} m/s"
        if unit == "N/deg":
            return f"{v:.1f} N/deg"
        return f"{v:g}" + (f" {unit}" if unit else "")

    def _status_lines(self, w: _Watch) -> list[str]:
        assert w.values is not None
        names = w.codec.signal_names
        on = {n for n, v in zip(names, w.values, strict=True) if v != 0.0}
        valid = "   ".join(
            f"{label} {'yes' if bit in on else 'NO'}" for label, bit in _VALID if bit in names
        )
        flags = [n for n in Status.__members__ if n in on and not n.endswith("_VALID")]
        health = list(InputHealth.__members__)  # STALE bits 0..3, FAULT bits 4..7
        inputs = []
        for k, label in enumerate(_INPUT_NAMES):
            state = [
                word for word, bit in (("STALE", health[k]), ("FAULT", health[4 + k])) if bit in on
            ]
            inputs.append(f"{label} {'+'.join(state) or 'ok'}")
        other = [
            f"{n} {self._value(w, i)}"
            for i, n in enumerate(names)
            if n not in Status.__members__ and n not in InputHealth.__members__
        ]
        return [
            f"    valid    {valid}",
            f"    status   {' '.join(flags) if flags else '-'}",
            f"    inputs   {'   '.join(inputs)}",
            f"    {'   '.join(other)}",
        ]

    def render(self, now: float, header: str = "") -> list[str]:
        """The full view at time `now` (same clock as `feed`), as lines."""
        elapsed = 0.0 if self.t_start is None else now - self.t_start
        bad = sum(w.e2e_errors + w.length_errors for w in self.watches.values())
        lines = [
            f"canest monitor{'  ' + header if header else ''}  {elapsed:.1f} s, "
            f"{self.frames} frames, {bad} counter/CRC/length errors"
        ]
        lines.append(f"{'message':<20} {'id':>5} {'rate':>9} {'age':>8}")
        for name, w in self.by_name.items():
            cid = f"{w.codec.frame_id:#05x}"
            if w.values is None:
                if name.startswith("SIM_TRUTH") and w.count == 0:
                    continue  # no emulator on this bus: not worth a line
                lines.append(f"{name:<20} {cid:>5}  no frames")
                continue
            age = now - w.t_last
            tag = "  STALE" if self._stale(w, now) else ""
            errors = (f"  e2e errors {w.e2e_errors}" if w.e2e_errors else "") + (
                f"  length errors {w.length_errors}" if w.length_errors else ""
            )
            lines.append(f"{name:<20} {cid:>5} {w.rate(now):7.1f}Hz {age:7.2f}s{tag}{errors}")
            if name == "CANEST_STATUS":
                lines.extend(self._status_lines(w))
            else:
                lines.append(
                    "    "
                    + "   ".join(
                        f"{n} {self._value(w, i)}" for i, n in enumerate(w.codec.signal_names)
                    )
                )
        lines.extend(self._truth_lines())
        return lines

    def _truth_lines(self) -> list[str]:
        est, tru = self.by_name.get("CANEST_STATE"), self.by_name.get("SIM_TRUTH_STATE")
        kst, ktr = self.by_name.get("CANEST_STIFFNESS"), self.by_name.get("SIM_TRUTH_STIFFNESS")
        parts = []
        if est is not None and tru is not None and est.values and tru.values:
            for n, unit, scale in (("VY", "m/s", 1.0), ("YAW_RATE", "deg/s", DEG)):
                a, b = est.get(n), tru.get(n)
                if a is not None and b is not None:
                    parts.append(f"{n} {(a - b) * scale:+.4f} {unit}")
        if kst is not None and ktr is not None and kst.values and ktr.values:
            for n in ("CF", "CR"):
                a, b = kst.get(n), ktr.get(n)
                if a is not None and b:
                    parts.append(f"{n} {100.0 * (a - b) / b:+.1f} %")
        return ["estimate - truth:  " + "   ".join(parts)] if parts else []

    def line(self, now: float) -> str:
        """One plain line: the main values, for logs and pipes."""
        elapsed = 0.0 if self.t_start is None else now - self.t_start
        out = [f"t={elapsed:.1f}s"]
        st = self.by_name.get("CANEST_STATE")
        if st is not None and st.values is not None:
            vy, r = st.get("VY"), st.get("YAW_RATE")
            out.append(
                f"state {st.rate(now):.0f}Hz vy={vy:+.4f} r={r:+.4f}"
                + (" STALE" if self._stale(st, now) else "")
            )
        else:
            out.append("state -")
        kf = self.by_name.get("CANEST_STIFFNESS")
        if kf is not None and kf.values is not None:
            out.append(
                f"stiffness {kf.rate(now):.0f}Hz cf={kf.get('CF'):.1f} cr={kf.get('CR'):.1f}"
            )
        kg = self.by_name.get("CANEST_GRIP")
        if kg is not None and kg.values is not None:
            out.append(f"grip mu={kg.get('MU'):.2f}±{kg.get('MU_STD'):.2f}")
        kh = self.by_name.get("CANEST_HANDLING")
        if kh is not None and kh.values is not None:
            out.append(
                f"handling K_us={kh.get('K_US'):+.2f}±{kh.get('K_US_STD'):.2f}deg/g "
                f"v_char={kh.get('V_CHAR'):.1f}±{kh.get('V_CHAR_STD'):.1f}m/s "
                f"Iz/m={kh.get('IZ_M'):.2f}±{kh.get('IZ_M_STD'):.2f}m2"
            )
        ss = self.by_name.get("CANEST_STATUS")
        if ss is not None and ss.values is not None:
            names = ss.codec.signal_names
            on = [n for n, v in zip(names, ss.values, strict=True) if v != 0.0]
            flags = [n for n in on if n in Status.__members__]
            health = [n for n in on if n in InputHealth.__members__]
            rejected = ss.get("FRAMES_REJECTED")
            out.append(
                f"status {','.join(flags) or '-'} inputs {','.join(health) or 'ok'}"
                + (f" rejected={rejected:.0f}" if rejected is not None else "")
            )
        bad = sum(w.e2e_errors + w.length_errors for w in self.watches.values())
        if bad:
            out.append(f"errors={bad}")
        return " | ".join(out)


def run_monitor(
    bus: can.BusABC,
    monitor: Monitor,
    out: TextIO,
    stop: threading.Event,
    tty: bool,
    interval: float | None = None,
    duration: float | None = None,
    once: bool = False,
    header: str = "",
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Receive and show until `stop` (or `duration` s). Returns the frames of canest seen.

    tty: redraw the full view in place every `interval` s (default 0.25); else print
    `Monitor.line` every `interval` s (default 1). `once`: print the full view once at the
    end instead: after `duration` s if given (rates and ages over that watch), else as soon
    as every canest message was seen (at most 1 s).
    """
    if interval is None:
        interval = 0.25 if tty else 1.0
    early = once and duration is None  # no --duration: stop as soon as all were seen
    if once and duration is None:
        duration = 1.0
    start = clock()
    end = math.inf if duration is None else start + duration
    next_draw = start + interval
    # in the kernel on SocketCAN; python-can filters in software elsewhere
    bus.set_filters(
        [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(monitor.ids)]
    )
    canest_names = [n for n in monitor.by_name if n.startswith("CANEST")]
    while not stop.is_set():
        now = clock()
        if now >= end:
            break
        msg = bus.recv(timeout=max(0.0, min(next_draw, end) - now))
        now = clock()
        if msg is not None and not msg.is_error_frame:
            monitor.feed(msg.arbitration_id, msg.data, now)
            if early and all(monitor.by_name[n].values is not None for n in canest_names):
                break
        if not once and now >= next_draw:
            next_draw = now + interval
            if tty:
                out.write(CLEAR + "\n".join(monitor.render(now, header)) + "\n")
            else:
                out.write(monitor.line(now) + "\n")
            out.flush()
    now = clock()
    if once or tty:
        out.write(("" if once else CLEAR) + "\n".join(monitor.render(now, header)) + "\n")
        out.flush()
    return sum(monitor.by_name[n].count for n in canest_names)
