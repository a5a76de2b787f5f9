"""The baselines beside every v_y figure, on simulated runs whose answer is known (a few
seconds of simulation each; tests/unit/test_baselines.py has the closed-form cases)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from canest.baselines import (
    BaselineCar,
    format_errors,
    linear_kf,
    open_loop,
    trace_errors,
    vy_errors,
)
from canest.core.estimator import make_estimator
from canest.sim.run import sim_params, simulate
from canest.sim.scenarios import get_scenario

CAR = BaselineCar(m=1270.0, iz=1537.0, lf=1.015, lr=1.9)


def test_on_a_linear_plant_with_the_exact_stiffness_the_model_baselines_are_exact() -> None:
    params = sim_params(0.001, "none", False, "exact")
    sc = replace(get_scenario("test1", params.vehicle), duration=12.0)  # snow, a sine
    tr = simulate(sc, make_estimator("ekf", params), params)
    errs = trace_errors(tr, params)
    keep = tr.t >= 1.0
    truth_rms = float(np.sqrt(np.mean(tr.vy_true[keep] ** 2)))
    assert errs["zero"]["all"] == pytest.approx(truth_rms, rel=1e-12)
    assert errs["open_loop"]["all"] < 0.01 * truth_rms  # the plant's own model and inputs
    assert errs["linear_kf"]["all"] < 0.01 * truth_rms
    assert errs["rows"]["all"] == np.count_nonzero(keep)
    assert errs["estimator"]["all"] == pytest.approx(
        float(np.sqrt(np.mean((tr.vy_est - tr.vy_true)[keep] ** 2))), rel=1e-12
    )
    line = format_errors(errs)
    assert line.startswith("v_y RMS    estimator") and "open_loop" in line


def test_the_kf_follows_the_measured_yaw_rate_where_the_model_is_wrong() -> None:
    params = sim_params(0.001, "realistic", False, "exact")
    sc = replace(get_scenario("test1", params.vehicle), duration=12.0)
    tr = simulate(sc, make_estimator("paper", params), params, seed=2)
    delta = tr.steer_meas / sc.steering_ratio
    # the wrong stiffness (dry, on snow): the open-loop model's r is far off, the KF's is not
    _, r_ol = open_loop(tr.t, tr.vx_meas, delta, CAR, 1400.0, 1745.0)
    _, r_kf = linear_kf(tr.t, tr.vx_meas, delta, tr.r_meas, tr.ay_meas, CAR, 1400.0, 1745.0)
    keep = tr.t >= 1.0

    def err(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean((x - tr.r_true)[keep] ** 2)))

    assert err(r_kf) < 0.5 * err(r_ol)


def test_the_tool_scores_a_replayed_logs_csv(tmp_path) -> None:
    import csv
    import json
    import subprocess
    import sys
    from pathlib import Path

    params = sim_params(0.01, "realistic", False, "paper")
    sc = replace(get_scenario("test2", params.vehicle), duration=10.0)
    tr = simulate(sc, make_estimator("ekf", params), params)
    path = tmp_path / "run.csv"
    with path.open("w", newline="") as f:  # the columns `canest replay --csv` writes, + truth
        w = csv.writer(f)
        w.writerow(["t", "vy", "yaw_rate_in", "ay_in", "vx_in", "steer_in", "vy_true"])
        for k in range(tr.steps):
            w.writerow(
                [
                    tr.t[k],
                    tr.vy_est[k],
                    tr.r_meas[k],
                    tr.ay_meas[k],
                    tr.vx_meas[k],
                    tr.steer_meas[k] / sc.steering_ratio,
                    tr.vy_true[k],
                ]
            )
    tool = Path(__file__).resolve().parents[2] / "tools" / "baselines.py"
    out = tmp_path / "b.json"
    done = subprocess.run(
        [
            sys.executable,
            str(tool),
            "log",
            str(path),
            "--cf",
            "1400",
            "--cr",
            "1746",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    got = json.loads(out.read_text())
    want = vy_errors(
        tr.t,
        tr.vy_true,
        tr.vx_meas,
        tr.steer_meas / sc.steering_ratio,
        tr.r_meas,
        tr.ay_meas,
        BaselineCar(1155.0, 1550.0, 1.015, 1.9),
        1400.0,
        1746.0,
        vy_est=tr.vy_est,
    )
    for name in ("estimator", "zero", "open_loop", "linear_kf"):
        assert got[name]["all"] == pytest.approx(want[name]["all"], rel=1e-6), name
    assert "open_loop" in done.stdout
