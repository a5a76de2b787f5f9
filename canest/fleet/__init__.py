"""canest at fleet scale: many recorded drives replayed on Dask distributed, then compared.

    logs (paths, globs, fsspec URLs) ──> one task per log on a Dask cluster:
        summarize_log(config, log) ──> a summary row (+ the per-step trace, if asked)
    ──> the rows, one per log, in a Parquet or CSV table ──> `canest fleet report`

- `summary`: `summarize_log`, the one function a task calls: a log through `canest.replay`
  and its summary row (columns `COLUMNS`); the understeer gradient is computed here.
- `files`: logs and outputs by path or fsspec URL (globs expanded, remote logs copied).
- `table`: the summary table and the traces, Parquet (pyarrow) or CSV.
- `job`: the Dask job: a local cluster of one worker per core, or a scheduler's address.
- `report`: the fleet figures and the robust-z outliers of a summary table.

Everything that needs the `fleet` extra (dask, distributed, pyarrow, fsspec) imports it where
it is used, so `import canest` and the other commands run without it; `require` names the
extra to install when it is missing.
"""

from __future__ import annotations

import importlib

EXTRA = "fleet"
"""The optional dependencies of `canest fleet`: ``pip install 'canest[fleet]'``."""


def require(*modules: str) -> None:
    """Import `modules` or raise a one-line CanestError naming the extra to install."""
    from canest.errors import CanestError

    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise CanestError(
            f"canest fleet needs the {EXTRA} extra: pip install "
            f"'canest[{EXTRA}]' (missing: {', '.join(missing)})"
        )
