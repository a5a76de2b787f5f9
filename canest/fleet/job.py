"""The fleet job on Dask distributed: one task per log, the rows gathered in order.

    client ── scatter(FleetJob) to every worker (once) ── map(run_task, logs) ── gather rows

`run_fleet` starts a `distributed.LocalCluster` of one single-threaded worker process per core
(a replay is CPU-bound Python: processes, not threads), or connects to the scheduler at
`scheduler` (``tcp://HOST:8786``), an existing cluster. Each task (`run_task`) copies a remote
log to local disk, calls `summarize_log`, writes the trace when asked (on the worker: the
traces never pass through the client) and returns the row; whatever goes wrong in a task is its
row's ``error``. A task that never returns a row (its worker died, e.g. out of memory, as many
times as Dask allows) is an error row too: a log never fails the job.

The workers need canest (the same version) and the fleet extra installed, and read the logs
themselves: local paths must be the same on every worker (a shared file system), URLs need the
protocol's fsspec package there. The configuration goes with the job, its DBC files' contents
too (`FleetJob.dbc_files`), so a worker needs neither the client's YAML nor its DBC.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canest.errors import CanestError
from canest.fleet import require
from canest.fleet.summary import car_of, error_row, error_text, summarize_log

if TYPE_CHECKING:
    from canest.config import Config

log = logging.getLogger("canest.fleet")

MODULES = ("dask", "distributed", "pyarrow", "fsspec")
"""What `canest fleet` imports from the fleet extra."""
CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class FleetJob:
    """What every task needs, sent to each worker once: the configuration with the bytes of
    its DBC files, and the job's options."""

    config: Config
    dbc_files: dict[str, bytes] = field(default_factory=dict)  # path (as in config) -> bytes
    traces: str | None = None  # folder (path or URL) for the per-step traces, or None
    trace_format: str = "parquet"  # parquet | csv
    exact: bool = False  # replay frame by frame (`canest replay --exact`)
    car_pattern: str | None = None  # regex for the car in a log's name (`car_of`)

    @classmethod
    def make(cls, config: Config, **options: Any) -> FleetJob:
        """A job for `config`, its DBC files read now (a CanestError if they cannot be)."""
        files: dict[str, bytes] = {}
        for p in {Path(config.dbc.path), Path(config.dbc.vehicle)}:
            try:
                files[str(p)] = p.read_bytes()
            except OSError as err:
                raise CanestError(f"DBC {str(p)!r}: cannot be read: {err.strerror or err}") from err
        if options.get("car_pattern") is not None:
            try:
                re.compile(options["car_pattern"])
            except re.error as err:
                raise ValueError(
                    f"--car: expected a regular expression, got {options['car_pattern']!r} ({err})"
                ) from None
        return cls(config, files, **options)

    def local_config(self) -> Config:
        """The configuration with its DBC paths valid here: the same paths where they hold the
        same bytes (the client's machine, a shared file system), else copies in a temporary
        folder named by the contents' hash."""
        cfg = self.config
        moved: dict[str, str] = {}
        for path, data in self.dbc_files.items():
            p = Path(path)
            try:
                same = p.is_file() and p.read_bytes() == data
            except OSError:
                same = False
            if not same:
                digest = hashlib.sha256(data).hexdigest()[:16]
                local = Path(tempfile.gettempdir()) / "canest-fleet-dbc" / digest / p.name
                if not local.is_file():
                    local.parent.mkdir(parents=True, exist_ok=True)
                    tmp = local.with_suffix(f".{os.getpid()}.tmp")
                    tmp.write_bytes(data)
                    tmp.replace(local)
                moved[path] = str(local)
        if not moved:
            return cfg
        dbc = cfg.dbc
        return replace(
            cfg,
            dbc=replace(
                dbc,
                path=Path(moved.get(str(dbc.path), dbc.path)),
                vehicle=Path(moved.get(str(dbc.vehicle), dbc.vehicle)),
            ),
        )


def run_task(name: str, index: int, job: FleetJob) -> dict[str, Any]:
    """One log of the job: its summary row (an error row if anything fails). The task function
    the workers run; also callable directly."""
    started = time.perf_counter()
    pattern = re.compile(job.car_pattern) if job.car_pattern is not None else None
    car = car_of(name, pattern)
    try:
        from canest.fleet.files import join, local_copy
        from canest.fleet.table import write_trace

        config = job.local_config()  # a compare of the DBCs' bytes: well under a ms
        with local_copy(name) as path:
            result = summarize_log(
                config, path, name=name, car=car, trace=job.traces is not None, exact=job.exact
            )
        row = result.row
        if job.traces is not None and result.trace is not None:
            row["trace"] = write_trace(
                result.trace, result.t0, join(job.traces, trace_name(index, name, job.trace_format))
            )
        row["task_s"] = time.perf_counter() - started
        return row
    except Exception as err:  # any failure is the row's error, never the job's
        return error_row(name, err, car, time.perf_counter() - started)


def trace_name(index: int, name: str, fmt: str) -> str:
    """The trace file of log number `index`: ``00042-drive.parquet`` (the index keeps logs of
    the same name in different folders apart)."""
    from canest.fleet.files import suffixes

    base = name.rstrip("/").rsplit("/", 1)[-1]
    suffix = suffixes(name)
    stem = base[: -len(suffix)] if suffix and base.endswith(suffix) else base
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", stem)[:80] or "log"
    return f"{index:05d}-{safe}.{fmt}"


@dataclass
class FleetRun:
    """What `run_fleet` did: the rows (in the order of the logs) and how it went."""

    rows: list[dict[str, Any]]
    workers: int  # worker processes (threads) the job ran on
    threads: int
    wall_s: float  # from the call to the last row, cluster start included
    start_s: float  # of that, starting or connecting to the cluster
    dashboard: str | None  # the dashboard's link, when one is up
    map_s: float = 0.0  # of that, from sending the job to the workers to the last row

    @property
    def errors(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["error"]]


def run_fleet(
    job: FleetJob,
    logs: Sequence[str],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = False,
    dashboard_address: str | None = ":8787",
    on_start: Callable[[FleetRun], None] | None = None,
) -> FleetRun:
    """Run `job` over `logs` (names: paths or URLs, globs expanded already) on Dask.

    `scheduler`: an existing cluster's address; else a LocalCluster of `workers` processes
    (default one per core this process may use), its dashboard at `dashboard_address` (None:
    none; needs bokeh). `progress`: Dask's progress bar on stdout. `on_start` is called once
    the cluster is up (with an empty FleetRun: workers, dashboard).
    """
    require(*MODULES)
    import distributed

    quiet_dask()
    started = time.perf_counter()
    cluster = None
    try:
        if scheduler is not None:
            client = _connect(scheduler)
        else:
            cluster = _local_cluster(workers, dashboard_address)
            client = distributed.Client(cluster)
        with client:
            info = client.scheduler_info()
            n_workers = len(info.get("workers", {}))
            threads = sum(w.get("nthreads", 1) for w in info.get("workers", {}).values())
            # The scheduler's HTTP server is its "dashboard" service even when it serves no
            # dashboard (no bokeh, or none asked for): a local cluster's link only if it does.
            up = "dashboard" in info.get("services", {}) and (
                cluster is None or (dashboard_address is not None and _has_bokeh())
            )
            link = client.dashboard_link if up else None
            start_s = time.perf_counter() - started
            if on_start is not None:
                on_start(FleetRun([], n_workers, threads, 0.0, start_s, link))
            mapped = time.perf_counter()
            rows = _map(client, job, logs, progress)
            map_s = time.perf_counter() - mapped
    finally:
        if cluster is not None:
            cluster.close()
    return FleetRun(rows, n_workers, threads, time.perf_counter() - started, start_s, link, map_s)


def _connect(scheduler: str) -> Any:
    """A Dask client of the running scheduler at `scheduler`; a one-line error if none."""
    import distributed

    try:
        return distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        raise CanestError(
            f"--scheduler {scheduler}: expected a running Dask scheduler, got {error_text(err)}"
        ) from err


def _local_cluster(workers: int | None, dashboard_address: str | None) -> Any:
    """A LocalCluster of `workers` single-threaded processes (None: one per core)."""
    import dask
    import distributed

    n = workers if workers is not None else cores()
    if n < 1:
        raise ValueError(f"--workers: expected at least 1, got {n}")
    try:
        # The workers' statistical profiler samples the running task's stack every
        # 10 ms (for the dashboard's profile page): a job of replays needs none of it.
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            return distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=dashboard_address if _has_bokeh() else None,
                silence_logs=_worker_log_level(),
            )
    except OSError as err:  # a port already taken, no room for the workers
        raise CanestError(f"cannot start a local Dask cluster: {err}") from err


def _map(client: Any, job: FleetJob, logs: Sequence[str], progress: bool) -> list[dict[str, Any]]:
    """One task per log on `client`'s cluster; the rows in the logs' order (a task that failed
    in Dask itself is an error row)."""
    import distributed

    spec = client.scatter(job, broadcast=True, hash=False)
    futures = client.map(run_task, list(logs), range(len(logs)), job=spec, pure=False)
    if progress:
        distributed.progress(futures, multi=False)
    distributed.wait(futures)
    done = [f for f in futures if f.status == "finished"]
    got = dict(zip((f.key for f in done), client.gather(done), strict=True))  # at once
    rows = [
        got[f.key] if f.key in got else _error_of(f, name)
        for f, name in zip(futures, logs, strict=True)
    ]
    client.cancel(futures)
    return rows


def _error_of(future: Any, name: str) -> dict[str, Any]:
    """The error row of a task that failed in Dask itself (run_task never raises)."""
    try:
        err = future.exception()
    except Exception as exc:  # cancelled: exception() raises it
        err = exc
    if type(err).__name__ == "KilledWorker":
        return error_row(
            name,
            "its worker died while replaying it, as many times as the "
            "scheduler allows (out of memory?)",
        )
    return error_row(name, err if err is not None else f"task {future.status}")


def quiet_dask() -> None:
    """Dask's own INFO lines (cluster start and stop, closed connections at shut-down) only
    with ``canest -vv``; its errors always."""
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        for name in ("distributed", "bokeh", "tornado"):
            logging.getLogger(name).setLevel(logging.ERROR)


def _worker_log_level() -> int:
    """The local workers' own log lines: only with ``canest -vv`` (their shut-down races, a
    heartbeat to a scheduler already gone, are logged as errors; a task's failure is its
    row's error anyway)."""
    return (
        logging.INFO
        if logging.getLogger().getEffectiveLevel() <= logging.DEBUG
        else logging.CRITICAL
    )


def cores() -> int:
    """Cores this process may use (its CPU affinity), the default number of workers."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _has_bokeh() -> bool:
    """Dask's dashboard needs bokeh: without it, no dashboard (and no warning about it)."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True
