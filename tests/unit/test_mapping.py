"""Vehicle signals -> the estimator's four SI inputs: units, sign, ratio, flags, E2E, staleness."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database
from helpers.mapping import fed

from canest.checks import REASON_SHIFT, Reject
from canest.core.status import InputHealth
from canest.errors import ConfigError
from canest.frames.codec import Codec, load_dbc
from canest.frames.e2e import AliveCounter
from canest.frames.mapping import (
    AY,
    G0,
    STEER,
    VX,
    YAW_RATE,
    InputMapper,
    InputSpec,
    InputSpecs,
)

DBC = Path(__file__).resolve().parents[2] / "dbc" / "canest.dbc"
DEG = math.pi / 180.0

# Toyota-like: steering angle = STEER_ANGLE + STEER_FRACTION (Motorola), speed in km/h, no E2E.
VEHICLE_DBC = """VERSION ""
NS_ :
BS_:
BU_: CAR
BO_ 37 STEER_ANGLE_SENSOR: 8 CAR
 SG_ STEER_ANGLE : 3|12@0- (1.5,0) [-1500|1500] "deg" Vector__XXX
 SG_ STEER_FRACTION : 39|4@0- (0.1,0) [-0.7|0.7] "deg" Vector__XXX
BO_ 36 KINEMATICS: 8 CAR
 SG_ YAW_RATE : 1|10@0+ (1,-512) [-512|511] "deg/s" Vector__XXX
 SG_ ACCEL_Y : 33|10@0+ (0.002,-1.024) [-1.024|1.022] "g" Vector__XXX
 SG_ ACC_FAULT : 48|1@1+ (1,0) [0|1] "" Vector__XXX
BO_ 170 WHEEL_SPEEDS: 8 CAR
 SG_ WHEEL_SPEED_FR : 7|16@0+ (0.01,-67.67) [0|250] "km/h" Vector__XXX
 SG_ WHEEL_SPEED_FL : 23|16@0+ (0.01,-67.67) [0|250] "km/h" Vector__XXX
 SG_ WHEEL_SPEED_RR : 39|16@0+ (0.01,-67.67) [0|250] "km/h" Vector__XXX
 SG_ WHEEL_SPEED_RL : 55|16@0+ (0.01,-67.67) [0|250] "km/h" Vector__XXX
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ 37 30;
"""

VEHICLE_SPECS = InputSpecs(
    yaw_rate=InputSpec("KINEMATICS", ("YAW_RATE",), "deg/s", sign=-1.0),
    ay=InputSpec("KINEMATICS", ("ACCEL_Y",), "g", invalid_signal="ACC_FAULT"),
    vx=InputSpec(
        "WHEEL_SPEEDS",
        ("WHEEL_SPEED_FR", "WHEEL_SPEED_FL", "WHEEL_SPEED_RR", "WHEEL_SPEED_RL"),
        "km/h",
        combine="mean",
    ),
    steer=InputSpec(
        "STEER_ANGLE_SENSOR", ("STEER_ANGLE", "STEER_FRACTION"), "deg", steering_ratio=14.0
    ),
)


@pytest.fixture(scope="module")
def db() -> Database:
    return load_dbc(DBC)


@pytest.fixture(scope="module")
def vehicle_db() -> Database:
    vdb = cantools.database.load_string(VEHICLE_DBC, database_format="dbc")
    assert isinstance(vdb, Database)
    return vdb


class Sender:
    """Encodes and E2E-protects canest input frames as the vehicle would."""

    def __init__(self, db: Database) -> None:
        self.codec = Codec(db)
        self.counters: dict[str, AliveCounter] = {}

    def frame(
        self, name: str, value: float, qf: int = 0, counter: int | None = None
    ) -> tuple[int, bytes]:
        c = self.codec[name]
        if counter is None:
            counter = self.counters.setdefault(name, AliveCounter()).next()
        data, _ = c.pack([qf, value], counter)  # [<X>_QF, <X>] in signal order
        return c.frame_id, data


def test_canest_inputs_map_to_si_units_with_the_steering_ratio(db: Database) -> None:
    m = fed(db, InputSpecs())
    s = Sender(db)
    assert m.feed(*s.frame("IMU_YAW_RATE", 20.0), t=1.0) == 1 << YAW_RATE
    assert m.feed(*s.frame("IMU_ACCEL_Y", -3.5), t=1.001) == 1 << AY
    assert m.feed(*s.frame("VEHICLE_SPEED", -4.2), t=1.002) == 1 << VX
    assert m.feed(*s.frame("STEERING_ANGLE", 160.0), t=1.003) == 1 << STEER
    assert m.value == pytest.approx([20.0 * DEG, -3.5, -4.2, 160.0 * DEG / 16.0], rel=1e-12)
    assert m.stamp == [1.0, 1.001, 1.002, 1.003]
    assert m.health(1.01) == 0


def test_before_any_frame_values_are_nan_and_every_input_is_stale(db: Database) -> None:
    m = fed(db, InputSpecs())
    assert all(math.isnan(v) for v in m.value)
    stale = InputHealth.YAW_STALE | InputHealth.AY_STALE | InputHealth.VX_STALE
    assert m.health(0.0) == stale | InputHealth.STEER_STALE


def test_an_input_goes_stale_after_five_cycles_unless_the_timeout_is_set(db: Database) -> None:
    m = fed(db, InputSpecs())
    assert m.timeouts == pytest.approx((0.05,) * 4)  # 5 × 10 ms
    s = Sender(db)
    for name in ("IMU_YAW_RATE", "IMU_ACCEL_Y", "VEHICLE_SPEED", "STEERING_ANGLE"):
        m.feed(*s.frame(name, 1.0), t=0.0)
    m.feed(*s.frame("IMU_YAW_RATE", 1.0), t=0.04)
    assert (m.health(0.05) & 0x0F) == 0
    stale = InputHealth.AY_STALE | InputHealth.VX_STALE | InputHealth.STEER_STALE
    assert (m.health(0.06) & 0x0F) == stale
    assert (m.health(0.0901) & 0x0F) == 0b1111
    m2 = fed(db, InputSpecs(), timeouts=[None, 0.2, None, None])
    assert m2.timeouts == pytest.approx((0.05, 0.2, 0.05, 0.05))


def test_a_sample_flagged_invalid_is_not_used_and_sets_the_fault_bit_until_a_valid_one(
    db: Database,
) -> None:
    m = fed(db, InputSpecs())
    s = Sender(db)
    m.feed(*s.frame("IMU_YAW_RATE", 10.0), t=0.0)
    assert m.feed(*s.frame("IMU_YAW_RATE", 99.0, qf=1), t=0.01) == 0
    assert m.value[YAW_RATE] == pytest.approx(10.0 * DEG)
    assert m.stamp[YAW_RATE] == 0.0
    assert m.flagged == InputHealth.YAW_FAULT
    assert m.health(0.02) & InputHealth.YAW_FAULT
    m.feed(*s.frame("IMU_YAW_RATE", 11.0), t=0.02)
    assert m.flagged == 0 and m.value[YAW_RATE] == pytest.approx(11.0 * DEG)


def test_frames_failing_e2e_or_length_are_rejected_saying_why(db: Database) -> None:
    m = fed(db, InputSpecs())
    s = Sender(db)
    fid, good = s.frame("VEHICLE_SPEED", 12.0, counter=0)
    assert m.feed(fid, good, t=0.0) == 1 << VX
    corrupt = bytearray(s.frame("VEHICLE_SPEED", 30.0, counter=1)[1])
    corrupt[3] ^= 0x01

    def why(got: int) -> Reject:
        return Reject(got >> REASON_SHIFT)

    assert why(m.feed(fid, bytes(corrupt), t=0.01)) == Reject.CRC
    assert why(m.feed(fid, good, t=0.02)) == Reject.REPEATED  # counter 0 again
    assert (
        why(m.feed(fid, s.frame("VEHICLE_SPEED", 30.0, counter=9)[1], t=0.03))
        == Reject.WRONG_SEQUENCE
    )  # a jump
    assert why(m.feed(fid, good[:6], t=0.04)) == Reject.DLC
    assert m.value[VX] == pytest.approx(12.0) and m.stamp[VX] == 0.0
    assert m.feed(fid, s.frame("VEHICLE_SPEED", 31.0, counter=10)[1], t=0.05) == 1 << VX
    assert m.feed(0x7FF, good, t=0.06) == 0  # a frame nobody maps: accepted, nothing taken


def test_e2e_can_be_switched_off(db: Database) -> None:
    m = fed(db, InputSpecs(), check_e2e=False)
    s = Sender(db)
    fid, data = s.frame("VEHICLE_SPEED", 12.0, counter=0)
    assert m.feed(fid, data, 0.0) and m.feed(fid, data, 0.01)  # repeated: accepted


def test_a_vehicle_dbc_maps_sums_means_signs_and_units(vehicle_db: Database) -> None:
    m = fed(vehicle_db, VEHICLE_SPECS)
    kin = vehicle_db.get_message_by_name("KINEMATICS")
    data = kin.encode({"YAW_RATE": 12, "ACCEL_Y": 0.25, "ACC_FAULT": 0})
    assert m.feed(kin.frame_id, data, 0.5) == (1 << YAW_RATE) | (1 << AY)  # one frame, two inputs
    assert m.value[YAW_RATE] == pytest.approx(-12 * DEG)
    assert m.value[AY] == pytest.approx(0.25 * G0)
    steer = vehicle_db.get_message_by_name("STEER_ANGLE_SENSOR")
    m.feed(steer.frame_id, steer.encode({"STEER_ANGLE": -30.0, "STEER_FRACTION": -0.6}), 0.5)
    assert m.value[STEER] == pytest.approx(-30.6 * DEG / 14.0)
    wheels = vehicle_db.get_message_by_name("WHEEL_SPEEDS")
    speeds = {
        "WHEEL_SPEED_FR": 36.0,
        "WHEEL_SPEED_FL": 36.5,
        "WHEEL_SPEED_RR": 35.5,
        "WHEEL_SPEED_RL": 36.0,
    }
    m.feed(wheels.frame_id, wheels.encode(speeds), 0.5)
    assert m.value[VX] == pytest.approx(10.0)  # 36 km/h
    # timeouts: 5 × 30 ms where the DBC gives a cycle time, else the default 0.1 s
    assert m.timeouts[STEER] == pytest.approx(0.15) and m.timeouts[YAW_RATE] == 0.1
    fault = kin.encode({"YAW_RATE": 3, "ACCEL_Y": 0.0, "ACC_FAULT": 1})
    assert m.feed(kin.frame_id, fault, 0.6) == 1 << YAW_RATE  # ay flagged, yaw still fed
    assert m.flagged == InputHealth.AY_FAULT


def test_steering_ratio_one_means_a_front_wheel_angle(vehicle_db: Database) -> None:
    specs = replace(
        VEHICLE_SPECS,
        steer=replace(VEHICLE_SPECS.steer, steering_ratio=1.0, signals=("STEER_ANGLE",)),
    )
    m = fed(vehicle_db, specs)
    steer = vehicle_db.get_message_by_name("STEER_ANGLE_SENSOR")
    m.feed(steer.frame_id, steer.encode({"STEER_ANGLE": 3.0, "STEER_FRACTION": 0.0}), 0.0)
    assert m.value[STEER] == pytest.approx(3.0 * DEG)


def test_a_missing_message_or_signal_names_the_config_key(vehicle_db: Database) -> None:
    bad = replace(VEHICLE_SPECS, yaw_rate=InputSpec("KINEMATIC", ("YAW_RATE",), "deg/s"))
    msg = r"'inputs\.yaw_rate\.message'.*did you mean 'KINEMATICS'"
    with pytest.raises(ConfigError, match=msg):
        InputMapper(vehicle_db, bad)
    bad = replace(
        VEHICLE_SPECS, steer=replace(VEHICLE_SPECS.steer, signals=("STEER_ANGLE", "STEER_FRACTON"))
    )
    with pytest.raises(ConfigError, match=r"'inputs\.steer\.signal'.*'STEER_FRACTON'"):
        InputMapper(vehicle_db, bad)
    bad = replace(VEHICLE_SPECS, ay=replace(VEHICLE_SPECS.ay, invalid_signal="ACC_FLT"))
    with pytest.raises(ConfigError, match=r"'inputs\.ay\.invalid_signal'"):
        InputMapper(vehicle_db, bad)


def test_mapped_frame_ids_are_exposed_for_bus_filters(db: Database) -> None:
    m = InputMapper(db, InputSpecs())
    assert m.frame_ids == {0x0A0, 0x0A1, 0x0A2, 0x0A3}
