"""A real car: 60 s of a Toyota RAV4 2018 on the highway (comma2k19), replayed with the packaged
`toyota-rav4-2018` profile. The data is found in ../shared/data/rav4 (beside the clone) or
$CANEST_RAV4_DIR; see that folder's README for what the log holds. Where it is absent the tests
skip, except under `CI=true`: CI has the data beside its clone, so there a missing folder fails.

What a real log can check without a ground truth: every frame decodes (none rejected), the
inputs are never stale, nothing goes non-finite, v_y stays small on a highway, the yaw-rate
estimate follows the measured one less its bias, and the stiffness is learned only while the
drive excites it (on a highway: rarely).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from canest.core.status import InputHealth, Status
from canest.frames.mapping import InputSpec
from canest.replay import ReplayResult, replay
from canest.vehicles import load_vehicle_config

DATA = Path(
    os.environ.get("CANEST_RAV4_DIR")
    or Path(__file__).resolve().parents[2].parent / "shared" / "data" / "rav4"
)
LOG = DATA / "rav4_2018-08-02_seg40.log.gz"
DBC = DATA / "toyota_2017.dbc"

_HAVE_DATA = LOG.is_file() and DBC.is_file()
if not _HAVE_DATA and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    # CI runs with ../shared beside the clone: a missing data folder is a broken set-up, not a
    # reason to skip the only real-car tests.
    pytest.fail(f"CI=true and the RAV4 data is missing from {DATA}", pytrace=False)
pytestmark = pytest.mark.skipif(not _HAVE_DATA, reason=f"RAV4 data not found in {DATA}")

DEG = math.pi / 180.0


def smooth(x: np.ndarray, seconds: float, dt: float) -> np.ndarray:
    n = max(1, round(seconds / dt))
    return np.convolve(x, np.ones(n) / n, mode="valid")


@pytest.fixture(scope="module")
def result() -> ReplayResult:
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC)
    return replay(config, LOG)


def test_every_frame_is_read_and_none_of_the_mapped_ones_is_rejected(result: ReplayResult) -> None:
    # 53,800 frames; the mapping reads KINEMATICS (0x24), STEER_ANGLE_SENSOR (0x25) at ~89 Hz
    # and SPEED (0xB4) at ~42 Hz. Every frame has its DBC length (the conversion padded them)
    # and its Toyota checksum right (the profile checks all three): nothing is rejected.
    assert result.frames_read == 53_800 and result.frames_skipped == 0
    assert result.mapped_by_id == {0x24: 4974, 0x25: 4974, 0xB4: 2487}
    assert result.frames_rejected == 0
    assert result.span_s == pytest.approx(60.0, abs=0.1)
    assert [
        (m["message"], m["protection"], m["accepted"], m["rejected"]) for m in result.messages
    ] == [
        ("KINEMATICS", "Toyota checksum", 4974, {}),
        ("STEER_ANGLE_SENSOR", "Toyota checksum", 4974, {}),
        ("SPEED", "Toyota checksum", 2487, {}),
    ]


def test_a_flipped_byte_in_a_mapped_frame_fails_its_toyota_checksum(tmp_path: Path) -> None:
    # GIVEN the log's first 20 s with one byte flipped in each of three mapped frames (one per
    # message) and one in an unmapped frame
    import gzip

    with gzip.open(LOG, "rt") as f:
        lines = f.read().splitlines()[:18_000]
    flipped = {"024": 0, "025": 0, "0B4": 0, "260": 0}
    for k, line in enumerate(lines):
        head, _, frame = line.rpartition(" ")
        fid, _, data = frame.partition("#")
        if fid in flipped and not flipped[fid] and k > 5000:
            b = bytearray.fromhex(data)
            b[2] ^= 0x10
            lines[k] = f"{head} {fid}#{b.hex().upper()}"
            flipped[fid] = 1
    assert all(flipped.values())
    log = tmp_path / "flipped.log"
    log.write_text("\n".join(lines) + "\n")
    # WHEN it is replayed with the profile
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC)
    res = replay(config, log)
    # THEN exactly the three mapped ones are rejected, each on its message, as bad checksums
    assert res.frames_rejected == 3 and res.rejected_by["crc"] == 3
    assert all(m["rejected"] == {"crc": 1} for m in res.messages)
    assert all(m["accepted"] + 1 == m["frames"] for m in res.messages)


def test_inputs_are_never_stale_and_nothing_goes_non_finite(result: ReplayResult) -> None:
    tr = result.trace
    assert result.summary()["non_finite"] == 0
    stale = int(
        InputHealth.YAW_STALE
        | InputHealth.AY_STALE
        | InputHealth.VX_STALE
        | InputHealth.STEER_STALE
    )
    assert tr.health[0] & stale and not np.any(tr.health[1:] & stale)  # first step: no frame yet
    assert not np.any(tr.status & int(Status.INPUT_INVALID | Status.SPEED_LOW))
    # The only faults are the service's stuck check on the yaw rate (see the next test)
    faults = int(InputHealth.AY_FAULT | InputHealth.VX_FAULT | InputHealth.STEER_FAULT)
    assert not np.any(tr.health & faults)
    if np.any(tr.health & int(InputHealth.YAW_FAULT)):
        assert result.input_checks["stuck"][0] > 0


def test_a_healthy_car_has_healthy_inputs_and_valid_states(result: ReplayResult) -> None:
    tr = result.trace
    assert np.all(tr.health[1:] == 0)
    assert tr.fraction(int(Status.VY_VALID | Status.R_VALID)) > 0.9


def test_the_mapped_inputs_have_the_readme_ranges_and_signs(result: ReplayResult) -> None:
    tr = result.trace
    r, ay, vx, delta = tr.yaw_rate[1:], tr.ay[1:], tr.vx[1:], tr.delta[1:]
    assert -2.3 * DEG < r.min() < -2.2 * DEG and 0.4 * DEG < r.max() < 0.45 * DEG
    assert 29.0 / 3.6 < vx.min() < 31.0 / 3.6 and 72.0 / 3.6 < vx.max() < 74.0 / 3.6
    sw = delta * 16.88 / DEG  # the steering-wheel angle
    assert -4.7 < sw.min() < -4.4 and 2.4 < sw.max() < 3.1
    assert ay.min() > -1.5 and ay.max() < 1.5
    # With the profile's signs a_y agrees with V·r (1 s smoothing), and r with the steering
    dt = result.dt
    assert np.corrcoef(smooth(ay, 1.0, dt), smooth(vx * r, 1.0, dt))[0, 1] > 0.75
    assert np.corrcoef(smooth(delta, 1.0, dt), smooth(r, 1.0, dt))[0, 1] > 0.75


def test_the_mapped_steering_predicts_the_measured_yaw_rate(result: ReplayResult) -> None:
    # The mapping's steering ratio, units and signs checked against physics: the neutral-steer
    # kinematic yaw rate V·δ/L (lf = lr) follows the measured one (1 s smoothing).
    tr = result.trace
    late = tr.t > 5.0
    dt = result.dt
    kinematic = tr.vx * tr.delta / 2.65
    corr = np.corrcoef(smooth(kinematic[late], 1.0, dt), smooth(tr.yaw_rate[late], 1.0, dt))
    assert corr[0, 1] > 0.85


def test_v_y_is_small_and_the_yaw_rate_bias_is_the_readme_one(result: ReplayResult) -> None:
    tr = result.trace
    late = tr.t > 5.0
    assert np.max(np.abs(tr.vy)) < 0.5  # m/s, highway: the car barely slips
    # The measured yaw rate carries a bias of about −0.3 deg/s (README); the estimate does not
    bias = float(np.mean(tr.yaw_rate[late] - tr.r[late]))
    assert -0.6 * DEG < bias < -0.1 * DEG


def test_r_tracks_the_measured_yaw_rate(result: ReplayResult) -> None:
    tr = result.trace
    late = tr.t > 5.0
    dt = result.dt
    corr = np.corrcoef(smooth(tr.r[late], 1.0, dt), smooth(tr.yaw_rate[late], 1.0, dt))[0, 1]
    assert corr > 0.9


def test_stiffness_is_learned_only_while_excited_and_stays_in_its_bounds(
    result: ReplayResult,
) -> None:
    tr = result.trace
    status = tr.status
    excited = (status & int(Status.EXCITED)) != 0
    learning = (status & int(Status.LEARNING)) != 0
    # A highway: excited a minority of the time, and learning never without excitation
    assert 0.0 < np.mean(excited) < 0.5
    # the EXCITED bit is the excitation after the step, LEARNING used the one before it
    assert not np.any(learning[1:] & ~excited[1:] & ~excited[:-1])
    # Valid stiffness only after some learning
    valid = (status & int(Status.CF_VALID | Status.CR_VALID)) != 0
    first_learning = int(np.argmax(learning))
    assert not np.any(valid[:first_learning])
    ekf = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC).params.ekf
    for c in (tr.cf, tr.cr):
        assert np.all((c >= ekf.c_lower - 1e-9) & (c <= ekf.c_upper + 1e-9))


def test_speed_from_the_wheel_speed_mean_agrees_with_the_speed_signal(result: ReplayResult) -> None:
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC)
    wheels = ("WHEEL_SPEED_FL", "WHEEL_SPEED_FR", "WHEEL_SPEED_RL", "WHEEL_SPEED_RR")
    vx = InputSpec(
        "WHEEL_SPEEDS",
        wheels,
        "km/h",
        combine="mean",
        invalid_signal=tuple(f"{w}_FAULT" for w in wheels),
    )
    res = replay(replace(config, inputs=replace(config.inputs, vx=vx)), LOG)
    assert res.frames_rejected == 0
    assert not np.any(res.trace.health[1:] & int(InputHealth.VX_FAULT | InputHealth.VX_STALE))
    assert res.mapped_by_id[0xAA] == 4974
    # The wheels read 2 % below the SPEED signal (tire radius vs speedometer calibration);
    # the two agree within 2 % around that 99 % of the time (wheel slip at ~38 s aside).
    ratio = res.trace.vx[50:] / result.trace.vx[50:]
    median = float(np.median(ratio))
    assert 0.96 < median < 1.0
    assert np.percentile(np.abs(ratio - median), 99) < 0.02


def test_the_toyota_dbc_loads_non_strictly_with_a_warning_when_strict_is_unset(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from canest.frames.mapping import load_vehicle_dbc

    with caplog.at_level(logging.WARNING, logger="canest.frames.mapping"):
        db = load_vehicle_dbc(DBC)
    assert db.get_message_by_name("KINEMATICS").frame_id == 0x24
    assert "PCS_HUD" in caplog.text and "strict=False" in caplog.text


def test_the_block_path_gives_the_per_frame_results_on_the_real_log(result: ReplayResult) -> None:
    # Two inputs in one message (KINEMATICS: yaw rate and a_y, each the other's stuck
    # reference), no E2E, a coarsely quantized yaw rate: the trace is the per-frame one.
    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC)
    exact = replay(config, LOG, exact=True)
    assert result.method == "vectorised" and exact.method == "exact"
    for col in result.trace.COLUMNS:
        np.testing.assert_array_equal(
            getattr(result.trace, col), getattr(exact.trace, col), err_msg=col, strict=True
        )
    assert result.input_checks == exact.input_checks


def test_the_mapping_check_is_quiet_on_the_profile_and_finds_km_h_read_as_m_s() -> None:
    # GIVEN the packaged profile on its real log: `canest check` finds nothing
    from canest.mapcheck import check_log

    config = load_vehicle_config(vehicle="toyota-rav4-2018", vehicle_dbc=DBC)
    report = check_log(config, LOG)
    assert report.findings == []
    assert report.stats["ay_per_vx_r"] > 0.7  # a_y ≈ V_x·r was tested (8 s of turns)
    assert 12.0 < report.stats["steering_ratio_estimate"] < 22.0
    # WHEN SPEED (km/h) is declared m/s, THEN the check says so, naming the key and value
    wrong = replace(config, inputs=replace(config.inputs, vx=replace(config.inputs.vx, unit="m/s")))
    found = {f.key: f.value for f in check_log(wrong, LOG).findings}
    assert found == {"inputs.vx.unit": "km/h"}
