"""A seeded candump text with every line shape the readers must handle (shared by the reader
tests of tests/scenario/test_replay.py and test_replay_paths.py)."""

from __future__ import annotations

import random


def random_candump(seed: int, variants: bool = True) -> str:
    """3000 lines: standard, extended, short, empty, CAN FD, remote and error frames, rx/tx
    flags, blank lines; with `variants` also three channels, a shorter time stamp and a double
    space (lines `can.LogReader` does not read alike)."""
    rng = random.Random(seed)
    lines = []
    t = 1_700_000_000.0
    for k in range(3000):
        t += rng.random() * 0.002
        fid = rng.choice((0x0A0, 0x0B0, 0x123, 0x7FF, 0x18DAF110))
        ident = f"{fid:08X}" if fid > 0x7FF else f"{fid:03X}"
        kind = k % 50
        if kind == 7:
            frame = f"{ident}#R"
        elif kind == 8:
            frame = f"{ident}#R4"
        elif kind == 9:
            frame = "20000080#0000000000000000"  # error frame
        elif kind == 10:
            frame = f"{ident}##1" + bytes(rng.randrange(256) for _ in range(12)).hex().upper()
        else:
            n = rng.randrange(9)
            frame = f"{ident}#" + bytes(rng.randrange(256) for _ in range(n)).hex()
        tail = " R" if kind == 11 else (" T" if kind == 12 else "")
        if variants:
            stamp = f"{t:.3f}" if kind == 14 else f"{t:.6f}"
            lines.append(f"({stamp}) can{k % 3} {frame}{tail}")
        else:
            lines.append(f"({t:.6f}) can0 {frame}{tail}")
        if kind == 13:
            lines.append("")
        if variants and kind == 15:
            lines.append(f"({t:.6f})  can0 123#00")
    return "\n".join(lines) + "\n"
