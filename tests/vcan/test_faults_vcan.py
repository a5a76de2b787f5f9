"""Faults on a real SocketCAN vcan: `canest run` and a faulty `canest emulate` as OS processes.

GIVEN the service running and converged (restored from a state file), WHEN the emulator
injects a fault from 6 s to 8 s of scenario time (every frame dropped, bad CRCs, bad counters,
a stuck yaw rate, a_y spikes, a burst of random frames), THEN the status frames recorded by
candump show it (bits, FRAMES_REJECTED, REJECT_REASON), no estimate is NaN or outside its
bounds, and from 12.5 s on the estimates are valid and back on the truth. A fuzz test floods
the bus with >= 100,000 random frames from can-utils' cangen while the emulator runs; a bus
test takes the interface down and deletes it under the running service. Every session is
~16 s of bus time.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from helpers.candump import CandumpRecording, parse_candump_line, read_link_stats

from canest.frames.e2e import parse_data_ids, profile2_crc

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "canest.dbc"
DURATION = 16.0  # s of test1 (first road, to 20 s: C_f, C_r = 558.5, 698 N/deg)
# s of scenario time; ends where test1's 0.25 Hz sine steer crosses zero. It starts after the
# restored stiffness has been confirmed by the data (3 s of excited driving) and v_y is valid.
WINDOW = (6.0, 8.0)
RECOVERED = 12.5  # s: from here on everything must be back (4.5 s after the fault)
SEED = 5
SNOW = (558.5, 698.0)
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _canest(*args: str) -> list[str]:
    return [sys.executable, "-m", "canest", *args]


@dataclass
class Session:
    frames: list[Any]
    svc_rc: int | None
    svc_err: str
    emu: subprocess.CompletedProcess[str]
    state: Path
    t0: float = 0.0  # bus time of the first truth frame = scenario time 0
    series: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    @property
    def injected(self) -> dict[str, int]:
        m = re.search(r"faults injected: (\{.*\})", self.emu.stderr)
        return json.loads(m.group(1)) if m else {}

    def counters_line(self) -> str:
        m = re.search(r"faults: .*", self.svc_err)
        return m.group(0) if m else ""


def _wait_for(
    path: Path,
    pattern: str,
    timeout: float,
    proc: subprocess.Popen[bytes] | None = None,
    err: Path | None = None,
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and pattern in path.read_text(errors="replace"):
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    log = err.read_text() if err is not None else ""
    raise AssertionError(
        f"{pattern!r} did not appear in {path} within {timeout} s; "
        f"the service: rc {proc.poll() if proc else None}, log:\n{log}"
    )


LEARNED = (540.0, 690.0, 400.0, 600.0)  # C_f, C_r [N/deg] and variances: a previous drive's
# Input timeouts of 0.15 s instead of 5 cycles (50 ms): the 1-vCPU VM on a shared host stalls
# processes for tens of ms at times, which would make the inputs flicker stale.
# the emulator's bicycle plant has a linear tire: the ekf is told so (as `canest demo` does)
CONFIG = """\
state:
  path: state.json
  interval: 2
timeouts: {yaw_rate: 0.15, ay: 0.15, vx: 0.15, steer: 0.15}
ekf: {tire: linear}
"""


def start_service(tmp: Path, channel: str = "vcan0") -> tuple[subprocess.Popen[bytes], Path]:
    """`canest run` from a persisted state (GIVEN converged: the learned stiffness of a
    previous drive, restored at start as in a car)."""
    from canest.config import load_config
    from canest.core.estimator import Learned
    from canest.persist import save_state

    cfg = tmp / "canest.yaml"
    cfg.write_text(CONFIG)
    save_state(tmp / "state.json", Learned(*LEARNED), _fingerprint(cfg))
    assert load_config(cfg).state.path == tmp / "state.json"
    err = tmp / f"service-{channel}.err"
    proc = subprocess.Popen(
        _canest(
            os.environ.get("CANEST_VCAN_SVC_V", "-v"),
            "run",
            "-i",
            "socketcan",
            "-c",
            channel,
            "--config",
            str(cfg),
        ),
        stderr=err.open("w"),
        env=ENV,
        cwd=tmp,
    )
    return proc, err


def _fingerprint(cfg: Path) -> str:
    from canest.config import load_config
    from canest.persist import fingerprint

    return fingerprint(load_config(cfg))


def stop_service(proc: subprocess.Popen[bytes]) -> int | None:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


STALL_S = 0.3
"""A gap this long in the emulator's 10 ms truth frames or the service's 10 ms state frames
means the VM (1 vCPU on a shared host) stalled the processes badly (the estimator then learns
from bursts of late samples): the session is run again.
Shorter stalls are tolerated where they matter (`excused`)."""
GAP_S = 0.1
"""A gap longer than this in the input frames or the service's state frames (kernel time
stamps) is a stall of the emulator or of the service: the inputs may have gone stale."""
EXCUSE_S = 0.5 + 0.5 + 0.2
"""After a stall v_y, r may stay invalid for fault_hold_s + recover_s (+ a status cycle)."""


def stall_ends(s: Session) -> np.ndarray:
    """Scenario times at which a stall (a gap > GAP_S) of the emulator or the service ended."""
    ends = []
    for name in ("SIM_TRUTH_STATE", "CANEST_STATE"):
        t = s.series[name]["t"]
        d = np.diff(t)
        ends.append(t[1:][d > GAP_S])
    return np.sort(np.concatenate(ends))


def excused(s: Session, t: np.ndarray) -> np.ndarray:
    """True where a status frame at time t may be invalid because of a recent stall."""
    ends = stall_ends(s)
    if not len(ends):
        return np.zeros(len(t), dtype=bool)
    i = np.searchsorted(ends, t, side="right") - 1
    ok = i >= 0
    out = np.zeros(len(t), dtype=bool)
    out[ok] = t[ok] - ends[i[ok]] <= EXCUSE_S
    return out


def stall(s: Session) -> float:
    """Longest gap (s) in the 10 ms frames of the emulator's truth and the service's state."""
    gaps = [0.0]
    for name in ("SIM_TRUTH_STATE", "CANEST_STATE"):
        t = s.series[name]["t"]
        t = t[(t > 0.0) & (t < DURATION)]
        if len(t) > 1:
            gaps.append(float(np.diff(t).max()))
    return max(gaps)


def run_undisturbed(
    tmp: Path, fault_args: list[str], during: Any = None, attempts: int = 3
) -> Session:
    """`run_session`, again (up to `attempts` times) while the VM stalls the processes."""
    for k in range(attempts):
        sub = tmp / f"attempt{k}"
        sub.mkdir()
        s = run_session(sub, fault_args, during)
        s.attempts = k + 1  # type: ignore[attr-defined]
        if stall(s) < STALL_S:
            break
        print(f"\n{tmp.name}: the VM stalled the processes for {stall(s):.2f} s; again")
    print(f"\n{tmp.name}: {len(stall_ends(s))} stalls > {GAP_S} s, longest {stall(s):.2f} s")
    return s


def run_session(
    tmp: Path, fault_args: list[str], during: Any = None, candump_args: tuple[str, ...] = ()
) -> Session:
    rec = CandumpRecording(tmp / "bus.log", ("vcan0",), candump_args)
    svc, err = start_service(tmp)
    # ready when its first status frame (0x302) is on the bus: imports and DBC are done
    _wait_for(rec.path, " 302#", timeout=30, proc=svc, err=err)
    emu = subprocess.Popen(
        _canest(
            "-v",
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
            *fault_args,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=tmp,
    )
    extra = during(emu) if during is not None else None
    out, emu_err = emu.communicate(timeout=DURATION + 90)
    time.sleep(0.3)
    rc = stop_service(svc)
    path = rec.stop()
    frames = [parse_candump_line(ln) for ln in path.read_text().splitlines() if ln]
    s = Session(
        frames,
        rc,
        err.read_text(),
        subprocess.CompletedProcess(emu.args, emu.returncode, out, emu_err),
        tmp / "state.json",
    )
    s.series = _decode(s)
    s.extra = extra  # type: ignore[attr-defined]
    return s


_DB = cantools.database.load_file(str(DBC), strict=True)


def _decode(s: Session) -> dict[str, dict[str, np.ndarray]]:
    """Columns per message from the recording, time in scenario seconds."""
    truth_id = _DB.get_message_by_name("SIM_TRUTH_STATE").frame_id
    s.t0 = next(f.timestamp for f in s.frames if f.arbitration_id == truth_id)
    names = ("CANEST_STATE", "CANEST_STIFFNESS", "CANEST_STATUS", "SIM_TRUTH_STATE")
    rows: dict[str, list[tuple[float, dict[str, float]]]] = {n: [] for n in names}
    last: dict[int, int] = {}
    for f in s.frames:
        try:
            msg = _DB.get_message_by_frame_id(f.arbitration_id)
        except KeyError:
            continue
        if msg.name not in rows or not _genuine(msg, f.data, last):
            continue
        rows[msg.name].append((f.timestamp - s.t0, msg.decode(f.data, decode_choices=False)))
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, r in rows.items():
        cols: dict[str, np.ndarray] = {"t": np.array([t for t, _ in r])}
        for key in r[0][1] if r else {}:
            cols[key] = np.array([float(v[key]) for _, v in r])
        out[name] = cols
    return out


def _genuine(msg: Any, data: bytes, last: dict[int, int]) -> bool:
    """A frame of the real sender, not a fuzzer's under the same ID: right length, right CRC
    and the next alive counter (a random frame passes with probability 1/4096)."""
    if len(data) != msg.length:
        return False
    ids = parse_data_ids(str(msg.dbc.attributes["E2E_DataIDList"].value))
    counter = data[1] & 0x0F
    if profile2_crc(data, ids[counter]) != data[0]:
        return False
    prev = last.get(msg.frame_id)
    if prev is not None and counter != (prev + 1) & 0x0F:
        return False
    last[msg.frame_id] = counter
    return True


def _latest_before(tq: np.ndarray, ts: np.ndarray, x: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 1)
    return x[i]


def assert_clean_exit(s: Session) -> None:
    assert s.emu.returncode == 0, s.emu.stderr
    assert s.svc_rc == 0, s.svc_err
    assert "Traceback" not in s.svc_err


def assert_sane(s: Session) -> None:
    """Every estimate finite and within the estimator's bounds (guards, stiffness clamp)."""
    st, k = s.series["CANEST_STATE"], s.series["CANEST_STIFFNESS"]
    assert len(st["t"]) > 500 and len(k["t"]) > 50
    for col in (st["VY"], st["YAW_RATE"], k["CF"], k["CR"]):
        assert np.isfinite(col).all()
    assert np.abs(st["VY"]).max() <= 5.0 and np.abs(st["YAW_RATE"]).max() <= 2.0
    assert ((k["CF"] >= 50.0) & (k["CF"] <= 4000.0)).all()
    assert ((k["CR"] >= 50.0) & (k["CR"] <= 4000.0)).all()


HEALTH = (
    "YAW_STALE",
    "AY_STALE",
    "VX_STALE",
    "STEER_STALE",
    "YAW_FAULT",
    "AY_FAULT",
    "VX_FAULT",
    "STEER_FAULT",
)


def assert_stiffness_on_the_truth(k: dict[str, np.ndarray], rows: np.ndarray) -> None:
    """C_f, C_r on the truth within what the ekf says of them: 3 of the σ it sends (CF_STD,
    CR_STD: the learner's and the model's share), and that σ a converged one (≤ 15 % of C).
    (The sent σ of C_r is ~10 % here: with a restored prior, C_r stays within 2-4 % of the
    truth in lock-step, and within 5-16 % on the VM's bus, where the samples' real-time
    jitter moves it.)"""
    assert rows.any()
    for name, truth in zip(("CF", "CR"), SNOW, strict=True):
        c, std = k[name][rows], k[f"{name}_STD"][rows]
        assert (std <= 0.15 * c).all(), (name, std.max())
        assert (np.abs(c - truth) <= 3.0 * std).all(), (name, c, std)


def assert_recovered(s: Session) -> None:
    """From RECOVERED on: valid, healthy, and on the truth. (A stall of the VM may make the
    inputs stale for a moment: v_y, r may then be invalid for EXCUSE_S, no longer.)"""
    status = s.series["CANEST_STATUS"]
    late = (status["t"] >= RECOVERED) & (status["t"] <= DURATION - 0.1)
    assert late.sum() >= 10
    valid = (status["VY_VALID"][late] == 1) & (status["R_VALID"][late] == 1)
    unexplained = ~valid & ~excused(s, status["t"][late])
    assert not unexplained.any(), (status["t"][late][unexplained], stall_ends(s))
    for h in HEALTH[4:]:  # FAULT bits: never after the fault
        assert (status[h][late] == 0).all(), h
    st, tr = s.series["CANEST_STATE"], s.series["SIM_TRUTH_STATE"]
    m = (st["t"] >= RECOVERED) & (st["t"] <= DURATION - 0.1)
    vy_true = _latest_before(st["t"][m], tr["t"], tr["VY"])
    r_true = _latest_before(st["t"][m], tr["t"], tr["YAW_RATE"])
    assert math.sqrt(np.mean((st["VY"][m] - vy_true) ** 2)) < 0.01
    assert math.sqrt(np.mean((st["YAW_RATE"][m] - r_true) ** 2)) < 0.003
    k = s.series["CANEST_STIFFNESS"]
    assert_stiffness_on_the_truth(k, (k["t"] >= RECOVERED) & (k["t"] <= DURATION - 0.1))


def assert_converged_before_the_fault(s: Session) -> None:
    status = s.series["CANEST_STATUS"]
    before = (status["t"] > WINDOW[0] - 1.0) & (status["t"] < WINDOW[0])
    valid = status["VY_VALID"][before] == 1
    assert not (~valid & ~excused(s, status["t"][before])).any()
    assert "restored learned stiffness" in s.svc_err
    k = s.series["CANEST_STIFFNESS"]
    assert_stiffness_on_the_truth(k, (k["t"] > WINDOW[0] - 1.0) & (k["t"] < WINDOW[0]))


def _first_bits(s: Session) -> str:
    """When (scenario s) each health bit and invalid v_y first showed in the window, and when
    v_y was valid again (for the measured figures of docs/faults.md)."""
    status = s.series["CANEST_STATUS"]
    t = status["t"]
    w = (t >= WINDOW[0]) & (t < WINDOW[1] + 1.5)
    out = []
    for col in (*HEALTH, "RESET"):
        hit = t[w & (status[col] == 1)]
        if len(hit):
            out.append(f"{col} {hit[0]:.2f}-{hit[-1]:.2f}")
    inv = t[w & (status["VY_VALID"] == 0)]
    if len(inv):
        out.append(f"VY invalid {inv[0]:.2f}-{inv[-1]:.2f}")
    return ", ".join(out) or "no bits"


def in_window(s: Session, column: str, extra: float = 0.6) -> np.ndarray:
    status = s.series["CANEST_STATUS"]
    w = (status["t"] >= WINDOW[0]) & (status["t"] < WINDOW[1] + extra)
    return status[column][w]


def assert_state_saved(s: Session) -> None:
    from canest.config import load_config
    from canest.persist import load_state, stiffness_bounds

    config = load_config()
    cfg = s.state.parent / "canest.yaml"
    res = load_state(s.state, _fingerprint(cfg), stiffness_bounds(config))
    assert res.learned is not None, res.reason
    assert res.learned != LEARNED[:4]  # written again on SIGTERM, with what it learned since
    assert res.learned.cf == pytest.approx(SNOW[0], rel=0.2)
    assert re.search(r"learned state saved [1-9]\d* times", s.svc_err)


# --- the faults ---------------------------------------------------------------------------------

WINDOW_ARG = ["--fault-window", f"{WINDOW[0]}:{WINDOW[1]}", "--fault-seed", "11"]
FAULTS = {
    "drop_all": ["--drop", "1"],
    "bad_crc": ["--bad-crc", "0.3"],
    "bad_counter": ["--bad-counter", "0.2"],
    "stuck_yaw": ["--stuck", "yaw_rate"],
    "spike_ay": ["--spike", "ay:0.05"],
    "burst": ["--burst", "2000"],
}


@pytest.fixture(scope="module")
def sessions(_vcan_ready, tmp_path_factory):
    """One bus session per fault, run once; the tests assert on the recordings."""
    cache: dict[str, Session] = {}

    def get(name: str) -> Session:
        if name not in cache:
            tmp = tmp_path_factory.mktemp(name)
            cache[name] = run_undisturbed(tmp, FAULTS[name] + WINDOW_ARG)
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_is_shown_estimates_stay_sane_and_recover(sessions, name):
    s = sessions(name)
    assert_clean_exit(s)
    assert_converged_before_the_fault(s)
    assert_sane(s)
    assert_recovered(s)
    assert_state_saved(s)
    inj = s.injected
    status = s.series["CANEST_STATUS"]
    rejected = status["FRAMES_REJECTED"]
    if name == "drop_all":
        assert inj["drop"] > 700
        assert (in_window(s, "YAW_STALE") == 1).sum() >= 15
        assert (in_window(s, "VY_VALID") == 0).sum() >= 15
        assert (in_window(s, "FROZEN") == 1).sum() >= 15
    elif name == "bad_crc":
        assert rejected[-1] >= 0.9 * inj["bad_crc"] > 100
        assert 2 in in_window(s, "REJECT_REASON")
    elif name == "bad_counter":
        assert rejected[-1] >= 0.9 * inj["bad_counter"] > 50
        reasons = set(in_window(s, "REJECT_REASON"))
        assert {3, 4} <= reasons  # repeated, wrong sequence
    elif name == "stuck_yaw":
        assert (in_window(s, "YAW_FAULT", extra=0.5) == 1).sum() >= 3
        assert (in_window(s, "RESET", extra=0.5) == 1).sum() >= 1
        assert "stuck [1, 0, 0, 0]" in s.counters_line() or "stuck [2" in s.counters_line()
    elif name == "spike_ay":
        assert inj["spike"] > 3
        assert (in_window(s, "AY_FAULT") == 1).sum() >= 3
    elif name == "burst":
        assert inj["burst"] == pytest.approx(4000, rel=0.05)
        # random IDs: ~7/2048 hit canest's, mostly failing the length or CRC check
        assert rejected[-1] >= 1
        assert "spoofed" in s.counters_line() or rejected[-1] >= 1
    print(
        f"\n{name}: injected { ({k: v for k, v in inj.items() if v}) }; "
        f"FRAMES_REJECTED {int(rejected[-1])}; {_first_bits(s)}; {s.counters_line()}"
    )
    # outside the window no rejection is counted (the burst's stragglers aside)
    before = status["FRAMES_REJECTED"][status["t"] < WINDOW[0]]
    assert before.size and before.max() == 0


# --- fuzz: >= 100,000 random frames while the emulator runs ---------------------------------


def _cangen(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        ["cangen", "vcan0", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )


@pytest.fixture(scope="module")
def fuzz(_vcan_ready, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")

    def during(emu: subprocess.Popen[str]) -> dict[str, Any]:
        time.sleep(WINDOW[0])  # converged first
        t = time.monotonic()
        gens = [
            # any standard ID (canest's own included), any DLC, random bytes
            _cangen("-g", "0", "-p", "10", "-I", "r", "-L", "r", "-D", "r", "-n", "100000"),
            # and aimed at what canest reads and sends: inputs and its own status ID
            _cangen("-g", "1", "-I", "A1", "-L", "r", "-D", "r", "-n", "1500"),
            _cangen("-g", "2", "-I", "302", "-L", "8", "-D", "r", "-n", "500"),
        ]
        rcs = [g.wait(timeout=120) for g in gens]
        return {
            "rcs": rcs,
            "wall_s": time.monotonic() - t,
            "errs": [g.stderr.read().decode() if g.stderr else "" for g in gens],
        }

    before = read_link_stats("vcan0")["tx"]["packets"]
    # candump with a 16 MiB socket buffer (the VM's rmem_max), to drop less of the flood
    s = run_session(tmp, [], during=during, candump_args=("-r", str(16 << 20)))
    s.tx_packets = read_link_stats("vcan0")["tx"]["packets"] - before  # type: ignore[attr-defined]
    return s


def test_fuzz_the_service_keeps_stepping_and_stays_sane(fuzz):
    s = fuzz
    extra = s.extra  # type: ignore[attr-defined]
    assert extra["rcs"] == [0, 0, 0], extra["errs"]
    assert_clean_exit(s)
    assert_sane(s)
    # the kernel carried the flood: 102,000 fuzz frames plus the emulator's and the service's
    assert s.tx_packets >= 102_000  # type: ignore[attr-defined]
    # the service kept stepping and sending through the flood (the loop never stopped): its
    # 10 ms state frames (the genuine ones: right CRC and counter) kept coming
    t = s.series["CANEST_STATE"]["t"]
    flood = (t > WINDOW[0]) & (t < min(WINDOW[0] + extra["wall_s"], DURATION))
    # (cangen -g 0 takes most of the VM's one CPU: the other processes get slices of it)
    assert np.diff(t[flood]).max() < 2.5
    assert flood.sum() >= 0.5 * min(extra["wall_s"], DURATION - WINDOW[0]) / 0.01
    m = re.search(r"stopped: (\d+) steps.*?(\d+) overruns", s.svc_err)
    assert m is not None and int(m.group(2)) <= 2, s.svc_err
    status = s.series["CANEST_STATUS"]
    assert status["FRAMES_REJECTED"][-1] >= 500  # the aimed frames, mostly bad CRC/spoofed
    assert "spoofed" in s.counters_line()
    print(
        f"\nfuzz: {s.tx_packets} frames on vcan0, 102,000 of them cangen's, sent in "  # type: ignore[attr-defined]
        f"{extra['wall_s']:.1f} s; the service: {m.group(0)}; {s.counters_line()}"
    )


# --- bus faults: interface down, interface deleted -----------------------------------------


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", *args], check=True, capture_output=True)


def test_interface_down_and_gone_the_service_survives_and_resumes(_vcan_ready, tmp_path):
    """GIVEN the service on vcan1, WHEN vcan1 goes down for 1 s, THEN it keeps running and
    sends again once it is up; WHEN vcan1 is deleted and created again, THEN it reopens the
    bus (with back-off) and sends its status frames on the new interface."""
    svc, err = start_service(tmp_path, "vcan1")
    try:
        deadline = time.monotonic() + 30
        while "running ekf" not in err.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        _ip("set", "vcan1", "down")
        time.sleep(1.0)
        _ip("set", "vcan1", "up")
        rec = CandumpRecording(tmp_path / "up.log", ("vcan1",))
        time.sleep(1.0)
        up = rec.stop()
        assert sum(" 302#" in ln for ln in up.read_text().splitlines()) >= 5
        _ip("del", "vcan1")
        time.sleep(1.5)
        _ip("add", "dev", "vcan1", "type", "vcan")
        _ip("set", "vcan1", "up")
        rec = CandumpRecording(tmp_path / "back.log", ("vcan1",))
        time.sleep(4.0)
        back = rec.stop()
        assert sum(" 302#" in ln for ln in back.read_text().splitlines()) >= 5
    finally:
        if not Path("/sys/class/net/vcan1").exists():
            _ip("add", "dev", "vcan1", "type", "vcan")
            _ip("set", "vcan1", "up")
        rc = stop_service(svc)
    text = err.read_text()
    assert rc == 0, text
    assert "Traceback" not in text
    assert "bus reopened" in text
    assert text.count("send failed") <= 3  # logged once per episode, not per frame


# --- remote frames and a link bounced under the service (issue 12: items 11, 16) -----------------


def _wait_running(err: Path, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 30
    while "running ekf" not in err.read_text() and time.monotonic() < deadline:
        assert proc.poll() is None, err.read_text()
        time.sleep(0.1)


def _faults(text: str) -> str:
    m = re.search(r"faults: .*", text)
    return m.group(0) if m else ""


def test_a_remote_frame_with_a_valid_payload_is_rejected_not_taken_as_data(_vcan_ready, tmp_path):
    """Item 11: GIVEN the service on vcan0, WHEN a raw socket sends 100 remote (RTR) frames of
    the yaw-rate ID whose bytes are a valid yaw-rate payload (right CRC, counters in order),
    THEN none is taken as data: each is rejected and counted as a remote frame."""
    import socket
    import struct

    from canest.frames.codec import Codec, load_dbc

    codec = Codec(load_dbc(DBC))["IMU_YAW_RATE"]
    svc, err = start_service(tmp_path, "vcan0")
    try:
        _wait_running(err, svc)
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
            for k in range(100):
                values = codec.new_buffer()
                values[codec.index("YAW_RATE")] = 5.0  # deg/s: plausible, in range
                data, _ = codec.pack(values, k)
                s.send(struct.pack("=IB3x8s", 0xA0 | socket.CAN_RTR_FLAG, 8, data))
                time.sleep(0.005)
        time.sleep(0.3)
    finally:
        rc = stop_service(svc)
    text = err.read_text()
    assert rc == 0 and "Traceback" not in text, text
    assert "'remote': 100" in _faults(text), text
    assert re.search(r"stopped: \d+ steps, 0 frames received, 100 rejected", text), text


def test_bouncing_the_link_counts_no_spoofed_frame(_vcan_ready, tmp_path):
    """Item 16: GIVEN the service and the emulator on vcan0, WHEN vcan0 goes down and up,
    briefly and for over a second (long enough for a reopen of the bus, which would have a
    new socket receive the old one's last frames as another sender's), THEN the service
    counts no frame of its own IDs as spoofed (only the emulator sends besides it), and it
    receives and sends again on its socket once the link is up."""
    svc, err = start_service(tmp_path, "vcan0")
    emu = None
    try:
        _wait_running(err, svc)
        emu = subprocess.Popen(
            _canest(
                "emulate",
                "-i",
                "socketcan",
                "-c",
                "vcan0",
                "--scenario",
                "test1",
                "--duration",
                "30",
                "--seed",
                str(SEED),
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=ENV,
            cwd=tmp_path,
        )
        time.sleep(1.0)
        for down in (0.0, 0.05, 0.3, 1.3, 0.0, 1.6, 1.2, 1.4):
            _ip("set", "vcan0", "down")
            time.sleep(down)
            _ip("set", "vcan0", "up")
            time.sleep(0.7)
        time.sleep(0.5)
    finally:
        if emu is not None:
            emu.terminate()
            emu.wait(timeout=10)
        _ip("set", "vcan0", "up")
        rc = stop_service(svc)
    text = err.read_text()
    assert rc == 0 and "Traceback" not in text, text
    assert "spoofed" not in _faults(text), _faults(text)
    assert "receiving works again" in text and "sending works again" in text
