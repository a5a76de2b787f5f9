"""`canest check`: the mapping check catches a wrong sign, unit or steering ratio, and stays
quiet on a correct mapping, of canest's own DBC and of a foreign (VW-MQB-like) one whose
messages carry opendbc's CHECKSUM and COUNTER, checked by configuration (`integrity:`).

The logs are the emulator's (`canest emulate --log`), the foreign one re-encoded from it.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path

import cantools
import pytest

from canest.cli import main
from canest.config import Config, load_config
from canest.frames.codec import Codec, load_dbc
from canest.frames.integrity import build
from canest.mapcheck import Finding, check_log
from canest.replay import replay

FOREIGN_DBC = """VERSION ""
NS_ :
BS_:
BU_: Gateway XXX
BO_ 257 ESP_02: 8 Gateway
 SG_ CHECKSUM : 0|8@1+ (1,0) [0|255] "" XXX
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" XXX
 SG_ ESP_Gierrate : 16|14@1+ (0.01,0) [0|163.83] "deg/s" XXX
 SG_ ESP_VZ_Gierrate : 30|1@1+ (1,0) [0|1] "" XXX
 SG_ ESP_Querbeschleunigung : 32|8@1+ (0.01,-1.27) [-1.27|1.27] "g" XXX
 SG_ ESP_V_Signal : 48|16@1+ (0.01,0) [0|655.32] "km/h" XXX
BO_ 134 LWI_01: 8 Gateway
 SG_ CHECKSUM : 0|8@1+ (1,0) [0|255] "" XXX
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" XXX
 SG_ LWI_Lenkradwinkel : 16|13@1+ (0.1,0) [0|800] "deg" XXX
 SG_ LWI_VZ_Lenkradwinkel : 29|1@1+ (1,0) [0|1] "" XXX
"""
ESP_02_IDS = (
    0x0A,
    0x41,
    0x88,
    0x1C,
    0x3F,
    0x65,
    0x72,
    0xC3,
    0x9D,
    0x27,
    0xB0,
    0x58,
    0xE4,
    0x11,
    0xD6,
    0x93,
)  # made up: a message of our own
FOREIGN_YAML = """dbc: {vehicle: foreign.dbc, require_protection: true}
inputs:
  yaw_rate: {message: ESP_02, signal: ESP_Gierrate, unit: deg/s, sign_signal: ESP_VZ_Gierrate}
  ay: {message: ESP_02, signal: ESP_Querbeschleunigung, unit: g}
  vx: {message: ESP_02, signal: ESP_V_Signal, unit: km/h}
  steer: {message: LWI_01, signal: LWI_Lenkradwinkel, unit: deg,
          sign_signal: LWI_VZ_Lenkradwinkel, steering_ratio: 16}
integrity:
  ESP_02: {kind: vw_mqb, data_id: [IDS]}
  LWI_01: {kind: vw_mqb, data_id: 0x86}
""".replace("IDS", ", ".join(f"0x{d:02X}" for d in ESP_02_IDS))


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 s of test1 (a sine on the steering wheel at speed) from the emulator, canest's DBC."""
    path = tmp_path_factory.mktemp("check") / "test1.log"
    assert (
        main(
            ["emulate", "--log", str(path), "--duration", "30", "--scenario", "test1", "--no-truth"]
        )
        == 0
    )
    return path


def with_inputs(config: Config, **changes: dict[str, object]) -> Config:
    inputs = config.inputs
    for name, fields in changes.items():
        inputs = replace(inputs, **{name: replace(getattr(inputs, name), **fields)})
    return replace(config, inputs=inputs)


def keys(findings: list[Finding]) -> dict[str, str]:
    return {f.key: f.value for f in findings}


def test_a_correct_mapping_gives_no_finding(drive: Path) -> None:
    report = check_log(load_config(), drive)
    assert report.findings == []
    assert report.stats["ay_per_vx_r"] == pytest.approx(1.0, abs=0.1)
    assert report.stats["steering_ratio_estimate"] == pytest.approx(16.0, rel=0.2)


@pytest.mark.parametrize(
    ("change", "key", "value"),
    [
        ({"ay": {"sign": -1.0}}, "inputs.ay.sign", "1"),
        ({"steer": {"sign": -1.0}}, "inputs.steer.sign", "1"),
        ({"yaw_rate": {"sign": -1.0}}, "inputs.yaw_rate.sign", "1"),
        ({"yaw_rate": {"unit": "rad/s"}}, "inputs.yaw_rate.unit", "deg/s"),  # deg/s as rad/s
        ({"vx": {"unit": "km/h"}}, "inputs.vx.unit", "m/s"),  # m/s given as km/h
        ({"ay": {"unit": "g"}}, "inputs.ay.unit", "m/s2"),
        ({"steer": {"steering_ratio": 32.0}}, "inputs.steer.steering_ratio", None),
        ({"steer": {"steering_ratio": 8.0}}, "inputs.steer.steering_ratio", None),
    ],
)
def test_each_mapping_mistake_is_found_with_its_key_and_value(
    drive: Path, change: dict[str, dict[str, object]], key: str, value: str | None
) -> None:
    report = check_log(with_inputs(load_config(), **change), drive)
    found = keys(report.findings)
    assert list(found) == [key]  # that one, and nothing else
    if value is not None:
        assert found[key] == value
    else:  # the ratio: the estimate, within 20 % of the true 16
        assert float(found[key]) == pytest.approx(16.0, rel=0.2)


def test_replay_points_to_canest_check_when_the_same_signs_show(drive: Path) -> None:
    config = with_inputs(load_config(), yaw_rate={"unit": "rad/s"})
    result = replay(config, drive)
    assert result.mapping_findings and "inputs.yaw_rate.unit: deg/s" in result.mapping_findings[0]
    from canest.replay import format_summary

    text = format_summary(result)
    assert "canest check" in text
    assert "canest check" not in format_summary(replay(load_config(), drive))


def test_the_check_command_exits_1_with_findings_and_0_without(
    drive: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("inputs:\n  yaw_rate: {unit: rad/s}\n")
    assert main(["check", str(drive), "--config", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "finding" in out and "inputs.yaw_rate.unit: deg/s" in out
    assert main(["check", str(drive)]) == 0
    assert "no finding" in capsys.readouterr().out


# --- a foreign DBC: VW-MQB-like messages, sign-magnitude signals, g and km/h ------------------


def foreign_log(
    drive: Path, folder: Path, corrupt: float = 0.0, stale_sign: float = 0.0
) -> tuple[Path, int]:
    """The drive re-encoded into FOREIGN_DBC's ESP_02 and LWI_01 with their CRCs and counters;
    `corrupt` of the ESP_02 frames with a flipped CRC byte, `stale_sign` with the yaw sign bit
    flipped under the old CRC. Returns the log and how many frames were spoiled."""
    (folder / "foreign.dbc").write_text(FOREIGN_DBC)
    (folder / "foreign.yaml").write_text(FOREIGN_YAML)
    own = Codec(
        load_dbc(load_config().dbc.path),
        ["IMU_YAW_RATE", "IMU_ACCEL_Y", "VEHICLE_SPEED", "STEERING_ANGLE"],
    )
    db = cantools.database.load_string(FOREIGN_DBC, database_format="dbc")
    esp, lwi = db.get_message_by_name("ESP_02"), db.get_message_by_name("LWI_01")
    from canest.frames.integrity import IntegritySpec

    p_esp = build(IntegritySpec("vw_mqb", data_ids=ESP_02_IDS), esp, "ESP_02")
    p_lwi = build(IntegritySpec("vw_mqb", data_ids=(0x86,)), lwi, "LWI_01")
    rng = random.Random(7)
    latest: dict[str, float] = {}
    lines = []
    spoiled = 0
    n_esp = n_lwi = 0
    for line in drive.read_text().splitlines():
        stamp, _, frame = line.split()
        fid, _, hexdata = frame.partition("#")
        c = own.by_frame_id.get(int(fid, 16))
        if c is None:
            continue
        values = c.decode(bytes.fromhex(hexdata))
        latest.update(values)
        if c.name == "VEHICLE_SPEED" and "YAW_RATE" in latest and "ACCEL_Y" in latest:
            yaw = latest["YAW_RATE"]
            data = esp.encode(
                {
                    "CHECKSUM": 0,
                    "COUNTER": 0,
                    "ESP_Gierrate": min(abs(yaw), 163),
                    "ESP_VZ_Gierrate": 1 if yaw < 0 else 0,
                    "ESP_Querbeschleunigung": max(-1.27, min(1.27, latest["ACCEL_Y"] / 9.80665)),
                    "ESP_V_Signal": latest["SPEED"] * 3.6,
                }
            )
            data = bytearray(p_esp.protect(data, n_esp))
            n_esp += 1
            if rng.random() < corrupt:
                data[0] ^= 0x24
                spoiled += 1
            elif rng.random() < stale_sign and abs(yaw) > 0.5:
                data[3] ^= 0x40  # ESP_VZ_Gierrate (bit 30), the CRC left as it was
                spoiled += 1
            lines.append(f"{stamp} can0 101#{bytes(data).hex().upper()}")
        if c.name == "STEERING_ANGLE":
            sw = values["STEER_WHEEL_ANGLE"]
            data = lwi.encode(
                {
                    "CHECKSUM": 0,
                    "COUNTER": 0,
                    "LWI_Lenkradwinkel": min(abs(sw), 800),
                    "LWI_VZ_Lenkradwinkel": 1 if sw < 0 else 0,
                }
            )
            lines.append(f"{stamp} can0 086#{p_lwi.protect(data, n_lwi).hex().upper()}")
            n_lwi += 1
    log = folder / "foreign.log"
    log.write_text("\n".join(lines) + "\n")
    return log, spoiled


def test_a_correct_foreign_mapping_is_quiet_and_every_crc_checks(
    drive: Path, tmp_path: Path
) -> None:
    log, _ = foreign_log(drive, tmp_path)
    config = load_config(tmp_path / "foreign.yaml")
    report = check_log(config, log)
    assert report.findings == []
    assert report.stats["ay_per_vx_r"] == pytest.approx(1.0, abs=0.15)
    result = replay(config, log)
    assert result.frames_rejected == 0 and result.mapping_findings == []
    assert {m["message"]: m["protection"] for m in result.messages} == {
        "ESP_02": "VW MQB CRC8 (E2E profile 2) + 4-bit alive counter",
        "LWI_01": "VW MQB CRC8 (E2E profile 2) + 4-bit alive counter",
    }


def test_foreign_frames_with_a_bad_crc_or_a_stale_one_are_all_rejected(
    drive: Path, tmp_path: Path
) -> None:
    # GIVEN 1 % of ESP_02 frames with a flipped CRC byte and 1 % with the yaw sign bit flipped
    # under the old CRC (the VW case)
    log, spoiled = foreign_log(drive, tmp_path, corrupt=0.01, stale_sign=0.01)
    assert spoiled > 30
    result = replay(load_config(tmp_path / "foreign.yaml"), log)
    # THEN each one is rejected as a bad CRC, on ESP_02, and the breakdown adds up
    esp = next(m for m in result.messages if m["message"] == "ESP_02")
    assert esp["rejected"] == {"crc": spoiled}
    assert esp["accepted"] + spoiled == esp["frames"]
    assert result.frames_rejected == sum(result.rejected_by.values()) == spoiled
    assert not math.isnan(result.stats.ranges()["r"][0])


def test_a_message_slower_than_its_cycle_time_and_a_constant_signal_are_found(
    drive: Path, tmp_path: Path
) -> None:
    # GIVEN the drive with every other STEERING_ANGLE frame gone (20 ms, the DBC says 10 ms)
    lines = drive.read_text().splitlines()
    kept, n = [], 0
    for line in lines:
        if " 0A3#" in line:
            n += 1
            if n % 2:
                continue
        kept.append(line)
    slow = tmp_path / "slow.log"
    slow.write_text("\n".join(kept) + "\n")
    found = keys(check_log(load_config(), slow).findings)
    assert list(found) == ["timeouts.steer"]
    assert float(found["timeouts.steer"]) == pytest.approx(0.1, rel=0.05)  # 5 × 20 ms
    # AND a_y mapped onto a signal that never changes (its quality flag)
    flag = with_inputs(load_config(), ay={"signals": ("ACCEL_Y_QF",), "invalid_signal": None})
    found = keys(check_log(flag, drive).findings)
    assert "inputs.ay.signal" in found
