#!/usr/bin/env python3
"""The v_y baselines (`canest.baselines`) beside an estimator's v_y error, for any run.

    python tools/baselines.py sim SCENARIO [--plant mb] [--car 1] [--estimator ekf] [--short]
    python tools/baselines.py log RUN.csv --truth vy_true [--config my-car.yaml] [--cf C --cr C]

`sim` runs a scenario (the options of `canest simulate`) and scores the estimator and the three
baselines against the simulator's truth, the model baselines with the plant's own stiffness
truth per sample. `log` reads a replayed log's CSV (`canest replay LOG --csv RUN.csv`, its
mapped inputs `yaw_rate_in`, `ay_in`, `vx_in`, `steer_in` and estimate `vy`) with a truth column
added (`--truth`, m/s), and uses the configuration's nominal car and a fixed stiffness
(`--cf/--cr`, default the configuration's `ekf.c0`). Prints v_y RMS overall and where
|a_y| < 4 m/s²; `--json FILE` writes them.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from canest.baselines import BaselineCar, format_errors, trace_errors, vy_errors


def _sim(a: argparse.Namespace) -> dict[str, Any]:
    from canest.core.estimator import make_estimator
    from canest.sim.plants import PlantSpec
    from canest.sim.run import sim_params, simulate
    from canest.sim.scenarios import get_scenario

    spec = PlantSpec(a.plant, a.car)
    params = sim_params(a.dt, a.noise, a.bias, a.nominal, plant=spec)
    sc = get_scenario(a.scenario, params.vehicle, spec, short=a.short)
    tr = simulate(sc, make_estimator(a.estimator, params), params, seed=a.seed, plant=spec)
    errs = trace_errors(tr, params)
    errs["run"] = {
        "scenario": sc.name,
        "plant": tr.plant,
        "estimator": a.estimator,
        "dt": a.dt,
        "seed": a.seed,
        "noise": a.noise,
        "bias": a.bias,
        "nominal": a.nominal,
        "ended": tr.ended,
    }
    return errs


def _column(rows: list[dict[str, str]], name: str, path: Path) -> np.ndarray:
    if rows and name not in rows[0]:
        raise SystemExit(f"baselines: {path}: expected a column {name!r}, got {', '.join(rows[0])}")
    return np.array([float(r[name]) for r in rows])


def _log(a: argparse.Namespace) -> dict[str, Any]:
    from canest.config import load_config

    path = Path(a.csv)
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise SystemExit(f"baselines: cannot read {path}: {err}") from None
    if not rows:
        raise SystemExit(f"baselines: {path}: no rows")
    config = load_config(a.config)
    p = config.params
    car = BaselineCar(m=p.nominal.m0, iz=p.nominal.iz0, lf=p.vehicle.lf, lr=p.vehicle.lr)
    cf = a.cf if a.cf is not None else p.ekf.c0
    cr = a.cr if a.cr is not None else p.ekf.c0
    col = {
        n: _column(rows, n, path)
        for n in ("t", a.truth, a.estimate, "yaw_rate_in", "ay_in", "vx_in", "steer_in")
    }
    errs = vy_errors(
        col["t"],
        col[a.truth],
        col["vx_in"],
        col["steer_in"],
        col["yaw_rate_in"],
        col["ay_in"],
        car,
        cf,
        cr,
        vy_est=col[a.estimate],
    )
    errs["run"] = {"log": str(path), "cf": cf, "cr": cr, "car": car.__dict__}
    return errs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("sim", help="a simulated run")
    s.add_argument("scenario")
    s.add_argument("--plant", choices=("bicycle", "mb"), default="bicycle")
    s.add_argument("--car", type=int, choices=(1, 2, 3), default=1)
    s.add_argument("--estimator", default="ekf")
    s.add_argument("--dt", type=float, default=0.01)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--noise", default="realistic", choices=("none", "paper", "realistic"))
    s.add_argument("--bias", action="store_true")
    s.add_argument("--nominal", default="exact", choices=("exact", "paper"))
    s.add_argument("--short", action="store_true")
    lg = sub.add_parser("log", help="a replayed log's CSV with a truth column")
    lg.add_argument("csv")
    lg.add_argument("--truth", default="vy_true", help="the truth column, m/s (default vy_true)")
    lg.add_argument("--estimate", default="vy", help="the estimate column (default vy)")
    lg.add_argument("--config", type=Path, help="the car's YAML (default: canest's default)")
    lg.add_argument("--cf", type=float, help="front stiffness, N/deg per tire (default: ekf.c0)")
    lg.add_argument("--cr", type=float, help="rear stiffness, N/deg per tire (default: ekf.c0)")
    for p in (s, lg):
        p.add_argument("--json", type=Path, help="also write the figures to this file")
    a = ap.parse_args(argv)
    errs = _sim(a) if a.what == "sim" else _log(a)
    print(json.dumps(errs["run"]))
    print(format_errors(errs))
    print(
        f"rows       {errs['rows']['all']} after the first 1 s, {errs['rows']['low_ay']} of them "
        f"with |a_y| < 4 m/s²"
    )
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(errs, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
