"""Accuracy metrics of a run, on plain arrays, and the run report (a JSON-ready dict).

Every metric takes plain arrays `(t, true, est)` (numpy or sequences; `true` may be a scalar) and
does not assume a uniform sampling interval, so the same report comes out of a simulator trace
(one row per estimator step) and out of frames decoded off the bus (one row per estimate frame).

Conventions
- Error % is signed: `(est − true) / true · 100`. Negative = the estimate is below the truth.
- The identifiable stiffness is `(m0/m)·truth` (ERRATA 10): the a_y-based estimators see
  `a_y = (2/m0)(C_f·α_f + C_r·α_r)`, so with the nominal m0 ≠ m they converge to (m0/m)·C.
  `*_err_ident_pct` is the error against that; with `--nominal exact` it equals `*_err_pct`.
- A segment covers the samples with `t0 ≤ t < t1`; its estimate is the mean over the last half,
  `t0 + (t1 − t0)/2 ≤ t < t1` (a plain mean of the samples there).
- t10 is the time from the segment start until the estimate enters ±10 % of the truth and stays
  there to the end of the segment; None (JSON null) if the last sample is outside the band.
- v_y and r errors (RMS and max |error|) skip the first second of the run (start-up transient).
- Values that are not finite (a diverged estimate) are reported as None.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from canest.core.params import Params
    from canest.sim.run import SimTrace

ArrayLike = npt.ArrayLike

T10_TOLERANCE = 0.10  # -, the ±10 % band of t10
SKIP_S = 1.0  # s, start-up time left out of the v_y and r error statistics

REPORT_KEYS = (
    "scenario",
    "estimator",
    "noise",
    "nominal",
    "segments",
    "vy_rms",
    "vy_max",
    "r_rms",
    "r_max",
    "steps",
    "step_us",
)
"""The keys every report has (optional extras: `bias`, `seed`, `dt`)."""

SEGMENT_KEYS = (
    "name",
    "t0",
    "t1",
    "cf_true",
    "cr_true",
    "cf_est",
    "cr_est",
    "cf_err_pct",
    "cr_err_pct",
    "cf_err_ident_pct",
    "cr_err_ident_pct",
    "cf_t10_s",
    "cr_t10_s",
)
"""The keys of every entry of `report["segments"]`."""


class SegmentLike(Protocol):
    """A named time span [t0, t1) in s (`canest.sim.scenarios.Segment` is one)."""

    @property
    def name(self) -> str: ...
    @property
    def t0(self) -> float: ...
    @property
    def t1(self) -> float: ...


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _arrays(t: ArrayLike, *xs: ArrayLike) -> tuple[np.ndarray, ...]:
    """t as a 1-D float array and each x broadcast to its shape (a scalar x is allowed)."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    return (tt, *(np.broadcast_to(np.asarray(x, dtype=float), tt.shape) for x in xs))


def error_pct(est: float, true: float) -> float | None:
    """Signed relative error [%]: (est − true)/true·100; None if true is 0 or a value not finite."""
    if not true or not math.isfinite(est) or not math.isfinite(true):
        return None
    return (est - true) / true * 100.0


def window_mean(t: ArrayLike, x: ArrayLike, t0: float, t1: float) -> float | None:
    """Mean of x over the samples with t0 ≤ t < t1; None if there are none (or it is not finite)."""
    tt, xx = _arrays(t, x)
    sel = (tt >= t0) & (tt < t1)
    if not sel.any():
        return None
    # fsum: a constant (a segment's truth) averages to itself exactly
    return _finite(math.fsum(xx[sel].tolist()) / int(np.count_nonzero(sel)))


def last_half_mean(t: ArrayLike, x: ArrayLike, t0: float, t1: float) -> float | None:
    """Mean of x over the last half of [t0, t1): t0 + (t1 − t0)/2 ≤ t < t1."""
    return window_mean(t, x, t0 + 0.5 * (t1 - t0), t1)


def time_to_band(
    t: ArrayLike, true: ArrayLike, est: ArrayLike, t0: float, t1: float, tol: float = T10_TOLERANCE
) -> float | None:
    """Time [s] from t0 until est enters |est − true| ≤ tol·|true| and stays there until t1.

    Over the samples with t0 ≤ t < t1. Returns the time of the first sample of the final
    in-band run minus t0 (0 if the segment starts in the band, up to the sampling interval);
    None if the last sample is out of the band (a NaN estimate is out) or there are no samples.
    """
    tt, yy, xx = _arrays(t, true, est)
    sel = (tt >= t0) & (tt < t1)
    if not sel.any():
        return None
    ts, inside = tt[sel], np.abs(xx[sel] - yy[sel]) <= tol * np.abs(yy[sel])
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    return max(0.0, float(ts[first] - t0))


def error_stats(
    t: ArrayLike, true: ArrayLike, est: ArrayLike, t_from: float
) -> tuple[float | None, float | None]:
    """(RMS, max |error|) of est − true over the samples with t ≥ t_from; (None, None) if none."""
    tt, yy, xx = _arrays(t, true, est)
    sel = tt >= t_from
    if not sel.any():
        return None, None
    e = xx[sel] - yy[sel]
    if not np.all(np.isfinite(e)):
        return None, None
    return float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))


def _end_time(t: np.ndarray) -> float:
    """The end of the sampled span: last sample plus the median sampling interval."""
    if t.size == 0:
        return 0.0
    if t.size == 1:
        return float(t[0])
    return float(t[-1] + np.median(np.diff(t)))


def segment_rows(
    t: ArrayLike,
    cf_true: ArrayLike,
    cf_est: ArrayLike,
    cr_true: ArrayLike,
    cr_est: ArrayLike,
    segments: Sequence[SegmentLike],
    ident_scale: float = 1.0,
    tol: float = T10_TOLERANCE,
) -> list[dict[str, Any]]:
    """One row per segment (keys `SEGMENT_KEYS`), for the segments the samples reach.

    A segment past the end of the samples is dropped; one the samples cut short ends at the
    last sample (plus the sampling interval), so a shortened run still reports its part.
    `ident_scale` is m0/m (ERRATA 10).
    """
    tt, yf, xf, yr, xr = _arrays(t, cf_true, cf_est, cr_true, cr_est)
    t_end = _end_time(tt)
    rows: list[dict[str, Any]] = []
    for seg in segments:
        t0, t1 = float(seg.t0), min(float(seg.t1), t_end)
        if tt.size == 0 or not ((tt >= t0) & (tt < t1)).any():
            continue
        row: dict[str, Any] = {"name": seg.name, "t0": t0, "t1": t1}
        per: dict[str, tuple[np.ndarray, np.ndarray]] = {"cf": (yf, xf), "cr": (yr, xr)}
        for key, (y, x) in per.items():
            true = last_half_mean(tt, y, t0, t1)
            est = last_half_mean(tt, x, t0, t1)
            err = err_ident = None
            if true is not None and est is not None:
                err = error_pct(est, true)
                err_ident = error_pct(est, ident_scale * true)
            row[f"{key}_true"] = true
            row[f"{key}_est"] = est
            row[f"{key}_err_pct"] = err
            row[f"{key}_err_ident_pct"] = err_ident
            row[f"{key}_t10_s"] = time_to_band(tt, y, x, t0, t1, tol)
        rows.append({k: row[k] for k in SEGMENT_KEYS})
    return rows


def report_from_arrays(
    *,
    scenario: str,
    estimator: str,
    noise: str,
    nominal: str,
    segments: Sequence[SegmentLike],
    t: ArrayLike,
    vy_true: ArrayLike,
    vy_est: ArrayLike,
    r_true: ArrayLike,
    r_est: ArrayLike,
    cf_true: ArrayLike,
    cf_est: ArrayLike,
    cr_true: ArrayLike,
    cr_est: ArrayLike,
    ident_scale: float,
    step_us: float | None,
    steps: int | None = None,
    skip_s: float = SKIP_S,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The run report (keys `REPORT_KEYS`, then `extra`) from plain arrays.

    `steps` defaults to the number of samples; `step_us` is the mean estimator cost per step
    [µs] (None where it was not measured, e.g. in another process).
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    t_from = (float(tt[0]) if tt.size else 0.0) + skip_s
    vy_rms, vy_max = error_stats(tt, vy_true, vy_est, t_from)
    r_rms, r_max = error_stats(tt, r_true, r_est, t_from)
    out: dict[str, Any] = {
        "scenario": scenario,
        "estimator": estimator,
        "noise": noise,
        "nominal": nominal,
        "segments": segment_rows(tt, cf_true, cf_est, cr_true, cr_est, segments, ident_scale),
        "vy_rms": vy_rms,
        "vy_max": vy_max,
        "r_rms": r_rms,
        "r_max": r_max,
        "steps": int(tt.size if steps is None else steps),
        "step_us": _finite(step_us),
    }
    if extra:
        out.update(extra)
    return out


def report(
    trace: SimTrace,
    estimator_name: str,
    noise: str,
    nominal: str,
    params: Params,
    *,
    bias: bool | None = None,
    seed: int | None = None,
) -> dict[str, Any]:
    """The report of a simulator run; adds `dt` (and `bias`, `seed` when given)."""
    extra: dict[str, Any] = {"dt": trace.dt}
    if bias is not None:
        extra["bias"] = bias
    if seed is not None:
        extra["seed"] = seed
    return report_from_arrays(
        scenario=trace.scenario.name,
        estimator=estimator_name,
        noise=noise,
        nominal=nominal,
        segments=trace.scenario.segments,
        t=trace.t,
        vy_true=trace.vy_true,
        vy_est=trace.vy_est,
        r_true=trace.r_true,
        r_est=trace.r_est,
        cf_true=trace.cf_true,
        cf_est=trace.cf_est,
        cr_true=trace.cr_true,
        cr_est=trace.cr_est,
        ident_scale=params.nominal.m0 / params.vehicle.m,
        step_us=trace.step_us,
        steps=trace.steps,
        extra=extra,
    )


def _worst(values: Sequence[float | None]) -> float | None:
    """The value of largest magnitude (sign kept); None if any is None (not finite)."""
    finite = [v for v in values if v is not None]
    if not values or len(finite) < len(values):
        return None
    return max(finite, key=abs)


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """One line of a results table: the worst segment errors (signed, largest |·|) and max t10.

    `t10_max` is None ("never") if some segment never settles within ±10 %.
    """
    segs = rep["segments"]
    t10s = [s["cf_t10_s"] for s in segs] + [s["cr_t10_s"] for s in segs]
    return {
        "cf_err_pct": _worst([s["cf_err_pct"] for s in segs]),
        "cr_err_pct": _worst([s["cr_err_pct"] for s in segs]),
        "cf_err_ident_pct": _worst([s["cf_err_ident_pct"] for s in segs]),
        "cr_err_ident_pct": _worst([s["cr_err_ident_pct"] for s in segs]),
        "t10_max": None if not t10s or any(v is None for v in t10s) else max(t10s),
        "vy_rms": rep["vy_rms"],
        "r_rms": rep["r_rms"],
        "step_us": rep["step_us"],
    }
