"""Other cars' DBC conventions, each a configuration key: Motorola, sign-magnitude, g, km/h, mph,
negative scale factors, quality bits (lists, qualifier values, "not available" codes), wheel
speed means, strict DBC loading with its fallback, inputs at different rates."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import cantools
import pytest
from cantools.database.can import Database
from helpers.mapping import fed

from canest.config import parse_config
from canest.core.status import InputHealth
from canest.errors import ConfigError, DbcError
from canest.frames.mapping import (
    AY,
    G0,
    STEER,
    VX,
    YAW_RATE,
    InputMapper,
    InputSpec,
    InputSpecs,
    load_vehicle_dbc,
)
from canest.service import Service

DEG = math.pi / 180.0

# A "foreign" car: every signal Motorola (big-endian), yaw rate with a negative scale factor and
# a 2-bit qualifier, a_y in g with a fault bit, steering in sign-magnitude with a "valid" bit
# (1 = valid), speed in km/h with 0xFFFF = "not available", wheel speeds in mph.
FOREIGN_DBC = """VERSION ""
NS_ :
BS_:
BU_: CAR
BO_ 256 YAW_ACC: 8 CAR
 SG_ YAW_RATE : 7|16@0- (-0.01,0) [-300|300] "deg/s" Vector__XXX
 SG_ ACCEL_Y : 23|16@0- (0.0001,0) [-3|3] "g" Vector__XXX
 SG_ YAW_QUALIFIER : 39|2@0+ (1,0) [0|3] "" Vector__XXX
 SG_ AY_FAULT : 37|1@0+ (1,0) [0|1] "" Vector__XXX
BO_ 257 STEER: 8 CAR
 SG_ STEER_MAG : 7|15@0+ (0.1,0) [0|3276.7] "deg" Vector__XXX
 SG_ STEER_SIGN : 8|1@0+ (1,0) [0|1] "" Vector__XXX
 SG_ STEER_VALID : 23|1@0+ (1,0) [0|1] "" Vector__XXX
BO_ 258 SPEED: 8 CAR
 SG_ SPEED_KPH : 7|16@0+ (0.01,0) [0|655.35] "km/h" Vector__XXX
BO_ 259 WHEELS: 8 CAR
 SG_ WHL_FL : 7|16@0+ (0.01,0) [0|655.35] "mph" Vector__XXX
 SG_ WHL_FR : 23|16@0+ (0.01,0) [0|655.35] "mph" Vector__XXX
 SG_ WHL_RL : 39|16@0+ (0.01,0) [0|655.35] "mph" Vector__XXX
 SG_ WHL_RR : 55|16@0+ (0.01,0) [0|655.35] "mph" Vector__XXX
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ 256 12;
BA_ "GenMsgCycleTime" BO_ 258 24;
"""

# The same mapping as YAML sees it (a configuration change only, no code).
FOREIGN_INPUTS: dict[str, Any] = {
    "yaw_rate": {
        "message": "YAW_ACC",
        "signal": "YAW_RATE",
        "unit": "deg/s",
        "invalid_signal": "YAW_QUALIFIER",
        "invalid_values": [2, 3],
    },
    "ay": {"message": "YAW_ACC", "signal": "ACCEL_Y", "unit": "g", "invalid_signal": "AY_FAULT"},
    "vx": {
        "message": "SPEED",
        "signal": "SPEED_KPH",
        "unit": "km/h",
        "invalid_signal": "SPEED_KPH",
        "invalid_values": 655.35,
    },
    "steer": {
        "message": "STEER",
        "signal": "STEER_MAG",
        "sign_signal": "STEER_SIGN",
        "unit": "deg",
        "steering_ratio": 15.0,
        "invalid_signal": "STEER_VALID",
        "invalid_values": [0],
    },
}


@pytest.fixture(scope="module")
def db() -> Database:
    d = cantools.database.load_string(FOREIGN_DBC, database_format="dbc", strict=True)
    assert isinstance(d, Database)
    return d


def specs_from_yaml(inputs: dict[str, Any]) -> InputSpecs:
    return parse_config({"inputs": inputs}).inputs


def encode(db: Database, name: str, **values: float) -> tuple[int, bytes]:
    msg = db.get_message_by_name(name)
    full = {s.name: 0 for s in msg.signals}
    full.update(values)
    return msg.frame_id, bytes(msg.encode(full, strict=False))


def test_motorola_signals_with_a_negative_scale_and_g_decode_to_si(db: Database) -> None:
    # GIVEN yaw rate raw = value / −0.01 (big-endian) and a_y in g
    m = fed(db, specs_from_yaml(FOREIGN_INPUTS))
    fid, data = encode(db, "YAW_ACC", YAW_RATE=12.34, ACCEL_Y=-0.25)
    # the raw field holds −1234: the negative scale is what makes the value positive
    assert int.from_bytes(data[0:2], "big", signed=True) == -1234
    # WHEN the frame is fed THEN both inputs update from the one frame, in SI units
    assert m.feed(fid, data, 1.0) == (1 << YAW_RATE) | (1 << AY)
    assert m.value[YAW_RATE] == pytest.approx(12.34 * DEG, rel=1e-12)
    assert m.value[AY] == pytest.approx(-0.25 * G0, rel=1e-12)


@pytest.mark.parametrize("angle", [123.4, -123.4, 0.0, -0.1, 3276.7, -3276.7])
def test_sign_magnitude_steering_is_negative_while_the_sign_bit_is_set(
    db: Database, angle: float
) -> None:
    m = fed(db, specs_from_yaml(FOREIGN_INPUTS))
    fid, data = encode(db, "STEER", STEER_MAG=abs(angle), STEER_SIGN=int(angle < 0), STEER_VALID=1)
    assert m.feed(fid, data, 0.0) == 1 << STEER
    assert m.value[STEER] == pytest.approx(angle * DEG / 15.0, rel=1e-12, abs=1e-15)


def test_a_valid_bit_of_0_invalidates_through_invalid_values(db: Database) -> None:
    m = fed(db, specs_from_yaml(FOREIGN_INPUTS))
    m.feed(*encode(db, "STEER", STEER_MAG=10.0, STEER_SIGN=1, STEER_VALID=1), 0.0)
    assert m.feed(*encode(db, "STEER", STEER_MAG=99.0, STEER_VALID=0), 0.01) == 0
    assert m.value[STEER] == pytest.approx(-10.0 * DEG / 15.0)
    assert m.flagged == InputHealth.STEER_FAULT and m.stamp[STEER] == 0.0


@pytest.mark.parametrize(("qualifier", "valid"), [(0, True), (1, True), (2, False), (3, False)])
def test_a_qualifier_invalidates_only_at_its_listed_values(
    db: Database, qualifier: int, valid: bool
) -> None:
    m = fed(db, specs_from_yaml(FOREIGN_INPUTS))
    got = m.feed(*encode(db, "YAW_ACC", YAW_RATE=5.0, YAW_QUALIFIER=qualifier), 0.0)
    assert bool(got & (1 << YAW_RATE)) is valid
    assert bool(m.flagged & InputHealth.YAW_FAULT) is not valid
    assert got & (1 << AY)  # a_y in the same frame has its own flag


def test_a_not_available_code_of_the_value_signal_itself_invalidates(db: Database) -> None:
    m = fed(db, specs_from_yaml(FOREIGN_INPUTS))
    assert m.feed(*encode(db, "SPEED", SPEED_KPH=72.0), 0.0) == 1 << VX
    assert m.value[VX] == pytest.approx(20.0)
    assert m.feed(*encode(db, "SPEED", SPEED_KPH=655.35), 0.01) == 0  # raw 0xFFFF
    assert m.flagged == InputHealth.VX_FAULT and m.value[VX] == pytest.approx(20.0)
    assert m.feed(*encode(db, "SPEED", SPEED_KPH=655.34), 0.02) == 1 << VX  # one LSB below


def test_a_list_of_fault_bits_invalidates_on_any_and_wheel_speeds_average_in_mph(
    db: Database,
) -> None:
    # Wheel speeds in mph, averaged; each wheel's "fault" is its 0xFFFF code here.
    wheels = ["WHL_FL", "WHL_FR", "WHL_RL", "WHL_RR"]
    inputs = {
        **FOREIGN_INPUTS,
        "vx": {
            "message": "WHEELS",
            "signal": wheels,
            "combine": "mean",
            "unit": "mph",
            "invalid_signal": wheels,
            "invalid_values": [655.35],
        },
    }
    m = fed(db, specs_from_yaml(inputs))
    assert (
        m.feed(*encode(db, "WHEELS", WHL_FL=30.0, WHL_FR=31.0, WHL_RL=29.0, WHL_RR=30.0), 0.0)
        == 1 << VX
    )
    assert m.value[VX] == pytest.approx(30.0 * 0.44704)
    assert (
        m.feed(*encode(db, "WHEELS", WHL_FL=30.0, WHL_FR=31.0, WHL_RL=655.35, WHL_RR=30.0), 0.01)
        == 0
    )
    assert m.flagged == InputHealth.VX_FAULT


def test_sign_minus_one_flips_and_units_rad_and_m_s_pass_through(db: Database) -> None:
    specs = InputSpecs(
        yaw_rate=InputSpec("YAW_ACC", ("YAW_RATE",), "rad/s", sign=-1.0),
        ay=InputSpec("YAW_ACC", ("ACCEL_Y",), "m/s2", sign=-1.0),
        vx=InputSpec("SPEED", ("SPEED_KPH",), "m/s"),
        steer=InputSpec("STEER", ("STEER_MAG",), "rad", steering_ratio=1.0),
    )
    m = fed(db, specs)
    m.feed(*encode(db, "YAW_ACC", YAW_RATE=0.5, ACCEL_Y=0.125), 0.0)
    m.feed(*encode(db, "SPEED", SPEED_KPH=12.5), 0.0)
    m.feed(*encode(db, "STEER", STEER_MAG=0.3), 0.0)
    assert m.value == pytest.approx([-0.5, -0.125, 12.5, 0.3])


def test_a_list_of_one_invalid_signal_is_the_same_as_the_name() -> None:
    a = specs_from_yaml(
        {"ay": {"message": "M", "signal": "A", "unit": "g", "invalid_signal": ["F"]}}
    )
    b = specs_from_yaml({"ay": {"message": "M", "signal": "A", "unit": "g", "invalid_signal": "F"}})
    assert a == b and a.ay.invalid_signals == ("F",)


@pytest.mark.parametrize(
    ("entry", "key", "needle"),
    [
        ({"invalid_values": [1]}, "inputs.ay.invalid_values", "expected an invalid_signal"),
        ({"invalid_signal": "F", "invalid_values": []}, "inputs.ay.invalid_values", "non-empty"),
        (
            {"invalid_signal": "F", "invalid_values": ["x"]},
            "inputs.ay.invalid_values[0]",
            "finite number",
        ),
        ({"sign_signal": "A"}, "inputs.ay.sign_signal", "other than"),
        ({"invalid_signal": "A"}, "inputs.ay.invalid_values", "values of A that mean invalid"),
        ({"sign_signal": 3}, "inputs.ay.sign_signal", "non-empty string"),
        ({"invalid_signal": []}, "inputs.ay.invalid_signal", "non-empty list"),
        ({"unit": "ft/s2"}, "inputs.ay.unit", "expected one of m/s2, g"),
        ({"sign_sgnal": "S"}, "inputs.ay.sign_sgnal", "did you mean 'sign_signal'"),
    ],
)
def test_bad_mapping_keys_are_config_errors_naming_the_key(
    entry: dict[str, Any], key: str, needle: str
) -> None:
    base = {"message": "M", "signal": "A", "unit": "g"}
    with pytest.raises(ConfigError) as err:
        specs_from_yaml({"ay": {**base, **entry}})
    assert err.value.key == key and needle in str(err.value)


def test_an_unknown_sign_signal_names_the_key_and_the_message_signals(db: Database) -> None:
    inputs = {**FOREIGN_INPUTS, "steer": {**FOREIGN_INPUTS["steer"], "sign_signal": "STEER_SGN"}}
    with pytest.raises(ConfigError) as err:
        InputMapper(db, specs_from_yaml(inputs))
    assert err.value.key == "inputs.steer.sign_signal"
    assert "did you mean 'STEER_SIGN'" in str(err.value)


# --- DBC loading --------------------------------------------------------------------------------

OVERLAPPING = FOREIGN_DBC.replace(
    "BA_DEF_ BO_",
    'BO_ 512 HUD: 8 CAR\n SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n'
    ' SG_ B : 4|8@1+ (1,0) [0|255] "" Vector__XXX\nBA_DEF_ BO_',
    1,
)


def test_a_dbc_that_fails_strict_loading_falls_back_with_a_warning_unless_strict(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "car.dbc"
    path.write_text(OVERLAPPING)
    with caplog.at_level(logging.WARNING, logger="canest.frames.mapping"):
        loaded = load_vehicle_dbc(path)  # dbc.strict unset
    assert loaded.get_message_by_name("HUD") is not None
    assert "overlapping" in caplog.text and "HUD" in caplog.text and "strict=False" in caplog.text
    with pytest.raises(DbcError, match="overlapping"):
        load_vehicle_dbc(path, strict=True)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="canest.frames.mapping"):
        load_vehicle_dbc(path, strict=False)
    assert caplog.text == ""


def test_dbc_strict_is_unset_by_default_and_validated() -> None:
    assert parse_config({}).dbc.strict is None
    assert parse_config({"dbc": {"strict": True}}).dbc.strict is True
    with pytest.raises(ConfigError, match=r"dbc\.strict"):
        parse_config({"dbc": {"strict": "yes"}})


# --- different rates ----------------------------------------------------------------------------


def test_inputs_on_messages_at_83_and_41_hz_are_held_and_never_stale(
    tmp_path: Path, db: Database
) -> None:
    # GIVEN yaw/a_y and steering at 12 ms (83 Hz), speed at 24 ms (41 Hz), timeouts from the
    # DBC's cycle times (5 × 12 ms, 5 × 24 ms; STEER has none: 0.1 s)
    path = tmp_path / "car.dbc"
    path.write_text(OVERLAPPING)
    cfg = parse_config(
        {"dbc": {"vehicle": str(path)}, "estimator": {"dt": 0.01}, "inputs": FOREIGN_INPUTS}
    )
    svc = Service.from_config(cfg)
    svc.phase_lock = False
    assert svc.mapper.timeouts == pytest.approx((0.06, 0.06, 0.12, 0.1))
    sent: list[int] = []
    healths = []
    t = 0.0
    for k in range(400):  # 4.8 s
        t = k * 0.012
        svc.advance(t, lambda fid, data: sent.append(fid))
        healths.append(svc.health)
        svc.receive(*encode(db, "YAW_ACC", YAW_RATE=1.0, ACCEL_Y=0.01), t)
        svc.receive(*encode(db, "STEER", STEER_MAG=10.0, STEER_VALID=1), t + 0.001)
        if k % 2 == 0:
            svc.receive(*encode(db, "SPEED", SPEED_KPH=54.0), t + 0.002)
    # THEN after the first step every step runs with healthy inputs
    assert healths[0] != 0 and all(h == 0 for h in healths[1:])
    assert svc.counters.steps == pytest.approx(t / 0.01, abs=2)
    assert svc.counters.frames_rejected == 0
    assert svc.inputs.value[VX] == pytest.approx(15.0)
