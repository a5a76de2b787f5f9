"""canest.cli and `canest simulate`: parsing, exit codes, the report (with a fake estimator)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from canest.cli import main
from canest.core import estimator as estimator_module
from canest.core import status as st
from canest.core.estimator import Estimator, Learned, estimator_names
from canest.core.params import Params
from canest.errors import CanestError
from canest.sim.metrics import REPORT_KEYS, SEGMENT_KEYS


class FakeEstimator(Estimator):
    """Converges C_f, C_r exponentially to fixed values; r̂ = measured r; v̂_y = 0."""

    name = "test-fake"

    def __init__(self, params: Params) -> None:
        super().__init__(params)
        self.reset()

    def reset(self) -> None:
        self.vy, self.r, self.cf, self.cr = 0.0, 0.0, 175.0, 175.0

    def restore(self, learned: Learned) -> None:
        self.cf, self.cr = learned.cf, learned.cr

    def step(self, t: float, yaw_rate: float, ay: float, vx: float, delta: float) -> int:
        a = self.dt / 0.1
        self.cf += a * (520.0 - self.cf)
        self.cr += a * (640.0 - self.cr)
        self.r = yaw_rate
        self.status = st.VY_VALID | st.R_VALID | (st.LEARNING if abs(ay) > 0.1 else 0)
        return self.status


@pytest.fixture(autouse=True)
def fake_estimator(monkeypatch: pytest.MonkeyPatch) -> None:
    """Registered for each test of this file only: other tests see the real registry."""
    estimator_names()  # the built-in estimators first, so they are not re-registered over it
    monkeypatch.setitem(estimator_module._REGISTRY, "test-fake", FakeEstimator)


FAKE = ["--estimator", "test-fake"]


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == "canest 0.1.0"


def test_a_command_is_required(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().err


def test_unknown_scenario_exits_2_naming_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "nope"]) == 2
    err = capsys.readouterr().err
    assert "'nope'" in err
    for name in ("test1", "test1-fw", "test2", "straight", "lane-change", "step-steer", "crawl"):
        assert name in err
    assert "Traceback" not in err


def test_unknown_estimator_exits_2_naming_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "test1", "--estimator", "nope", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("canest: error: unknown estimator 'nope'")
    assert "test-fake" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "test1", "--dt", "-1"],
        ["simulate", "test1", "--dt", "abc"],
        ["simulate", "test1", "--noise", "loud"],
        ["simulate", "test1", "--nominal", "guess"],
        ["simulate", "test1", "--seed", "1.5"],
    ],
)
def test_bad_options_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert "error" in capsys.readouterr().err


def test_too_large_dt_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "test1", *FAKE, "--dt", "0.5"]) == 2
    assert capsys.readouterr().err.startswith("canest: error: --dt")


def test_report_has_the_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "r.json"
    code = main(
        [
            "simulate",
            "test1",
            *FAKE,
            "--duration",
            "2",
            "--seed",
            "4",
            "--bias",
            "--report",
            str(out),
        ]
    )
    assert code == 0
    rep = json.loads(out.read_text())
    assert set(rep) == {*REPORT_KEYS, "bias", "seed", "dt"}
    assert rep["scenario"] == "test1"
    assert rep["estimator"] == "test-fake"
    assert rep["noise"] == "realistic"  # the default
    assert rep["nominal"] == "paper"
    assert rep["bias"] is True and rep["seed"] == 4 and rep["dt"] == 0.001
    assert rep["steps"] == 2000
    (seg,) = rep["segments"]  # a 2 s run only reaches the first (snow) segment
    assert tuple(seg) == SEGMENT_KEYS
    assert seg["name"] == "snow" and seg["t1"] == pytest.approx(2.0)
    assert seg["cf_est"] == pytest.approx(520.0, rel=0.01)
    table = capsys.readouterr().out
    assert "snow" in table and "µs/step" in table


def test_nominal_exact_and_noise_none(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "simulate",
                "test2",
                *FAKE,
                "--duration",
                "1.5",
                "--nominal",
                "exact",
                "--noise",
                "none",
                "--dt",
                "0.01",
                "--report",
                str(out),
            ]
        )
        == 0
    )
    rep = json.loads(out.read_text())
    assert rep["nominal"] == "exact" and rep["noise"] == "none"
    assert rep["steps"] == 150 and rep["dt"] == 0.01
    seg = rep["segments"][0]
    assert seg["cf_err_pct"] == pytest.approx(seg["cf_err_ident_pct"])


def test_unwritable_report_is_an_error_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(
        ["simulate", "test1", *FAKE, "--duration", "0.1", "--report", str(blocker / "r.json")]
    )
    assert code == 2
    assert capsys.readouterr().err.startswith("canest: error: cannot write the report")


def test_canest_error_exits_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import canest.sim.run

    def boom(*args: object, **kwargs: object) -> None:
        raise CanestError("the bus is on fire")

    monkeypatch.setattr(canest.sim.run, "simulate", boom)
    assert main(["simulate", "test1", *FAKE]) == 2
    assert capsys.readouterr().err == "canest: error: the bus is on fire\n"


def test_ctrl_c_exits_130_quietly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import canest.sim.run

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(canest.sim.run, "simulate", interrupted)
    assert main(["simulate", "test1", *FAKE]) == 130
    assert capsys.readouterr().err == ""


def test_python_dash_m_canest() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "canest", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0
    assert done.stdout.strip() == "canest 0.1.0"


def test_simulate_help_documents_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "default: realistic" in out and "default: paper" in out
    assert "--duration" not in out  # hidden, for tests


# --- run and monitor: --vehicle NAME, --vehicle-dbc PATH, CANEST_DBC_PATH ---------------------

TOYOTA_LIKE_DBC = """VERSION ""

NS_ :

BS_:

BU_: XXX

BO_ 36 KINEMATICS: 8 XXX
 SG_ YAW_RATE : 0|16@1- (0.01,0) [-300|300] "deg/s" XXX
 SG_ ACCEL_Y : 16|16@1- (0.001,0) [-30|30] "m/s^2" XXX

BO_ 37 STEER_ANGLE_SENSOR: 8 XXX
 SG_ STEER_ANGLE : 0|16@1- (0.1,0) [-3000|3000] "deg" XXX
 SG_ STEER_FRACTION : 16|8@1- (0.1,0) [-12|12] "deg" XXX

BO_ 180 SPEED: 8 XXX
 SG_ SPEED : 0|16@1+ (0.01,0) [0|655] "km/h" XXX
"""
"""The messages and signals the toyota-rav4-2018 profile maps (not opendbc's DBC itself)."""


@pytest.fixture
def no_dbc_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    from canest.vehicles import DBC_PATH_ENV

    monkeypatch.delenv(DBC_PATH_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("command", ["run", "monitor"])
def test_run_and_monitor_help_list_the_vehicle_options(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "--vehicle NAME" in out and "--vehicle-dbc PATH" in out
    assert "toyota-rav4-2018" in out and "CANEST_DBC_PATH" in out


@pytest.mark.parametrize("command", ["run", "monitor"])
@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (
            ["--vehicle", "toyota-rav4"],
            "expected a vehicle profile, one of toyota-rav4-2018, got "
            "'toyota-rav4' (did you mean 'toyota-rav4-2018'?)",
        ),
        (["--vehicle", "nope"], "expected a vehicle profile, one of toyota-rav4-2018, got 'nope'"),
        (
            ["--vehicle", "toyota-rav4-2018", "--config", "x.yaml"],
            "expected --config FILE.yaml or --vehicle NAME, got both",
        ),
    ],
)
def test_run_and_monitor_refuse_a_bad_vehicle_choice(
    command: str,
    extra: list[str],
    needle: str,
    no_dbc_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main([command, "-i", "virtual", "-c", "test-cli-vehicle", *extra, "--duration", "0.1"]) == 2
    )
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_run_needs_the_vehicle_dbc_and_says_where_to_put_it(
    no_dbc_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "run",
                "-i",
                "virtual",
                "-c",
                "test-cli-vehicle",
                "--vehicle",
                "toyota-rav4-2018",
                "--duration",
                "0.1",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "config key 'dbc.vehicle'" in err and "toyota_2017.dbc" in err
    assert "--vehicle-dbc PATH" in err and "CANEST_DBC_PATH" in err


def test_run_with_a_vehicle_profile_and_its_dbc_from_the_option_or_the_path(
    no_dbc_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import logging

    from canest.vehicles import DBC_PATH_ENV

    folder = no_dbc_path / "dbcs"
    folder.mkdir()
    (folder / "toyota_2017.dbc").write_text(TOYOTA_LIKE_DBC)
    caplog.set_level(logging.INFO, logger="canest.run")
    argv = [
        "run",
        "-i",
        "virtual",
        "-c",
        "test-cli-vehicle",
        "--vehicle",
        "toyota-rav4-2018",
        "--duration",
        "0.2",
    ]
    assert main([*argv, "--vehicle-dbc", str(folder / "toyota_2017.dbc")]) == 0
    monkeypatch.setenv(DBC_PATH_ENV, f"/nonexistent:{folder}")
    assert main(argv) == 0
    running = [r.getMessage() for r in caplog.records if r.getMessage().startswith("running")]
    assert len(running) == 2
    for line in running:  # the profile's step and the Toyota IDs, not canest's defaults
        assert "dt 0.012 s" in line and "inputs 0x24, 0x25, 0xb4" in line


def test_run_finds_a_config_files_vehicle_dbc_in_canest_dbc_path(
    no_dbc_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from canest.frames import default_dbc_path
    from canest.vehicles import DBC_PATH_ENV

    folder = no_dbc_path / "dbcs"
    folder.mkdir()
    shutil.copy(default_dbc_path(), folder / "my-car.dbc")
    cfg = no_dbc_path / "my-car.yaml"
    cfg.write_text("dbc: {vehicle: my-car.dbc}\n")
    argv = [
        "run",
        "-i",
        "virtual",
        "-c",
        "test-cli-dbc-path",
        "--config",
        str(cfg),
        "--duration",
        "0.1",
    ]
    assert main(argv) == 2
    assert "CANEST_DBC_PATH" in capsys.readouterr().err
    monkeypatch.setenv(DBC_PATH_ENV, str(folder))
    assert main(argv) == 0


def test_monitor_takes_a_vehicle_profile_without_its_dbc(
    no_dbc_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The monitor reads canest's own frames only: the car's DBC is not needed, unless given
    (then it must exist)."""
    argv = [
        "monitor",
        "-i",
        "virtual",
        "-c",
        "test-cli-monitor",
        "--vehicle",
        "toyota-rav4-2018",
        "--once",
        "--duration",
        "0.1",
    ]
    assert main(argv) == 1  # it ran: no canest frame on the bus
    assert "error" not in capsys.readouterr().err
    assert main([*argv, "--vehicle-dbc", str(no_dbc_path / "none.dbc")]) == 2
    assert "config key 'dbc.vehicle': expected an existing file" in capsys.readouterr().err


def test_run_takes_a_real_time_priority_and_goes_on_without_it(
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import logging
    import os

    calls: list[tuple[int, int, int]] = []

    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append((pid, policy, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    caplog.set_level(logging.INFO, logger="canest.run")
    argv = ["run", "-i", "virtual", "-c", "test-cli-rt", "--duration", "0.1"]
    # GIVEN a system that refuses SCHED_FIFO THEN a warning says why, and the service runs
    assert main([*argv, "--rt-priority", "20"]) == 0
    assert calls == [(0, os.SCHED_FIFO, 20)]
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("real-time priority 20" in m and "CAP_SYS_NICE" in m for m in warned)
    assert any(r.getMessage().startswith("stopped:") for r in caplog.records)
    # and a priority out of range is a usage error naming the range
    assert main([*argv, "--rt-priority", "100"]) == 2
    assert "expected a SCHED_FIFO priority 1..99, got '100'" in capsys.readouterr().err


# --- tried as a new user would (issue 12: items 15, 19, 21, 23) -----------------------------------


def test_a_bus_that_cannot_be_opened_is_a_one_line_error_saying_why(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Item 19: `canest demo -i socketcan -c vcan0` where the bus cannot be opened (a kernel
    without CAN: errno 97) is a one-line error that says so, not a traceback."""
    import errno

    import can

    def no_can(*args: object, **kw: object) -> None:
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    monkeypatch.setattr(can, "Bus", no_can)
    for argv in (
        ["demo", "-i", "socketcan", "-c", "vcan0", "--duration", "1", "--no-plot"],
        ["run", "-i", "socketcan", "-c", "vcan0", "--duration", "1"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "cannot open the bus socketcan vcan0: this kernel has no SocketCAN" in err, err
        assert "Traceback" not in err and err.count("\n") == 1
