"""The figures: `canest simulate --plot` and `plot_run` on plain arrays write a PNG (here,
not in tests/unit: matplotlib takes seconds to import)."""

from __future__ import annotations

from pathlib import Path

import pytest

from canest.cli import main
from canest.core import status as st


def test_plot_writes_a_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "fig.png"
    assert (
        main(["simulate", "crawl", "--estimator", "paper", "--duration", "3", "--plot", str(out)])
        == 0
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_run_takes_plain_arrays(tmp_path: Path) -> None:
    # As the CAN demo calls it: rows at a frame rate, plain lists, scalars for constants.
    pytest.importorskip("matplotlib")
    from canest.plot import plot_run
    from canest.sim.scenarios import Segment

    t = [0.02 * k for k in range(500)]
    out = plot_run(
        tmp_path / "demo.png",
        t=t,
        delta=[0.01] * 500,
        vx=15.0,
        cf_true=1400.0,
        cf_est=[1000.0 + k for k in range(500)],
        cr_true=1745.0,
        cr_est=1500.0,
        vy_true=0.0,
        vy_est=0.001,
        r_true=0.1,
        r_est=0.1,
        status=[st.VY_VALID | st.LEARNING] * 500,
        ident_scale=0.909,
        steering_ratio=16.0,
        segments=[Segment("dry", 0.0, 10.0, 1400, 1745)],
        title="demo",
    )
    assert out.read_bytes()[:4] == b"\x89PNG"
