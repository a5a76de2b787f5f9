"""`canest simulate SCENARIO`: run an estimator on the simulator (no CAN frames at all).

The plant (RK4), the sensor model and the estimator step at the same fixed dt; the run ends with
a per-segment table of the stiffness estimates on stdout, optionally a JSON report
(`canest.sim.metrics.report`) and a figure (`canest.plot`).
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

from canest.commands._bus import add_plant_arguments, mounting, plant_spec
from canest.core.estimator import DEFAULT_ESTIMATOR
from canest.errors import CanestError

log = logging.getLogger(__name__)

NOISE_CHOICES = ("none", "paper", "realistic")
NOMINAL_CHOICES = ("paper", "exact")
DEFAULT_NOISE = "realistic"
DEFAULT_NOMINAL = "paper"
DEFAULT_DT = 0.001  # s, the paper's Δk

EPILOG = """\
defaults: a realistic automotive IMU (--noise realistic: r 0.005 rad/s, a_y 0.05 m/s² RMS at
1 kHz) and the paper's nominal mass m0 = 1155 kg against the true 1270 kg (--nominal paper), as
on a real car whose mass is never known exactly. With a nominal mass the a_y-based estimators
identify (m0/m)·C, 9.1 % below the truth; the table shows the error against both.

examples:
  canest simulate test1                           the default estimator (ekf), realistic noise
  canest simulate test1 --estimator paper --noise paper --nominal exact
                                                  the paper's scheme under the paper's conditions
  canest simulate test2 --bias --report out/test2.json --plot out/test2.png
  canest simulate sine-dwell --plant mb --dt 0.01   a scenario at the limit on the multibody
                                                  plant (the extra canest[sim]; docs/plants.md)

The last lines give the v_y RMS error beside three baselines (v_y = 0, the open-loop linear
model and a linear KF with the plant's own stiffness; canest.baselines), overall and where
|a_y| < 4 m/s², and, if the plant run ended early (a spin, a wheel lifting), why.

error % = (estimate − truth)/truth·100 (negative: below the truth), estimate averaged over the
last half of each road segment; t10 = time from the segment start until the estimate enters and
stays within ±10 % of the truth ("never" if it does not).
"""


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


HELP = "run an estimator on a simulated scenario and report its accuracy"
"""The one-line help of `canest simulate` (`canest --help` lists it)."""


def register(subparsers: Any) -> None:
    from canest.sim.scenarios import scenario_names  # (not for the others' parsers)

    p = subparsers.add_parser(
        "simulate",
        help=HELP,
        description="Run an estimator on a simulated driving scenario (plant, sensors and\n"
        "estimator at a fixed step) and print its accuracy per road segment.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "scenario",
        choices=scenario_names(),
        metavar="SCENARIO",
        help="one of: " + ", ".join(scenario_names()),
    )
    p.add_argument(
        "--estimator",
        default=DEFAULT_ESTIMATOR,
        metavar="NAME",
        help="estimator: 'paper' (the paper's scheme with the ERRATA resolutions), "
        "'paper-literal' (as printed), 'ekf' (canest's joint EKF) "
        f"(default: {DEFAULT_ESTIMATOR})",
    )
    p.add_argument(
        "--noise",
        choices=NOISE_CHOICES,
        default=DEFAULT_NOISE,
        help="sensor noise: none; paper (a_y 5e-4 m/s², r 5e-5 rad/s); realistic "
        f"(a_y 0.05 m/s², r 0.005 rad/s, V_x 0.02 m/s) (default: {DEFAULT_NOISE})",
    )
    p.add_argument(
        "--bias",
        action="store_true",
        help="add constant sensor biases: a_y 0.05 m/s², r 0.002 rad/s",
    )
    p.add_argument(
        "--nominal",
        choices=NOMINAL_CHOICES,
        default=DEFAULT_NOMINAL,
        help="estimator's nominal m0, Iz0: paper (1155 kg, 1550 kg·m²) or exact "
        f"(the plant's 1270 kg, 1537 kg·m²) (default: {DEFAULT_NOMINAL})",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed (default: 0)")
    p.add_argument(
        "--dt",
        type=_positive_float,
        default=DEFAULT_DT,
        metavar="S",
        help=f"estimator and sensor step [s] (default: {DEFAULT_DT:g}, the paper's)",
    )
    p.add_argument(
        "--report",
        type=Path,
        metavar="FILE.json",
        help="write the JSON report (canest.sim.metrics.report) to FILE",
    )
    p.add_argument(
        "--plot",
        type=Path,
        metavar="FILE.png",
        help="draw the run figure to FILE (needs matplotlib: canest[plot])",
    )
    p.add_argument("--duration", type=_positive_float, metavar="S", help=argparse.SUPPRESS)
    add_plant_arguments(p.add_argument_group("plant and sensors (docs/plants.md)"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canest.baselines import format_errors, trace_errors
    from canest.core.estimator import make_estimator
    from canest.progress import ProgressBar
    from canest.sim.metrics import report
    from canest.sim.run import sim_params, simulate
    from canest.sim.scenarios import get_scenario
    from canest.sim.vehicle import VehicleSim

    if args.dt > 0.1:
        raise ValueError(f"--dt: expected a step of at most 0.1 s, got {args.dt:g}")
    spec = plant_spec(args)
    params = sim_params(args.dt, args.noise, args.bias, args.nominal, plant=spec)
    scenario = get_scenario(args.scenario, params.vehicle, spec, short=args.short)
    if args.duration is not None:
        scenario = replace(scenario, duration=args.duration)
    estimator = make_estimator(args.estimator, params)
    log.info(
        "scenario %s, %g s; plant %s; estimator %s; dt %g s; nominal m0 %g kg; sensors %s",
        scenario.name,
        scenario.duration,
        spec.label(),
        args.estimator,
        params.dt,
        params.nominal.m0,
        params.sensors,
    )

    with ProgressBar(f"{scenario.name} plant", unit="samples") as bar:
        car = VehicleSim(
            scenario,
            params,
            params.dt,
            args.seed,
            plant=spec,
            mounting=mounting(args, spec),
            progress=bar,
        )
    with ProgressBar(f"{scenario.name} {args.estimator}", unit="steps") as bar:
        trace = simulate(scenario, estimator, params, progress=bar, car=car)
    rep = report(
        trace, args.estimator, args.noise, args.nominal, params, bias=args.bias, seed=args.seed
    )
    if spec.kind != "bicycle":
        rep["plant"] = trace.plant
    if trace.ended:
        rep["ended"] = trace.ended

    print(format_table(rep, scenario.description, params.nominal.m0 / params.vehicle.m))
    print(format_errors(trace_errors(trace, params)))
    if trace.ended:
        print(f"ended      the plant run ends early: {trace.ended}")

    if args.report is not None:
        _write_json(args.report, rep)
        log.info("report written to %s", args.report)
    if args.plot is not None:
        from canest.plot import plot_trace

        bias = ", bias" if args.bias else ""
        title = (
            f"{scenario.name}: {scenario.description}\nestimator {args.estimator}, "
            f"noise {args.noise}{bias}, nominal {args.nominal} "
            f"(m0/m = {params.nominal.m0 / params.vehicle.m:.3f}), seed {args.seed}, "
            f"dt {params.dt * 1e3:g} ms"
        )
        plot_trace(trace, args.plot, params, title=title)
        log.info("plot written to %s", args.plot)
    return 0


def _write_json(path: Path, rep: dict[str, Any]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rep, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    except OSError as err:
        raise CanestError(f"cannot write the report {str(path)!r}: {err}") from err


def _num(x: float | None, fmt: str, none: str = "–") -> str:
    return none if x is None else format(x, fmt)


def format_table(rep: dict[str, Any], description: str = "", ident_scale: float = 1.0) -> str:
    """The human-readable summary of a report: one row per segment, then the state errors."""
    bias = "on" if rep.get("bias") else "off"
    dt = rep.get("dt")
    head = [
        f"scenario   {rep['scenario']}" + (f": {description}" if description else ""),
        f"estimator  {rep['estimator']}   noise {rep['noise']}   bias {bias}   "
        f"nominal {rep['nominal']} (m0/m = {ident_scale:.3f})"
        + (f"   seed {rep['seed']}" if "seed" in rep else "")
        + (f"   dt {dt * 1e3:g} ms" if dt else ""),
        "",
    ]
    half = "  {:>7} {:>7} {:>7} {:>8} {:>7}"
    cols = ("true", "est", "err %", "m0/m %", "t10 s")
    lines = [
        f"{'':<10} {'':>11}  {'Cf [N/deg per tire]':-^40}  {'Cr [N/deg per tire]':-^40}",
        f"{'segment':<10} {'t0–t1 [s]':>11}" + half.format(*cols) + half.format(*cols),
    ]
    for s in rep["segments"]:
        row = f"{s['name']:<10} {s['t0']:>5.1f}–{s['t1']:<5.1f}"
        for k in ("cf", "cr"):
            row += half.format(
                _num(s[f"{k}_true"], ".1f"),
                _num(s[f"{k}_est"], ".1f"),
                _num(s[f"{k}_err_pct"], "+.1f"),
                _num(s[f"{k}_err_ident_pct"], "+.1f"),
                _num(s[f"{k}_t10_s"], ".2f", "never"),
            )
        lines.append(row)
    if not rep["segments"]:
        lines.append("(no segment reached)")

    def state(name: str, rms: float | None, peak: float | None, unit: str) -> str:
        if rms is None or peak is None:
            return f"{name} error  not finite (diverged)"
        return f"{name} error  RMS {rms:.4g} {unit}, max {peak:.4g} {unit}"

    tail = [
        "",
        state("v_y", rep["vy_rms"], rep["vy_max"], "m/s") + "   (after the first 1 s)",
        state("r  ", rep["r_rms"], rep["r_max"], "rad/s"),
        f"cost       {_num(rep['step_us'], '.2f', '?')} µs/step mean over {rep['steps']} steps",
        "",
        "err % = (est − true)/true·100 over the segment's last half; m0/m %: the same against "
        "the identifiable (m0/m)·true;",
        "t10 = time from the segment start to enter and stay within ±10 % of the truth.",
    ]
    return "\n".join(head + lines + tail)
