"""`canest monitor`: canest's frames decoded into a live view (values, rates, health, errors)."""

from __future__ import annotations

import pytest
from helpers.monitor import Frames, lockstep_drive

from canest.cli import main
from canest.config import Config, load_config
from canest.frames.codec import Codec, load_dbc
from canest.monitor import Monitor
from canest.service import Service


@pytest.fixture(scope="module")
def config() -> Config:
    return load_config()


@pytest.fixture(scope="module")
def drive(config: Config) -> tuple[Frames, Service]:
    return lockstep_drive(config)


def fed(config: Config, frames: Frames, names: tuple[str, ...] | None = None) -> Monitor:
    mon = (
        Monitor(load_dbc(config.dbc.path))
        if names is None
        else Monitor(load_dbc(config.dbc.path), names)
    )
    for t, fid, data in frames:
        mon.feed(fid, data, t)
    return mon


def test_the_view_shows_values_rates_validity_health_and_the_truth(
    config: Config, drive: tuple[Frames, Service]
) -> None:
    frames, svc = drive
    mon = fed(config, frames)
    t_end = frames[-1][0]
    text = "\n".join(mon.render(t_end + 0.001, "virtual x"))
    # the latest estimate as sent (the DBC's LSB: 0.0005 m/s, 0.0001 rad/s)
    vy = mon.by_name["CANEST_STATE"].get("VY")
    assert vy == pytest.approx(svc.estimator.vy, abs=0.0005)
    assert f"VY {vy:+.4f} m/s" in text
    assert "CANEST_STATE         0x300   100.0Hz" in text
    assert "CANEST_STIFFNESS     0x301    10.0Hz" in text
    assert "ESTIMATOR ekf" in text and "REJECT_REASON none" in text
    assert "valid    v_y yes   r yes" in text
    assert "inputs   yaw ok   ay ok   vx ok   steer ok" in text
    assert "SIM_TRUTH_STATE" in text and "estimate - truth:  VY " in text
    assert "0 counter/CRC/length errors" in text and "STALE" not in text
    assert "CANEST_HANDLING      0x304    10.0Hz" in text and "K_US " in text
    assert "K_us NO   Iz/m NO" in text  # 3 s: nothing learned yet
    line = mon.line(t_end)
    assert line.startswith("t=3.0s | state 100Hz vy=") and "inputs ok rejected=0" in line
    assert " | handling K_us=" in line and "deg/g v_char=" in line


def test_a_message_that_stops_is_stale_and_one_never_seen_says_so(
    config: Config, drive: tuple[Frames, Service]
) -> None:
    frames, _ = drive
    mon = fed(config, [f for f in frames if f[1] != 0x301])  # no stiffness frames
    text = "\n".join(mon.render(frames[-1][0] + 1.0))
    assert "CANEST_STIFFNESS     0x301  no frames" in text
    assert "CANEST_STATE         0x300     0.0Hz    1.00s  STALE" in text
    assert "STALE" in mon.line(frames[-1][0] + 1.0)


def test_without_the_emulator_there_are_no_truth_lines(
    config: Config, drive: tuple[Frames, Service]
) -> None:
    frames, _ = drive
    mon = fed(config, [f for f in frames if f[1] < 0x310])
    text = "\n".join(mon.render(frames[-1][0]))
    assert "SIM_TRUTH" not in text and "truth" not in text


def test_counter_crc_and_length_errors_are_counted(
    config: Config, drive: tuple[Frames, Service]
) -> None:
    frames, _ = drive
    states = [f for f in frames if f[1] == 0x300][:20]
    bad = bytearray(states[10][2])
    bad[5] ^= 0x10
    mixed = [
        *states[:10],
        (states[10][0], 0x300, bytes(bad)),
        states[11],
        states[11],  # repeated counter
        (states[12][0], 0x300, states[12][2][:6]),
    ]  # short
    mon = fed(config, mixed)
    w = mon.by_name["CANEST_STATE"]
    assert (w.e2e_errors, w.length_errors, w.count) == (2, 1, 14)
    text = "\n".join(mon.render(states[12][0]))
    assert "3 counter/CRC/length errors" in text and "e2e errors 2  length errors 1" in text


def test_status_bits_and_input_health_are_named(config: Config) -> None:
    db = load_dbc(config.dbc.path)
    codec = Codec(db)["CANEST_STATUS"]
    values = [0.0] * len(codec.signal_names)
    for name in ("VY_VALID", "FROZEN", "YAW_STALE", "AY_FAULT", "YAW_FAULT"):
        values[codec.index(name)] = 1.0
    values[codec.index("FRAMES_REJECTED")] = 7.0
    data, _ = codec.pack(values, 0)
    mon = Monitor(db)
    mon.feed(codec.frame_id, data, 0.0)
    text = "\n".join(mon.render(0.0))
    assert "valid    v_y yes   r NO   Cf NO   Cr NO" in text
    assert "status   FROZEN" in text
    assert "inputs   yaw STALE+FAULT   ay FAULT   vx ok   steer ok" in text
    assert "FRAMES_REJECTED 7 frames" in text
    assert "status VY_VALID,FROZEN inputs YAW_STALE,YAW_FAULT,AY_FAULT rejected=7" in mon.line(0.0)


# --- the loop and the command on a virtual bus ---------------------------------------------------


def test_the_command_once_exits_1_when_no_canest_frame_comes(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main(
            ["monitor", "-i", "virtual", "-c", "canest-monitor-none", "--once", "--duration", "0.2"]
        )
        == 1
    )
    assert "no frames" in capsys.readouterr().out
