"""The service on python-can's virtual bus and the live loop in real time: the slow ones
(a simulation in lock-step, or seconds of wall clock each; tests/unit/test_service.py has the
fast, I/O-free ones).

GIVEN the emulator and the service in lock-step on a virtual bus, WHEN test1 runs, THEN every
frame decodes with cantools and passes its E2E check, the output frames keep their DBC cycle
times, and the estimates equal those of `canest simulate` with the same settings up to the
DBC's quantization. The live loop marks missing inputs stale, reopens a vanished interface
with back-off, and handles a bus-off (reopened when it lasts, not when the controller
restarts).
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest
from helpers.service import Car as _Car
from helpers.service import FlakyBus, down

from canest.commands._bus import sim_params
from canest.config import load_config
from canest.core.estimator import make_estimator
from canest.demo import report_from_recording, run_lockstep
from canest.frames.codec import Codec, load_dbc
from canest.live import run_live
from canest.service import Service
from canest.sim import metrics
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario


@pytest.fixture(scope="module")
def config():
    return load_config()


DURATION = 10.0


@pytest.fixture(scope="module")
def demo(config):
    params = sim_params(config, "realistic", False)
    scenario = replace(get_scenario("test1", params.vehicle), duration=DURATION)
    res = run_lockstep(config, scenario, params, seed=3, channel="test-service")
    db = load_dbc(config.dbc.path)
    res.recording.decode(db, Codec(db))
    return res, scenario, params


def test_every_recorded_frame_decodes_and_passes_e2e(demo):
    res, _, _ = demo
    rec = res.recording
    assert rec.undecodable == 0
    assert rec.e2e_errors == {}
    assert {
        "CANEST_STATE",
        "CANEST_STIFFNESS",
        "CANEST_STATUS",
        "SIM_TRUTH_STATE",
        "IMU_YAW_RATE",
    } <= set(rec.columns)
    assert res.service.counters.frames_rejected == 0


@pytest.mark.parametrize(
    "name, cycle", [("CANEST_STATE", 0.01), ("CANEST_STIFFNESS", 0.1), ("CANEST_STATUS", 0.1)]
)
def test_outputs_at_their_dbc_cycle_time(demo, name, cycle):
    res, _, _ = demo
    t = res.recording.columns[name]["t"]
    assert len(t) == pytest.approx(DURATION / cycle, abs=1)
    assert np.allclose(np.diff(t), cycle, atol=1e-6)


def test_bus_adds_only_quantization_to_simulate(demo, config):
    res, scenario, params = demo
    svc = res.service
    est_params = replace(config.params, dt=svc.dt)
    sim_p = replace(params, dt=svc.dt)
    trace = simulate(scenario, make_estimator(svc.estimator.name, est_params), sim_p, seed=3)
    rep_sim = metrics.report(trace, svc.estimator.name, "realistic", "paper", est_params)
    rep_bus = report_from_recording(
        res.recording,
        scenario,
        svc.estimator.name,
        "realistic",
        "paper",
        est_params,
        None,
        svc.counters.steps,
        {},
    )
    (s_sim,), (s_bus,) = rep_sim["segments"], rep_bus["segments"]
    # CF/CR frames carry 0.1 N/deg; the inputs' LSBs perturb the estimate a little more.
    assert s_bus["cf_est"] == pytest.approx(s_sim["cf_est"], rel=5e-3)
    assert s_bus["cr_est"] == pytest.approx(s_sim["cr_est"], rel=5e-3)
    assert rep_bus["vy_rms"] == pytest.approx(rep_sim["vy_rms"], abs=1e-3)
    assert rep_bus["r_rms"] == pytest.approx(rep_sim["r_rms"], abs=2e-4)


def test_status_frame_reports_estimator_and_validity(demo):
    res, _, _ = demo
    st = res.recording.columns["CANEST_STATUS"]
    assert set(st["ESTIMATOR"]) == {2.0}  # ekf in the DBC's value table
    assert st["VY_VALID"][-1] == 1.0 and st["R_VALID"][-1] == 1.0
    assert st["YAW_STALE"].max() == 0.0


def test_live_loop_on_virtual_bus_marks_stale_inputs_and_stops(config):
    """GIVEN the live loop with no input frames, THEN it keeps sending status frames that say
    every input is stale and v_y/r invalid, and it stops when asked."""
    svc = Service.from_config(config)
    stop = threading.Event()
    kw = {"interface": "virtual", "channel": "test-live", "receive_own_messages": False}
    with can.Bus(**kw) as svc_bus, can.Bus(**kw) as listener:
        th = threading.Thread(target=run_live, args=(svc, svc_bus, stop))
        th.start()
        time.sleep(0.5)
        stop.set()
        th.join(2.0)
        assert not th.is_alive()
        frames = []
        while (m := listener.recv(timeout=0.0)) is not None:
            frames.append(m)
    db = load_dbc(config.dbc.path)
    status = [
        db.decode_message(m.arbitration_id, m.data)
        for m in frames
        if m.arbitration_id == db.get_message_by_name("CANEST_STATUS").frame_id
    ]
    assert len(status) >= 3
    assert all(s["YAW_STALE"] == 1 and s["VY_VALID"] == 0 for s in status)
    state = [m for m in frames if m.arbitration_id == 0x300]
    assert 30 <= len(state) <= 70  # ~100 Hz for 0.5 s


def test_a_vanished_interface_is_reopened_with_back_off_and_the_loop_resumes(config, caplog):
    svc = Service.from_config(config)
    gone = FlakyBus(recv_errors=[down("ENODEV")])
    fresh = FlakyBus()
    attempts = []

    def reopen():
        attempts.append(time.monotonic())
        if len(attempts) < 3:
            raise OSError(19, "No such device")
        return fresh

    with caplog.at_level("INFO", logger="canest.live"):
        last = run_live(svc, gone, threading.Event(), duration=1.5, reopen=reopen)
    assert gone.shut and last is fresh and not fresh.shut
    assert svc.counters.bus_reopens == 1 and len(attempts) == 3
    gaps = np.diff(attempts)
    assert gaps[0] == pytest.approx(0.1, abs=0.05) and gaps[1] == pytest.approx(0.2, abs=0.05)
    assert len(fresh.sent) > 50  # it sends again on the new bus
    assert caplog.text.count("cannot reopen the bus") == 1
    assert "bus reopened after 3 attempts" in caplog.text


class _TimedBus(FlakyBus):
    """Returns each (after_s, message) once `after_s` has passed since its first receive."""

    def __init__(self, timed):
        super().__init__()
        self.timed = list(timed)
        self.t0: float | None = None

    def recv(self, timeout=None):
        if self.t0 is None:
            self.t0 = time.monotonic()
        if self.timed and time.monotonic() - self.t0 >= self.timed[0][0]:
            return self.timed.pop(0)[1]
        time.sleep(min(timeout or 0.0, 0.005))
        return None


def _bus_off(klass=0x40):
    return can.Message(arbitration_id=klass, is_error_frame=True, data=bytes(8))


def _input_messages(config, ticks):
    car = _Car(config)
    return [
        can.Message(arbitration_id=i, data=d, is_extended_id=False)
        for _ in range(ticks)
        for i, d in car.emu.tick()[1]
    ]


def test_a_lasting_bus_off_is_logged_once_and_the_bus_reopened(config, caplog, monkeypatch):
    """GIVEN a controller that reports bus-off (three error frames) and then nothing, WHEN
    it lasts BUSOFF_REOPEN_S[0], THEN the loop logs it once, keeps stepping (status frames go
    on), reopens the bus and, frames coming again on the new bus, ends the episode."""
    import canest.live.loop as loop

    monkeypatch.setattr(loop, "BUSOFF_REOPEN_S", (0.3, 10.0))
    svc = Service.from_config(config)
    off = FlakyBus(frames=[_bus_off()] * 3)
    fresh = FlakyBus(frames=_input_messages(config, 5))
    with caplog.at_level("INFO", logger="canest.live"):
        last = run_live(svc, off, threading.Event(), duration=0.8, reopen=lambda: fresh)
    c = svc.counters
    assert c.bus_off == 3 and c.error_frames == 3
    assert c.bus_reopens == 1 and last is fresh and off.shut
    assert caplog.text.count("reports bus-off") == 1
    assert "bus-off for 0." in caplog.text  # the reason of the reopen
    assert "frames received again" in caplog.text
    assert len(off.sent) >= 20 and len(fresh.sent) >= 20  # stepping went on throughout


def test_a_bus_off_ends_with_the_next_frame_and_a_restart_postpones_the_reopen(
    config, caplog, monkeypatch
):
    """GIVEN a bus-off, then the controller's restart (CAN_ERR_RESTARTED, e.g. restart-ms)
    before BUSOFF_REOPEN_S[0] and frames after it, THEN the bus is not reopened (the kernel
    recovered it) and the episode ends with the first frame."""
    import canest.live.loop as loop

    monkeypatch.setattr(loop, "BUSOFF_REOPEN_S", (0.5,))
    svc = Service.from_config(config)
    inputs = _input_messages(config, 3)
    bus = _TimedBus([(0.0, _bus_off()), (0.3, _bus_off(0x100))] + [(0.6, m) for m in inputs])
    reopened = []
    with caplog.at_level("INFO", logger="canest.live"):
        run_live(
            svc,
            bus,
            threading.Event(),
            duration=1.0,
            reopen=lambda: reopened.append(1) or FlakyBus(),
        )
    c = svc.counters
    assert c.bus_off == 1 and c.error_frames == 2 and c.frames_rx == len(inputs)
    assert not reopened and c.bus_reopens == 0
    assert caplog.text.count("reports bus-off") == 1
    assert "frames received again" in caplog.text
