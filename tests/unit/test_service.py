"""The service and the emulator on python-can's in-process virtual bus (fast feedback).

GIVEN the emulator and the service in lock-step on a virtual bus, WHEN test1 runs, THEN every
frame decodes with cantools and passes its E2E check, the output frames keep their DBC cycle
times, and the estimates equal those of `canest simulate` with the same settings up to the
DBC's quantization.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest

from canest.commands._bus import sim_params
from canest.config import load_config
from canest.core.estimator import make_estimator
from canest.demo import report_from_recording, run_lockstep
from canest.frames.codec import Codec, load_dbc
from canest.service import Service, run_live
from canest.sim import metrics
from canest.sim.run import simulate
from canest.sim.scenarios import get_scenario

DURATION = 10.0


@pytest.fixture(scope="module")
def config():
    return load_config()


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
    assert {"CANEST_STATE", "CANEST_STIFFNESS", "CANEST_STATUS", "SIM_TRUTH_STATE",
            "IMU_YAW_RATE"} <= set(rec.columns)
    assert res.service.counters.frames_rejected == 0


@pytest.mark.parametrize("name, cycle", [("CANEST_STATE", 0.01), ("CANEST_STIFFNESS", 0.1),
                                         ("CANEST_STATUS", 0.1)])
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
    rep_bus = report_from_recording(res.recording, scenario, svc.estimator.name, "realistic",
                                    "paper", est_params, None, svc.counters.steps, {})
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
    svc = Service(config)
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
    status = [db.decode_message(m.arbitration_id, m.data) for m in frames
              if m.arbitration_id == db.get_message_by_name("CANEST_STATUS").frame_id]
    assert len(status) >= 3
    assert all(s["YAW_STALE"] == 1 and s["VY_VALID"] == 0 for s in status)
    state = [m for m in frames if m.arbitration_id == 0x300]
    assert 30 <= len(state) <= 70  # ~100 Hz for 0.5 s
