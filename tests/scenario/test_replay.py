"""`canest replay`: recorded logs through the service at their recorded times.

The round trip: a simulated drive encoded in a foreign-style DBC (Motorola, sign-magnitude
steering, a_y in g, speed in km/h, a negative scale factor), written as a candump log and
replayed, gives the estimates `canest.sim.run.simulate` computes at the same dt from the same
samples quantized to the DBC's LSBs.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
import yaml
from cantools.database.can import Database

from canest.cli import main
from canest.config import Config, parse_config
from canest.core.estimator import make_estimator
from canest.core.params import DEG, Params
from canest.core.status import Status
from canest.frames import default_dbc_path
from canest.frames.codec import CAN_EFF_FLAG, bus_id
from canest.frames.mapping import G0
from canest.io.logs import FrameLog
from canest.replay import replay
from canest.replay.plot import plot_replay
from canest.replay.table import CsvTrace
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS
from canest.sim.vehicle import VehicleSim
from canest.vehicles import DBC_PATH_ENV, load_vehicle_config, vehicle_names

FOREIGN_DBC = """VERSION ""
NS_ :
BS_:
BU_: CAR
BO_ 256 YAW_ACC: 8 CAR
 SG_ YAW_RATE : 7|16@0- (-0.01,0) [-300|300] "deg/s" Vector__XXX
 SG_ ACCEL_Y : 23|16@0- (0.0001,0) [-3|3] "g" Vector__XXX
BO_ 257 STEER: 8 CAR
 SG_ STEER_MAG : 7|15@0+ (0.1,0) [0|3276.7] "deg" Vector__XXX
 SG_ STEER_SIGN : 8|1@0+ (1,0) [0|1] "" Vector__XXX
BO_ 258 SPEED: 8 CAR
 SG_ SPEED_KPH : 7|16@0+ (0.01,0) [0|655.35] "km/h" Vector__XXX
"""
LSB = {"r_lsb": 0.01 * DEG, "ay_lsb": 0.0001 * G0, "vx_lsb": 0.01 / 3.6, "steer_lsb": 0.1 * DEG}

FOREIGN_YAML: dict[str, Any] = {
    "dbc": {"vehicle": "foreign.dbc"},
    "estimator": {"name": "ekf", "dt": 0.01},
    "inputs": {
        "yaw_rate": {"message": "YAW_ACC", "signal": "YAW_RATE", "unit": "deg/s"},
        "ay": {"message": "YAW_ACC", "signal": "ACCEL_Y", "unit": "g"},
        "vx": {"message": "SPEED", "signal": "SPEED_KPH", "unit": "km/h"},
        "steer": {
            "message": "STEER",
            "signal": "STEER_MAG",
            "sign_signal": "STEER_SIGN",
            "unit": "deg",
        },
    },
}
DT = 0.01
DURATION = 20.0


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 20 s drive (test1: sine steering, snow → wet) as a candump log of the foreign DBC."""
    d = tmp_path_factory.mktemp("foreign")
    (d / "foreign.dbc").write_text(FOREIGN_DBC)
    (d / "foreign.yaml").write_text(yaml.safe_dump(FOREIGN_YAML))
    db = cantools.database.load_string(FOREIGN_DBC, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    config = parse_config(FOREIGN_YAML, base_dir=d)
    scenario = replace(get_scenario("test1", config.params.vehicle), duration=DURATION)
    sensors = NOISE_LEVELS["realistic"]
    car = VehicleSim(scenario, replace(config.params, sensors=sensors), DT, seed=3)
    yaw, steer, speed = (db.get_message_by_name(n) for n in ("YAW_ACC", "STEER", "SPEED"))
    log = d / "drive.log"
    writer = can.Logger(log)
    for k in range(car.n):
        s = car.sample()
        t = 100.0 + k * DT
        sw = s.steer_meas / DEG  # the scenario's ratio is the vehicle's: a steering-wheel angle
        for j, (msg, values) in enumerate(
            (
                (yaw, {"YAW_RATE": s.r_meas / DEG, "ACCEL_Y": s.ay_meas / G0}),
                (steer, {"STEER_MAG": abs(sw), "STEER_SIGN": int(sw < 0)}),
                (speed, {"SPEED_KPH": s.vx_meas * 3.6}),
            )
        ):
            writer.on_message_received(
                can.Message(
                    timestamp=t + 0.0001 * j,
                    arbitration_id=msg.frame_id,
                    is_extended_id=False,
                    data=msg.encode(values, strict=False),
                    channel="can0",
                )
            )
    writer.stop()
    return {"dir": d, "log": log, "config": config, "scenario": scenario, "sensors": sensors}


def test_a_replayed_foreign_dbc_drive_gives_the_simulator_estimates(
    foreign: dict[str, Any],
) -> None:
    # GIVEN the drive's frames in a Motorola / sign-magnitude / g / km/h DBC
    config: Config = foreign["config"]
    # WHEN it is replayed
    res = replay(config, foreign["log"])
    # AND the simulator runs the same samples, quantized to the DBC's LSBs, at the same dt
    params: Params = replace(config.params, sensors=replace(foreign["sensors"], **LSB))
    sim = simulate(foreign["scenario"], make_estimator("ekf", params), params, seed=3)
    # THEN every frame was mapped and accepted, and the step after sample k (the replay steps
    # before it takes the frames stamped at its own time) equals the simulator's step k
    n = sim.steps
    assert res.frames_read == 3 * n and res.frames_rejected == 0 and res.frames_skipped == 0
    tr = res.trace
    assert len(tr) == n and tr.health[0] != 0 and np.all(tr.health[1:] == 0)
    assert tr.t[1:] == pytest.approx(np.arange(1, n) * DT, abs=1e-6)
    np.testing.assert_allclose(tr.yaw_rate[1:], sim.r_meas[:-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr.delta[1:], sim.steer_meas[:-1] / 16.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.vy[1:], sim.vy_est[:-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(tr.r[1:], sim.r_est[:-1], rtol=0, atol=1e-7)
    np.testing.assert_allclose(tr.cf[1:], sim.cf_est[:-1], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(tr.cr[1:], sim.cr_est[:-1], rtol=1e-6, atol=1e-6)
    # The service holds v_y, r invalid for a moment after its inputs become healthy.
    state_valid = int(Status.VY_VALID | Status.R_VALID)
    np.testing.assert_array_equal(tr.status[1:] & ~state_valid, sim.status[:-1] & ~state_valid)
    later = tr.t[1:] > 1.0
    np.testing.assert_array_equal(tr.status[1:][later], sim.status[:-1][later])
    assert res.steps == n - 1  # the first step had no samples yet: held, not stepped


def test_the_replayed_inputs_are_the_samples_within_half_an_lsb(foreign: dict[str, Any]) -> None:
    # Against the unquantized samples, the mapped inputs differ by the DBC's rounding only
    # (the simulator's trace keeps no measured speed).
    config: Config = foreign["config"]
    res = replay(config, foreign["log"])
    params = replace(config.params, sensors=foreign["sensors"])
    sim = simulate(foreign["scenario"], make_estimator("ekf", params), params, seed=3)
    tr = res.trace
    for got, want, lsb in (
        (tr.yaw_rate, sim.r_meas, LSB["r_lsb"]),
        (tr.ay, sim.ay_meas, LSB["ay_lsb"]),
        (tr.delta, sim.steer_meas / 16.0, LSB["steer_lsb"] / 16.0),
    ):
        err = np.abs(got[1:] - want[:-1])
        assert np.max(err) <= 0.5 * lsb * (1 + 1e-9)
        assert np.max(err) > 0.25 * lsb  # and the rounding does happen


def _drive_config(foreign: dict[str, Any]) -> Path:
    return Path(foreign["dir"]) / "foreign.yaml"


def test_outputs_csv_frame_log_and_plot(foreign: dict[str, Any], tmp_path: Path) -> None:
    config: Config = foreign["config"]
    out_log = tmp_path / "est.log"
    sink = FrameLog(out_log)
    out_csv = tmp_path / "est.csv"
    table = CsvTrace(out_csv)
    res = replay(config, foreign["log"], sink=sink, row_sinks=[table])
    sink.close()
    table.close()
    # The estimate frames: canest's DBC, the recording's times, counters and CRCs valid
    own = cantools.database.load_file(str(default_dbc_path()), strict=False)
    frames = list(can.LogReader(out_log))
    assert len(frames) == res.frames_tx == sink.frames
    assert frames[0].timestamp == pytest.approx(100.0)
    names = {own.get_message_by_frame_id(f.arbitration_id).name for f in frames}
    assert names == {
        "CANEST_STATE",
        "CANEST_STIFFNESS",
        "CANEST_GRIP",
        "CANEST_HANDLING",
        "CANEST_STATUS",
    }
    states = [
        own.decode_message(f.arbitration_id, f.data)
        for f in frames
        if f.arbitration_id == own.get_message_by_name("CANEST_STATE").frame_id
    ]
    assert states[-1]["VY"] == pytest.approx(res.trace.vy[-1], abs=0.0005)
    # CSV: one row per step, the documented columns, written as the rows were made
    with out_csv.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(res.trace)
    for key in (
        "t",
        "timestamp",
        "vy",
        "r",
        "cf",
        "cr",
        "status",
        "health",
        "VY_VALID",
        "CF_VALID",
        "inputs_ok",
        "yaw_rate_in",
        "ay_in",
        "vx_in",
        "steer_in",
    ):
        assert key in rows[0]
    assert float(rows[-1]["vy"]) == pytest.approx(res.trace.vy[-1], rel=1e-5, abs=1e-9)
    assert rows[0]["inputs_ok"] == "0" and rows[-1]["inputs_ok"] == "1"
    pytest.importorskip("matplotlib")
    png = plot_replay(res, tmp_path / "replay.png", steering_ratio=16.0)
    assert png.stat().st_size > 20_000


def test_error_remote_and_malformed_frames_are_skipped_or_counted(
    foreign: dict[str, Any], tmp_path: Path
) -> None:
    config: Config = foreign["config"]
    log = tmp_path / "bad.log"
    w = can.Logger(log)
    frames = list(can.LogReader(foreign["log"]))[:300]
    for m in frames:
        w.on_message_received(m)
    t = frames[-1].timestamp
    w.on_message_received(
        can.Message(
            timestamp=t + 0.001, arbitration_id=0x100, data=b"\x00" * 4, is_extended_id=False
        )
    )  # short
    w.on_message_received(
        can.Message(
            timestamp=t + 0.002,
            arbitration_id=0x101,
            is_remote_frame=True,
            dlc=8,
            is_extended_id=False,
        )
    )
    w.on_message_received(can.Message(timestamp=t + 0.003, is_error_frame=True))
    w.on_message_received(
        can.Message(timestamp=t + 0.004, arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)
    )  # not mapped
    w.stop()
    res = replay(config, log)
    assert res.frames_read == 302 and res.frames_skipped == 2
    assert res.frames_mapped == 301 and res.frames_rejected == res.rejected_length == 1


def test_the_cli_prints_the_summary_and_writes_every_output(
    foreign: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, js = tmp_path / "o.csv", tmp_path / "s.json"
    argv = [
        "replay",
        str(foreign["log"]),
        "--config",
        str(_drive_config(foreign)),
        "--out",
        str(out),
        "--json",
        str(js),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "6000 frames over 20.0 s" in text and "0 rejected" in text and "real time" in text
    summary = json.loads(js.read_text())
    assert summary["frames_read"] == 6000 and summary["non_finite"] == 0
    assert summary["validity"]["VY_VALID"] > 0.9
    assert out.read_text().startswith("t,timestamp,vy,")
    assert main([*argv[:4], "--out", str(tmp_path / "o.asc")]) == 0
    assert len(list(can.LogReader(tmp_path / "o.asc"))) == summary["frames_tx"]


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--vehicle", "toyota-rav4"], "did you mean 'toyota-rav4-2018'"),
        (["--vehicle", "toyota-rav4-2018", "--config", "x.yaml"], "got both"),
        (["--vehicle", "toyota-rav4-2018"], "--vehicle-dbc"),
        (["--config", "CONFIG", "--out", "x.unknown"], "unknown"),
    ],
)
def test_cli_usage_errors_exit_2(
    foreign: dict[str, Any],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    extra: list[str],
    needle: str,
) -> None:
    monkeypatch.delenv(DBC_PATH_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    extra = [str(_drive_config(foreign)) if a == "CONFIG" else a for a in extra]
    assert main(["replay", str(foreign["log"]), *extra]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_missing_log_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["replay", str(tmp_path / "none.log")]) == 2
    assert "expected an existing file" in capsys.readouterr().err


def test_the_rav4_profile_names_its_dbc_and_the_readme_vehicle(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert "toyota-rav4-2018" in vehicle_names()
    fake = tmp_path / "toyota_2017.dbc"
    fake.write_text(FOREIGN_DBC)  # only its existence is checked when the config is read
    for cfg in (
        load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=fake),
        _with_env(monkeypatch, tmp_path),
    ):
        assert cfg.dbc.vehicle == fake.resolve()
        assert cfg.dbc.strict is False
        v = cfg.params.vehicle
        assert (v.m, v.lf, v.lr, v.steering_ratio) == (1792.0, 1.325, 1.325, 16.88)
        assert v.iz == pytest.approx(v.m * v.lf * v.lr, rel=0.01)
        assert cfg.params.nominal.m0 == v.m and cfg.params.nominal.iz0 == v.iz
        assert cfg.inputs.steer.signals == ("STEER_ANGLE", "STEER_FRACTION")
        assert cfg.inputs.steer.steering_ratio == 16.88
        assert cfg.inputs.ay.sign == -1.0 and cfg.inputs.yaw_rate.sign == 1.0
        assert cfg.inputs.vx.unit == "km/h"


def _with_env(monkeypatch: pytest.MonkeyPatch, folder: Path) -> Config:
    monkeypatch.setenv(DBC_PATH_ENV, f"/nonexistent:{folder}")
    return load_vehicle_config(vehicle="toyota-rav4-2018")


def test_realtime_replay_sends_the_recording_and_the_estimates_at_its_pace(
    foreign: dict[str, Any], tmp_path: Path
) -> None:
    # The first 0.5 s of the drive, 5 × faster, onto a virtual bus.
    short = tmp_path / "short.log"
    w = can.Logger(short)
    for m in list(can.LogReader(foreign["log"]))[:150]:
        w.on_message_received(m)
    w.stop()
    kw: dict[str, Any] = {"interface": "virtual", "channel": "canest-replay-test"}
    got: list[can.Message] = []
    with can.Bus(**kw) as tx, can.Bus(**kw) as rx:
        res = replay(foreign["config"], short, realtime_bus=tx, speed=5.0)
        while (m := rx.recv(timeout=0.05)) is not None:  # the virtual bus queues them
            got.append(m)
    assert res.wall_s == pytest.approx(res.span_s / 5.0, abs=0.05)
    ids = [m.arbitration_id for m in got]
    assert len(got) == 150 + res.frames_tx
    assert ids.count(0x100) == 50 and ids.count(0x300) == len(res.trace) == 50
    stamps = [m.timestamp for m in got]
    assert stamps[-1] - stamps[0] == pytest.approx(0.49 / 5.0, abs=0.03)  # sent at its pace


def test_a_log_of_canest_frames_replays_with_the_default_config_and_checks_e2e(
    tmp_path: Path,
) -> None:
    # GIVEN 2 s of the emulator's input frames (canest's DBC, E2E protected), one CRC corrupted
    from canest.config import load_config
    from canest.emulator import Emulator
    from canest.frames.codec import Codec, load_dbc

    config = load_config()
    emu = Emulator(
        Codec(load_dbc(config.dbc.path)), get_scenario("test1"), config.params, seed=0, truth=False
    )
    log = tmp_path / "canest.log"
    w = can.Logger(log)
    for k in range(200):
        t, frames = emu.tick()
        for fid, data in frames:
            if k == 100 and fid == 0xA0:
                data = bytes([data[0] ^ 0xFF]) + data[1:]
            w.on_message_received(
                can.Message(timestamp=t, arbitration_id=fid, data=data, is_extended_id=False)
            )
    w.stop()
    # WHEN it is replayed with no --config THEN that frame alone is rejected, as E2E
    res = replay(config, log)
    assert res.frames_read == res.frames_mapped == 800
    assert res.frames_rejected == res.rejected_e2e == 1 and res.rejected_length == 0
    assert res.summary()["non_finite"] == 0 and res.steps > 190


def test_the_fast_candump_reader_yields_what_logreader_yields(tmp_path: Path) -> None:
    # GIVEN a candump log (plain and gzipped) with standard, extended, short, empty, CAN FD,
    # remote and error frames, and rx/tx flags
    import gzip

    from helpers.candump_text import random_candump

    from canest.io.candump import CandumpReader
    from canest.io.logs import read_log

    text = random_candump(5, variants=False)
    plain = tmp_path / "x.log"
    plain.write_text(text)
    packed = tmp_path / "x.log.gz"
    with gzip.open(packed, "wt") as f:
        f.write(text)
    want = [
        (m.timestamp, bus_id(m.arbitration_id, m.is_extended_id), bytes(m.data))
        for m in can.LogReader(plain)
        if not (m.is_error_frame or m.is_remote_frame)
    ]
    assert any(w[1] & CAN_EFF_FLAG for w in want)  # extended IDs: flagged, never standard
    n_skipped = sum(1 for m in can.LogReader(plain) if m.is_error_frame or m.is_remote_frame)
    assert len(want) > 2500 and n_skipped == 180
    for path in (plain, packed):
        # WHEN the fast reader reads it
        reader = read_log(path)
        assert isinstance(reader, CandumpReader)
        got = [(t, fid, data) for t, fid, data, _ in reader]
        # THEN it gives LogReader's data frames: IDs (an extended one with CAN_EFF_FLAG), data
        # and times, and the same skip count
        assert [g[1:] for g in got] == [w[1:] for w in want]
        assert np.allclose([g[0] for g in got], [w[0] for w in want], rtol=0, atol=1e-6)
        assert reader.skipped == n_skipped


def test_the_foreign_drive_replays_vectorised_with_the_per_frame_results(
    foreign: dict[str, Any],
) -> None:
    # Motorola signals, a negative scale, sign-magnitude steering, g and km/h, no E2E, three
    # messages 0.1 ms apart: the vectorised decode must give the compiled decoder's values.
    config: Config = foreign["config"]
    fast = replay(config, foreign["log"])
    exact = replay(config, foreign["log"], exact=True)
    assert (fast.method, exact.method) == ("vectorised", "exact")
    for col in fast.trace.COLUMNS:
        np.testing.assert_array_equal(
            getattr(fast.trace, col), getattr(exact.trace, col), err_msg=col, strict=True
        )
    a, b = fast.summary(), exact.summary()
    for key in ("wall_s", "speed_x_realtime", "method", "fallback", "frames_exact"):
        a.pop(key)
        b.pop(key)
    assert a == b


# --- hostile and mistaken input (issue 12: items 19, 22, 23) --------------------------------------


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("(1.5) can0 root:x:0:0:root:/root:/bin/bash", "line 3: expected a frame ID#DATA"),
        ("(1.5) can0 0A0#zz", "line 3: expected the data as pairs of hex digits"),
        ("(1.5) can0 0A0#00 extra words here", "line 3: expected a candump line"),
        ("(soon) can0 0A0#00", "line 3: expected a time stamp"),
        ("(1.5) can0 123456789#00", "line 3: expected a frame ID of 1 to 8 hex digits"),
        ("(1.5) can0 0A0#" + "00" * 65, "line 3: expected at most 64 data bytes, got 65"),
    ],
)
def test_a_bad_log_line_is_reported_by_its_number_without_its_content(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
    line: str,
    expected: str,
) -> None:
    """Item 23: GIVEN a candump log with a bad third line, THEN the warning names the file and
    the line number and says what was expected, without quoting the line; the line is left
    out and counted, the frames before and after it replayed. The same line first in the
    log (garbage from its start) is a one-line error, as specific."""
    log = tmp_path / "bad.log"
    log.write_text(f"(1.0) can0 0A0#00\n\n{line}\n(2.0) can0 0A0#00\n")
    first = tmp_path / "first.log"
    first.write_text(f"{line}\n(1.0) can0 0A0#00\n(2.0) can0 0A0#00\n")
    for exact in ([], ["--exact"]):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            assert main(["replay", str(log), *exact]) == 0
        (said,) = [r.getMessage() for r in caplog.records]
        out = capsys.readouterr().out
        assert "2 frames" in out and "1 unreadable line/record left out" in out
        assert expected in said and str(log) in said, said
        said = said.replace(str(log), "")  # (the path has root in it: /tmp/pytest-of-root)
        assert "root" not in said and "extra" not in said
        assert main(["replay", str(first), *exact]) == 2
        err = capsys.readouterr().err
        assert expected.replace("line 3", "line 1") in err and str(first) in err, err
        err = err.replace(str(first), "")
        assert "root" not in err and "extra" not in err and "Traceback" not in err
        assert err.count("\n") == 1


def test_replay_of_a_folder_or_a_garbage_blf_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Items 23 and 19: `replay DIRECTORY` says it got a folder (not "got none"); a .blf that
    is none is a one-line error (not a BLFParseError traceback), as is a .asc of garbage."""
    assert main(["replay", str(tmp_path)]) == 2
    assert "expected an existing file, got a folder" in capsys.readouterr().err
    blf = tmp_path / "garbage.blf"
    blf.write_bytes(bytes(range(256)) * 4)
    asc = tmp_path / "garbage.asc"
    asc.write_bytes(b"date Mon Jan 1\nbase hex timestamps absolute\n 1.0 1 0A0 Rx d 9 zz\n")
    for path in (blf, asc):
        assert main(["replay", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("canest: error: log ") and err.count("\n") == 1, err
        assert "Traceback" not in err


def test_a_fully_stale_input_reads_100_percent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Item 23: `yaw_stale 1e+02 %` reads `yaw_stale 100.0 %`."""
    log = tmp_path / "stale.log"
    log.write_text("".join(f"({1.0 + 0.01 * k:.2f}) can0 7FF#00\n" for k in range(100)))
    assert main(["replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "yaw_stale 100.0 %" in out and "e+02" not in out


def test_realtime_replay_drops_canests_own_recorded_frames_and_says_so(
    foreign: dict[str, Any], tmp_path: Path
) -> None:
    """Item 22: GIVEN a log recorded beside a running canest (its estimate frames in it),
    WHEN it is replayed in real time, THEN the recorded estimate frames are not sent again
    beside the new ones (counted, and the summary says so), unless asked to keep them."""
    from canest.replay import format_summary

    short = tmp_path / "with-own.log"
    w = can.Logger(short)
    for k, m in enumerate(list(can.LogReader(foreign["log"]))[:150]):
        w.on_message_received(m)
        if k % 3 == 0:  # an old estimate frame of canest's beside each input triple
            w.on_message_received(
                can.Message(
                    timestamp=m.timestamp, arbitration_id=0x300, data=bytes(8), is_extended_id=False
                )
            )
    w.stop()
    kw: dict[str, Any] = {"interface": "virtual", "channel": "canest-replay-own"}
    for keep in (False, True):
        got: list[can.Message] = []
        with can.Bus(**kw) as tx, can.Bus(**kw) as rx:
            res = replay(foreign["config"], short, realtime_bus=tx, speed=10.0, keep_own=keep)
            while (m := rx.recv(timeout=0.05)) is not None:
                got.append(m)
        own = [m for m in got if m.arbitration_id == 0x300]
        if keep:
            assert res.own_dropped == 0 and len(own) == 50 + len(res.trace)
        else:
            assert res.own_dropped == 50 and len(own) == len(res.trace) == 50
            assert all(m.data != bytes(8) for m in own)
            assert "50 frames of canest's own IDs in the log not sent again" in format_summary(res)


def test_realtime_replay_cuts_a_long_pause_short(foreign: dict[str, Any], tmp_path: Path) -> None:
    """Item 3, in real time: a pause of 5 s between two stretches of a log is cut to GAP_S
    (1 s) of waiting, not slept through (a one-day gap would be a day)."""
    from canest.service import GAP_S

    frames = list(can.LogReader(foreign["log"]))[:60]  # 0.2 s of the drive
    log = tmp_path / "pause.log"
    w = can.Logger(log)
    for shift in (0.0, 5.0):
        for m in frames:
            w.on_message_received(
                can.Message(
                    timestamp=m.timestamp + shift,
                    arbitration_id=m.arbitration_id,
                    data=m.data,
                    is_extended_id=False,
                )
            )
    w.stop()
    with can.Bus(interface="virtual", channel="canest-replay-pause") as tx:
        res = replay(foreign["config"], log, realtime_bus=tx)
    assert res.span_s == pytest.approx(5.2, abs=0.02) and res.gaps == 1
    assert res.wall_s == pytest.approx(0.2 + GAP_S + 0.2, abs=0.25)


def test_a_service_handed_over_is_the_one_driven_with_the_same_results(
    foreign: dict[str, Any],
) -> None:
    # GIVEN a Service built from the configuration (as for its checks)
    from canest.service import Service

    config: Config = foreign["config"]
    svc = Service.from_config(config)
    # WHEN the replay is handed it
    handed = replay(config, foreign["log"], service=svc)
    # THEN that one ran the steps, and the results are those of a replay that builds its own
    own = replay(config, foreign["log"])
    assert svc.counters.steps == handed.steps == own.steps > 0
    for col in own.trace.COLUMNS:
        assert np.array_equal(
            getattr(handed.trace, col), getattr(own.trace, col), equal_nan=True
        ), col
    # AND a Service already stepped is refused, as are Service arguments beside one
    with pytest.raises(ValueError, match="not yet stepped"):
        replay(config, foreign["log"], service=svc)
    with pytest.raises(ValueError, match="not yet stepped"):
        replay(config, foreign["log"], service=Service.from_config(config), checks=None)
