"""dbc/canest.dbc: loads strictly, carries what every frame needs, mirrors the status bits."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database

from canest.config import ESTIMATOR_NAMES
from canest.core.status import InputHealth, Status
from canest.frames import default_dbc_path
from canest.frames.codec import Codec
from canest.frames.e2e import derive_data_ids, parse_data_ids

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "canest.dbc"
NODES = {"VEHICLE", "CANEST", "SIM"}

# name: (frame ID, cycle ms, sender, {signal: (start, length, signed, scale, unit)})
EXPECTED: dict[str, tuple[int, int, str, dict[str, tuple[int, int, bool, float, str | None]]]] = {
    "IMU_YAW_RATE": (0x0A0, 10, "VEHICLE", {"YAW_RATE": (16, 16, True, 0.005, "deg/s")}),
    "IMU_ACCEL_Y": (0x0A1, 10, "VEHICLE", {"ACCEL_Y": (16, 16, True, 0.001, "m/s2")}),
    "VEHICLE_SPEED": (0x0A2, 10, "VEHICLE", {"SPEED": (16, 16, True, 0.01, "m/s")}),
    "STEERING_ANGLE": (0x0A3, 10, "VEHICLE", {"STEER_WHEEL_ANGLE": (16, 18, True, 0.01, "deg")}),
    "CANEST_STATE": (
        0x300,
        10,
        "CANEST",
        {
            "VY": (16, 16, True, 0.0005, "m/s"),
            "YAW_RATE": (32, 16, True, 0.0001, "rad/s"),
            "VY_STD": (48, 8, False, 0.005, "m/s"),
            "YAW_RATE_STD": (56, 8, False, 0.0005, "rad/s"),
        },
    ),
    "CANEST_STIFFNESS": (
        0x301,
        100,
        "CANEST",
        {
            "CF": (12, 16, False, 0.1, "N/deg"),
            "CR": (28, 16, False, 0.1, "N/deg"),
            "CF_STD": (44, 10, False, 1, "N/deg"),
            "CR_STD": (54, 10, False, 1, "N/deg"),
        },
    ),
    "CANEST_STATUS": (
        0x302,
        100,
        "CANEST",
        {
            "ESTIMATOR": (12, 4, False, 1, None),
            "FRAMES_REJECTED": (40, 13, False, 1, "frames"),
            "REJECT_REASON": (53, 3, False, 1, None),
        },
    ),
    "CANEST_GRIP": (
        0x303,
        100,
        "CANEST",
        {"MU": (16, 10, False, 0.002, None), "MU_STD": (26, 8, False, 0.002, None)},
    ),
    "CANEST_HANDLING": (
        0x304,
        100,
        "CANEST",
        {
            "K_US": (12, 13, True, 0.004, "deg/g"),
            "K_US_STD": (25, 8, False, 0.01, "deg/g"),
            "V_CHAR": (33, 10, False, 0.25, "m/s"),
            "V_CHAR_STD": (43, 7, False, 0.5, "m/s"),
            "IZ_M": (50, 9, False, 0.01, "m2"),
            "IZ_M_STD": (59, 5, False, 0.02, "m2"),
        },
    ),
    "SIM_TRUTH_STATE": (
        0x310,
        10,
        "SIM",
        {"VY": (16, 16, True, 0.0005, "m/s"), "YAW_RATE": (32, 16, True, 0.0001, "rad/s")},
    ),
    "SIM_TRUTH_STIFFNESS": (
        0x311,
        100,
        "SIM",
        {"CF": (12, 16, False, 0.1, "N/deg"), "CR": (28, 16, False, 0.1, "N/deg")},
    ),
}


@pytest.fixture(scope="module")
def db() -> Database:
    loaded = cantools.database.load_file(str(DBC), strict=True)
    assert isinstance(loaded, Database)
    return loaded


def test_the_packaged_default_is_the_same_file_as_the_repo_dbc() -> None:
    packaged = ROOT / "canest" / "data" / "canest.dbc"
    assert packaged.is_symlink()
    assert packaged.samefile(DBC)
    assert default_dbc_path().samefile(DBC)


def test_messages_ids_cycle_times_and_senders_are_as_specified(db: Database) -> None:
    assert {m.name for m in db.messages} == set(EXPECTED)
    assert {n.name for n in db.nodes} == NODES
    for name, (frame_id, cycle, sender, signals) in EXPECTED.items():
        m = db.get_message_by_name(name)
        assert (m.frame_id, m.cycle_time, m.senders) == (frame_id, cycle, [sender]), name
        for sig, (start, length, signed, scale, unit) in signals.items():
            s = m.get_signal_by_name(sig)
            assert (s.start, s.length, s.is_signed, s.scale, s.unit) == (
                start,
                length,
                signed,
                scale,
                unit,
            ), f"{name}.{sig}"


def test_every_message_is_classic_standard_8_bytes_commented_with_nodes(
    db: Database,
) -> None:
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame and not m.is_fd, m.name
        assert m.frame_id < 0x800
        assert m.comment, m.name
        assert m.cycle_time and m.cycle_time > 0, m.name
        assert set(m.senders) <= NODES and m.senders, m.name


def test_every_signal_is_intel_commented_within_its_raw_range(db: Database) -> None:
    for m in db.messages:
        for s in m.signals:
            where = f"{m.name}.{s.name}"
            assert s.byte_order == "little_endian", where
            assert s.comment, where
            assert set(s.receivers) <= NODES, where
            assert s.minimum is not None and s.maximum is not None, where
            raw_lo = -(1 << (s.length - 1)) if s.is_signed else 0
            raw_hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            assert math.isclose(s.minimum, raw_lo * s.scale + s.offset, abs_tol=1e-9), where
            assert math.isclose(s.maximum, raw_hi * s.scale + s.offset, abs_tol=1e-9), where
            if s.scale != 1:  # a scaled signal is a physical quantity: it has a unit
                assert s.unit or s.name in ("NIS_AY", "MU", "MU_STD"), where  # dimensionless


def test_every_message_is_e2e_profile2_with_its_derived_data_ids(db: Database) -> None:
    lists = {}
    for m in db.messages:
        assert m.dbc is not None
        attrs = m.dbc.attributes
        assert attrs["E2E_Profile"].value == "P02", m.name
        ids = parse_data_ids(str(attrs["E2E_DataIDList"].value))
        assert ids == derive_data_ids(m.frame_id), m.name
        crc, counter = m.get_signal_by_name("CRC"), m.get_signal_by_name("COUNTER")
        assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4), m.name
        lists[m.name] = ids
    # no two messages share a data ID at the same counter: a frame under another ID fails
    names = list(lists)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert all(x != y for x, y in zip(lists[a], lists[b], strict=True)), (a, b)


def test_status_signals_mirror_the_status_bits_one_to_one(db: Database) -> None:
    m = db.get_message_by_name("CANEST_STATUS")
    flags = {s.name: s for s in m.signals if s.length == 1}
    mirrored = {}
    for group, base in ((Status, 16), (InputHealth, 32)):
        for member in group:
            assert member.name is not None
            s = flags.get(member.name)
            assert s is not None, f"no signal for {group.__name__}.{member.name}"
            assert s.start == base + member.value.bit_length() - 1, member.name
            mirrored[member.name] = s
    assert set(flags) == set(mirrored), "status signals that are no Status/InputHealth bit"
    # so the status word can be read whole: bytes 2-3 = Status, byte 4 = InputHealth
    assert max(Status).value < 1 << 16 and max(InputHealth).value < 1 << 8


def test_estimator_value_table_is_the_configurable_estimators(db: Database) -> None:
    choices = db.get_message_by_name("CANEST_STATUS").get_signal_by_name("ESTIMATOR").choices
    assert choices is not None
    assert {int(k): str(v) for k, v in choices.items()} == dict(enumerate(ESTIMATOR_NAMES))


def test_the_codec_compiles_every_message(db: Database) -> None:
    codec = Codec(db)
    assert len(codec) == len(db.messages)
    assert all(c.e2e is not None and c.cycle_time_s for c in codec)


# --- hostile DBC files (issue 12) ----------------------------------------------------------------


def test_an_infinite_signal_range_is_a_dbc_error_naming_the_signal(tmp_path: Path) -> None:
    """Item 9: GIVEN a DBC whose signal has [-1e999|1e999] (infinite), THEN a DbcError naming
    the signal, not an OverflowError traceback from the generated encoder."""
    from canest.errors import DbcError
    from canest.frames.codec import load_dbc

    text = DBC.read_text().replace("[-16.384|16.3835]", "[-1e999|1e999]", 1)
    assert text != DBC.read_text()
    p = tmp_path / "inf.dbc"
    p.write_text(text)
    with pytest.raises(DbcError, match=r"CANEST_STATE\.VY: expected a finite \[minimum\|maximum\]"):
        Codec(load_dbc(p))


def test_a_dbc_parse_error_says_where_without_quoting_the_file(tmp_path: Path) -> None:
    """Item 10: GIVEN dbc.path naming a file that is no DBC (a password file), THEN the error
    gives its line and column, never its content."""
    from canest.errors import DbcError
    from canest.frames.codec import load_dbc

    p = tmp_path / "shadow"
    p.write_text("root:$6$very.secret.hash:19000:0:99999:7:::\ndaemon:*:19000:0:99999:7:::\n")
    with pytest.raises(DbcError) as info:
        load_dbc(p)
    text = str(info.value)
    assert "line 1, column" in text and "secret" not in text and "daemon" not in text, text
