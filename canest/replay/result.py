"""What a replay reports: `ReplayResult` (counts, the trace kept, the summary), its summary text."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canest.checks import MAX_TIME_S
from canest.io.frames import counted
from canest.replay.trace import ReplayTrace, TraceStats
from canest.service import GAP_S


@dataclass
class ReplayResult:
    path: Path
    trace: ReplayTrace  # every row, or a decimated trace (every `trace_stride`-th row)
    t0: float  # s, timestamp of the log's first frame
    span_s: float  # s, last − first frame time
    wall_s: float  # s, wall time of the replay loop
    stats: TraceStats = field(default_factory=TraceStats)  # over every row
    trace_stride: int = 1
    frames_read: int = 0  # frames in the log (data frames)
    frames_skipped: int = 0  # error and remote frames (not data)
    frames_mapped: int = 0  # frames of the messages the mapping reads
    frames_rejected: int = 0  # of those, rejected (every reason)
    rejected_length: int = 0
    rejected_e2e: int = 0
    frames_tx: int = 0  # estimate frames produced
    tx_errors: int = 0  # real time: frames the bus did not take
    steps: int = 0  # estimator steps run (held steps with a stale input not counted)
    estimator: str = ""
    dt: float = 0.0
    mapped_by_id: dict[int, int] = field(default_factory=dict)
    input_checks: dict[str, list[int]] = field(default_factory=dict)  # spikes, stuck per input
    rejected_by: dict[str, int] = field(default_factory=dict)  # the service's reasons
    bad_time: int = 0  # frames whose time stamp is no finite number within ±MAX_TIME_S
    own_dropped: int = 0  # real time: recorded frames of canest's output IDs not sent again
    gaps: int = 0  # pauses of over GAP_S in the log: their steps skipped (Service._skip_gap)
    gap_s: float = 0.0  # s of steps skipped over them
    method: str = "exact"  # "vectorised" (every frame through `Service.take_block`), "exact"
    #                        (per frame), or "vectorised+exact" (the clean parts vectorised)
    fallback: str = ""  # why not (all) vectorised ("" if all)
    frames_exact: int = 0  # frames taken per frame (the rest: vectorised)
    blocks_by_line: int = 0  # blocks of text read by the line rules (lines the array parser
    #                          leaves: CAN FD, \r, tabs, non-ASCII), then checked as arrays
    log_left_out: int = 0  # lines or records of the log unreadable after its first frame, left
    #                        out (a log cut mid-line, a cut .gz, .blf or .asc)
    log_damage: str = ""  # the first of them: where and why ("line 5012: expected ...")
    mapping_findings: list[str] = field(default_factory=list)  # `canest.mapcheck` on the trace
    messages: list[dict[str, Any]] = field(default_factory=list)  # per mapped message: name,
    #   id, protection, frames, accepted, rejected by reason (`canest.replay.message_report`)

    @property
    def speed(self) -> float:
        """Replay speed as a multiple of real time (recorded span / wall time)."""
        return self.span_s / self.wall_s if self.wall_s > 0.0 else math.inf

    def summary(self) -> dict[str, Any]:
        """The numbers `canest replay` prints, as a JSON-able dict (over every row)."""
        st = self.stats
        return {
            "log": str(self.path),
            "frames_read": self.frames_read,
            "frames_skipped": self.frames_skipped,
            "frames_mapped": self.frames_mapped,
            "frames_rejected": self.frames_rejected,
            "rejected_length": self.rejected_length,
            "rejected_e2e": self.rejected_e2e,
            "frames_tx": self.frames_tx,
            "tx_errors": self.tx_errors,
            "rows": st.rows,
            "steps": self.steps,
            "estimator": self.estimator,
            "dt": self.dt,
            "span_s": self.span_s,
            "wall_s": self.wall_s,
            "speed_x_realtime": self.speed,
            "ranges": st.ranges(),
            "validity": {k: st.share(n) for k, n in st.valid.items()},
            "handling": {
                k: None if x is None else {"value": x[0], "std": x[1]}
                for k, x in st.handling.items()
            },
            "inputs_healthy": st.share(st.healthy),
            "input_health": {k: st.share(n) for k, n in st.health_bits.items()},
            "input_checks": self.input_checks,
            "rejected_by": {k: v for k, v in self.rejected_by.items() if v},
            "non_finite": st.non_finite,
            "bad_time": self.bad_time,
            "gaps": self.gaps,
            "gap_s": self.gap_s,
            "own_dropped": self.own_dropped,
            "method": self.method,
            "fallback": self.fallback,
            "frames_exact": self.frames_exact,
            "blocks_by_line": self.blocks_by_line,
            "log_left_out": self.log_left_out,
            "log_damage": self.log_damage,
            "messages": self.messages,
            "mapping_findings": self.mapping_findings,
        }


def format_summary(result: ReplayResult) -> str:
    """The human summary `canest replay` prints."""
    s = result.summary()
    deg = 180.0 / math.pi

    def rng(name: str, scale: float, unit: str, fmt: str = ".3g") -> str:
        r = s["ranges"][name]
        return (
            f"{name} {r[0] * scale:{fmt}} .. {r[1] * scale:{fmt}} {unit}" if r else f"{name} none"
        )

    ids = ", ".join(f"{i:#x}: {n}" for i, n in sorted(result.mapped_by_id.items()))
    v = s["validity"]
    lines = [
        f"log        {result.path}: {s['frames_read']} frames over {s['span_s']:.1f} s"
        + (f" ({s['frames_skipped']} error/remote frames skipped)" if s["frames_skipped"] else "")
        + (f"; {counted(s['log_left_out'])} ({s['log_damage']})" if s["log_left_out"] else ""),
        f"mapped     {s['frames_mapped']} frames ({ids or 'none'}); {s['frames_rejected']} "
        f"rejected ({rejected_text(s['rejected_by'])})"
        + (
            f"; {s['bad_time']} frames with a time stamp that is no finite number within "
            f"±{MAX_TIME_S:g} s skipped"
            if s["bad_time"]
            else ""
        )
        + (
            f"; {s['gaps']} pauses of over {GAP_S:g} s in the log ({s['gap_s']:.1f} s): the "
            f"estimator held over them, not stepped through"
            if s["gaps"]
            else ""
        ),
        f"steps      {s['steps']} {s['estimator']} steps of {s['dt'] * 1e3:g} ms, "
        f"{s['rows']} estimate rows, {s['frames_tx']} estimate frames"
        + (f", {s['tx_errors']} frames the bus did not take" if s["tx_errors"] else "")
        + (f", {s['non_finite']} non-finite values" if s["non_finite"] else ""),
        f"estimates  {rng('vy', 1.0, 'm/s')};  {rng('r', deg, 'deg/s')};  "
        f"{rng('cf', 1.0, 'N/deg', '.0f')};  {rng('cr', 1.0, 'N/deg', '.0f')}",
        "validity   " + "  ".join(f"{k.lower()} {100 * x:.1f} %" for k, x in v.items()),
        "handling   " + _handling(s["handling"]),
        f"inputs     healthy {100 * s['inputs_healthy']:.1f} % of the steps"
        + "".join(f"; {k.lower()} {_percent(x)} %" for k, x in s["input_health"].items() if x > 0.0)
        + "".join(
            f"; {kind} {'/'.join(str(n) for n in counts)} (yaw/ay/vx/steer)"
            for kind, counts in s["input_checks"].items()
            if any(counts)
        ),
        f"speed      {result.wall_s:.2f} s wall for {s['span_s']:.1f} s of log: "
        f"{result.speed:.0f}× real time, {result.method} path"
        + (f" ({result.fallback})" if result.fallback else "")
        + (
            f"; {result.blocks_by_line} blocks of the log read line by line (lines the array "
            f"parser leaves)"
            if result.blocks_by_line
            else ""
        ),
    ]
    for m in result.messages:
        lines.append(
            f"message    {m['message']} ({m['id']:#x}): {m['protection']}; "
            f"{m['accepted']} accepted, "
            f"{sum(m['rejected'].values())} rejected ({rejected_text(m['rejected'])})"
        )
    if result.mapping_findings:
        lines.append(
            f"mapping    the inputs look mis-mapped ({result.mapping_findings[0]}"
            + (
                f"; {len(result.mapping_findings) - 1} more"
                if len(result.mapping_findings) > 1
                else ""
            )
            + f"): run `canest check {result.path.name} --config ...`"
        )
    if result.own_dropped:
        lines.append(
            f"own frames {result.own_dropped} frames of canest's own IDs in the log "
            f"not sent again (--keep-own-frames sends them)"
        )
    return "\n".join(lines)


REASON_TEXT = {
    "dlc": "wrong length",
    "crc": "bad checksum/CRC",
    "repeated": "repeated counter",
    "wrong_sequence": "counter jumped",
}


def rejected_text(by: dict[str, int]) -> str:
    """Every reason with a count, so that the parts add up to the total: "0 wrong length,
    0 bad checksum/CRC, 3 out of range"."""
    always = ("dlc", "crc")
    parts = [f"{by.get(k, 0)} {REASON_TEXT[k]}" for k in always]
    parts += [
        f"{n} {REASON_TEXT.get(k, k.replace('_', ' '))}"
        for k, n in by.items()
        if n and k not in always
    ]
    return ", ".join(parts)


def _handling(h: dict[str, Any]) -> str:
    """The last valid handling figures: what holds whatever the mass (docs/estimator.md)."""
    parts = []
    for name, label, unit, fmt in (
        ("k_us", "K_us", "deg/g", "+.2f"),
        ("v_char", "v_char", "m/s", ".1f"),
        ("iz_m", "I_z/m", "m²", ".2f"),
    ):
        x = h[name]
        parts.append(
            f"{label} {x['value']:{fmt}} ± {x['std']:.2g} {unit}" if x else f"{label} never valid"
        )
    return ";  ".join(parts) + " (the last valid)"


def _percent(x: float) -> str:
    """A fraction as a percentage for the summary: 100, 12.5, 0.25, 0.0031."""
    p = 100.0 * x
    return f"{p:.1f}" if p >= 0.1 else f"{p:.2g}"
