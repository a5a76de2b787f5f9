"""`canest check LOG [--config FILE.yaml | --vehicle NAME]`: test a mapping against a recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from canest.commands._bus import add_bus_arguments, add_vehicle_arguments, load

HELP = "check a configuration's signal mapping against a recorded log: units, signs, ratio"
"""The one-line help of `canest check` (`canest --help` lists it)."""

EPILOG = """\
Decodes the log's mapped frames as the service would and tests what a correct mapping gives:
a_y ≈ V_x·r in turns (its sign and scale: a unit off by 180/π, 9.81 or 3.6 shows as that
factor), the yaw rate's sign against the steering, the steering ratio from the kinematic
relation, each message's frame rate against its DBC cycle time and the inputs' timeouts, and
signals that never change. Each finding names the key to change and the value to try.
Exit status: 0 no finding, 1 findings.

examples:
  canest check drive.log.gz --config my-car.yaml
  canest check drive.log.gz --vehicle toyota-rav4-2018 --vehicle-dbc toyota_2017.dbc
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check",
        help=HELP,
        description="Test a configuration's mapping of a car's signals to the four inputs "
        "against a recorded log, before trusting the estimates.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, metavar="LOG", help="the recorded log")
    add_bus_arguments(p)  # --config
    add_vehicle_arguments(p)
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE.json",
        help="write the findings and measurements as JSON",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canest.mapcheck import check_log

    config = load(args)
    report = check_log(config, args.log)
    for note in report.notes:
        print(f"note       {note}")
    for f in report.findings:
        print(f"finding    {f.text()}")
    if not report.findings and report.stats.get("relations_tested"):
        print("ok         no finding: the mapping gives what a correct one gives")
    elif not report.findings:
        print("ok         no finding, but the signs and units were not tested (see the notes)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.summary(), indent=2) + "\n")
    return 1 if report.findings else 0
