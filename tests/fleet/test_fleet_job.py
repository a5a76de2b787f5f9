"""`canest fleet` end to end on a real Dask LocalCluster of 2 worker processes (issue 17).

GIVEN a fleet of 24 one-minute logs made here by the emulator (8 cars of one model, each with
its own load, driving Test#1's sine over snow, wet and dry roads, lane changes and the Test#2
circle on a dry road; car-05 with worn front tires, C_f × 0.6; one log with corrupted CRCs),
3 corrupt logs (a .gz that is none, an empty file, a .blf of junk) and 2 damaged ones (a gzip
cut short, a junk line mid-log),
WHEN `canest fleet "ROOT/*/*" --workers 2 --traces DIR` runs and `canest fleet report` on it,
THEN every summary row matches `canest replay` of the same log (its JSON and its CSV trace),
the corrupt logs are error rows (and the job still succeeds), the damaged ones rows of the
frames read with the damage counted, and the planted car is the one
outlier of K_us and C_f.

A second job connects to an existing cluster (--scheduler) with a packaged vehicle profile
and the real RAV4 log named by a file:// URL; its row matches `canest replay` too.
About a minute on 2 cores.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import multiprocessing
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from canest.cli import main
from canest.config import load_config
from canest.core.params import DEG
from canest.fleet.synth import SynthLog, plan, write_log
from canest.fleet.table import read_summary, read_trace
from canest.service import REJECT_REASONS

PLANTED = "car-05"
CARS, LOGS_PER_CAR, DURATION = 8, 3, 60.0
CORRUPT = ("car-01/none.log.gz", "car-03/empty.log", "car-04/junk.blf")
DAMAGED = ("car-01/truncated.log.gz", "car-02/junk-line.log")  # read up to (past) the damage

RAV4 = Path(
    os.environ.get("CANEST_RAV4_DIR")
    or Path(__file__).resolve().parents[2].parent / "shared" / "data" / "rav4"
)
RAV4_LOG = RAV4 / "rav4_2018-08-02_seg40.log.gz"
RAV4_DBC = RAV4 / "toyota_2017.dbc"
CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def run_cli(args: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(args)
    return code, out.getvalue()


def fleet_plan() -> list[SynthLog]:
    logs = plan(CARS, LOGS_PER_CAR, DURATION, seed=17, tires={5: (0.6, 1.0)})
    # one drive with 2 % corrupted CRCs: rejected frames, counted by reason, not an error
    k = next(
        i for i, log in enumerate(logs) if log.car == "car-02" and log.scenario == "lane-change"
    )
    logs[k] = SynthLog(**{**logs[k].__dict__, "bad_crc": 0.02})
    return logs


def write_corrupt(root: Path, good: Path) -> None:
    text = good.read_text()
    (root / "car-01").mkdir(exist_ok=True)
    packed = gzip.compress(text.encode())
    (root / DAMAGED[0]).write_bytes(packed[: len(packed) // 2])
    lines = text.splitlines(keepends=True)
    half = len(lines) // 2
    (root / DAMAGED[1]).write_text(
        "".join(lines[:half]) + "(1.0) can0 not-a-frame\n" + "".join(lines[half:])
    )
    (root / CORRUPT[0]).write_bytes(text.encode()[:4000])  # named .gz, not gzipped
    (root / CORRUPT[1]).write_text("")
    (root / CORRUPT[2]).write_bytes(bytes(range(256)) * 8)


def _write_and_replay(args: tuple[SynthLog, Path]) -> None:
    """The log, and `canest replay LOG --json LOG.json --out LOG.csv` of it beside it."""
    log, path = args
    write_log(load_config(), log, path)
    code, _ = run_cli(["replay", str(path), "--json", f"{path}.json", "--out", f"{path}.csv"])
    assert code == 0


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    work = tmp_path_factory.mktemp("fleet")
    root = work / "logs"
    config = load_config()
    logs = fleet_plan()
    for log in logs:
        (root / log.car).mkdir(parents=True, exist_ok=True)
    # on both cores; forked before any Dask thread exists in this process
    with multiprocessing.get_context("fork").Pool(2) as pool:
        pool.map(_write_and_replay, [(log, root / log.path) for log in logs])
    refs = work / "refs"  # out of the fleet's glob
    for log in logs:
        (refs / log.car).mkdir(parents=True, exist_ok=True)
        for suffix in (".json", ".csv"):
            (root / (log.path + suffix)).rename(refs / (log.path + suffix))
    write_corrupt(root, root / logs[0].path)
    summary = work / "summary.parquet"
    traces = work / "traces"
    code, out = run_cli(
        [
            "fleet",
            f"{root}/*/*",
            "--workers",
            "2",
            "--out",
            str(summary),
            "--traces",
            str(traces),
            "--dashboard",
            "none",
            "--no-progress",
        ]
    )
    return {
        "root": root,
        "refs": refs,
        "logs": logs,
        "config": config,
        "code": code,
        "out": out,
        "rows": {
            Path(r["log"]).relative_to(root).as_posix(): r for r in read_summary(str(summary))
        },
        "summary": summary,
    }


def test_the_job_succeeds_on_two_workers(fleet: dict[str, Any]) -> None:
    assert fleet["code"] == 0, fleet["out"]
    assert "2 workers" in fleet["out"]
    assert len(fleet["rows"]) == CARS * LOGS_PER_CAR + len(CORRUPT) + len(DAMAGED)
    workers = {r["worker"] for r in fleet["rows"].values() if not r["error"]}
    assert len(workers) == 2, workers  # both processes took logs


def test_corrupt_logs_are_error_rows(fleet: dict[str, Any], tmp_path: Path) -> None:
    rows = fleet["rows"]
    for name in CORRUPT:
        row = rows[name]
        assert row["error"], name
        assert str(fleet["root"] / name) in row["error"]  # it names the log
        assert row["car"] == name.split("/")[0]
        assert row["frames_read"] is None and row["cf_final"] is None
        code, _ = run_cli(["replay", str(fleet["root"] / name)])  # replay refuses it too
        assert code == 2
    assert "none.log.gz" in fleet["out"]  # the job says which
    good = [r for n, r in rows.items() if n not in CORRUPT]
    assert all(not r["error"] for r in good), [r["error"] for r in good if r["error"]]
    # a log cut short, or with a junk line inside: a row of the frames read, the damage in it
    assert [rows[n]["log_left_out"] for n in DAMAGED] == [1, 1]
    assert rows[DAMAGED[1]]["log_damage"].startswith("line ")
    assert all(r["log_left_out"] == 0 for n, r in rows.items() if n not in CORRUPT + DAMAGED)


def test_every_row_matches_canest_replay(fleet: dict[str, Any]) -> None:
    """Against `canest replay LOG --json --out`, run on each log in the fixture."""
    rows = fleet["rows"]
    params = fleet["config"].params
    for log in fleet["logs"]:
        row = rows[log.path]
        j, c = fleet["refs"] / f"{log.path}.json", fleet["refs"] / f"{log.path}.csv"
        assert_row_matches(row, json.loads(j.read_text()), read_csv(c), params)
        trace = read_trace(row["trace"])
        assert_trace_matches(trace, read_csv(c))
        assert row["car"] == log.car
        assert row["start"].timestamp() == pytest.approx(log.start, abs=1e-6)
    crc = rows[next(x.path for x in fleet["logs"] if x.bad_crc)]
    assert crc["rejected_crc"] > 0 and crc["frames_rejected"] >= crc["rejected_crc"]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        reader = csv.reader(f)
        header = next(reader)
        data = np.array([[float(x) for x in line] for line in reader])
    return {name: data[:, i] for i, name in enumerate(header)}


def assert_row_matches(
    row: dict[str, Any], js: dict[str, Any], tr: dict[str, np.ndarray], params: Any
) -> None:
    """A summary row against `canest replay --json` (exact) and its `--out` CSV trace (its
    6 significant digits)."""
    assert row["error"] == ""
    for key in (
        "frames_read",
        "frames_mapped",
        "frames_rejected",
        "steps",
        "estimator",
        "method",
        "gaps",
    ):
        assert row[key] == js[key], key
    assert row["duration_s"] == js["span_s"]
    assert row["dt_s"] == js["dt"]
    for reason in REJECT_REASONS:
        assert row[f"rejected_{reason}"] == js["rejected_by"].get(reason, 0), reason
    assert row["cf_valid_share"] == js["validity"]["CF_VALID"]
    assert row["cr_valid_share"] == js["validity"]["CR_VALID"]
    assert row["excitation_share"] == js["validity"]["EXCITED"]
    assert len(tr["t"]) == js["rows"]
    rel = {"rel": 2e-5}
    for axle, bit in (("cf", "CF_VALID"), ("cr", "CR_VALID")):
        valid = tr[bit] == 1
        assert row[f"{axle}_final"] == pytest.approx(tr[axle][-1], **rel)
        assert row[f"{axle}_final_std"] == pytest.approx(tr[f"{axle}_std"][-1], rel=1e-3)
        assert row[f"{axle}_final_valid"] == bool(valid[-1])
        if not valid.any():  # never learned in this drive: no median
            assert row[f"{axle}_median"] is None and row[f"{axle}_median_std"] is None
            continue
        assert row[f"{axle}_median"] == pytest.approx(np.median(tr[axle][valid]), **rel)
        assert row[f"{axle}_median_std"] == pytest.approx(
            np.median(tr[f"{axle}_std"][valid]), rel=1e-3
        )
    vx = tr["vx_in"]
    ok = np.isfinite(vx)
    assert row["speed_min_mps"] == pytest.approx(vx[ok].min(), **rel)
    assert row["speed_max_mps"] == pytest.approx(vx[ok].max(), **rel)
    seg = ok[1:] & ok[:-1]
    dist = np.sum((0.5 * np.abs(vx[1:] + vx[:-1]) * np.diff(tr["t"]))[seg])
    assert row["distance_m"] == pytest.approx(dist, rel=1e-4)
    # K_us: the estimator's own (the ekf publishes it, with σ and KUS_VALID) ...
    assert row["k_us_source"] == "estimator"
    csv_k = {"abs": 6e-5}  # the CSV's 4 decimals of deg/g
    assert row["k_us_deg_per_g"] == pytest.approx(tr["k_us"][-1], **csv_k)
    assert row["k_us_std_deg_per_g"] == pytest.approx(tr["k_us_std"][-1], rel=1e-3)
    kus_valid = tr["KUS_VALID"] == 1
    assert row["k_us_valid_share"] == pytest.approx(kus_valid.mean(), abs=1e-9)
    if kus_valid.any():
        assert row["k_us_median_deg_per_g"] == pytest.approx(
            np.median(tr["k_us"][kus_valid]), **csv_k
        )
    else:
        assert row["k_us_median_deg_per_g"] is None
    # ... which is the model's steady-state gradient of its C_f, C_r by hand: axle stiffness
    # 2·C [N/deg] per rad; the estimator model's mass m0
    caf, car = 2.0 * tr["cf"][-1] / DEG, 2.0 * tr["cr"][-1] / DEG
    lf, lr = params.vehicle.lf, params.vehicle.lr
    k = params.nominal.m0 / (lf + lr) * (lr / caf - lf / car)
    assert row["k_us_deg_per_g"] == pytest.approx(k * 9.80665 * 180.0 / math.pi, rel=1e-4)


def assert_trace_matches(trace: dict[str, np.ndarray], tr: dict[str, np.ndarray]) -> None:
    assert len(trace["t"]) == len(tr["t"])
    np.testing.assert_allclose(trace["t"], tr["t"], atol=1e-6)
    np.testing.assert_allclose(trace["timestamp"], tr["timestamp"], atol=1e-6, rtol=0)
    for name in ("cf", "cr", "vy", "r"):
        np.testing.assert_allclose(trace[name], tr[name], rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(trace["status"], tr["status"])
    np.testing.assert_array_equal(trace["health"], tr["health"])


def test_the_report_finds_the_planted_outlier(fleet: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "report"
    code, text = run_cli(["fleet", "report", str(fleet["summary"]), "--out", str(out)])
    assert code == 0
    with (out / "outliers.csv").open() as f:
        flagged = list(csv.DictReader(f))
    by_car = {(o["name"], o["quantity"]): float(o["z"]) for o in flagged if o["level"] == "car"}
    assert by_car.get((PLANTED, "k_us"), 0.0) > 3.5, flagged  # understeers far more
    assert by_car.get((PLANTED, "cf"), 0.0) < -3.5, flagged  # its front tires are soft
    assert [car for car, q in by_car if q == "k_us"] == [PLANTED]  # the only one
    assert PLANTED in text
    for name in ("cf-cr-over-time.png", "k-us-histogram.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
    page = (out / "index.html").read_text()
    assert PLANTED in page and "none.log.gz" in page  # the outlier and the error rows


@pytest.fixture(scope="module")
def cluster() -> Any:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


@pytest.mark.skipif(not CI and not RAV4_LOG.is_file(), reason=f"RAV4 data not in {RAV4}")
def test_a_job_on_an_existing_cluster_with_a_vehicle_profile(cluster: Any, tmp_path: Path) -> None:
    """--scheduler, --vehicle with --vehicle-dbc, a file:// URL and a CSV summary."""
    summary = tmp_path / "rav4.csv"
    url = RAV4_LOG.resolve().as_uri()
    code, out = run_cli(
        [
            "fleet",
            url,
            str(tmp_path / "missing.log"),
            "--vehicle",
            "toyota-rav4-2018",
            "--vehicle-dbc",
            str(RAV4_DBC),
            "--scheduler",
            cluster.scheduler_address,
            "--out",
            str(summary),
            "--no-progress",
        ]
    )
    assert code == 0, out
    assert cluster.scheduler_address in out
    rows = {r["log"]: r for r in read_summary(str(summary))}
    assert set(rows) == {str(RAV4_LOG.resolve()), str(tmp_path / "missing.log")}
    assert "no such file" in rows[str(tmp_path / "missing.log")]["error"]
    j, c = tmp_path / "r.json", tmp_path / "r.csv"
    code, _ = run_cli(
        [
            "replay",
            str(RAV4_LOG),
            "--vehicle",
            "toyota-rav4-2018",
            "--vehicle-dbc",
            str(RAV4_DBC),
            "--json",
            str(j),
            "--out",
            str(c),
        ]
    )
    assert code == 0
    js, tr = json.loads(j.read_text()), read_csv(c)
    row = rows[str(RAV4_LOG.resolve())]
    for key in ("frames_read", "frames_mapped", "frames_rejected", "steps"):
        assert row[key] == js[key], key
    assert row["duration_s"] == js["span_s"]
    assert row["cf_final"] == pytest.approx(tr["cf"][-1], rel=2e-5)
    assert row["car"] == "rav4"  # its folder
    assert row["start"].year == 2018  # the recording's epoch time stamps
    assert 1000.0 < row["distance_m"] < 2500.0  # 60 s on a highway
