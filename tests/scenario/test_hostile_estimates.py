"""Estimates wrong while flagged valid (issue 12, items 1 and 2): a wrong restored prior, and a
steering fault just as the road changes. Test#1 on the bicycle plant, realistic noise.

Item 1: a restored stiffness is a prior; it must be confirmed by the data before it is called
valid and dropped when the data contradict it. Item 2: raw-maximum steering frames (rejected)
for 2 s from t = 20 s, where the road turns from snow to wet: v_y within 0.05 m/s whenever
VY_VALID is set from 3 s after the fault on (docs/faults.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from canest.config import load_config
from canest.core import status as st
from canest.core.estimator import Learned, make_estimator
from canest.emulator import Emulator
from canest.frames.codec import Codec, load_dbc
from canest.service import Service
from canest.sim.run import sim_params
from canest.sim.scenarios import get_scenario
from canest.sim.vehicle import VehicleSim

# Restored priors that gave v_y errors of 1.6-2.5 m/s while valid, or never re-learned
BAD_PRIORS = [(1000.0, 50.0), (200.0, 200.0), (2000.0, 200.0), (50.0, 4000.0)]


@pytest.mark.parametrize("cf, cr", BAD_PRIORS)
def test_a_wrong_restored_prior_is_never_valid_and_is_relearned(cf: float, cr: float) -> None:
    params = sim_params(0.01, "realistic", False, "exact")
    sc = get_scenario("test1", params.vehicle)
    car = VehicleSim(sc, params, 0.01, 0)
    est = make_estimator("ekf", params)
    est.restore(Learned(cf, cr, (0.01 * cf) ** 2, (0.01 * cr) ** 2))  # claimed certain
    worst = 0.0
    beyond = valid = 0
    for _ in range(car.n):
        s = car.sample()
        word = est.step(s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / sc.steering_ratio)
        if word & st.VY_VALID:
            valid += 1
            err = abs(est.vy - s.vy_true)
            worst = max(worst, err)
            beyond += err > 3.0 * est.std_vy
    assert valid > 0.8 * car.n
    assert worst < 0.05 and beyond == 0
    dry = sc.segments[-1]
    assert est.cf == pytest.approx(dry.cf, rel=0.05) and est.cr == pytest.approx(dry.cr, rel=0.05)


def test_a_steering_fault_at_a_road_change_leaves_v_y_right_while_valid() -> None:
    config = load_config()
    codec = Codec(load_dbc(config.dbc.path))
    params = sim_params(0.01, "realistic", False, "exact")
    emu = Emulator(codec, get_scenario("test1", params.vehicle), params, seed=0, truth=True)
    svc = Service.from_config(config)
    svc.phase_lock = False
    steer = codec["STEERING_ANGLE"]
    top = steer.signal("STEER_WHEEL_ANGLE").maximum
    quality = steer.index("STEER_WHEEL_ANGLE_QF")
    at = steer.index("STEER_WHEEL_ANGLE")
    raw_max = [0.0] * len(steer.signal_names)
    raw_max[at] = top
    raw_max[quality] = 0.0
    truth = codec["SIM_TRUTH_STATE"]
    fault = (20.0, 22.0)
    rows = []
    vy_true = 0.0
    while not emu.done:
        t, frames = emu.tick()
        for fid, data in frames:
            if fid == truth.frame_id:
                vy_true = truth.decode(data)["VY"]  # the truth, from the emulator's frame
                continue
            if fid == steer.frame_id and fault[0] <= t < fault[1]:
                data, _ = steer.pack(raw_max, int(steer.decode(data)["COUNTER"]))
            svc.receive(fid, data, t)
        svc.advance(t, lambda i, d: None)
        rows.append((t, svc.status, svc.estimator.vy, vy_true))
    a = np.array(rows)
    t, word, vy, vy_true = a[:, 0], a[:, 1].astype(int), a[:, 2], a[:, 3]
    assert svc.counters.rejected_by["out_of_range"] > 0.9 * 2.0 / 0.01  # the fault was seen
    late = (t >= fault[1] + 3.0) & ((word & st.VY_VALID) != 0)
    assert late.sum() > 1000
    assert np.abs(vy[late] - vy_true[late]).max() < 0.05
