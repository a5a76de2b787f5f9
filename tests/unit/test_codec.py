"""The compiled codec agrees with cantools bit for bit, clamps and flags, and applies E2E."""

from __future__ import annotations

import math
import os
import random
from pathlib import Path

import cantools
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc
from cantools.database.can import Database, Message

from canest.errors import DbcError
from canest.frames.codec import Codec, MessageCodec, SignalLayout, load_dbc

DBC = Path(__file__).resolve().parents[2] / "dbc" / "canest.dbc"

# A vehicle-style DBC: Motorola signals (Toyota's steering sensor), offsets, a negative scale, a
# DBC range wider than the raw field (A), no range (B), an integer scale with an offset (C).
VEHICLE_DBC = """VERSION ""
NS_ :
BS_:
BU_: CAR
BO_ 37 STEER_ANGLE_SENSOR: 8 CAR
 SG_ STEER_ANGLE : 3|12@0- (1.5,0) [-1500|1500] "deg" Vector__XXX
 SG_ STEER_FRACTION : 39|4@0- (0.1,0) [-0.7|0.7] "deg" Vector__XXX
 SG_ STEER_RATE : 35|12@0- (1,0) [-2000|2000] "deg/s" Vector__XXX
BO_ 180 SPEED: 8 CAR
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" Vector__XXX
 SG_ CHECKSUM : 63|8@0+ (1,0) [0|255] "" Vector__XXX
 SG_ SPEED : 47|16@0+ (0.01,-67.67) [0|250] "km/h" Vector__XXX
BO_ 100 MIXED: 6 CAR
 SG_ A : 0|12@1- (-0.05,10) [-200|300] "x" Vector__XXX
 SG_ B : 23|10@0+ (0.5,-3) [0|0] "" Vector__XXX
 SG_ C : 40|7@1+ (3,1) [1|382] "" Vector__XXX
"""


def from_text(text: str) -> Database:
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


@pytest.fixture(scope="module")
def own_db() -> Database:
    return load_dbc(DBC)


@pytest.fixture(scope="module")
def vehicle_db() -> Database:
    return from_text(VEHICLE_DBC)


def all_messages(own_db: Database, vehicle_db: Database) -> list[Message]:
    return [*own_db.messages, *vehicle_db.messages]


def encodable_range(s: SignalLayout) -> tuple[float, float]:
    """The values that encode without clamping: the DBC range ∩ the raw field's range."""
    p1, p2 = s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset
    return max(s.minimum, min(p1, p2)), min(s.maximum, max(p1, p2))


def random_value(rng: random.Random, s: SignalLayout) -> float:
    lo, hi = encodable_range(s)
    kind = rng.random()
    if kind < 0.15:
        return rng.choice((lo, hi))
    if kind < 0.5:  # on the grid, or exactly half-way between two steps (rounding ties)
        k = rng.randint(s.raw_min, s.raw_max) + (0.5 if rng.random() < 0.5 else 0.0)
        v = k * s.scale + s.offset
        return v if lo <= v <= hi else lo
    return rng.uniform(lo, hi)


def cantools_encode(msg: Message, values: dict[str, float]) -> bytes:
    full = {s.name: 0 for s in msg.signals} | values
    return bytes(msg.encode(full, scaling=True, strict=True, padding=False))


def test_encode_equals_cantools_bit_for_bit_for_every_message(
    own_db: Database,
    vehicle_db: Database,
) -> None:
    rng = random.Random(1)
    for msg in all_messages(own_db, vehicle_db):
        codec = MessageCodec(msg)
        for _ in range(1500):
            values = [random_value(rng, s) for s in codec.layouts]
            ours, clamped = codec.encode(values)
            expected = cantools_encode(msg, dict(zip(codec.signal_names, values, strict=True)))
            assert clamped == 0, (msg.name, values)
            assert ours == expected, (msg.name, values)


def test_decode_equals_cantools_for_random_payloads_of_every_message(
    own_db: Database,
    vehicle_db: Database,
) -> None:
    rng = random.Random(2)
    for msg in all_messages(own_db, vehicle_db):
        codec = MessageCodec(msg)
        for _ in range(1500):
            data = rng.randbytes(msg.length)
            theirs = msg.decode(data, decode_choices=False, scaling=True)
            assert codec.decode(data) == theirs, (msg.name, data.hex())


def test_decode_into_writes_signal_names_in_order_and_rejects_a_wrong_length(
    own_db: Database,
) -> None:
    codec = Codec(own_db)["CANEST_STATE"]
    assert codec.signal_names == ("VY", "YAW_RATE", "VY_STD", "YAW_RATE_STD")
    payload, _ = codec.encode([-1.25, 0.5, 0.02, 0.001])
    out = codec.new_buffer()
    assert codec.decode_into(payload, out) is True
    assert out == pytest.approx([-1.25, 0.5, 0.02, 0.001])
    before = list(out)
    assert codec.decode_into(payload[:7], out) is False
    assert codec.decode_into(payload + b"\x00", out) is False
    assert out == before
    with pytest.raises(ValueError, match="expected 8 bytes, got 7"):
        codec.decode(payload[:7])


def test_an_out_of_range_value_is_clamped_to_the_dbc_range_and_flagged(own_db: Database) -> None:
    codec = Codec(own_db)["CANEST_STATE"]
    msg = own_db.get_message_by_name("CANEST_STATE")
    vy, r = codec.signal("VY"), codec.signal("YAW_RATE")
    payload, clamped = codec.encode([20.0, -0.1, 0.0, 0.0])
    assert clamped == 0b01
    assert payload == cantools_encode(
        msg, {"VY": vy.maximum, "YAW_RATE": -0.1, "VY_STD": 0.0, "YAW_RATE_STD": 0.0}
    )
    payload, clamped = codec.encode([0.3, -9.0, 0.0, 0.0])
    assert clamped == 0b10
    assert codec.decode(payload)["YAW_RATE"] == r.minimum
    _, clamped = codec.encode([vy.maximum, r.minimum, 0.0, 0.0])  # the bounds are not clamped
    assert clamped == 0


def test_non_finite_values_encode_to_the_bounds_or_zero_and_are_flagged(own_db: Database) -> None:
    codec = Codec(own_db)["CANEST_STIFFNESS"]  # CF, CR, CF_STD, CR_STD, all >= 0
    payload, clamped = codec.encode([math.nan, math.inf, -math.inf, 5.0])
    assert clamped == 0b0111
    decoded = codec.decode(payload)
    assert decoded["CF"] == 0.0 and decoded["CR"] == 6553.5 and decoded["CF_STD"] == 0.0
    assert decoded["CR_STD"] == 5.0


def test_a_dbc_range_wider_than_the_raw_field_saturates_the_raw_value(vehicle_db: Database) -> None:
    codec = MessageCodec(vehicle_db.get_message_by_name("MIXED"))
    a = codec.signal("A")
    assert a.needs_raw_saturation()
    for value, expected in ((250.0, 112.4), (-150.0, -92.35)):  # scale −0.05, offset 10
        payload, clamped = codec.encode([value, 0.0, 1.0])
        assert clamped == 0b001
        assert codec.decode(payload)["A"] == pytest.approx(expected)


def test_a_subset_codec_decodes_only_its_signals(vehicle_db: Database) -> None:
    msg = vehicle_db.get_message_by_name("STEER_ANGLE_SENSOR")
    codec = MessageCodec(msg, ["STEER_FRACTION", "STEER_ANGLE"])
    data = cantools_encode(msg, {"STEER_ANGLE": -90.0, "STEER_FRACTION": 0.3, "STEER_RATE": 7})
    assert codec.decode(data) == {"STEER_FRACTION": pytest.approx(0.3), "STEER_ANGLE": -90.0}
    with pytest.raises(DbcError, match="did you mean 'STEER_RATE'"):
        MessageCodec(msg, ["STEER_RATES"])


def test_protect_fills_counter_and_crc_like_cantools_and_keeps_byte1_high_nibble(
    own_db: Database,
) -> None:
    codec = Codec(own_db)["CANEST_STATUS"]
    msg = own_db.get_message_by_name("CANEST_STATUS")
    assert codec.e2e is not None
    assert "CRC" not in codec.signal_names and "COUNTER" not in codec.signal_names
    values = [0.0] * len(codec.signal_names)
    values[codec.index("ESTIMATOR")] = 2
    values[codec.index("FRAMES_REJECTED")] = 321
    for counter in range(20):
        frame, clamped = codec.pack(values, counter)
        c = counter % 16
        plain = cantools_encode(msg, {"ESTIMATOR": 2, "FRAMES_REJECTED": 321, "COUNTER": c})
        expected = apply_profile2_crc(plain, codec.e2e.data_ids[c])
        assert expected is not None
        assert frame == bytes(expected) and clamped == 0
        assert frame[1] >> 4 == 2  # ESTIMATOR survives
        decoded = codec.decode(frame)
        assert decoded["COUNTER"] == c and decoded["ESTIMATOR"] == 2
        assert codec.checker().check(frame) <= 2


def test_unprotected_messages_have_no_e2e(vehicle_db: Database) -> None:
    codec = MessageCodec(vehicle_db.get_message_by_name("SPEED"))
    assert codec.e2e is None and "CHECKSUM" in codec.signal_names
    with pytest.raises(DbcError, match="not E2E protected"):
        codec.protect(b"\x00" * 8, 0)


def test_a_p02_message_without_data_ids_or_crc_is_a_dbc_error() -> None:
    text = """VERSION ""
NS_ :
BS_:
BU_: N
BO_ 1 M: 8 N
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ X : 16|8@1+ (1,0) [0|255] "" Vector__XXX
BA_DEF_ BO_ "E2E_Profile" STRING ;
BA_DEF_ BO_ "E2E_DataIDList" STRING ;
BA_ "E2E_Profile" BO_ 1 "P02";
"""
    db = from_text(text)
    with pytest.raises(DbcError, match="E2E_DataIDList"):
        MessageCodec(db.get_message_by_name("M"))
    ids = " ".join(["0x01"] * 16)
    db = from_text(text + f'BA_ "E2E_DataIDList" BO_ 1 "{ids}";\n')
    with pytest.raises(DbcError, match="COUNTER"):
        MessageCodec(db.get_message_by_name("M"))


def test_codec_resolves_names_and_frame_ids_and_names_a_missing_message(own_db: Database) -> None:
    codec = Codec(own_db, ["CANEST_STATE", "IMU_YAW_RATE"])
    assert codec.by_frame_id[0x300] is codec["CANEST_STATE"]
    assert codec["IMU_YAW_RATE"].cycle_time_s == 0.01
    assert "CANEST_STATE" in codec and "CANEST_STATUS" not in codec
    with pytest.raises(DbcError, match="did you mean 'CANEST_STATE'"):
        Codec(own_db, ["CANEST_STATES"])
    with pytest.raises(DbcError, match="expected an existing file"):
        load_dbc(DBC.with_name("missing.dbc"))


def test_generated_source_is_straight_line_code(own_db: Database) -> None:
    src = Codec(own_db)["CANEST_STATUS"].source
    assert "for " not in src and "{" not in src and "dict" not in src


def test_a_dbc_loaded_again_is_the_same_database_and_a_changed_one_is_parsed_afresh(
    tmp_path: Path,
) -> None:
    # GIVEN a DBC file, loaded once
    path = tmp_path / "car.dbc"
    path.write_text(VEHICLE_DBC)
    first = load_dbc(path)
    # WHEN it is loaded again, unchanged: the database kept in the process comes back
    assert load_dbc(path) is first
    # (not across strictness: a strict and a lenient load are kept apart)
    assert load_dbc(path, strict=False) is not first
    # WHEN the file changes, even to the same size and time stamps
    stat = path.stat()
    changed = VEHICLE_DBC.replace("STEER_RATE", "STEER_RATX")
    assert len(changed) == len(VEHICLE_DBC)
    path.write_text(changed)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    # THEN it is parsed afresh: the new signal name, and the old database unchanged
    again = load_dbc(path)
    assert again is not first
    names = {s.name for s in again.get_message_by_name("STEER_ANGLE_SENSOR").signals}
    assert "STEER_RATX" in names and "STEER_RATE" not in names
    assert "STEER_RATE" in {s.name for s in first.get_message_by_name("STEER_ANGLE_SENSOR").signals}


def test_a_dbc_loads_as_cantools_load_file_does_crlf_and_cp1252(tmp_path: Path) -> None:
    # GIVEN a DBC with CRLF line ends and a cp1252 byte in a comment
    path = tmp_path / "crlf.dbc"
    text = VEHICLE_DBC + 'CM_ BO_ 37 "Lenkwinkel \xb0";\n'
    path.write_bytes(text.replace("\n", "\r\n").encode("cp1252"))
    # WHEN canest loads it, and cantools' own load_file
    db = load_dbc(path)
    ref = cantools.database.load_file(str(path), database_format="dbc")
    # THEN the two agree
    assert isinstance(ref, Database)
    assert [m.name for m in db.messages] == [m.name for m in ref.messages]
    assert (
        db.get_message_by_name("STEER_ANGLE_SENSOR").comment
        == ref.get_message_by_name("STEER_ANGLE_SENSOR").comment
        == "Lenkwinkel °"
    )
