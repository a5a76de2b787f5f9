"""canest's DBC through cantools' own command line: `cantools decode` names the signals, their
units and value tables (one cantools process, ~1 s with its start-up; tests/unit/test_dbc.py
checks the DBC itself)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database

from canest.frames.e2e import derive_data_ids, profile2_crc

DBC = Path(__file__).resolve().parents[2] / "dbc" / "canest.dbc"


@pytest.fixture(scope="module")
def db() -> Database:
    loaded = cantools.database.load_file(str(DBC), strict=True)
    assert isinstance(loaded, Database)
    return loaded


def _candump_line(db: Database, name: str, values: dict[str, float], counter: int) -> str:
    """One frame of message `name` (its E2E CRC right) as a candump line."""
    m = db.get_message_by_name(name)
    payload = bytearray(m.encode({"CRC": 0, "COUNTER": counter, **values}))
    payload[0] = profile2_crc(payload, derive_data_ids(m.frame_id)[counter])
    return f"  vcan0  {m.frame_id:03X}   [8]  {' '.join(f'{b:02X}' for b in payload)}\n"


@pytest.fixture(scope="module")
def cantools_decoded(db: Database) -> list[str]:
    """`cantools decode canest.dbc` (one process) of a yaw-rate and a handling frame."""
    lines = [
        _candump_line(db, "IMU_YAW_RATE", {"YAW_RATE_QF": 0, "YAW_RATE": 12.5}, 3),
        _candump_line(
            db,
            "CANEST_HANDLING",
            {
                "K_US": 1.66,
                "K_US_STD": 0.12,
                "V_CHAR": 24.5,
                "V_CHAR_STD": 1.5,
                "IZ_M": 1.62,
                "IZ_M_STD": 0.08,
            },
            5,
        ),
    ]
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DBC)],
        input="".join(lines),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    frames = out.split("  vcan0  ")[1:]  # each input line echoed, then its decoded signals
    assert len(frames) == 2, out
    return frames


def test_cantools_decode_command_prints_named_signals(cantools_decoded: list[str]) -> None:
    out = cantools_decoded[0]
    assert "IMU_YAW_RATE(" in out
    assert "YAW_RATE: 12.5 deg/s" in out and "COUNTER: 3" in out and "valid" in out


def test_cantools_decode_command_prints_the_handling_figures(cantools_decoded: list[str]) -> None:
    out = cantools_decoded[1]
    assert "CANEST_HANDLING(" in out and "K_US: 1.66" in out and "deg/g" in out
    assert "V_CHAR: 24.5 m/s" in out and "IZ_M: 1.62 m2" in out
