"""End to end on a real SocketCAN vcan: `canest emulate` and `canest run` as separate OS
processes, the bus recorded by can-utils' `candump -L`, every assertion made on that recording.

GIVEN the service running on vcan0, WHEN the emulator drives 22 s of test1 in real time,
THEN every ID keeps its DBC cycle time, every estimate frame decodes with cantools and passes
its counter and CRC check, the estimates match the truth frames as well as the simulator does
for the same settings, and `candump | python -m cantools decode` prints the named signals.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc
from helpers.candump import CandumpRecording

from canest.commands._bus import sim_params
from canest.config import load_config
from canest.core.estimator import make_estimator
from canest.demo import BusRecording, report_from_recording
from canest.frames import default_dbc_path
from canest.frames.codec import Codec
from canest.frames.e2e import parse_data_ids
from canest.sim import metrics
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "canest.dbc"
DURATION = 22.0  # s of test1, real time
SEED = 5
# the emulator's bicycle plant has a linear tire: the ekf is told so (as `canest demo` does)
CONFIG = "ekf: {tire: linear}\n"
OUTPUTS = ("CANEST_STATE", "CANEST_STIFFNESS", "CANEST_GRIP", "CANEST_HANDLING", "CANEST_STATUS")


def _canest(*args: str) -> list[str]:
    return [sys.executable, "-m", "canest", *args]


STALL_S = 0.1
"""A gap this long between two input frames means the VM (one vCPU on a shared host) stalled
the emulator: the session is run again, up to ATTEMPTS times, since a stalled real-time run
measures the host, not canest."""
ATTEMPTS = 3


def _run_session(tmp: Path) -> dict:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rec = CandumpRecording(tmp / "bus.log", ("vcan0",))
    svc_log = (tmp / "service.err").open("w")
    (tmp / "canest.yaml").write_text(CONFIG)
    svc = subprocess.Popen(
        _canest(
            "-v", "run", "-i", "socketcan", "-c", "vcan0", "--config", str(tmp / "canest.yaml")
        ),
        stderr=svc_log,
        env=env,
        cwd=tmp,
    )
    time.sleep(1.5)  # start-up: imports, DBC compile; the service then sends stale status
    decode = subprocess.run(
        # -n: candump exits by itself after 200 frames (~1.7 s of the service's output), so
        # its stdio buffer is flushed; a `timeout` kill would drop the unflushed tail.
        f"timeout 20 candump -n 200 vcan0 | {sys.executable} -m cantools decode {DBC}",
        shell=True,
        capture_output=True,
        text=True,
        cwd=tmp,
    )
    emu = subprocess.run(
        _canest(
            "emulate",
            "-i",
            "socketcan",
            "-c",
            "vcan0",
            "--scenario",
            "test1",
            "--duration",
            str(DURATION),
            "--seed",
            str(SEED),
        ),
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp,
        timeout=DURATION + 60,
    )
    time.sleep(0.3)
    svc.send_signal(signal.SIGTERM)
    try:
        svc_rc = svc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        svc.kill()
        svc_rc = None
    svc_log.close()
    path = rec.stop()
    return {
        "log": path,
        "emu": emu,
        "svc_rc": svc_rc,
        "decode": decode,
        "svc_err": (tmp / "service.err").read_text(),
    }


def _longest_input_gap(path: Path) -> float:
    from helpers.candump import parse_candump_line

    t = [
        f.timestamp
        for f in map(parse_candump_line, path.read_text().splitlines())
        if f.arbitration_id == 0x0A0
    ]
    return float(np.max(np.diff(t))) if len(t) > 1 else float("inf")


@pytest.fixture(scope="module")
def session(_vcan_ready, tmp_path_factory):
    """Run the whole bus session (again while the VM stalls it); the tests assert on it."""
    for k in range(ATTEMPTS):
        tmp = tmp_path_factory.mktemp(f"e2e{k}")
        s = _run_session(tmp)
        s["gap"] = _longest_input_gap(s["log"])
        if s["gap"] < STALL_S:
            break
        print(f"\nattempt {k + 1}: the emulator stalled for {s['gap']:.2f} s; again")
    return s


@pytest.fixture(scope="module")
def frames(session):
    from helpers.candump import parse_candump_line

    return [parse_candump_line(ln) for ln in session["log"].read_text().splitlines() if ln]


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC, strict=True)


def test_processes_exit_cleanly(session):
    assert session["emu"].returncode == 0, session["emu"].stderr
    assert session["svc_rc"] == 0, session["svc_err"]
    assert "Traceback" not in session["svc_err"]


def test_every_id_at_its_dbc_cycle_time(frames, db):
    by_id: dict[int, list[float]] = {}
    for f in frames:
        by_id.setdefault(f.arbitration_id, []).append(f.timestamp)
    assert {m.frame_id for m in db.messages} <= set(by_id), "some DBC message never appeared"
    for msg in db.messages:
        t = np.array(by_id[msg.frame_id])
        mean_period = (t[-1] - t[0]) / (len(t) - 1)
        assert mean_period == pytest.approx(msg.cycle_time / 1000.0, rel=0.10), msg.name
        assert len(t) > 10


def test_every_estimate_frame_decodes_and_passes_counter_and_crc(frames, db):
    for name in OUTPUTS:
        msg = db.get_message_by_name(name)
        data_ids = parse_data_ids(msg.dbc.attributes["E2E_DataIDList"].value)
        own = [f for f in frames if f.arbitration_id == msg.frame_id]
        assert len(own) > 100 if name == "CANEST_STATE" else len(own) > 10
        last = None
        for f in own:
            values = msg.decode(f.data)  # raises on an undecodable frame
            assert set(values) >= {s.name for s in msg.signals}
            counter = f.data[1] & 0x0F
            assert check_profile2_crc(f.data, data_ids[counter]), f"{name}: bad CRC"
            if last is not None:
                assert counter == (last + 1) % 16, f"{name}: counter {last} -> {counter}"
            last = counter


def test_estimates_match_truth_like_the_simulator(frames, db, tmp_path):
    (tmp_path / "canest.yaml").write_text(CONFIG)
    config = load_config(tmp_path / "canest.yaml")
    params = sim_params(config, "realistic", False)
    scenario = replace(get_scenario("test1", params.vehicle), duration=DURATION)
    codec = Codec(db)
    rec = BusRecording(
        frames=[
            (f.timestamp, f.arbitration_id, f.data)
            for f in frames
            if f.arbitration_id in codec.by_frame_id
        ]
    )
    # From the first truth frame on (the service ran before the emulator started).
    t_truth = next(
        f.timestamp
        for f in frames
        if f.arbitration_id == db.get_message_by_name("SIM_TRUTH_STATE").frame_id
    )
    rec.frames = [r for r in rec.frames if r[0] >= t_truth]
    rec.decode(db, codec)
    assert rec.e2e_errors == {}
    name = config.estimator.name
    bus = report_from_recording(
        rec, scenario, name, "realistic", "paper", config.params, None, 0, {}
    )
    est_params = replace(config.params, dt=config.estimator.dt)
    # The simulator's accuracy for the same settings: the envelope over a few noise seeds
    # (the bus run is one more realization, with real-time sampling jitter on top).
    sims = []
    for seed in (SEED, 0, 1, 2, 3):
        trace = simulate(
            scenario, make_estimator(name, est_params), replace(params, dt=est_params.dt), seed=seed
        )
        sims.append(metrics.report(trace, name, "realistic", "paper", est_params))
    seg_bus = bus["segments"][0]
    for k in ("cf", "cr"):
        worst = max(abs(r["segments"][0][f"{k}_err_ident_pct"]) for r in sims)
        assert abs(seg_bus[f"{k}_err_ident_pct"]) <= worst + 2.0, (k, seg_bus, worst)
    assert bus["vy_rms"] <= 1.5 * max(r["vy_rms"] for r in sims) + 0.002
    assert bus["r_rms"] <= 1.5 * max(r["r_rms"] for r in sims) + 0.001


def test_candump_piped_into_cantools_decode_prints_named_signals(session):
    out = session["decode"].stdout
    for text in (
        "CANEST_STATUS(",
        "VY_VALID:",
        "YAW_STALE:",
        "CANEST_STATE(",
        "VY:",
        "YAW_RATE:",
        "CANEST_STIFFNESS(",
        "CF:",
    ):
        assert text in out, f"{text!r} missing from cantools decode output:\n{out[:2000]}"


def test_default_dbc_is_the_repository_dbc():
    assert default_dbc_path().resolve() == DBC.resolve()
