"""The trace of a replay as CSV, written block by block as the rows are made (`CsvTrace`)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from canest.core.status import Status
from canest.errors import CanestError
from canest.frames.mapping import INPUTS
from canest.replay.trace import COLUMNS

STATUS_COLUMNS = (
    "VY_VALID",
    "R_VALID",
    "CF_VALID",
    "CR_VALID",
    "MU_VALID",
    "KUS_VALID",
    "IZ_M_VALID",
    "LEARNING",
    "EXCITED",
    "FROZEN",
    "INNOVATION_HIGH",
)
HANDLING_COLUMNS = ("k_us", "k_us_std", "v_char", "v_char_std", "iz_m", "iz_m_std")
HEADER = (
    "t",
    "timestamp",
    "vy",
    "r",
    "cf",
    "cr",
    "cf_std",
    "cr_std",
    "vy_std",
    "r_std",
    "mu",
    "mu_std",
    *HANDLING_COLUMNS,
    "status",
    "health",
    *STATUS_COLUMNS,
    "inputs_ok",
    *(f"{n}_in" for n in INPUTS),
)
"""t (s since the first frame), timestamp (the recording's), the estimates and their σ (`nan`
where the estimator gives none; C for the configured mass m0; K_us deg/g, v_char m/s, I_z/m
m², which hold whatever the mass, v_char `inf` for a neutral car), the status and
input-health words and their main bits, the mapped inputs."""


class CsvTrace:
    """A row sink (`canest.replay.trace.RowSink`) writing the rows to a CSV file as they come."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.file = self.path.open("w", newline="", encoding="utf-8")
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err}") from err
        self.writer = csv.writer(self.file)
        self._write([HEADER])
        self.bits = [int(Status[n]) for n in STATUS_COLUMNS]

    def add(self, rows: np.ndarray, t0: float) -> None:
        c = {name: rows[:, i].tolist() for i, name in enumerate(COLUMNS)}
        bits = self.bits
        out: list[list[object]] = []
        for k, t in enumerate(c["t"]):
            s, h = int(c["status"][k]), int(c["health"][k])
            out.append(
                [
                    f"{t - t0:.6f}",
                    f"{t:.6f}",
                    f"{c['vy'][k]:.6g}",
                    f"{c['r'][k]:.6g}",
                    f"{c['cf'][k]:.6g}",
                    f"{c['cr'][k]:.6g}",
                    f"{c['cf_std'][k]:.4g}",
                    f"{c['cr_std'][k]:.4g}",
                    f"{c['vy_std'][k]:.4g}",
                    f"{c['r_std'][k]:.4g}",
                    f"{c['mu'][k]:.4g}",
                    f"{c['mu_std'][k]:.4g}",
                    *(f"{c[n][k]:.5g}" for n in HANDLING_COLUMNS),
                    s,
                    h,
                    *(1 if s & b else 0 for b in bits),
                    1 if h == 0 else 0,
                    f"{c['yaw_rate'][k]:.6g}",
                    f"{c['ay'][k]:.6g}",
                    f"{c['vx'][k]:.6g}",
                    f"{c['delta'][k]:.6g}",
                ]
            )
        self._write(out)

    def _write(self, rows: Sequence[Sequence[object]]) -> None:
        try:
            self.writer.writerows(rows)
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err}") from err

    def close(self) -> None:
        try:
            self.file.close()
        except OSError as err:
            raise CanestError(f"cannot write {str(self.path)!r}: {err}") from err
