"""The run figure, like the paper's figs 3–11, from plain arrays (the `plot` extra: matplotlib).

Panels: front-wheel angle (steering-wheel angle on the right axis) and speed; C_f and C_r
estimated vs true with the ±10 % band and, when the nominal mass differs from the true one,
the identifiable (m0/m)·truth dashed (ERRATA 10); v_y and r estimated vs true; a strip of the
status bits over time.

matplotlib is imported only when a figure is drawn, and through `matplotlib.figure.Figure`
(Agg canvas, no pyplot): nothing global is touched, no display is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from canest.core import status as st
from canest.errors import CanestError
from canest.sim.metrics import SKIP_S, SegmentLike, error_stats

if TYPE_CHECKING:
    from canest.core.params import Params
    from canest.sim.run import SimTrace

DEG = 180.0 / math.pi  # deg per rad (display only)

# (label, bit mask, colour); a row is drawn for a bit when it is set at least once, the first
# six always (validity, learning, excitation).
STATUS_ROWS: tuple[tuple[str, int, str], ...] = (
    ("v_y valid", st.VY_VALID, "tab:blue"),
    ("r valid", st.R_VALID, "tab:orange"),
    ("Cf valid", st.CF_VALID, "tab:green"),
    ("Cr valid", st.CR_VALID, "tab:red"),
    ("learning", st.LEARNING, "tab:purple"),
    ("excited", st.EXCITED, "tab:brown"),
    ("held (speed/input)", st.HOLD_MASK, "tab:gray"),
    ("clamped", st.CLAMPED, "tab:olive"),
    ("innovation high", st.INNOVATION_HIGH, "tab:pink"),
    ("reset", st.RESET, "black"),
    ("frozen", st.FROZEN, "tab:cyan"),
    ("K_us valid", st.KUS_VALID, "tab:purple"),
    ("Iz/m valid", st.IZ_M_VALID, "tab:gray"),
)
_ALWAYS = 6
_STRIP_COLUMNS = 1500  # time bins of the status strip


def _status_image(t: np.ndarray, status: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """RGBA image (rows × bins) of the fraction of each bin's samples with the bit set."""
    from matplotlib.colors import to_rgb

    rows = [
        (label, mask, colour)
        for i, (label, mask, colour) in enumerate(STATUS_ROWS)
        if i < _ALWAYS or np.any(status & mask)
    ]
    n = t.size
    bins = max(1, min(_STRIP_COLUMNS, n))
    edges = np.linspace(0, n, bins + 1).astype(int)
    counts = np.maximum(np.diff(edges), 1)
    img = np.ones((len(rows), bins, 4))
    for i, (_, mask, colour) in enumerate(rows):
        on = ((status & mask) != 0).astype(float)
        frac = np.add.reduceat(on, edges[:-1]) / counts if n else np.zeros(bins)
        img[i, :, :3] = to_rgb(colour)
        img[i, :, 3] = frac
    return img, [label for label, _, _ in rows]


def _segment_marks(ax: Any, segments: Sequence[SegmentLike], t_end: float, label: bool) -> None:
    for seg in segments:
        if seg.t0 >= t_end:
            continue
        if seg.t0 > 0.0:
            ax.axvline(seg.t0, color="0.5", lw=0.8, ls=":")
        if label:
            mid = 0.5 * (seg.t0 + min(seg.t1, t_end))
            ax.text(
                mid,
                0.98,
                seg.name,
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=9,
                color="0.3",
            )


def _stiffness_panel(
    ax: Any, t: np.ndarray, true: np.ndarray, est: np.ndarray, ident_scale: float, which: str
) -> None:
    ax.fill_between(t, 0.9 * true, 1.1 * true, color="0.85", lw=0, label="truth ±10 %")
    ax.plot(t, true, color="black", lw=1.2, label="truth")
    if abs(ident_scale - 1.0) > 1e-9:
        ax.plot(
            t,
            ident_scale * true,
            color="black",
            lw=1.0,
            ls="--",
            label=f"(m0/m)·truth = {ident_scale:.3f}·truth",
        )
    ax.plot(t, est, color="tab:blue", lw=1.2, label="estimate")
    ax.set_title(f"{which}, cornering stiffness per tire")
    ax.set_ylabel(f"{which} [N/deg]")
    finite = np.concatenate([true[np.isfinite(true)], est[np.isfinite(est)]])
    if finite.size:
        top = float(np.max(finite))
        ax.set_ylim(0.0, max(top * 1.15, 1.0))
    ax.legend(loc="lower right", fontsize=8)


def plot_run(
    path: str | Path,
    *,
    t: npt.ArrayLike,
    delta: npt.ArrayLike,
    vx: npt.ArrayLike,
    cf_true: npt.ArrayLike,
    cf_est: npt.ArrayLike,
    cr_true: npt.ArrayLike,
    cr_est: npt.ArrayLike,
    vy_true: npt.ArrayLike,
    vy_est: npt.ArrayLike,
    r_true: npt.ArrayLike,
    r_est: npt.ArrayLike,
    status: npt.ArrayLike,
    ident_scale: float = 1.0,
    steering_ratio: float | None = None,
    segments: Sequence[SegmentLike] = (),
    title: str = "",
    dpi: int = 110,
) -> Path:
    """Draw the run figure to `path` (PNG, or any format matplotlib knows by the suffix).

    Units: t [s], delta [rad] front-wheel angle, vx [m/s], C [N/deg per tire], vy [m/s],
    r [rad/s], status the `Status` word per row. `steering_ratio` adds the steering-wheel
    angle axis; `segments` marks the road changes. Returns the path.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CanestError("plotting needs matplotlib: pip install 'canest[plot]'") from err

    tt = np.asarray(t, dtype=float).reshape(-1)

    def col(x: npt.ArrayLike) -> np.ndarray:
        return np.broadcast_to(np.asarray(x, dtype=float), tt.shape)

    words = np.broadcast_to(np.asarray(status, dtype=np.int64), tt.shape)
    t_end = float(tt[-1]) if tt.size else 0.0

    fig = Figure(figsize=(14, 13), layout="constrained")
    gs = fig.add_gridspec(4, 2, height_ratios=[1.0, 1.35, 1.1, 0.9])
    ax_d = fig.add_subplot(gs[0, 0])
    ax_v = fig.add_subplot(gs[0, 1], sharex=ax_d)
    ax_cf = fig.add_subplot(gs[1, 0], sharex=ax_d)
    ax_cr = fig.add_subplot(gs[1, 1], sharex=ax_d)
    ax_vy = fig.add_subplot(gs[2, 0], sharex=ax_d)
    ax_r = fig.add_subplot(gs[2, 1], sharex=ax_d)
    ax_s = fig.add_subplot(gs[3, :], sharex=ax_d)

    # Inputs
    ax_d.plot(tt, col(delta) * DEG, color="tab:green", lw=1.0)
    ax_d.set_title("Front-wheel angle δ")
    ax_d.set_ylabel("δ [deg]")
    if steering_ratio and abs(steering_ratio - 1.0) > 1e-9:
        ratio = float(steering_ratio)

        def to_wheel(x: npt.ArrayLike) -> np.ndarray:
            return np.asarray(x, dtype=float) * ratio

        def to_front(x: npt.ArrayLike) -> np.ndarray:
            return np.asarray(x, dtype=float) / ratio

        sec = ax_d.secondary_yaxis("right", functions=(to_wheel, to_front))
        sec.set_ylabel(f"steering wheel [deg] (ratio {ratio:g})")
    speed = col(vx)
    ax_v.plot(tt, speed, color="tab:green", lw=1.0)
    if tt.size and np.all(np.isfinite(speed)):
        ax_v.set_ylim(min(0.0, float(speed.min()) * 1.1), max(float(speed.max()) * 1.1, 1.0))
    ax_v.set_title("Longitudinal speed V_x")
    ax_v.set_ylabel("V_x [m/s]")

    # Stiffness
    _stiffness_panel(ax_cf, tt, col(cf_true), col(cf_est), ident_scale, "Cf")
    _stiffness_panel(ax_cr, tt, col(cr_true), col(cr_est), ident_scale, "Cr")

    # States
    t_from = (float(tt[0]) if tt.size else 0.0) + SKIP_S
    for ax, true, est, name, unit, scale in (
        (ax_vy, col(vy_true), col(vy_est), "v_y", "m/s", 1.0),
        (ax_r, col(r_true), col(r_est), "r", "deg/s", DEG),
    ):
        rms, peak = error_stats(tt, true, est, t_from)
        # The truth on top: a noisy estimate must not hide it.
        ax.plot(tt, est * scale, color="tab:blue", lw=2.0, alpha=0.7, label="estimate")
        ax.plot(tt, true * scale, color="black", lw=0.9, label="truth", zorder=3)
        stats = "error RMS / max after 1 s: " + (
            f"{rms * scale:.3g} / {peak * scale:.3g} {unit}"
            if rms is not None and peak is not None
            else "not finite"
        )
        ax.set_title(
            ("Lateral velocity v_y" if name == "v_y" else "Yaw rate r") + f"  ({stats})",
            fontsize=10,
        )
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(loc="lower right", fontsize=8)

    # Status strip
    img, labels = _status_image(tt, words)
    t0 = float(tt[0]) if tt.size else 0.0
    ax_s.imshow(
        img,
        aspect="auto",
        interpolation="nearest",
        extent=(t0, max(t_end, t0 + 1e-9), len(labels) - 0.5, -0.5),
    )
    ax_s.set_yticks(range(len(labels)), labels, fontsize=8)
    ax_s.set_title("Status bits (shade = fraction of the time the bit is set)")
    ax_s.set_xlabel("t [s]")
    for i in range(len(labels) - 1):
        ax_s.axhline(i + 0.5, color="0.85", lw=0.5)

    for ax in (ax_d, ax_v, ax_cf, ax_cr, ax_vy, ax_r):
        ax.grid(True, color="0.9")
        _segment_marks(ax, segments, t_end, label=ax in (ax_cf, ax_cr))
    for ax in (ax_d, ax_v, ax_cf, ax_cr, ax_vy, ax_r):
        ax.tick_params(labelbottom=ax in (ax_vy, ax_r))
    ax_vy.set_xlabel("t [s]")
    ax_r.set_xlabel("t [s]")
    if tt.size:
        ax_d.set_xlim(t0, t_end)
    if title:
        fig.suptitle(title, fontsize=13)

    return save_figure(fig, path, dpi)


def save_figure(fig: Any, path: str | Path, dpi: int) -> Path:
    """Write a figure (format by the suffix), creating the folder; CanestError if it cannot."""
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    except OSError as err:
        raise CanestError(f"cannot write the plot {str(out)!r}: {err}") from err
    return out


def plot_trace(trace: SimTrace, path: str | Path, params: Params, title: str = "") -> Path:
    """`plot_run` on a simulator trace."""
    return plot_run(
        path,
        t=trace.t,
        delta=trace.delta,
        vx=trace.vx,
        cf_true=trace.cf_true,
        cf_est=trace.cf_est,
        cr_true=trace.cr_true,
        cr_est=trace.cr_est,
        vy_true=trace.vy_true,
        vy_est=trace.vy_est,
        r_true=trace.r_true,
        r_est=trace.r_est,
        status=trace.status,
        ident_scale=params.nominal.m0 / params.vehicle.m,
        steering_ratio=trace.scenario.steering_ratio,
        segments=trace.scenario.segments,
        title=title,
    )
