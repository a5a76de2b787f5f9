"""The estimates of a replay, row by row as they are made: one row per estimate (state) frame.

`Recorder` is the service's `send`: it hands every frame to a frame sink and keeps a row per
state frame, ROW_BLOCK rows at a time, which it gives as a numpy block to its row sinks as
soon as it is full: `TraceStats` (what the summary says: ranges, validity, input health),
`TraceKeeper` (the trace in memory: all of it, or decimated to a bounded number of rows for a
plot) and `canest.replay.table.CsvTrace` (the CSV file). Memory stays bounded by the block,
whatever the length of the log (unless the whole trace is asked for).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from canest.core.status import InputHealth, Status
from canest.service import Service

Sink = Callable[[float, int, bytes], None]  # (t s, frame id, payload) of each estimate frame

COLUMNS = (
    "t",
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
    "k_us",
    "k_us_std",
    "v_char",
    "v_char_std",
    "iz_m",
    "iz_m_std",
    "status",
    "health",
    "yaw_rate",
    "ay",
    "vx",
    "delta",
)
"""A row: t (s; absolute in the blocks sinks get, since the first frame in `ReplayTrace`), the
estimates and their σ (NaN where the estimator gives none; v_char inf for a neutral car), the
status and input-health words, the inputs the step used."""
ROW_BLOCK = 4096
"""Rows buffered before the row sinks get them."""
PLOT_ROWS = 20_000
"""Most rows a decimated trace keeps (every k-th row, k a power of two)."""
VALIDITY_BITS = (
    "VY_VALID",
    "R_VALID",
    "CF_VALID",
    "CR_VALID",
    "KUS_VALID",
    "IZ_M_VALID",
    "EXCITED",
    "LEARNING",
    "FROZEN",
    "SPEED_LOW",
    "REVERSING",
)
"""The status bits whose share of the rows the summary gives (the last two: held, slow or
reversing; reverse is also read from the data for a speed without a sign)."""
HANDLING = ("k_us", "v_char", "iz_m")
"""The handling figures the summary gives: their last valid value and σ."""
RANGES = ("vy", "r", "cf", "cr")


class RowSink(Protocol):
    """What takes the rows: `add` a block (rows × COLUMNS, absolute times; t0 the log's first
    frame time), `close` at the end."""

    def add(self, rows: np.ndarray, t0: float) -> None: ...

    def close(self) -> None: ...


@dataclass
class ReplayTrace:
    """One row per estimate (state) frame: numpy arrays of equal length."""

    t: np.ndarray  # s since the log's first frame
    vy: np.ndarray  # m/s
    r: np.ndarray  # rad/s
    cf: np.ndarray  # N/deg per tire
    cr: np.ndarray
    cf_std: np.ndarray  # N/deg
    cr_std: np.ndarray
    vy_std: np.ndarray  # m/s (NaN: the estimator gives none)
    r_std: np.ndarray  # rad/s
    mu: np.ndarray  # -, the road's peak friction coefficient (NaN: not estimated)
    mu_std: np.ndarray  # -
    k_us: np.ndarray  # deg/g, understeer gradient (NaN: none)
    k_us_std: np.ndarray
    v_char: np.ndarray  # m/s, characteristic (K_us > 0) or critical speed (inf: neutral)
    v_char_std: np.ndarray
    iz_m: np.ndarray  # m², yaw inertia over mass
    iz_m_std: np.ndarray  # NaN while the inertia is not learned
    status: np.ndarray  # int, Status word as sent (masked by the input health)
    health: np.ndarray  # int, InputHealth word
    yaw_rate: np.ndarray  # rad/s, the mapped input (latest sample)
    ay: np.ndarray  # m/s²
    vx: np.ndarray  # m/s
    delta: np.ndarray  # rad, front-wheel angle

    COLUMNS = COLUMNS

    def __len__(self) -> int:
        return len(self.t)

    def fraction(self, bits: int) -> float:
        """Fraction of the rows with all of `bits` set in the status word."""
        return float(np.mean((self.status & bits) == bits)) if len(self) else 0.0

    @classmethod
    def of(cls, rows: np.ndarray, t0: float) -> ReplayTrace:
        cols = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
        cols["t"] = cols["t"] - t0
        cols["status"] = cols["status"].astype(np.int64)
        cols["health"] = cols["health"].astype(np.int64)
        return cls(**cols)


def _std(var: float) -> float:
    """σ of a variance; NaN where there is none (NaN or negative)."""
    return math.sqrt(var) if var >= 0.0 else math.nan


class Recorder:
    """The service's `send`: every frame to `sink`, a row per state frame to the row sinks."""

    def __init__(
        self, svc: Service, state_id: int, sink: Sink | None, row_sinks: Sequence[RowSink]
    ) -> None:
        self.svc = svc
        self.state_id = state_id
        self.sink = sink
        self.row_sinks = tuple(row_sinks)
        self.t0 = math.nan  # the log's first frame time (set before the first row)
        self.rows: list[tuple[float, ...]] = []

    def __call__(self, frame_id: int, data: bytes) -> None:
        svc = self.svc
        # Service.advance sets next_step to t + dt before it sends the frames of step t.
        t = (svc.next_step or 0.0) - svc.dt
        if self.sink is not None:
            self.sink(t, frame_id, data)
        if frame_id == self.state_id:
            est = svc.estimator
            v = svc.samples
            self.rows.append(
                (
                    t,
                    est.vy,
                    est.r,
                    est.cf,
                    est.cr,
                    math.sqrt(est.var_cf) if est.var_cf > 0.0 else 0.0,
                    math.sqrt(est.var_cr) if est.var_cr > 0.0 else 0.0,
                    _std(est.var_vy),
                    _std(est.var_r),
                    est.mu,
                    _std(est.var_mu),
                    est.k_us,
                    _std(est.var_k_us),
                    est.v_char,
                    _std(est.var_v_char),
                    est.iz_m,
                    _std(est.var_iz_m),
                    svc.status,
                    svc.health,
                    v[0],
                    v[1],
                    v[2],
                    v[3],
                )
            )
            if len(self.rows) >= ROW_BLOCK:
                self.flush()

    def flush(self) -> None:
        if not self.rows:
            return
        block = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        self.rows.clear()
        for s in self.row_sinks:
            s.add(block, self.t0)

    def close(self) -> None:
        self.flush()
        for s in self.row_sinks:
            s.close()


class TraceStats:
    """What the summary says of every row: counts, ranges, validity and input-health shares."""

    def __init__(self) -> None:
        self.rows = 0
        self.lo = dict.fromkeys(RANGES, math.inf)
        self.hi = dict.fromkeys(RANGES, -math.inf)
        self.valid = dict.fromkeys(VALIDITY_BITS, 0)
        self.healthy = 0
        self.health_bits = dict.fromkeys(InputHealth.__members__, 0)
        self.non_finite = 0
        # the last row with KUS_VALID (IZ_M_VALID): (value, σ) per HANDLING figure
        self.handling: dict[str, tuple[float, float] | None] = dict.fromkeys(HANDLING)

    def add(self, rows: np.ndarray, t0: float) -> None:
        self.rows += len(rows)
        for name in RANGES:
            x = rows[:, COLUMNS.index(name)]
            finite = x[np.isfinite(x)]
            self.non_finite += len(x) - len(finite)
            if finite.size:
                self.lo[name] = min(self.lo[name], float(finite.min()))
                self.hi[name] = max(self.hi[name], float(finite.max()))
        status = rows[:, COLUMNS.index("status")].astype(np.int64)
        health = rows[:, COLUMNS.index("health")].astype(np.int64)
        for name in VALIDITY_BITS:
            bit = int(Status[name])
            self.valid[name] += int(np.count_nonzero((status & bit) == bit))
        self.healthy += int(np.count_nonzero(health == 0))
        for name in HANDLING:
            bit = int(Status.IZ_M_VALID if name == "iz_m" else Status.KUS_VALID)
            on = np.flatnonzero((status & bit) == bit)
            if on.size:
                k = on[-1]
                self.handling[name] = (
                    float(rows[k, COLUMNS.index(name)]),
                    float(rows[k, COLUMNS.index(name + "_std")]),
                )
        for name, m in InputHealth.__members__.items():
            self.health_bits[name] += int(np.count_nonzero(health & int(m)))

    def close(self) -> None:
        pass

    def ranges(self) -> dict[str, list[float] | None]:
        return {n: [self.lo[n], self.hi[n]] if self.lo[n] <= self.hi[n] else None for n in RANGES}

    def share(self, count: int) -> float:
        return count / self.rows if self.rows else 0.0


class TraceKeeper:
    """The trace in memory: every row (`full`), or every `stride`-th row with the stride
    doubled whenever more than `max_rows` are kept (bounded memory, for a plot)."""

    def __init__(self, full: bool = True, max_rows: int = PLOT_ROWS) -> None:
        self.full = full
        self.max_rows = max_rows
        self.stride = 1
        self.seen = 0  # rows seen
        self.blocks: list[np.ndarray] = []
        self.kept = 0
        self.t0 = math.nan

    def add(self, rows: np.ndarray, t0: float) -> None:
        self.t0 = t0
        if not self.full:
            index = self.seen + np.arange(len(rows))
            rows = rows[index % self.stride == 0]
        self.seen += len(rows) if self.full else len(index)
        self.blocks.append(rows)
        self.kept += len(rows)
        while not self.full and self.kept > self.max_rows:
            self.stride *= 2
            kept = np.concatenate(self.blocks)
            # the rows kept so far sit at seen-indices that are multiples of the old stride
            self.blocks = [kept[::2]]
            self.kept = len(self.blocks[0])

    def close(self) -> None:
        pass

    def trace(self, t0: float) -> ReplayTrace:
        rows = np.concatenate(self.blocks) if self.blocks else np.zeros((0, len(COLUMNS)))
        return ReplayTrace.of(rows, t0)
