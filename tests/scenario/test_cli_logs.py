"""`canest emulate --log` and `canest demo --log` write candump logs with no CAN at all (a few
seconds of simulation, in-process), and `canest replay` reads them."""

from __future__ import annotations

from pathlib import Path

import pytest

from canest.cli import main


def test_emulate_and_demo_write_a_log_to_replay_without_any_can(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Item 21: `canest emulate --log FILE` and `canest demo --log FILE` write a candump log
    with no CAN at all, and `canest replay FILE` reads it."""
    drive, demo = tmp_path / "drive.log", tmp_path / "out" / "demo.log.gz"
    assert main(["emulate", "--log", str(drive), "--duration", "3", "--scenario", "test2"]) == 0
    assert "drive.log: 1530 frames over 3.0 s of test2" in capsys.readouterr().out
    assert main(["demo", "--duration", "2", "--no-plot", "--log", str(demo)]) == 0
    assert "demo.log.gz: " in capsys.readouterr().out
    for path, steps in ((drive, 299), (demo, 199)):
        assert main(["replay", str(path)]) == 0
        out = capsys.readouterr().out
        assert f"steps      {steps} ekf steps" in out and "0 rejected" in out, out
    assert main(["emulate", "--log", str(drive), "-i", "virtual"]) == 2
    assert "not both" in capsys.readouterr().err
