"""The parts of `canest fleet` without a cluster: K_us, the robust z, car names, errors, the
tables, the task on an fsspec URL, the DBCs shipped with a job, the command's usage errors, and
the base command without the fleet extra."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from canest.cli import main
from canest.config import load_config
from canest.core.model import state_matrices
from canest.core.params import DEG
from canest.errors import CanestError
from canest.fleet import files, job, report, summary, table
from canest.fleet.synth import SynthLog, write_log

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "car-x" / "drive.log"
    path.parent.mkdir()
    return write_log(
        load_config(), SynthLog("car-x", "drive.log", "lane-change", 10.0, 3, 1.7e9), path
    )


@pytest.mark.parametrize(("cf", "cr"), [(1400.0, 1745.0), (600.0, 1745.0), (1745.0, 900.0)])
def test_k_us_is_the_models_steady_state_understeer(cf: float, cr: float) -> None:
    """GIVEN the bicycle model with the estimator's mass m0, WHEN it is in a steady turn,
    THEN δ = L/R + K_us·a_y with summary's K_us (deg/g)."""
    config = load_config()
    p = config.params
    m, iz, lf, lr = p.nominal.m0, p.nominal.iz0, p.vehicle.lf, p.vehicle.lr
    vx, delta = 20.0, 0.02
    m11, m12, m21, m22, n1, n2 = state_matrices(vx, cf / DEG, cr / DEG, m, iz, lf, lr)
    det = m11 * m22 - m12 * m21  # 0 = M·x + N·δ
    r = -(m11 * n2 - m21 * n1) * delta / det
    ay = vx * r  # steady state: v̇_y = 0
    k = (delta - (lf + lr) * r / vx) / ay  # rad per m/s²
    got = summary._k_us(config, cf, cr)
    assert got == pytest.approx(k * 9.80665 / DEG, rel=1e-9)
    assert (got > 0) == (lr / cf > lf / cr)  # understeer where the front saturates first
    assert summary._k_us(config, 0.0, cr) is None


def test_robust_z() -> None:
    z = report.robust_z([10.0, 11.0, 9.0, 10.5, 9.5, 30.0])
    assert abs(z[-1]) > 3.5 and np.all(np.abs(z[:-1]) < 2.0)
    # MAD 0 (most values equal): the mean absolute deviation stands in
    z = report.robust_z([1.0, 1.0, 1.0, 1.0, 5.0])
    assert z[-1] > 3.5 and np.all(z[:-1] == 0.0)
    assert np.all(report.robust_z([2.0, 2.0, 2.0]) == 0.0)  # no spread: nothing flagged
    assert np.all(report.robust_z([1.0, 100.0]) == 0.0)  # too few values


def test_car_of() -> None:
    assert summary.car_of("/data/fleet/VIN123/2026-01-01.log.gz") == "VIN123"
    assert summary.car_of("s3://bucket/VIN9/a.log") == "VIN9"
    assert summary.car_of("simplecache::s3://bucket/VIN9/a.log") == "VIN9"
    import re

    assert summary.car_of("/x/vin-42_2026.log", re.compile(r"vin-(?P<car>\d+)")) == "42"
    assert summary.car_of("/x/vin-42_2026.log", re.compile(r"vin-(\d+)")) == "42"
    assert summary.car_of("/x/other.log", re.compile(r"vin-(\d+)")) == ""


def test_error_text_is_one_short_line() -> None:
    assert (
        summary.error_text(CanestError("log 'a': expected X, got Y"))
        == "log 'a': expected X, got Y"
    )
    assert (
        summary.error_text(ZeroDivisionError("division by zero"))
        == "ZeroDivisionError: division by zero"
    )
    assert summary.error_text(MemoryError()) == "MemoryError"
    long = summary.error_text(ValueError("a\nb " + "x" * 1000))
    assert "\n" not in long and len(long) == summary.MAX_ERROR_CHARS


ROWS = [
    {
        **summary.empty_row("/a/car1/x.log", "car1"),
        "start": datetime(2026, 1, 2, 3, 4, 5, 123456, UTC),
        "duration_s": 60.5,
        "cf_final": 1234.5,
        "cf_final_valid": True,
        "frames_read": 7,
        "k_us_deg_per_g": 1.5,
        "k_us_source": "computed",
        "trace": "t/00000-x.parquet",
    },
    summary.error_row("/a/car2/bad.log", CanestError("log '/a/car2/bad.log': junk"), "car2", 0.25),
]


@pytest.mark.parametrize("name", ["s.parquet", "s.csv"])
def test_summary_table_round_trip(tmp_path: Path, name: str) -> None:
    out = str(tmp_path / "sub" / name)
    table.write_summary(ROWS, out)
    back = table.read_summary(out)
    assert len(back) == 2
    for got, want in zip(back, ROWS, strict=True):
        assert list(got)[: len(summary.COLUMNS)] == list(summary.COLUMNS)
        assert {k: got[k] for k in summary.COLUMNS} == {
            k: (
                ""
                if want[k] is None and name.endswith(".csv") and summary.COLUMNS[k] == "str"
                else want[k]
            )
            for k in summary.COLUMNS
        }


def test_read_summary_refuses_other_tables(tmp_path: Path) -> None:
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(CanestError, match="without the column"):
        table.read_summary(str(other))
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"not parquet at all")
    with pytest.raises(CanestError, match="expected a Parquet file"):
        table.read_summary(str(junk))
    with pytest.raises(CanestError, match="no such file"):
        table.read_summary(str(tmp_path / "none.parquet"))


def test_a_task_reads_a_remote_log_and_writes_its_trace_there(log: Path) -> None:
    """fsspec's memory:// file system stands in for object storage (same process)."""
    import fsspec

    mem = fsspec.filesystem("memory")
    mem.pipe("/fleet/car-x/drive.log", log.read_bytes())
    spec = job.FleetJob.make(load_config(), traces="memory://traces")
    remote = job.run_task("memory://fleet/car-x/drive.log", 3, spec)
    local = job.run_task(str(log), 3, job.FleetJob.make(load_config()))
    assert remote["error"] == "" and remote["car"] == "car-x"
    for k in summary.COLUMNS:
        if k not in ("log", "replay_s", "task_s", "trace"):
            assert remote[k] == local[k], k
    assert remote["trace"] == "memory://traces/00003-drive.parquet"
    trace = table.read_trace(remote["trace"])
    want = summary.summarize_log(load_config(), log, trace=True).trace
    assert want is not None and len(trace["t"]) == len(want)
    assert trace["cf"][-1] == pytest.approx(remote["cf_final"])
    missing = job.run_task("memory://fleet/car-x/none.log", 0, spec)
    assert "memory://fleet/car-x/none.log" in missing["error"]


def test_expand(tmp_path: Path, log: Path) -> None:
    (tmp_path / "a").mkdir()
    for n in ("1.log", "2.log", "x.txt"):
        (tmp_path / "a" / n).write_text("")
    got = files.expand(
        [
            f"{tmp_path}/a/*.log",
            str(tmp_path / "a" / "1.log"),
            f"{tmp_path}/b/*.log",
            str(tmp_path / "none.log"),
            log.as_uri(),
        ]
    )
    assert got == [
        (str(tmp_path / "a" / "1.log"), None),
        (str(tmp_path / "a" / "2.log"), None),
        (f"{tmp_path}/b/*.log", "no file matches it"),
        (str(tmp_path / "none.log"), None),
        (str(log), None),
    ]


def test_a_job_carries_its_dbcs_to_a_worker_without_them(tmp_path: Path) -> None:
    config = load_config()
    spec = job.FleetJob.make(config)
    data = Path(config.dbc.path).read_bytes()
    elsewhere = str(tmp_path / "client-only" / "canest.dbc")  # not on this "worker"
    from dataclasses import replace

    moved = replace(
        spec,
        config=replace(
            config, dbc=replace(config.dbc, path=Path(elsewhere), vehicle=Path(elsewhere))
        ),
        dbc_files={elsewhere: data},
    )
    local = moved.local_config()
    assert local.dbc.path == local.dbc.vehicle != Path(elsewhere)
    assert local.dbc.path.read_bytes() == data
    assert spec.local_config() is spec.config  # where the files are, nothing moves


def test_usage_errors(
    capsys: pytest.CaptureFixture[str], log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert main(["fleet", "report", "s.parquet", "--workers", "2"]) == 2
    assert "options of the job" in capsys.readouterr().err
    assert main(["fleet", "report"]) == 2
    assert main(["fleet", str(log), "--z", "3"]) == 2
    assert main(["fleet", str(log), "--scheduler", "tcp://127.0.0.1:9", "--workers", "2"]) == 2
    assert main(["fleet", str(log), "--car", "("]) == 2
    assert "--car: expected a regular expression" in capsys.readouterr().err
    monkeypatch.setattr(job, "CONNECT_TIMEOUT_S", 1.0)
    assert main(["fleet", str(log), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "expected a running Dask scheduler" in err and len(err.splitlines()) == 1


BLOCK = textwrap.dedent("""
    import sys
    from importlib.abc import MetaPathFinder
    BLOCKED = {"dask", "distributed", "pyarrow", "fsspec", "bokeh"}
    class Block(MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"No module named {name!r} (blocked)")
    sys.meta_path.insert(0, Block())
    from canest.cli import main
""")


def test_the_base_command_runs_without_the_fleet_extra(log: Path) -> None:
    """GIVEN an interpreter where dask, distributed, pyarrow, fsspec and bokeh cannot be
    imported (a gateway install), THEN canest and `canest replay` run, `canest fleet --help`
    too, and `canest fleet LOG` is a one-line error naming the extra."""
    script = BLOCK + textwrap.dedent(f"""
        assert main(["--help"]) == 0
        assert main(["fleet", "--help"]) == 0
        assert main(["replay", {str(log)!r}]) == 0
        code = main(["fleet", {str(log)!r}])
        print("exit", code)
        assert not BLOCKED & set(m.split(".")[0] for m in sys.modules)
    """)
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("exit 2")
    err = [line for line in done.stderr.splitlines() if line.strip()]
    assert err == [
        "canest: error: canest fleet needs the fleet extra: pip install "
        "'canest[fleet]' (missing: dask, distributed, pyarrow, fsspec)"
    ]


def test_distance_skips_pauses(log: Path) -> None:
    """A pause of over GAP_S in a log adds no distance (nothing is known of it)."""
    config = load_config()
    text = log.read_text().splitlines(keepends=True)
    half = len(text) // 2

    def shift(line: str, by: float) -> str:
        t, rest = line.split(")", 1)
        return f"({float(t[1:]) + by:.6f}){rest}"

    paused = log.parent / "paused.log"
    paused.write_text("".join(text[:half]) + "".join(shift(x, 100.0) for x in text[half:]))
    a = summary.summarize_log(config, log).row
    b = summary.summarize_log(config, paused).row
    assert b["gaps"] == 1 and b["duration_s"] == pytest.approx(a["duration_s"] + 100.0)
    assert b["distance_m"] == pytest.approx(a["distance_m"], rel=0.01)
    assert math.isclose(a["distance_m"], 80 / 3.6 * 10.0, rel_tol=0.01)  # 80 km/h, 10 s


class FakeFuture:
    def __init__(self, status: str, err: BaseException | None) -> None:
        self.status, self.err = status, err

    def exception(self) -> BaseException | None:
        if self.status == "cancelled":
            raise self.err or RuntimeError("cancelled")
        return self.err


def test_a_task_that_dask_lost_is_an_error_row() -> None:
    from distributed.scheduler import KilledWorker

    row = job._error_of(FakeFuture("error", KilledWorker("k", "w", 3)), "/a/car/x.log")
    assert row["log"] == "/a/car/x.log" and "worker died" in row["error"]
    from concurrent.futures import CancelledError

    row = job._error_of(FakeFuture("cancelled", CancelledError("k")), "/a/car/y.log")
    assert row["error"].startswith("CancelledError")


def test_k_us_is_the_estimators_own_else_computed(log: Path) -> None:
    """The ekf publishes K_us with its σ and KUS_VALID: the row takes it; the paper's scheme
    publishes none: the row computes it from C_f, C_r (`k_us_source` says which)."""
    ekf = summary.summarize_log(load_config(), log).row
    assert ekf["k_us_source"] == "estimator"
    assert ekf["k_us_std_deg_per_g"] is not None and ekf["k_us_std_deg_per_g"] > 0.0
    assert 0.0 <= ekf["k_us_valid_share"] <= 1.0
    from dataclasses import replace

    base = load_config()
    paper_config = replace(base, estimator=replace(base.estimator, name="paper"))
    paper = summary.summarize_log(paper_config, log).row
    assert paper["k_us_source"] == "computed"
    assert paper["k_us_std_deg_per_g"] is None and paper["k_us_valid_share"] is None
    assert paper["k_us_deg_per_g"] == pytest.approx(
        summary._k_us(paper_config, paper["cf_final"], paper["cr_final"])
    )
