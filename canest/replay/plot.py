"""The figure of a replay: inputs, estimates and a status / input-health strip over time, drawn
from the trace the replay kept (decimated for a long log: `canest.replay.trace.TraceKeeper`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from canest.core.status import InputHealth
from canest.errors import CanestError
from canest.replay.result import ReplayResult

_HEALTH_ROWS = tuple((name.lower(), int(m)) for name, m in InputHealth.__members__.items())


def plot_replay(
    result: ReplayResult,
    path: str | Path,
    title: str = "",
    steering_ratio: float | None = None,
    dpi: int = 100,
) -> Path:
    """Inputs, estimates and a status / input-health strip over time, to `path` (PNG)."""
    try:
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CanestError("plotting needs matplotlib: pip install 'canest[plot]'") from err
    from canest.plot import STATUS_ROWS

    tr = result.trace
    t = tr.t
    deg = 180.0 / math.pi
    fig = Figure(figsize=(14, 16), layout="constrained")
    gs = fig.add_gridspec(5, 2, height_ratios=[1.0, 1.0, 1.1, 1.0, 1.2])
    ax = [fig.add_subplot(gs[i // 2, i % 2]) for i in range(8)]
    for a in ax[1:]:
        a.sharex(ax[0])
    ax_s = fig.add_subplot(gs[4, :], sharex=ax[0])

    a = ax[0]
    a.plot(t, tr.yaw_rate * deg, color="0.4", lw=0.8, label="measured r (input)")
    a.plot(t, tr.r * deg, color="tab:blue", lw=1.5, label="estimated r")
    a.set_title("Yaw rate: measured (with its bias) and estimated")
    a.set_ylabel("r [deg/s]")
    a.legend(loc="best", fontsize=8)
    a = ax[1]
    a.plot(t, tr.ay, color="tab:green", lw=0.8, label="a_y (input)")
    a.plot(t, tr.vx * tr.r, color="tab:blue", lw=1.2, label="V_x·r̂ (steady-state a_y)")
    a.set_title("Lateral acceleration")
    a.set_ylabel("a_y [m/s²]")
    a.legend(loc="best", fontsize=8)
    a = ax[2]
    a.plot(t, tr.vx * 3.6, color="tab:green", lw=1.0)
    a.set_title("Speed V_x")
    a.set_ylabel("V_x [km/h]")
    a = ax[3]
    ratio = steering_ratio or 1.0
    a.plot(t, tr.delta * deg * ratio, color="tab:green", lw=1.0)
    a.set_title("Steering-wheel angle" + (f" (front wheel = / {ratio:g})" if ratio != 1 else ""))
    a.set_ylabel("steering wheel [deg]" if ratio != 1 else "δ [deg]")
    a = ax[4]
    a.plot(t, tr.vy, color="tab:blue", lw=1.2)
    a.axhline(0.0, color="0.6", lw=0.6)
    a.set_title("Lateral velocity v_y (estimated)")
    a.set_ylabel("v_y [m/s]")
    a = ax[5]
    for x, sd, name, colour in (
        (tr.cf, tr.cf_std, "C_f", "tab:blue"),
        (tr.cr, tr.cr_std, "C_r", "tab:red"),
    ):
        a.fill_between(t, x - sd, x + sd, color=colour, alpha=0.15, lw=0)
        a.plot(t, x, color=colour, lw=1.2, label=f"{name} ± 1σ")
    a.set_title("Cornering stiffness per tire, for the configured mass m0 (valid: the strip)")
    a.set_ylabel("C [N/deg]")
    a.set_ylim(bottom=0.0)
    a.legend(loc="best", fontsize=8)
    # the handling figures, which hold whatever the mass (NaN: none, not drawn)
    a = ax[6]
    a.fill_between(
        t, tr.k_us - tr.k_us_std, tr.k_us + tr.k_us_std, color="tab:purple", alpha=0.15, lw=0
    )
    a.plot(t, tr.k_us, color="tab:purple", lw=1.2, label="K_us ± 1σ")
    a.axhline(0.0, color="0.6", lw=0.6)
    a.set_title("Understeer gradient (> 0 understeer; valid: the strip)")
    a.set_ylabel("K_us [deg/g]")
    a.legend(loc="best", fontsize=8)
    a = ax[7]
    v = np.where(np.isfinite(tr.v_char), tr.v_char, np.nan)
    a.fill_between(t, v - tr.v_char_std, v + tr.v_char_std, color="tab:orange", alpha=0.15, lw=0)
    a.plot(t, v, color="tab:orange", lw=1.2, label="v_char ± 1σ")
    a.set_title("Characteristic speed (critical if K_us < 0) and I_z/m")
    a.set_ylabel("v_char [m/s]")
    a.set_ylim(bottom=0.0)
    b = a.twinx()
    b.plot(t, tr.iz_m, color="tab:gray", lw=1.0, label="I_z/m")
    b.set_ylabel("I_z/m [m²]")
    b.set_ylim(bottom=0.0)
    a.legend(loc="upper left", fontsize=8)
    b.legend(loc="upper right", fontsize=8)
    for a in ax:
        a.grid(True, color="0.9")
    for a in ax[:6]:
        a.tick_params(labelbottom=False)
    ax[6].set_xlabel("t [s]")
    ax[7].set_xlabel("t [s]")

    # Strip: the estimator's status rows that occur, then the input health bits that occur.
    rows: list[tuple[str, np.ndarray, str]] = []
    for i, (label, mask, colour) in enumerate(STATUS_ROWS):
        on = (tr.status & mask) != 0
        if i < 6 or on.any():
            rows.append((label, on, colour))
    for label, bit in _HEALTH_ROWS:
        on = (tr.health & bit) != 0
        if on[1:].any():  # the first step comes before any frame: every input is stale
            rows.append((f"input {label}", on, "tab:red"))
    if not any(label.startswith("input") for label, _, _ in rows):
        rows.append(("inputs all healthy", tr.health == 0, "tab:green"))
    from matplotlib.colors import to_rgb

    n = len(t)
    bins = max(1, min(1500, n))
    edges = np.linspace(0, n, bins + 1).astype(int)
    counts = np.maximum(np.diff(edges), 1)
    img = np.ones((len(rows), bins, 4))
    for i, (_, on, colour) in enumerate(rows):
        img[i, :, :3] = to_rgb(colour)
        img[i, :, 3] = np.add.reduceat(on.astype(float), edges[:-1]) / counts if n else 0.0
    t_end = float(t[-1]) if n else 1.0
    ax_s.imshow(
        img,
        aspect="auto",
        interpolation="nearest",
        extent=(0.0, max(t_end, 1e-9), len(rows) - 0.5, -0.5),
    )
    ax_s.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=8)
    for i in range(len(rows) - 1):
        ax_s.axhline(i + 0.5, color="0.85", lw=0.5)
    ax_s.set_title("Status and input-health bits (shade = fraction of the time set)")
    ax_s.set_xlabel("t [s]")
    if n:
        ax[0].set_xlim(0.0, t_end)
    fig.suptitle(title or f"canest replay {result.path.name}", fontsize=13)
    from canest.plot import save_figure

    return save_figure(fig, path, dpi)
