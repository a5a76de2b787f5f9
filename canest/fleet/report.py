"""`canest fleet report SUMMARY`: the fleet's figures and its outliers, from a summary table.

What is compared, per log: the median C_f, C_r over the log's steps where the estimator flags
them valid, and the K_us of those two medians (where the log has both). Per car: the median of
its logs' values. (The final values are in the summary too, but a drive that ends on a long
straight ends with the stiffness no longer valid: the medians use every validated stretch.)
An outlier is a value whose robust z-score over the fleet exceeds Z (default 3.5, Iglewicz and
Hoaglin's cut-off):

    z = (x − median) / (1.4826·MAD),   MAD = median |x − median|

(1.4826·MAD is σ for normal data; where MAD is 0, 1.2533·mean |x − median| stands in, and
where that is 0 too nothing is flagged). It needs three values at least. The per-car view is
the one for "which car differs from its model"; the per-log view also shows single drives
(a snow day, a loaded trip) that the car's median hides.

Outputs in a folder: ``cf-cr-over-time.png`` (C_f, C_r of each car against the logs' start
times), ``k-us-histogram.png`` (K_us of the logs and of the cars' medians, the outlier bounds),
``outliers.csv`` and ``index.html`` (the figures, the outliers and the error rows on one page).
"""

from __future__ import annotations

import csv
import html
import io
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canest.errors import CanestError
from canest.fleet import EXTRA
from canest.fleet.table import read_summary

DEFAULT_Z = 3.5
MAD_SIGMA = 1.4826  # σ / MAD for normal data
MEAN_AD_SIGMA = 1.2533  # σ / mean absolute deviation for normal data
MIN_VALUES = 3

QUANTITIES: dict[str, tuple[str, str]] = {
    # quantity -> (label, unit)
    "cf": ("C_f", "N/deg"),
    "cr": ("C_r", "N/deg"),
    "k_us": ("K_us", "deg/g"),
}
MANY_CARS = 12  # above this, the cars that are not outliers are drawn in grey, unlabelled


def robust_z(values: Sequence[float] | np.ndarray) -> np.ndarray:
    """The robust z-score of each value (see the module's docstring); zeros if < MIN_VALUES."""
    x = np.asarray(values, dtype=float)
    if x.size < MIN_VALUES:
        return np.zeros_like(x)
    med = np.median(x)
    dev = np.abs(x - med)
    scale = MAD_SIGMA * float(np.median(dev))
    if scale == 0.0:
        scale = MEAN_AD_SIGMA * float(np.mean(dev))
    if scale == 0.0:
        return np.zeros_like(x)
    return (x - med) / scale


VALUE_COLUMNS = {"cf": "cf_median", "cr": "cr_median", "k_us": "k_us_median_deg_per_g"}
STD_COLUMNS = {"cf": "cf_median_std", "cr": "cr_median_std"}


def log_values(row: dict[str, Any]) -> dict[str, float]:
    """A replayed log's comparable values (VALUE_COLUMNS): the medians over its valid steps,
    those it has."""
    out: dict[str, float] = {}
    if row.get("error"):
        return out
    for q, column in VALUE_COLUMNS.items():
        v = row.get(column)
        if v is not None and math.isfinite(v):
            out[q] = float(v)
    return out


@dataclass
class Outlier:
    level: str  # "car" or "log"
    name: str  # the car, or the log
    car: str
    quantity: str  # cf, cr, k_us
    value: float
    median: float  # the fleet's median of the same quantity at the same level
    z: float


@dataclass
class FleetReport:
    logs: int
    errors: list[dict[str, Any]]
    cars: dict[str, list[dict[str, Any]]]  # car -> its replayed rows
    car_medians: dict[str, dict[str, float]]  # car -> quantity -> median over its logs
    outliers: list[Outlier]
    z_limit: float
    medians: dict[tuple[str, str], float] = field(default_factory=dict)  # (level, q) -> median
    files: list[str] = field(default_factory=list)

    def text(self) -> str:
        """The report's summary and its outliers table, for the terminal."""
        replayed = sum(len(v) for v in self.cars.values())
        lines = [
            f"fleet      {self.logs} logs of {len(self.cars)} cars: {replayed} replayed, "
            f"{len(self.errors)} error rows"
        ]
        for (level, q), med in sorted(self.medians.items()):
            label, unit = QUANTITIES[q]
            lines.append(f"median     {label} per {level} {med:.4g} {unit}")
        lines.append(
            f"outliers   {len(self.outliers)} with |robust z| > {self.z_limit:g}"
            + (":" if self.outliers else "")
        )
        if self.outliers:
            lines.append(_table(self.outliers))
        return "\n".join(lines)


def _table(outliers: Sequence[Outlier]) -> str:
    head = ("level", "car / log", "quantity", "value", "fleet median", "z")
    body = [
        (
            o.level,
            o.name,
            QUANTITIES[o.quantity][0],
            f"{o.value:.4g}",
            f"{o.median:.4g}",
            f"{o.z:+.1f}",
        )
        for o in outliers
    ]
    widths = [max(len(r[i]) for r in (head, *body)) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 3 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join("  " + fmt.format(*r) for r in (head, *body))


def analyse(rows: Sequence[dict[str, Any]], z_limit: float = DEFAULT_Z) -> FleetReport:
    """The per-car medians and the outliers of a summary's rows."""
    errors = [r for r in rows if r.get("error")]
    cars: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        if not r.get("error"):
            cars[str(r.get("car") or "")].append(r)
    car_medians: dict[str, dict[str, float]] = {}
    for car, car_rows in cars.items():
        values: dict[str, list[float]] = defaultdict(list)
        for r in car_rows:
            for q, v in log_values(r).items():
                values[q].append(v)
        car_medians[car] = {q: float(np.median(v)) for q, v in values.items()}
    report = FleetReport(len(rows), errors, dict(cars), car_medians, [], z_limit)
    for q in QUANTITIES:
        per_car = [(car, m[q]) for car, m in car_medians.items() if q in m]
        per_log = [(r, log_values(r)[q]) for rs in cars.values() for r in rs if q in log_values(r)]
        for level, items in (
            ("car", [(c, c, v) for c, v in per_car]),
            ("log", [(str(r["log"]), str(r.get("car") or ""), v) for r, v in per_log]),
        ):
            if not items:
                continue
            vals = np.array([v for _, _, v in items])
            med = float(np.median(vals))
            report.medians[(level, q)] = med
            for (name, car, v), z in zip(items, robust_z(vals), strict=True):
                if abs(z) > z_limit:
                    report.outliers.append(Outlier(level, name, car, q, v, med, float(z)))
    report.outliers.sort(key=lambda o: (o.level != "car", -abs(o.z)))
    return report


def write_report(summary: str, out: str | Path, z_limit: float = DEFAULT_Z) -> FleetReport:
    """Read `summary`, analyse it and write the figures, outliers.csv and index.html to `out`."""
    report = analyse(read_summary(summary), z_limit)
    folder = Path(out)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CanestError(f"cannot write {str(folder)!r}: {err.strerror or err}") from err
    figures = [
        plot_over_time(report, folder / "cf-cr-over-time.png"),
        plot_k_us(report, folder / "k-us-histogram.png"),
    ]
    table = folder / "outliers.csv"
    page = folder / "index.html"
    try:
        with table.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["level", "name", "car", "quantity", "value", "fleet_median", "z"])
            for o in report.outliers:
                w.writerow(
                    [
                        o.level,
                        o.name,
                        o.car,
                        o.quantity,
                        f"{o.value:.6g}",
                        f"{o.median:.6g}",
                        f"{o.z:.3f}",
                    ]
                )
        page.write_text(_html(report, summary, [p.name for p in figures]), encoding="utf-8")
    except OSError as err:
        raise CanestError(f"cannot write into {str(folder)!r}: {err.strerror or err}") from err
    report.files = [str(p) for p in (*figures, table, page)]
    return report


def _figure(size: tuple[float, float]) -> Any:
    try:
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CanestError(
            f"canest fleet report needs matplotlib: pip install 'canest[{EXTRA}]'"
        ) from err
    return Figure(figsize=size, layout="constrained")


def plot_over_time(report: FleetReport, path: Path) -> Path:
    """C_f and C_r of each car (its logs' medians over their valid steps) over the logs'
    start times."""
    from canest.plot import save_figure

    fig = _figure((12, 8))
    axes = [fig.add_subplot(2, 1, 1)]
    axes.append(fig.add_subplot(2, 1, 2, sharex=axes[0]))
    flagged = {o.name for o in report.outliers if o.level == "car"}
    many = len(report.cars) > MANY_CARS
    for ax, q in zip(axes, ("cf", "cr"), strict=True):
        label, unit = QUANTITIES[q]
        for car in sorted(report.cars):
            pts = sorted(
                (r["start"], log_values(r)[q], r.get(STD_COLUMNS[q]) or 0.0)
                for r in report.cars[car]
                if r.get("start") is not None and q in log_values(r)
            )
            if not pts:
                continue
            t = [p[0] for p in pts]
            y = np.array([p[1] for p in pts])
            sd = np.array([p[2] for p in pts])
            if many and car not in flagged:
                ax.plot(t, y, color="0.7", lw=0.8, marker=".", ms=3, zorder=1)
                continue
            name = car or "(no car)"
            lines = ax.plot(
                t,
                y,
                lw=1.4,
                marker="o",
                ms=4,
                zorder=3,
                label=name + (" (outlier)" if car in flagged else ""),
            )
            ax.fill_between(t, y - sd, y + sd, color=lines[0].get_color(), alpha=0.12, lw=0)
        med = report.medians.get(("car", q))
        if med is not None:
            ax.axhline(med, color="k", lw=0.8, ls="--", label=f"fleet median {med:.4g}")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_title(
            f"{label} per car over time (each log's median over its valid steps, "
            f"± its median σ" + ("; grey: cars that are not outliers" if many else "") + ")"
        )
        ax.grid(True, color="0.9")
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="best", fontsize=8, ncol=2 if len(handles) > 8 else 1)
    axes[1].set_xlabel("log start (UTC)")
    fig.suptitle(
        f"Fleet: {len(report.cars)} cars, {sum(len(v) for v in report.cars.values())} logs"
    )
    return save_figure(fig, path, 100)


def plot_k_us(report: FleetReport, path: Path) -> Path:
    """Histogram of K_us over the logs and over the cars' medians, with the outlier bounds."""
    from canest.plot import save_figure

    fig = _figure((10, 5.5))
    ax = fig.add_subplot(1, 1, 1)
    logs = np.array(
        [v["k_us"] for rs in report.cars.values() for r in rs if "k_us" in (v := log_values(r))]
    )
    cars = np.array([m["k_us"] for m in report.car_medians.values() if "k_us" in m])
    if logs.size:
        bins = np.histogram_bin_edges(logs, bins=min(60, max(20, logs.size // 2)))
        ax.hist(logs, bins=bins, color="tab:blue", alpha=0.6, label=f"logs ({logs.size})")
        if cars.size:
            ax.hist(
                cars,
                bins=bins,
                histtype="step",
                color="k",
                lw=1.5,
                label=f"cars' medians ({cars.size})",
            )
        for values, colour, level in ((logs, "tab:blue", "log"), (cars, "k", "car")):
            if values.size < MIN_VALUES:
                continue
            med = float(np.median(values))
            z = robust_z(values)
            k = np.flatnonzero(z != 0.0)
            if k.size:
                scale = (values[k[0]] - med) / z[k[0]]
                for sign in (-1.0, 1.0):
                    ax.axvline(
                        med + sign * report.z_limit * scale,
                        color=colour,
                        ls=":",
                        lw=1.0,
                        label=f"|z| = {report.z_limit:g} per {level}" if sign > 0 else None,
                    )
            ax.axvline(med, color=colour, ls="--", lw=1.0, label=f"median per {level} {med:.3g}")
    else:
        ax.text(0.5, 0.5, "no log with valid C_f and C_r", ha="center", transform=ax.transAxes)
    ax.set_xlabel("understeer gradient K_us [deg/g]")
    ax.set_ylabel("count")
    ax.set_title("K_us of the fleet (from each log's median C_f, C_r over its valid steps)")
    ax.grid(True, color="0.9")
    if logs.size:
        ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path, 100)


def _html(report: FleetReport, summary: str, figures: Sequence[str]) -> str:
    e = html.escape
    out = io.StringIO()
    out.write(
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>canest fleet "
        f"report: {e(summary)}</title><style>body{{font-family:sans-serif;margin:2em}}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
        "text-align:left}td.n{text-align:right}img{max-width:100%}</style></head><body>\n"
    )
    out.write(f"<h1>canest fleet report</h1>\n<p>{e(summary)}</p>\n")
    out.write(f"<pre>{e(report.text().split(chr(10) + '  level')[0])}</pre>\n")
    for name in figures:
        out.write(f"<p><img src='{e(name)}' alt='{e(name)}'></p>\n")
    out.write(f"<h2>Outliers (|robust z| &gt; {report.z_limit:g})</h2>\n")
    if report.outliers:
        out.write(
            "<table><tr><th>level</th><th>car / log</th><th>quantity</th><th>value</th>"
            "<th>fleet median</th><th>z</th></tr>\n"
        )
        for o in report.outliers:
            label, unit = QUANTITIES[o.quantity]
            out.write(
                f"<tr><td>{o.level}</td><td>{e(o.name)}</td><td>{label} [{unit}]</td>"
                f"<td class=n>{o.value:.4g}</td><td class=n>{o.median:.4g}</td>"
                f"<td class=n>{o.z:+.1f}</td></tr>\n"
            )
        out.write("</table>\n")
    else:
        out.write("<p>none</p>\n")
    out.write(f"<h2>Error rows ({len(report.errors)})</h2>\n")
    if report.errors:
        out.write("<table><tr><th>log</th><th>error</th></tr>\n")
        for r in report.errors:
            out.write(f"<tr><td>{e(str(r['log']))}</td><td>{e(str(r['error']))}</td></tr>\n")
        out.write("</table>\n")
    out.write("</body></html>\n")
    return out.getvalue()
