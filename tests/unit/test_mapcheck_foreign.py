"""`canest check` on the mistakes a user with a foreign car's DBC makes that the a_y ≈ V_x·r
fit alone cannot see: a sign-magnitude signal mapped without its sign bit, a steering angle in
the other angle unit, a wrong integrity scheme or data ID (every frame rejected by the
service), a log that cannot be read; and the config's spellings of units as DBCs write them.

The messages follow opendbc's vw_mqb_2010.dbc (MIT, comma.ai): LWI_01's sign-magnitude
steering angle (LWI_Lenkradwinkel + LWI_VZ_Lenkradwinkel) with its CHECKSUM and COUNTER.
"""

from __future__ import annotations

import gzip
import math
from dataclasses import replace
from pathlib import Path

import cantools
import numpy as np
import pytest

from canest.cli import main
from canest.config import load_config
from canest.errors import CanestError, ConfigError
from canest.frames.integrity import IntegritySpec, build
from canest.mapcheck import check_inputs, check_log
from canest.replay import replay

L = load_config().params.vehicle.lf + load_config().params.vehicle.lr
K_US = math.radians(2.0) / 9.80665  # rad/(m/s²)


def drive(n_s: float = 30.0, hz: float = 50.0) -> tuple[np.ndarray, list[np.ndarray]]:
    """A slalom at 18–22 m/s (left and right turns, 2 m/s² peaks) as mapped SI inputs: r, a_y =
    V·r, V_x, the front-wheel angle L·r/V + K·a_y (kinematic, understeer 2 deg/g)."""
    t = np.arange(0.0, n_s, 1.0 / hz)
    vx = 20.0 + 2.0 * np.sin(2 * math.pi * 0.03 * t)
    r = 0.1 * np.sin(2 * math.pi * 0.2 * t)
    return t, [r, vx * r, vx, L * r / vx + K_US * vx * r]


def findings(config, v):  # type: ignore[no-untyped-def]
    t, _ = drive()
    return {f.key: f for f in check_inputs(config, [t] * 4, v).findings}


def test_a_correct_drive_is_tested_and_quiet() -> None:
    t, v = drive()
    report = check_inputs(load_config(), [t] * 4, v)
    assert report.findings == [] and report.stats["relations_tested"]


@pytest.mark.parametrize("name", ["yaw_rate", "ay", "steer"])
def test_a_magnitude_without_its_sign_bit_is_found(name: str) -> None:
    # GIVEN one lateral input mapped as its magnitude only (the sign bit not mapped)
    _, v = drive()
    i = {"yaw_rate": 0, "ay": 1, "steer": 3}[name]
    v[i] = np.abs(v[i])
    # THEN the one finding names its sign_signal
    got = findings(load_config(), v)
    assert list(got) == [f"inputs.{name}.sign_signal"]
    assert "never negative" in got[f"inputs.{name}.sign_signal"].what


def test_a_drive_turning_one_way_only_says_nothing_of_signs() -> None:
    # a circle (left turns only): a magnitude cannot be told from a signed value
    _, v = drive()
    v = [np.abs(v[0]), np.abs(v[1]), v[2], np.abs(v[3])]
    assert "inputs.yaw_rate.sign_signal" not in findings(load_config(), v)


@pytest.mark.parametrize(
    ("unit", "scale", "want"), [("rad", 180 / math.pi, "deg"), ("deg", math.pi / 180, "rad")]
)
def test_a_steering_angle_in_the_other_angle_unit_is_found(
    unit: str, scale: float, want: str
) -> None:
    config = load_config()
    config = replace(
        config, inputs=replace(config.inputs, steer=replace(config.inputs.steer, unit=unit))
    )
    _, v = drive()
    v[3] = v[3] * scale
    got = findings(config, v)
    assert list(got) == ["inputs.steer.unit"] and got["inputs.steer.unit"].value == want


def test_uncorrelated_inputs_are_a_note_and_not_an_ok(capsys: pytest.CaptureFixture[str]) -> None:
    t, v = drive()
    rng = np.random.default_rng(0)
    v[0] = 0.1 * rng.standard_normal(len(t))  # a yaw rate that is no yaw rate
    v[3] = 0.01 * rng.standard_normal(len(t))  # nor a steering angle
    report = check_inputs(load_config(), [t] * 4, v)
    assert not report.stats.get("relations_tested")
    assert any("not judged" in n for n in report.notes)


# --- a foreign DBC's log: integrity and unreadable files ------------------------------------

DBC = """VERSION ""
NS_ :
BS_:
BU_: Gateway_MQB XXX
BO_ 134 LWI_01: 8 Gateway_MQB
 SG_ CHECKSUM : 0|8@1+ (1,0) [0|255] "" XXX
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" XXX
 SG_ LWI_QBit_Lenkradwinkel : 15|1@1+ (1,0) [0|1] "" XXX
 SG_ LWI_Lenkradwinkel : 16|13@1+ (0.1,0) [0|800] "Unit_DegreOfArc" XXX
 SG_ LWI_VZ_Lenkradwinkel : 29|1@1+ (1,0) [0|1] "" XXX
BO_ 257 ESP_02: 8 Gateway_MQB
 SG_ ESP_Querbeschleunigung : 16|8@1+ (0.01,-1.27) [-1.27|1.27] "Unit_ForceOfGravi" XXX
 SG_ ESP_Gierrate : 40|14@1+ (0.01,0) [0|163.82] "Unit_DegreOfArcPerSecon" XXX
 SG_ ESP_VZ_Gierrate : 54|1@1+ (1,0) [0|1] "" XXX
BO_ 253 ESP_21: 8 Gateway_MQB
 SG_ ESP_v_Signal : 32|16@1+ (0.01,0) [0.00|655.32] "Unit_KiloMeterPerHour" XXX
"""
YAML = """dbc: {vehicle: vw.dbc}
inputs:
  yaw_rate: {message: ESP_02, signal: ESP_Gierrate, unit: deg/s, sign_signal: ESP_VZ_Gierrate}
  ay: {message: ESP_02, signal: ESP_Querbeschleunigung, unit: g}
  vx: {message: ESP_21, signal: ESP_v_Signal, unit: kph}
  steer: {message: LWI_01, signal: LWI_Lenkradwinkel, sign_signal: LWI_VZ_Lenkradwinkel,
          unit: deg, steering_ratio: 16}
integrity:
  LWI_01: {kind: vw_mqb, data_id: DATA_ID}
"""


@pytest.fixture
def vw(tmp_path: Path) -> Path:
    """30 s of the slalom as ESP_02, ESP_21 (50 Hz) and LWI_01 (100 Hz, data ID 0x86) frames."""
    (tmp_path / "vw.dbc").write_text(DBC)
    db = cantools.database.load_string(DBC)
    esp, spd, lwi = (db.get_message_by_name(n) for n in ("ESP_02", "ESP_21", "LWI_01"))
    protect = build(IntegritySpec("vw_mqb", data_ids=(0x86,)), lwi, "LWI_01")
    t, v = drive(hz=100.0)
    lines = []
    for k, tk in enumerate(t):
        sw = math.degrees(v[3][k]) * 16
        data = lwi.encode(
            {
                "CHECKSUM": 0,
                "COUNTER": 0,
                "LWI_QBit_Lenkradwinkel": 0,
                "LWI_Lenkradwinkel": abs(sw),
                "LWI_VZ_Lenkradwinkel": int(sw < 0),
            }
        )
        lines.append(f"({1e9 + tk:.6f}) can0 086#{protect.protect(data, k).hex()}")
        if k % 2 == 0:
            y = math.degrees(v[0][k])
            data = esp.encode(
                {
                    "ESP_Gierrate": abs(y),
                    "ESP_VZ_Gierrate": int(y < 0),
                    "ESP_Querbeschleunigung": v[1][k] / 9.80665,
                }
            )
            lines.append(f"({1e9 + tk:.6f}) can0 101#{data.hex()}")
            kmh = {"ESP_v_Signal": v[2][k] * 3.6}
            lines.append(f"({1e9 + tk:.6f}) can0 0FD#{spd.encode(kmh).hex()}")
    (tmp_path / "vw.log").write_text("\n".join(lines) + "\n")
    return tmp_path


def _config(folder: Path, data_id: int = 0x86):  # type: ignore[no-untyped-def]
    (folder / "vw.yaml").write_text(YAML.replace("DATA_ID", hex(data_id)))
    return load_config(folder / "vw.yaml")


def test_a_foreign_log_mapped_right_is_quiet_and_kph_reads_as_km_h(vw: Path) -> None:
    config = _config(vw)
    assert config.inputs.vx.unit == "km/h"
    report = check_log(config, vw / "vw.log")
    assert report.findings == [] and report.stats["relations_tested"]
    assert report.stats["integrity_failed.LWI_01"] == {"crc": 0, "counter": 0}


def test_a_wrong_data_id_is_found_as_the_service_would_reject_every_frame(vw: Path) -> None:
    report = check_log(_config(vw, 0x87), vw / "vw.log")
    keys = [f.key for f in report.findings]
    assert keys == ["integrity.LWI_01.kind"]
    assert "3000 of 3000 frames fail" in report.findings[0].what
    assert "steer goes stale" in report.findings[0].what


def test_an_unreadable_or_empty_log_is_one_line_naming_it(
    vw: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = _config(vw)
    raw = (vw / "vw.log").read_bytes()
    (vw / "cut.log.gz").write_bytes(gzip.compress(raw)[:2000])
    (vw / "none.log.gz").write_bytes(raw[:2000])  # no gzip at all
    (vw / "empty.log").write_text("")
    # a cut .gz: the frames before the cut checked, the cut noted (tests/unit/test_log_damage.py)
    assert check_log(config, vw / "cut.log.gz").stats["log_left_out"] == 1
    with pytest.raises(CanestError, match=r"log '.*none\.log\.gz': cannot be read"):
        check_log(config, vw / "none.log.gz")
    with pytest.raises(CanestError, match=r"log '.*empty\.log': expected CAN frames, got none"):
        check_log(config, vw / "empty.log")
    assert main(["check", str(vw / "none.log.gz"), "--config", str(vw / "vw.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_an_input_left_out_of_a_foreign_yaml_is_named(vw: Path) -> None:
    text = YAML.replace("DATA_ID", "0x86").splitlines(keepends=True)
    (vw / "vw.yaml").write_text("".join(x for x in text if not x.startswith("  ay:")))
    with pytest.raises(ConfigError, match=r"'inputs\.ay': expected a mapping of ay .* got none"):
        check_log(load_config(vw / "vw.yaml"), vw / "vw.log")


MUX_DBC = """VERSION ""
NS_ :
BS_:
BU_: XXX
BO_ 300 MUXED: 8 XXX
 SG_ PAGE M : 0|8@1+ (1,0) [0|255] "" XXX
 SG_ YAW m1 : 8|16@1- (0.01,0) [-300|300] "deg/s" XXX
 SG_ AY : 24|8@1- (0.1,0) [-12|12] "m/s2" XXX
 SG_ VX : 32|16@1+ (0.01,0) [0|300] "km/h" XXX
 SG_ STEER : 48|16@1- (0.1,0) [-800|800] "deg" XXX
"""
MUX_YAML = """dbc: {vehicle: mux.dbc}
inputs:
  yaw_rate: {message: MUXED, signal: SIGNAL, unit: deg/s}
  ay: {message: MUXED, signal: AY, unit: m/s2}
  vx: {message: MUXED, signal: VX, unit: km/h}
  steer: {message: MUXED, signal: STEER, unit: deg}
"""


@pytest.mark.parametrize(
    ("cut", "key", "said"),
    [
        ("  ay:", "inputs.ay", "expected a mapping of ay"),  # an input left out
        ("ESP_Gierrate,", "inputs.yaw_rate.signal", "expected a signal of message ESP_02"),
        ("ESP_21,", "inputs.vx.message", "expected a message of the DBC, got 'ESP_2'"),
    ],
)
def test_a_mapping_error_names_the_yaml_file_and_the_key(
    vw: Path, cut: str, key: str, said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # GIVEN a foreign car's YAML with one input left out, or a signal or message misspelt
    text = YAML.replace("DATA_ID", "0x86")
    if cut.startswith("  "):
        text = "".join(x for x in text.splitlines(keepends=True) if not x.startswith(cut))
    else:
        text = text.replace(cut, cut[:-2] + ",")
    (vw / "vw.yaml").write_text(text)
    config = load_config(vw / "vw.yaml")
    # THEN `check` and the service (replay) name the file and the key, what was expected
    for run in (["check"], ["replay"]):
        with pytest.raises(ConfigError) as err:
            check_log(config, vw / "vw.log") if run == ["check"] else replay(config, vw / "vw.log")
        assert err.value.source == str(vw / "vw.yaml") and err.value.key == key
        assert str(err.value).startswith(f"{vw / 'vw.yaml'}: config key '{key}': {said}")
        assert main([*run, str(vw / "vw.log"), "--config", str(vw / "vw.yaml")]) == 2
        assert f"{vw / 'vw.yaml'}: config key '{key}'" in capsys.readouterr().err


@pytest.mark.parametrize(("signal", "got"), [("YAW", "multiplexer value is 1"), ("PAGE", "switch")])
def test_a_multiplexed_signal_is_expected_plain_and_named_with_the_file(
    tmp_path: Path, signal: str, got: str
) -> None:
    (tmp_path / "mux.dbc").write_text(MUX_DBC)
    (tmp_path / "mux.yaml").write_text(MUX_YAML.replace("SIGNAL", signal))
    config = load_config(tmp_path / "mux.yaml")
    (tmp_path / "x.log").write_text("(1.0) can0 12C#0100000000000000\n")
    with pytest.raises(ConfigError) as err:
        check_log(config, tmp_path / "x.log")
    text = str(err.value)
    assert text.startswith(f"{tmp_path / 'mux.yaml'}: config key 'inputs.yaw_rate.message'")
    assert f"signal MUXED.{signal}: expected a plain signal (not multiplexed), got" in text
    assert got in text


@pytest.mark.parametrize(("every", "finding"), [(400, False), (20, True)])
def test_out_of_order_frames_are_counted_as_replay_counts_them(
    vw: Path, every: int, finding: bool
) -> None:
    # GIVEN the log with a frame moved 5 lines later every `every` lines (a merged log)
    lines = (vw / "vw.log").read_text().splitlines(keepends=True)
    for k in range(100, len(lines) - 10, every):
        lines.insert(k + 5, lines.pop(k))
    (vw / "late.log").write_text("".join(lines))
    config = _config(vw)
    report = check_log(config, vw / "late.log")
    # THEN check counts the frames the service rejects as out of order, and the worst step
    rejected = replay(config, vw / "late.log").rejected_by["time_backwards"]
    assert rejected > 0 and report.stats["time_backwards"] == rejected
    assert 0.009 < report.stats["time_backwards_max_s"] < 0.03  # 5 lines: 10 to 20 ms
    said = f"{rejected} mapped frames come earlier than the one before them"
    assert any(said in f.what for f in report.findings) == finding
    assert any(said in n for n in report.notes) != finding
    # and none in the log in order
    assert check_log(config, vw / "vw.log").stats["time_backwards"] == 0
