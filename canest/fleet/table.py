"""The fleet's tables: the summary (one row per log) and the per-step traces, Parquet or CSV.

The format is the file's suffix: ``.csv`` is CSV (a header, then one line per row; times ISO
8601 UTC, null an empty field, booleans true/false), anything else Parquet (pyarrow; the
columns typed: strings, float64, int64, bool, timestamp[us, UTC]). Paths or fsspec URLs.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from datetime import datetime
from typing import Any

import numpy as np

from canest.errors import CanestError
from canest.fleet import require
from canest.fleet.files import open_input, open_output
from canest.fleet.summary import COLUMNS
from canest.replay import ReplayTrace

TRACE_COLUMNS = ("t", "timestamp", *(c for c in ReplayTrace.COLUMNS if c != "t"))
"""A trace's columns: `canest.replay.ReplayTrace`'s, with ``timestamp`` (the recording's time,
s) after ``t`` (s since the log's first frame); units as there."""


def is_csv(name: str) -> bool:
    return name.lower().endswith(".csv")


def _arrow_type(kind: str) -> Any:
    import pyarrow as pa

    return {
        "str": pa.string(),
        "float": pa.float64(),
        "int": pa.int64(),
        "bool": pa.bool_(),
        "time": pa.timestamp("us", tz="UTC"),
    }[kind]


def write_summary(rows: Sequence[dict[str, Any]], name: str) -> str:
    """Write the rows (dicts with the keys of `COLUMNS`) to `name`; returns `name`."""
    if is_csv(name):
        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow([_csv_cell(row.get(c)) for c in COLUMNS])
        with open_output(name, "wb") as f:
            f.write(text.getvalue().encode("utf-8"))
        return name
    require("pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([(c, _arrow_type(k)) for c, k in COLUMNS.items()])
    table = pa.Table.from_pylist([{c: row.get(c) for c in COLUMNS} for row in rows], schema=schema)
    with open_output(name, "wb") as f:
        pq.write_table(table, f)
    return name


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, datetime):
        return value.isoformat()
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def read_summary(name: str) -> list[dict[str, Any]]:
    """The rows of a summary table written by `write_summary` (Parquet or CSV), as dicts with
    Python values (None for null). Columns it lacks are None; others are kept."""
    if is_csv(name):
        with open_input(name, "rb") as f:
            text = f.read().decode("utf-8")
        reader = csv.DictReader(io.StringIO(text))
        missing = [c for c in ("log", "car", "error") if c not in (reader.fieldnames or [])]
        if missing:
            raise CanestError(
                f"{name!r}: expected a canest fleet summary, got a CSV without "
                f"the column(s) {', '.join(missing)}"
            )
        return [
            {c: _parse(c, row.get(c)) for c in {**dict.fromkeys(COLUMNS), **row}} for row in reader
        ]
    require("pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        with open_input(name, "rb") as f:
            table = pq.read_table(f)
    except (pa.ArrowInvalid, OSError) as err:
        raise CanestError(
            f"{name!r}: expected a Parquet file (or a .csv), got one pyarrow "
            f"cannot read ({type(err).__name__})"
        ) from err
    missing = [c for c in ("log", "car", "error") if c not in table.column_names]
    if missing:
        raise CanestError(
            f"{name!r}: expected a canest fleet summary, got a table without "
            f"the column(s) {', '.join(missing)}"
        )
    rows: list[dict[str, Any]] = table.to_pylist()
    for row in rows:
        for c in COLUMNS:
            row.setdefault(c, None)
    return rows


def _parse(column: str, text: str | None) -> Any:
    kind = COLUMNS.get(column, "str")
    if text is None:
        return None
    if kind == "str":
        return text
    if text == "":
        return None
    try:
        if kind == "float":
            return float(text)
        if kind == "int":
            return int(text)
        if kind == "bool":
            return text.lower() in ("true", "1")
        return datetime.fromisoformat(text)
    except ValueError as err:
        raise CanestError(
            f"summary column {column!r}: expected a {kind} value, got {text[:40]!r}"
        ) from err


def write_trace(trace: ReplayTrace, t0: float, name: str) -> str:
    """A log's per-step trace to `name` (Parquet, or CSV by the suffix): `TRACE_COLUMNS`."""
    cols: dict[str, np.ndarray] = {
        "t": trace.t,
        "timestamp": trace.t + t0,
        **{c: getattr(trace, c) for c in TRACE_COLUMNS[2:]},
    }
    if is_csv(name):
        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(TRACE_COLUMNS)
        ints = ("status", "health")
        lists = [cols[c].tolist() for c in TRACE_COLUMNS]
        for values in zip(*lists, strict=True):
            w.writerow(
                [
                    int(v) if c in ints else repr(v)
                    for c, v in zip(TRACE_COLUMNS, values, strict=True)
                ]
            )
        with open_output(name, "wb") as f:
            f.write(text.getvalue().encode("utf-8"))
        return name
    require("pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({c: pa.array(cols[c]) for c in TRACE_COLUMNS})
    with open_output(name, "wb") as f:
        pq.write_table(table, f)
    return name


def read_trace(name: str) -> dict[str, np.ndarray]:
    """A trace written by `write_trace`, as arrays by column."""
    if is_csv(name):
        with open_input(name, "rb") as f:
            text = f.read().decode("utf-8")
        reader = csv.reader(io.StringIO(text))
        header = next(reader)
        data = np.array([[float(x) for x in line] for line in reader], dtype=float)
        data = data.reshape(-1, len(header))
        return {c: data[:, i] for i, c in enumerate(header)}
    require("pyarrow")
    import pyarrow.parquet as pq

    with open_input(name, "rb") as f:
        table = pq.read_table(f)
    return {c: table.column(c).to_numpy() for c in table.column_names}
