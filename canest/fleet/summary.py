"""One log in, one summary row out: the function every fleet task calls.

`summarize_log(config, log)` replays a log with `canest.replay` (the single call site, in
`_replay`) and reduces the result to a flat row of `COLUMNS`: what the log is (name, car, start,
duration, distance, speed range, how much of it excited the estimator), what the estimator
learned (the final and the median C_f, C_r with their σ and validity share, the understeer
gradient), what it rejected (frame counts by reason) and what it cost (replay time). A log that
cannot be replayed is a row too: `error_row`, with the error's one line in ``error``.

Units: stiffness N/deg per tire (canest's unit, as on the bus), σ the same; K_us deg/g;
distance m; speed m/s; times s; ``start`` the log's first time stamp as UTC.
"""

from __future__ import annotations

import math
import os
import re
import socket
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np

from canest.core.params import DEG
from canest.core.status import CF_VALID, CR_VALID, EXCITED, IZ_M_VALID, KUS_VALID
from canest.service import GAP_S, REJECT_REASONS

if TYPE_CHECKING:
    from canest.config import Config
    from canest.replay import ReplayResult, ReplayTrace

G = 9.80665  # m/s² per g
K_US_ESTIMATOR = "estimator"
"""``k_us_source`` where the estimator published K_us (its own σ and KUS_VALID with it)."""
K_US_COMPUTED = "computed"
"""``k_us_source`` for an estimator that publishes none: computed from C_f, C_r (`_k_us`)."""

# Column name -> kind ("str", "float", "int", "bool", "time"); the order of the table.
COLUMNS: dict[str, str] = {
    "log": "str",  # the path or URL as the job was given it (a glob expanded)
    "car": "str",  # the car it belongs to (its folder by default; `car_of`)
    "error": "str",  # "" if replayed, else the one-line reason
    "start": "time",  # UTC, the first frame's time stamp
    "duration_s": "float",  # last − first frame time
    "distance_m": "float",  # ∫|V_x| dt over the steps (not across pauses of over GAP_S)
    "speed_min_mps": "float",  # V_x range over the steps, m/s
    "speed_max_mps": "float",
    "excitation_share": "float",  # fraction of the steps with the EXCITED bit
    "cf_final": "float",  # N/deg per tire, at the last step
    "cf_final_std": "float",  # N/deg, its 1-σ
    "cf_final_valid": "bool",  # CF_VALID at the last step
    "cf_median": "float",  # N/deg, median over the steps with CF_VALID (null if none)
    "cf_median_std": "float",  # N/deg, median σ over the same steps
    "cf_valid_share": "float",  # fraction of the steps with CF_VALID
    "cr_final": "float",
    "cr_final_std": "float",
    "cr_final_valid": "bool",
    "cr_median": "float",
    "cr_median_std": "float",
    "cr_valid_share": "float",
    "k_us_deg_per_g": "float",  # understeer gradient at the last step (`_handling`)
    "k_us_std_deg_per_g": "float",  # its 1-σ (null where the estimator gives none)
    "k_us_median_deg_per_g": "float",  # median over the steps with KUS_VALID (null if none)
    "k_us_valid_share": "float",  # fraction of the steps with KUS_VALID
    "k_us_source": "str",  # K_US_ESTIMATOR or K_US_COMPUTED
    "iz_m_median_m2": "float",  # median I_z/m over the steps with IZ_M_VALID (null if none)
    "frames_read": "int",
    "log_left_out": "int",  # lines/records unreadable after the first frame, left out (a cut log)
    "log_damage": "str",  # the first of them: where and why ("" if none)
    "frames_mapped": "int",  # frames of the four inputs' messages
    "frames_rejected": "int",  # of those, rejected for any reason (the columns below)
    **{f"rejected_{reason}": "int" for reason in REJECT_REASONS},
    "gaps": "int",  # pauses of over GAP_S in the log (the estimator held over them)
    "steps": "int",
    "estimator": "str",
    "dt_s": "float",
    "method": "str",  # the replay's path: vectorised, exact, vectorised+exact
    "replay_s": "float",  # wall time of the replay loop (`canest replay`'s speed line)
    "task_s": "float",  # wall time of the whole task: reading, replay, summary, trace
    "worker": "str",  # host:pid that ran it
    "trace": "str",  # where its per-step trace went ("" if none was asked)
}


@dataclass
class LogSummary:
    """`summarize_log`'s answer: the row, and the per-step trace when asked for."""

    row: dict[str, Any]
    trace: ReplayTrace | None = None
    t0: float = 0.0  # s, the log's first time stamp (the trace's t is relative to it)


def summarize_log(
    config: Config,
    log: str | Path,
    *,
    name: str | None = None,
    car: str = "",
    trace: bool = False,
    exact: bool = False,
) -> LogSummary:
    """Replay `log` (a local path; `canest.fleet.files.local_copy` makes one of a URL) with
    `config` and summarize it; `name` is the ``log`` column (default: the path), `car` the
    ``car`` column. Raises what the replay raises (CanestError for an unreadable log); the
    fleet task turns that into an `error_row`."""
    started = time.perf_counter()
    result = _replay(config, Path(log), exact)
    row = _row(config, result, str(log) if name is None else name, car)
    row["task_s"] = time.perf_counter() - started
    return LogSummary(row, result.trace if trace else None, result.t0)


def _replay(config: Config, path: Path, exact: bool) -> ReplayResult:
    """The one call into the replay API."""
    from canest.replay import replay

    return replay(config, path, exact=exact)


def _row(config: Config, result: ReplayResult, name: str, car: str) -> dict[str, Any]:
    tr = result.trace
    s = result.summary()
    n = len(tr)
    row = empty_row(name, car)
    vx = np.abs(tr.vx)
    dt = np.diff(tr.t)
    seg = (dt <= GAP_S) & np.isfinite(vx[1:]) & np.isfinite(vx[:-1])
    finite_vx = tr.vx[np.isfinite(tr.vx)]
    row.update(
        start=_utc(result.t0),
        duration_s=result.span_s,
        distance_m=float(np.sum(0.5 * (vx[1:] + vx[:-1])[seg] * dt[seg])),
        speed_min_mps=float(finite_vx.min()) if finite_vx.size else None,
        speed_max_mps=float(finite_vx.max()) if finite_vx.size else None,
        excitation_share=tr.fraction(EXCITED),
        frames_read=result.frames_read,
        log_left_out=result.log_left_out,
        log_damage=result.log_damage,
        frames_mapped=result.frames_mapped,
        frames_rejected=result.frames_rejected,
        **{f"rejected_{k}": int(result.rejected_by.get(k, 0)) for k in REJECT_REASONS},
        gaps=result.gaps,
        steps=result.steps,
        estimator=result.estimator,
        dt_s=result.dt,
        method=result.method,
        replay_s=result.wall_s,
        worker=_worker(),
    )
    for axle, x, sd, bit in (
        ("cf", tr.cf, tr.cf_std, CF_VALID),
        ("cr", tr.cr, tr.cr_std, CR_VALID),
    ):
        valid = (tr.status & bit) == bit
        row[f"{axle}_valid_share"] = s["validity"]["CF_VALID" if bit == CF_VALID else "CR_VALID"]
        if n:
            row[f"{axle}_final"] = _num(x[-1])
            row[f"{axle}_final_std"] = _num(sd[-1])
            row[f"{axle}_final_valid"] = bool(valid[-1])
        if valid.any():
            row[f"{axle}_median"] = _num(np.median(x[valid]))
            row[f"{axle}_median_std"] = _num(np.median(sd[valid]))
    row.update(_handling(config, tr, row))
    return row


def _handling(config: Config, tr: ReplayTrace, row: dict[str, Any]) -> dict[str, Any]:
    """K_us and I_z/m: the estimator's own where it publishes them (σ and validity with
    them), else K_us computed from the final and median C_f, C_r (`_k_us`)."""
    out: dict[str, Any] = {}
    if len(tr) and math.isfinite(tr.k_us[-1]):
        valid = (tr.status & KUS_VALID) == KUS_VALID
        out.update(
            k_us_deg_per_g=_num(tr.k_us[-1]),
            k_us_std_deg_per_g=_num(tr.k_us_std[-1]),
            k_us_valid_share=tr.fraction(KUS_VALID),
            k_us_source=K_US_ESTIMATOR,
        )
        if valid.any():
            out["k_us_median_deg_per_g"] = _num(np.median(tr.k_us[valid]))
        izm = (tr.status & IZ_M_VALID) == IZ_M_VALID
        if izm.any():
            out["iz_m_median_m2"] = _num(np.median(tr.iz_m[izm]))
        return out
    for key, axle in (("k_us_deg_per_g", "final"), ("k_us_median_deg_per_g", "median")):
        cf, cr = row[f"cf_{axle}"], row[f"cr_{axle}"]
        if cf is not None and cr is not None:
            out[key] = _k_us(config, cf, cr)
            out["k_us_source"] = K_US_COMPUTED
    return out


def _k_us(config: Config, cf: float, cr: float) -> float | None:
    """The understeer gradient K_us [deg/g] of stiffness cf, cr [N/deg per tire].

    For an estimator that does not publish its own (`_handling`: the ekf does, the paper's
    scheme does not).

    The steady-state steer of the bicycle model is δ = L/R + K_us·a_y with
        K_us = (m/L)·(l_r/C_αf − l_f/C_αr)   [rad/(m/s²)],   L = l_f + l_r,
    where C_α is an axle's stiffness in N/rad: two tires per axle, C_α = 2·C[N/deg]/DEG.
    m is the estimator model's mass, nominal.m0: the C_f, C_r it estimates are those that make
    its model (with m0) fit the car, so this K_us is the car's whatever m0's error (a 10 % low
    m0 gives C 10 % low, and the same K_us; with the profile's m it would be 10 % off). Where a
    profile gives m0 = m (the packaged ones) the two are the same. deg/g = rad/(m/s²)·G/DEG.
    """
    p = config.params
    lf, lr = p.vehicle.lf, p.vehicle.lr
    caf, car = 2.0 * cf / DEG, 2.0 * cr / DEG
    if not (caf > 0.0 and car > 0.0 and math.isfinite(caf) and math.isfinite(car)):
        return None
    k = p.nominal.m0 / (lf + lr) * (lr / caf - lf / car)
    return k * G / DEG


def empty_row(name: str, car: str = "") -> dict[str, Any]:
    """A row of `COLUMNS` with only `name` and `car` set (the rest None, ``error`` "")."""
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(log=name, car=car, error="", k_us_source="", trace="")
    return row


def error_row(
    name: str, error: str | BaseException, car: str = "", task_s: float | None = None
) -> dict[str, Any]:
    """The row of a log that could not be replayed: `error` as one line (a CanestError's
    message names the log and what was expected; any other exception also its type)."""
    row = empty_row(name, car)
    row.update(error=error_text(error), task_s=task_s, worker=_worker())
    return row


MAX_ERROR_CHARS = 300


def error_text(error: str | BaseException) -> str:
    """One line of at most MAX_ERROR_CHARS for the ``error`` column."""
    from canest.errors import CanestError

    if isinstance(error, BaseException):
        text = (
            str(error)
            if isinstance(error, CanestError)
            else (f"{type(error).__name__}: {error}" if str(error) else type(error).__name__)
        )
    else:
        text = error
    line = " ".join(text.split())
    return line if len(line) <= MAX_ERROR_CHARS else line[: MAX_ERROR_CHARS - 1] + "…"


def car_of(log: str, pattern: re.Pattern[str] | None = None) -> str:
    """The car a log belongs to: with `pattern`, its group ``car`` (or its first group, or the
    whole match) searched in the log's path or URL, "" if it does not match; without, the name
    of the log's folder (``s3://bucket/CAR/drive.log.gz`` -> ``CAR``)."""
    if pattern is None:
        path = log.split("://", 1)[-1].split("::")[-1]
        return PurePosixPath(path.replace("\\", "/")).parent.name
    m = pattern.search(log)
    if m is None:
        return ""
    if "car" in pattern.groupindex:
        return m.group("car") or ""
    return (m.group(1) or "") if pattern.groups else m.group(0)


def _utc(t: float) -> datetime | None:
    try:
        return datetime.fromtimestamp(t, UTC)
    except (OverflowError, OSError, ValueError):
        return None


def _num(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def _worker() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"
