"""`canest monitor` on python-can's virtual bus in real time: a sender thread loops a drive's
frames while the monitor (the function and the command) watches for up to 2 s of wall clock
(tests/unit/test_monitor.py has the view itself, fed directly)."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest
from helpers.monitor import Frames, lockstep_drive

from canest.cli import main
from canest.config import Config, load_config
from canest.frames.codec import load_dbc
from canest.monitor import CLEAR, Monitor, run_monitor
from canest.service import Service


@pytest.fixture(scope="module")
def config() -> Config:
    return load_config()


@pytest.fixture(scope="module")
def drive(config: Config) -> tuple[Frames, Service]:
    return lockstep_drive(config)


@pytest.fixture
def sender(drive: tuple[Frames, Service]) -> Iterator[str]:
    """Sends the drive's estimate and truth frames on a virtual channel, looping."""
    frames, _ = drive
    out = [f for f in frames if f[1] >= 0x300]
    channel = "canest-monitor-test"
    stop = threading.Event()

    def loop(bus: can.BusABC) -> None:
        while not stop.is_set():
            for _, fid, data in out:
                if stop.is_set():
                    return
                bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                if fid == 0x300:  # a state frame every ms: the drive at 10× its pace
                    stop.wait(0.001)

    with can.Bus(interface="virtual", channel=channel) as bus:
        th = threading.Thread(target=loop, args=(bus,), daemon=True)
        th.start()
        yield channel
        stop.set()
        th.join(2.0)


def test_run_monitor_prints_plain_lines_when_not_a_terminal(config: Config, sender: str) -> None:
    out = io.StringIO()
    with can.Bus(interface="virtual", channel=sender) as bus:
        seen = run_monitor(
            bus,
            Monitor(load_dbc(config.dbc.path)),
            out,
            threading.Event(),
            tty=False,
            interval=0.1,
            duration=0.55,
        )
    lines = out.getvalue().splitlines()
    assert seen > 0 and 4 <= len(lines) <= 6
    assert all(ln.startswith("t=") and "| state " in ln for ln in lines)
    assert CLEAR not in out.getvalue()


def test_run_monitor_redraws_in_place_on_a_terminal(config: Config, sender: str) -> None:
    out = io.StringIO()
    with can.Bus(interface="virtual", channel=sender) as bus:
        run_monitor(
            bus,
            Monitor(load_dbc(config.dbc.path)),
            out,
            threading.Event(),
            tty=True,
            interval=0.1,
            duration=0.35,
        )
    text = out.getvalue()
    assert text.count(CLEAR) >= 3 and "CANEST_STATUS" in text


def test_the_command_once_prints_the_view_and_exits_0(
    sender: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["monitor", "-i", "virtual", "-c", sender, "--once", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("canest monitor  virtual " + sender)
    assert "CANEST_STATE" in out and "CANEST_STIFFNESS" in out and "CANEST_STATUS" in out


def test_the_command_prints_lines_for_a_duration(
    sender: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv: list[Any] = [
        "monitor",
        "-i",
        "virtual",
        "-c",
        sender,
        "--duration",
        "0.35",
        "--interval",
        "0.1",
    ]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) >= 2 and all(ln.startswith("t=") for ln in lines)


def test_once_with_a_duration_watches_for_the_whole_duration(
    sender: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 12, item 23: `monitor --once --duration 2` exited at 0.0 s (as soon as every
    message was seen); it watches the 2 s asked for, so the view shows rates and ages."""
    t0 = time.monotonic()
    assert main(["monitor", "-i", "virtual", "-c", sender, "--once", "--duration", "1"]) == 0
    assert time.monotonic() - t0 >= 0.95
    first = capsys.readouterr().out.splitlines()[0]
    elapsed = float(first.split("  ")[2].split(" s,")[0])
    assert elapsed >= 0.8, first
