"""The replay's block path (`Service.take_block`) gives exactly the per-frame replay's results.

Every test replays a log both ways (`replay(...)` and `replay(..., exact=True)`) and compares
every trace column, the output frames and the counters bit for bit. A clean log must take the
vectorised path throughout; a log with a fault the vectorised path up to the fault, then the
per-frame path (the hand-over: the service's state must be what the frames before left).
"""

from __future__ import annotations

import gzip
import io
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers.candump_text import random_candump

from canest.cli import main
from canest.config import Config, load_config
from canest.core.params import DEG
from canest.emulator import INPUT_MESSAGES
from canest.frames.codec import Codec, load_dbc
from canest.io.candump import CandumpBlocks, CandumpLines, CandumpReader, parse_candump
from canest.io.frames import FrameArrays
from canest.replay import EXACT_ENV, ReplayResult, ReplayTrace, replay
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS
from canest.sim.vehicle import VehicleSim

T0 = 1_700_000_000.0  # s, the first frame's time stamp (an epoch time, as candump writes)
SIGNALS = ("YAW_RATE", "ACCEL_Y", "SPEED", "STEER_WHEEL_ANGLE")
FLAGS = ("YAW_RATE_QF", "ACCEL_Y_QF", "SPEED_QF", "STEER_WHEEL_ANGLE_QF")

Row = dict[str, Any]  # one frame before encoding: t (s), j (input), value (DBC unit), counter


def drive(seconds: float = 5.0, dt: float = 0.001) -> list[Row]:
    """test1 with realistic sensors, the four input frames every dt (as tools/bench's log)."""
    config = load_config()
    sc = get_scenario("test1", config.params.vehicle)
    params = replace(config.params, sensors=NOISE_LEVELS["realistic"])
    car = VehicleSim(sc, params, dt, seed=0)
    ratio_out = config.params.vehicle.steering_ratio / sc.steering_ratio
    rows: list[Row] = []
    for k in range(round(seconds / dt)):
        s = car.sample()
        for j, v in enumerate(
            (s.r_meas / DEG, s.ay_meas, s.vx_meas, s.steer_meas * ratio_out / DEG)
        ):
            rows.append({"t": T0 + s.t, "j": j, "value": v, "counter": k % 16, "flag": 0})
    return rows


def write_log(
    path: Path, rows: list[Row], corrupt: Callable[[int, bytes], bytes] | None = None
) -> Path:
    """The rows as a candump -L log of canest.dbc's input frames (E2E protected)."""
    config = load_config()
    codec = Codec(load_dbc(config.dbc.path), INPUT_MESSAGES)
    msgs = [codec[n] for n in INPUT_MESSAGES]
    lines = []
    for n, row in enumerate(rows):
        c = msgs[row["j"]]
        buf = c.new_buffer()
        buf[c.index(SIGNALS[row["j"]])] = row["value"]
        buf[c.index(FLAGS[row["j"]])] = row["flag"]
        data, _ = c.pack(buf, row["counter"])
        if corrupt is not None:
            data = corrupt(n, data)
        lines.append(f"({row['t']:.6f}) vcan0 {c.frame_id:03X}#{data.hex().upper()}\n")
    path.write_text("".join(lines))
    return path


def config_for(name: str = "ekf", dt: float = 0.001) -> Config:
    c = load_config()
    return replace(c, estimator=replace(c.estimator, name=name, dt=dt))


def assert_same(fast: ReplayResult, exact: ReplayResult) -> None:
    """Every trace column bit for bit (NaN where NaN), and every count of the summary."""
    assert exact.method == "exact"
    for col in ReplayTrace.COLUMNS:
        np.testing.assert_array_equal(
            getattr(fast.trace, col), getattr(exact.trace, col), err_msg=col, strict=True
        )
    a, b = fast.summary(), exact.summary()
    for key in ("log", "wall_s", "speed_x_realtime", "method", "fallback", "frames_exact"):
        a.pop(key)
        b.pop(key)
    assert a == b
    assert fast.mapped_by_id == exact.mapped_by_id
    assert (fast.t0, fast.span_s) == (exact.t0, exact.span_s)


@pytest.fixture(scope="module")
def rows() -> list[Row]:
    return drive()


@pytest.fixture(scope="module")
def clean_log(rows: list[Row], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("fast") / "clean.log", rows)


@pytest.mark.parametrize(
    ("name", "dt"), [("ekf", 0.001), ("paper", 0.001), ("ekf", 0.01), ("paper", 0.01)]
)
def test_a_clean_log_takes_the_vectorised_path_with_the_exact_results(
    clean_log: Path, name: str, dt: float
) -> None:
    # GIVEN 5 s of the four inputs at 1 kHz, every frame valid
    config = config_for(name, dt)
    sent: dict[str, list[tuple[float, int, bytes]]] = {"fast": [], "exact": []}
    # WHEN it is replayed both ways, every estimate frame kept
    fast = replay(config, clean_log, sink=lambda t, i, d: sent["fast"].append((t, i, d)))
    exact = replay(
        config, clean_log, exact=True, sink=lambda t, i, d: sent["exact"].append((t, i, d))
    )
    # THEN the vectorised path ran, and the trace, frames and counters are the same
    assert fast.method == "vectorised" and fast.fallback == ""
    assert_same(fast, exact)
    assert sent["fast"] == sent["exact"] and len(sent["fast"]) == exact.frames_tx
    assert exact.steps > 0 and exact.frames_mapped == len(clean_log.read_text().splitlines())


def test_the_exact_path_can_be_forced(
    clean_log: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(EXACT_ENV, "1")
    res = replay(config_for(), clean_log)
    assert res.method == "exact" and "asked" in res.fallback
    monkeypatch.setenv(EXACT_ENV, "0")
    assert replay(config_for(), clean_log).method == "vectorised"
    monkeypatch.delenv(EXACT_ENV)
    assert main(["replay", str(clean_log), "--exact"]) == 0
    assert "exact path" in capsys.readouterr().out
    assert main(["replay", str(clean_log)]) == 0
    assert "vectorised path" in capsys.readouterr().out


def _bad_crc(n: int, data: bytes) -> bytes:
    return bytes([data[0] ^ 0x5A]) + data[1:] if n == 1001 else data


def _short(n: int, data: bytes) -> bytes:
    return data[:6] if n == 2002 else data


def _spike(rows: list[Row]) -> None:
    rows[4 * 1500]["value"] += 120.0  # deg/s of yaw rate in 1 ms: the service's jump rule


def _backwards(rows: list[Row]) -> None:
    rows[4 * 2000]["t"] -= 0.01


def _stuck(rows: list[Row]) -> None:
    held = rows[4 * 1000 + 3]["value"]
    for k in range(1000, 2600):  # the steering angle frozen for 1.6 s while the car turns
        rows[4 * k + 3]["value"] = held


def _flagged(rows: list[Row]) -> None:
    rows[4 * 3000 + 1]["flag"] = 1


def _repeated(rows: list[Row]) -> None:
    rows[4 * 700 + 2]["counter"] = rows[4 * 699 + 2]["counter"]


def _out_of_range(rows: list[Row]) -> None:
    rows[4 * 800 + 1]["value"] = 25.0  # m/s² of a_y: inside the DBC's range, not the guards'


@pytest.mark.parametrize(
    ("fault", "why"),
    [
        ("crc", "CRC"),
        ("length", "length"),
        ("spike", "spike"),
        ("backwards", "earlier"),
        ("stuck", "stuck"),
        ("flag", "flagged"),
        ("repeated", "counter"),
        ("range", "range"),
    ],
)
def test_a_log_with_a_fault_goes_per_frame_from_the_fault_on(
    rows: list[Row], tmp_path: Path, fault: str, why: str
) -> None:
    # GIVEN the clean drive with one fault the per-frame path reacts to
    faulty = [dict(r) for r in rows]
    corrupt = {"crc": _bad_crc, "length": _short}.get(fault)
    mutate = {
        "spike": _spike,
        "backwards": _backwards,
        "stuck": _stuck,
        "flag": _flagged,
        "repeated": _repeated,
        "range": _out_of_range,
    }.get(fault)
    if mutate is not None:
        mutate(faulty)
    log = write_log(tmp_path / f"{fault}.log", faulty, corrupt)
    # WHEN it is replayed THEN vectorised up to the fault, then per frame (saying why), with the
    # per-frame results, and the fault had its effect
    config = config_for("ekf", 0.001)
    res = replay(config, log)
    assert res.method == "vectorised+exact" and why in res.fallback
    assert_same(res, replay(config, log, exact=True))
    s = res.summary()
    assert (
        s["frames_rejected"]
        or any(any(v) for v in s["input_checks"].values())
        or s["input_health"]["AY_FAULT"] > 0
    )


def test_what_the_per_frame_path_accepts_stays_vectorised(rows: list[Row], tmp_path: Path) -> None:
    # GIVEN a lost frame (counter step 2: accepted), frames canest does not map, remote and
    # error frames, repeated time stamps, and a gzipped copy
    lossy = [dict(r) for r in rows]
    del lossy[4 * 900 + 1]
    log = write_log(tmp_path / "lossy.log", lossy)
    lines = log.read_text().splitlines(keepends=True)
    extra = [
        f"({T0 + 0.0105:.6f}) vcan0 7FF#0102 T\n",
        f"({T0 + 0.0205:.6f}) vcan0 123#R\n",
        f"({T0 + 0.0305:.6f}) vcan0 20000080#0000000000000000\n",
    ]
    for at, line in ((124, extra[2]), (84, extra[1]), (44, extra[0])):  # after ms 30, 20, 10
        lines.insert(at, line)
    log.write_text("".join(lines))
    gz = tmp_path / "lossy.log.gz"
    gz.write_bytes(gzip.compress(log.read_bytes()))
    config = config_for("paper", 0.001)
    exact = replay(config, log, exact=True)
    assert exact.frames_rejected == 0 and exact.frames_skipped == 2
    for path in (log, gz):
        # WHEN replayed THEN vectorised, and the same
        fast = replay(config, path)
        assert fast.method == "vectorised", fast.fallback
        assert_same(fast, exact)


def test_a_log_with_a_late_start_of_one_input_is_stale_until_it_comes(
    rows: list[Row], tmp_path: Path
) -> None:
    # The speed frames start 1 s late: every step before is stale, as per frame.
    late = [r for r in rows if not (r["j"] == 2 and r["t"] < T0 + 1.0)]
    log = write_log(tmp_path / "late.log", late)
    config = config_for("ekf", 0.01)
    fast = replay(config, log)
    assert fast.method == "vectorised"
    assert_same(fast, replay(config, log, exact=True))
    assert np.all(fast.trace.health[fast.trace.t < 0.99] & 0x4)


@pytest.mark.parametrize("variant", ["plain", "gz", "no final newline", "one shape"])
def test_the_vectorised_reader_reads_what_the_candump_reader_reads(
    tmp_path: Path, variant: str
) -> None:
    text = random_candump(7)
    if variant == "no final newline":
        text = text.rstrip("\n")
    if variant == "one shape":
        text = "".join(f"({1e9 + k * 0.001:.6f}) can0 0A{k % 4}#{k:016X}\n" for k in range(999))
    path = tmp_path / ("x.log.gz" if variant == "gz" else "x.log")
    if variant == "gz":
        path.write_bytes(gzip.compress(text.encode()))
    else:
        path.write_text(text)
    rules = CandumpLines()  # the line rules, line by line, as Python's text mode reads lines
    with path.open("rb") as f:
        raw = gzip.decompress(f.read()) if variant == "gz" else f.read()
    want = list(rules.frames(io.TextIOWrapper(io.BytesIO(raw), encoding="utf-8")))
    blocks = CandumpBlocks(path, chunk_bytes=4096)  # many blocks
    parts = list(blocks)
    assert len(parts) > 5 and blocks.line_blocks < len(parts)  # the parser read most of them
    got = FrameArrays(
        np.concatenate([b.t for b in parts]),
        np.concatenate([b.ids for b in parts]),
        np.concatenate([b.lengths for b in parts]),
        np.zeros(0),
    )
    assert len(got) == len(want) and blocks.skipped == rules.skipped
    assert blocks.lines == rules.line
    assert got.t.tolist() == [w[0] for w in want]  # the same floats, not just close
    assert got.ids.tolist() == [w[1] for w in want]
    assert [b.payload(k) for b in parts for k in range(len(b))] == [w[2] for w in want]


@pytest.mark.parametrize(
    "text",
    [
        "(1.0) can0 123#00\r\n(2.0) can0 123#01\r\n",  # \r: text mode reads other lines
        "(1.0) can0 123#00\n(2.0)\tcan0 123#01\n",  # a tab
        "(1.0) can0 123#00\n(2.0) can0 123#0\n",  # odd hex: the per-frame reader's error
        "(1.0) can0 123#00\n(2.0) can0\n",  # a line that is no frame
        "(1.0) can0 123#00\n(2.0) cän0 123#01\n",  # non-ASCII
    ],
)
def test_text_the_vectorised_reader_cannot_match_exactly_is_left_to_the_reader(text: str) -> None:
    assert parse_candump(text.encode()) is None


def test_inputs_held_while_their_references_rest_stay_vectorised(
    rows: list[Row], tmp_path: Path
) -> None:
    # GIVEN a parked car: every input one value for 5 s (the stuck check's first condition
    # holds for seconds, but no reference input moves), a_y dithering in its last LSBs
    parked = [dict(r, value=(0.002 * (k % 3) if r["j"] == 1 else 0.0)) for k, r in enumerate(rows)]
    log = write_log(tmp_path / "parked.log", parked)
    config = config_for("ekf", 0.01)
    fast = replay(config, log)
    exact = replay(config, log, exact=True)
    # THEN vectorised, the same results, and the per-frame path saw nothing stuck either
    assert fast.method == "vectorised", fast.fallback
    assert_same(fast, exact)
    assert exact.summary()["input_checks"]["stuck"] == [0, 0, 0, 0]


def test_a_log_whose_clock_jumps_back_is_stepped_on_the_new_time_line(tmp_path: Path) -> None:
    # GIVEN 6 s at 100 Hz whose time stamps jump back 100 s at 3 s (a recorder restarting)
    jumped = drive(6.0, 0.01)
    for r in jumped:
        if r["t"] >= T0 + 3.0:
            r["t"] -= 100.0
    log = write_log(tmp_path / "jump.log", jumped)
    # WHEN replayed THEN per frame (time goes back), re-anchored once, and stepped on after the
    # jump as before it (not held until the new time line reaches the old one)
    res = replay(config_for("ekf", 0.01), log)
    assert res.method == "vectorised+exact" and "earlier" in res.fallback
    assert_same(res, replay(config_for("ekf", 0.01), log, exact=True))
    assert res.summary()["rejected_by"]["time_backwards"] > 0
    assert len(res.trace) > 0.95 * 600


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN, element by element for sequences and dicts."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return bool(a == b)


@pytest.mark.parametrize("fault", ["crc", "spike", "stuck", "flag", "range", "backwards"])
def test_a_block_leaves_the_service_as_the_per_frame_path_does(
    rows: list[Row], tmp_path: Path, fault: str
) -> None:
    # GIVEN a log with a fault part-way, read as one block
    from canest.service import Service

    faulty = [dict(r) for r in rows]
    mutate = {
        "spike": _spike,
        "stuck": _stuck,
        "flag": _flagged,
        "range": _out_of_range,
        "backwards": _backwards,
    }.get(fault)
    if mutate is not None:
        mutate(faulty)
    log = write_log(tmp_path / f"{fault}.log", faulty, _bad_crc if fault == "crc" else None)
    config = config_for("paper", 0.001)
    blocks = list(CandumpBlocks(log))
    assert len(blocks) == 1
    # WHEN one service takes the block as far as it is clean, and another takes those frames
    # one by one as the replay's per-frame path does
    fast = Service.from_config(config)
    fast.phase_lock = False
    end, why = fast.take_block(blocks[0], lambda i, d: None)
    assert 0 < end < len(blocks[0]) and why
    slow = Service.from_config(config)
    slow.phase_lock = False
    due = -math.inf
    for t, fid, data, _ in list(CandumpReader(log))[:end]:
        if t + 1e-9 >= due:
            slow.advance(t, lambda i, d: None)
            due = slow.next_step if slow.next_step is not None else -math.inf
        if fid in slow.input_ids:
            slow.receive(fid, data, t)
    # THEN everything the per-frame path reads next is the same: every plain value of the
    # service (also any added later), its outputs, its input checker, the counters
    a, b = fast.snapshot(), slow.snapshot()
    assert {"_good_since", "_next_step", "outputs", "inputs"} <= set(b)
    assert {"value", "stamp", "_lp", "_const_since", "_ref_lo", "_last_rx", "integrity"} <= set(
        b["inputs"]
    )
    assert a.keys() == b.keys()
    for name in b:
        assert _same(a[name], b[name]), name


def test_a_message_of_the_wrong_length_throughout_is_left_to_the_per_frame_path(
    rows: list[Row], tmp_path: Path
) -> None:
    # The speed frames are all 6 bytes (the DBC says 8): each is rejected (dlc), from the first.
    log = write_log(tmp_path / "dlc.log", rows[:2000], lambda n, d: d[:6] if n % 4 == 2 else d)
    res = replay(config_for(), log)
    assert res.method == "vectorised+exact" and "length" in res.fallback
    assert_same(res, replay(config_for(), log, exact=True))
    assert res.rejected_length == 500


def test_a_fault_in_the_first_frame_leaves_it_all_to_the_per_frame_path(
    rows: list[Row], tmp_path: Path
) -> None:
    log = write_log(
        tmp_path / "first.log", rows[:400], lambda n, d: bytes([d[0] ^ 1]) + d[1:] if n == 0 else d
    )
    res = replay(config_for(), log)
    assert res.method == "exact" and "CRC" in res.fallback and res.rejected_e2e == 1
    assert_same(res, replay(config_for(), log, exact=True))


# --- hostile logs (issue 12: items 3, 6, 12, 17) -------------------------------------------------


def _bounded_sink(limit: int = 200_000) -> Callable[[float, int, bytes], None]:
    """A sink that fails the test (instead of running away) past `limit` estimate frames."""
    count = [0]

    def sink(t: float, fid: int, data: bytes) -> None:
        count[0] += 1
        assert count[0] < limit, "stepping through a gap"

    return sink


def test_a_log_with_pauses_and_a_day_long_gap_replays_the_same_both_ways(
    rows: list[Row], tmp_path: Path
) -> None:
    """Item 3: GIVEN the drive with a 1.5 s pause after 1 s and a one-day gap after 3 s,
    WHEN it is replayed, THEN neither path steps through the gaps (two gaps counted, the steps
    of the drive only), the vectorised path takes it all, with the per-frame results."""
    gapped = []
    for r in rows:
        t = r["t"] - T0
        shift = (1.5 if t >= 1.0 else 0.0) + (86400.0 if t >= 3.0 else 0.0)
        gapped.append({**r, "t": r["t"] + shift})
    log = write_log(tmp_path / "gaps.log", gapped)
    config = config_for("ekf", 0.01)
    fast = replay(config, log, sink=_bounded_sink())
    exact = replay(config, log, exact=True, sink=_bounded_sink())
    assert fast.method == "vectorised", fast.fallback
    assert_same(fast, exact)
    s = exact.summary()
    assert s["gaps"] == 2 and s["gap_s"] == pytest.approx(1.5 + 86400.0, abs=0.05)
    assert len(exact.trace) == pytest.approx(500, abs=4)  # 5 s of drive at 10 ms


def test_the_issues_two_line_log_with_a_huge_gap_ends_at_once(tmp_path: Path) -> None:
    log = tmp_path / "g.log"
    log.write_text("(1.0) can0 123#00\n(100000.0) can0 123#00\n")
    for exact in (False, True):
        res = replay(load_config(), log, exact=exact, sink=_bounded_sink(100))
        assert res.gaps == 1 and len(res.trace) == 2  # a step at each frame, none between


@pytest.mark.parametrize("stamps", [("nan",), ("inf", "-inf"), ("1e308",), ("nan", "1e308")])
def test_time_stamps_that_are_no_numbers_are_counted_and_skipped_both_ways(
    rows: list[Row], tmp_path: Path, stamps: tuple[str, ...]
) -> None:
    """Items 3 and 17: GIVEN the drive with frames stamped NaN, ±inf or 1e308, THEN each is
    counted (bad_time; the mapped ones rejected by the service), no clock moves to it (no
    hang, no memory growth) and both paths give the same results."""
    log = write_log(tmp_path / "times.log", rows[: 4 * 2000])
    lines = log.read_text().splitlines(keepends=True)
    for k, stamp in enumerate(stamps):
        at = 4000 + 400 * k
        lines[at] = f"({stamp}) " + lines[at].split(" ", 1)[1]
    log.write_text("".join(lines))
    config = config_for("ekf", 0.01)
    fast = replay(config, log, sink=_bounded_sink())
    exact = replay(config, log, exact=True, sink=_bounded_sink())
    assert fast.method == "vectorised+exact" and "time stamp" in fast.fallback
    assert_same(fast, exact)
    s = exact.summary()
    assert s["bad_time"] == len(stamps) and s["rejected_by"]["bad_time"] == len(stamps)
    assert exact.span_s == pytest.approx(1.999, abs=1e-6) and s["gaps"] == 0


def test_extended_ids_are_not_the_standard_ids_of_their_low_bits(
    rows: list[Row], tmp_path: Path
) -> None:
    """Item 12: GIVEN the drive with an extended copy (000000A2#...) of each speed frame,
    THEN the copies are not taken as the standard 0x0A2 (no repeated counters rejected), on
    either path alike."""
    log = write_log(tmp_path / "ext.log", rows[: 4 * 1000])
    lines = []
    for line in log.read_text().splitlines(keepends=True):
        lines.append(line)
        if " 0A2#" in line:
            lines.append(line.replace(" 0A2#", " 000000A2#"))
    log.write_text("".join(lines))
    config = config_for("ekf", 0.01)
    fast, exact = replay(config, log), replay(config, log, exact=True)
    assert_same(fast, exact)
    assert exact.frames_rejected == 0 and exact.mapped_by_id[0xA2] == 1000


def test_ids_written_with_the_eff_flag_read_alike_on_both_paths(
    rows: list[Row], tmp_path: Path
) -> None:
    """Item 12: GIVEN every frame's ID written in 8 digits (800000A0, 000000A1, ...: one line
    shape, the vectorised reader's fast case), THEN both paths read extended IDs, none of
    canest's standard inputs, and agree."""
    log = write_log(tmp_path / "eff.log", rows[: 4 * 500])
    text = log.read_text()
    for j, fid in enumerate((0xA0, 0xA1, 0xA2, 0xA3)):
        text = text.replace(f" {fid:03X}#", f" {(0x80000000 if j == 0 else 0) | fid:08X}#")
    log.write_text(text)
    parsed = parse_candump(log.read_bytes())
    assert parsed is not None and np.all(parsed.ids >= 0x80000000)
    config = config_for("ekf", 0.01)
    fast, exact = replay(config, log), replay(config, log, exact=True)
    assert_same(fast, exact)
    assert exact.frames_mapped == 0 and exact.mapped_by_id == {}


def test_one_over_long_line_costs_no_memory_and_is_reported_by_number(
    rows: list[Row], tmp_path: Path
) -> None:
    """Item 6: GIVEN a 0.6 MB log with one 32 kB line (and one of 5 MB), THEN the vectorised
    parser does not allocate frames × the widest payload (it leaves the log to the per-frame
    reader), and the replay leaves that line out and names its number (as the first line of
    a log, it is a one-line error)."""
    import tracemalloc

    from canest.errors import CanestError

    log = write_log(tmp_path / "long.log", rows[:20_000])
    lines = log.read_text().splitlines(keepends=True)
    lines[10_000] = lines[10_000].rstrip("\n") + "ab" * 16_000 + "\n"
    log.write_text("".join(lines))
    raw = log.read_bytes()
    tracemalloc.start()
    try:
        parsed = parse_candump(raw)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert parsed is None and peak < 40e6, peak
    huge = tmp_path / "huge.log"
    huge.write_text(lines[0] + "(1.0) vcan0 0A0#" + "ab" * 2_500_000 + "\n")
    for path, number, n in ((log, 10_001, 19_999), (huge, 2, 1)):
        for exact in (False, True):
            result = replay(config_for(), path, exact=exact)
            assert (result.frames_read, result.log_left_out) == (n, 1)
            assert result.log_damage.startswith(
                f"line {number}: expected a candump line of at most 512 characters"
            )
    first = tmp_path / "first.log"  # the same line first: the log is none, an error
    first.write_text("(1.0) vcan0 0A0#" + "ab" * 300_000 + "\n" + lines[0])
    for exact in (False, True):
        with pytest.raises(
            CanestError, match=r"line 1: expected a candump line of at most 512 characters"
        ):
            replay(config_for(), first, exact=exact)
