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


@pytest.mark.parametrize("argv", [
    ["simulate", "test1", "--dt", "-1"],
    ["simulate", "test1", "--dt", "abc"],
    ["simulate", "test1", "--noise", "loud"],
    ["simulate", "test1", "--nominal", "guess"],
    ["simulate", "test1", "--seed", "1.5"],
])
def test_bad_options_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert "error" in capsys.readouterr().err


def test_too_large_dt_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "test1", *FAKE, "--dt", "0.5"]) == 2
    assert capsys.readouterr().err.startswith("canest: error: --dt")


def test_report_has_the_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "r.json"
    code = main(["simulate", "test1", *FAKE, "--duration", "2", "--seed", "4", "--bias",
                 "--report", str(out)])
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
    assert main(["simulate", "test2", *FAKE, "--duration", "1.5", "--nominal", "exact",
                 "--noise", "none", "--dt", "0.01", "--report", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["nominal"] == "exact" and rep["noise"] == "none"
    assert rep["steps"] == 150 and rep["dt"] == 0.01
    seg = rep["segments"][0]
    assert seg["cf_err_pct"] == pytest.approx(seg["cf_err_ident_pct"])


def test_plot_writes_a_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "fig.png"
    assert main(["simulate", "crawl", *FAKE, "--duration", "3", "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unwritable_report_is_an_error_not_a_traceback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(["simulate", "test1", *FAKE, "--duration", "0.1",
                 "--report", str(blocker / "r.json")])
    assert code == 2
    assert capsys.readouterr().err.startswith("canest: error: cannot write the report")


def test_canest_error_exits_2(monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    import canest.sim.run

    def boom(*args: object, **kwargs: object) -> None:
        raise CanestError("the bus is on fire")

    monkeypatch.setattr(canest.sim.run, "simulate", boom)
    assert main(["simulate", "test1", *FAKE]) == 2
    assert capsys.readouterr().err == "canest: error: the bus is on fire\n"


def test_ctrl_c_exits_130_quietly(monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    import canest.sim.run

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(canest.sim.run, "simulate", interrupted)
    assert main(["simulate", "test1", *FAKE]) == 130
    assert capsys.readouterr().err == ""


def test_python_dash_m_canest() -> None:
    done = subprocess.run([sys.executable, "-m", "canest", "--version"], capture_output=True,
                          text=True, timeout=60, check=False)
    assert done.returncode == 0
    assert done.stdout.strip() == "canest 0.1.0"


def test_simulate_help_documents_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "default: realistic" in out and "default: paper" in out
    assert "--duration" not in out  # hidden, for tests


def test_plot_run_takes_plain_arrays(tmp_path: Path) -> None:
    # As the CAN demo will call it: rows at a frame rate, plain lists, scalars for constants.
    pytest.importorskip("matplotlib")
    from canest.plot import plot_run
    from canest.sim.scenarios import Segment

    t = [0.02 * k for k in range(500)]
    out = plot_run(
        tmp_path / "demo.png", t=t, delta=[0.01] * 500, vx=15.0, cf_true=1400.0,
        cf_est=[1000.0 + k for k in range(500)], cr_true=1745.0, cr_est=1500.0, vy_true=0.0,
        vy_est=0.001, r_true=0.1, r_est=0.1, status=[st.VY_VALID | st.LEARNING] * 500,
        ident_scale=0.909, steering_ratio=16.0, segments=[Segment("dry", 0.0, 10.0, 1400, 1745)],
        title="demo")
    assert out.read_bytes()[:4] == b"\x89PNG"
