"""Options shared by the commands that touch a bus or the simulated car.

python-can's conventions: `-i/--interface`, `-c/--channel`, `-b/--bitrate`; where an option is
not given, the environment (`CAN_INTERFACE`, `CAN_CHANNEL`, `CAN_BITRATE`), then the
configuration file's `bus:` section. The configuration: `--config FILE.yaml`, or (commands with
`add_vehicle_arguments`) `--vehicle NAME`, a packaged profile, with `--vehicle-dbc PATH` or
`CANEST_DBC_PATH` for the vehicle DBC it names (`canest.vehicles.load_vehicle_config`).
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canest.errors import ConfigError

if TYPE_CHECKING:  # (imported where used: `canest --help` loads none of them)
    from canest.config import Config
    from canest.core.params import Params
    from canest.sim.plants import PlantSpec
    from canest.sim.sensors import Mounting

NOISE_CHOICES = ("none", "paper", "realistic")
NOMINAL_CHOICES = ("paper", "exact")


def add_bus_arguments(p: argparse.ArgumentParser, default_interface: str | None = None) -> None:
    g = p.add_argument_group("bus (python-can)")
    g.add_argument(
        "-i",
        "--interface",
        default=None,
        help="python-can interface, e.g. socketcan, virtual (env CAN_INTERFACE; "
        f"default: {default_interface or 'the config file'})",
    )
    g.add_argument(
        "-c",
        "--channel",
        default=None,
        help="channel, e.g. vcan0, can0 (env CAN_CHANNEL; default: the config file)",
    )
    g.add_argument(
        "-b",
        "--bitrate",
        type=int,
        default=None,
        help="bit rate in bit/s for interfaces that set it (env CAN_BITRATE)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.yaml",
        help="YAML configuration (default: the packaged canest/data/default.yaml)",
    )


def add_vehicle_arguments(p: argparse.ArgumentParser) -> None:
    """`--vehicle NAME` (a packaged profile instead of --config) and `--vehicle-dbc PATH`."""
    from canest.vehicles import DBC_PATH_ENV, vehicle_names

    names = ", ".join(vehicle_names()) or "none"
    g = p.add_argument_group("vehicle")
    g.add_argument(
        "--vehicle",
        default=None,
        metavar="NAME",
        help=f"a packaged vehicle profile instead of --config: {names}",
    )
    g.add_argument(
        "--vehicle-dbc",
        type=Path,
        default=None,
        metavar="PATH",
        help="the vehicle's DBC (replaces the configuration's dbc.vehicle; a "
        "relative dbc.vehicle not next to the YAML is looked up in the folders "
        f"of {DBC_PATH_ENV})",
    )


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulated vehicle")
    g.add_argument(
        "--noise",
        choices=NOISE_CHOICES,
        default="realistic",
        help="sensor noise (default: realistic)",
    )
    g.add_argument(
        "--bias", action="store_true", help="constant sensor biases: a_y 0.05 m/s², r 0.002 rad/s"
    )
    g.add_argument("--seed", type=int, default=0, help="noise seed (default: 0)")
    add_plant_arguments(g)


def add_plant_arguments(g: Any) -> None:
    """--plant, --car, --short, --steer-latency, --imu-x (docs/plants.md)."""
    g.add_argument(
        "--plant",
        choices=("bicycle", "mb"),
        default="bicycle",
        help="the true plant: bicycle (the paper's linear model) or mb (the "
        "multibody model of commonroad-vehicle-models, the extra canest[sim]) "
        "(default: bicycle)",
    )
    g.add_argument(
        "--car",
        type=int,
        choices=(1, 2, 3),
        default=1,
        help="the MB plant's car: 1 Ford Escort (front-wheel drive), 2 BMW 320i, "
        "3 VW Vanagon (default: 1)",
    )
    g.add_argument(
        "--short",
        action="store_true",
        help="the short variant of a scenario at the limit (the tests')",
    )
    g.add_argument(
        "--steer-latency",
        type=float,
        default=None,
        metavar="MS",
        help="the steering sensor lags the IMU by MS milliseconds (a closed-loop run; default 0)",
    )
    g.add_argument(
        "--imu-x",
        type=float,
        default=None,
        metavar="M",
        help="the IMU sits M metres ahead of the CG (a closed-loop run; default: "
        "0.3 on the MB plant, 0 on the bicycle)",
    )


def plant_spec(args: argparse.Namespace) -> PlantSpec:
    from canest.sim.plants import PlantSpec

    return PlantSpec(kind=args.plant, car=args.car)


def mounting(args: argparse.Namespace, spec: PlantSpec) -> Mounting | None:
    """The sensors' mounting the options ask for (None: the plant's default)."""
    from canest.sim.sensors import default_mounting

    if args.steer_latency is None and args.imu_x is None:
        return None
    m = default_mounting(spec.kind)
    if args.steer_latency is not None:
        if not 0.0 <= args.steer_latency <= 1000.0:
            raise ValueError(f"--steer-latency: expected 0 to 1000 ms, got {args.steer_latency}")
        m = replace(m, steer_latency=args.steer_latency / 1000.0)
    if args.imu_x is not None:
        m = replace(m, imu_x=args.imu_x)
    return m


def bus_kwargs(
    args: argparse.Namespace, config: Config, default_interface: str | None = None
) -> dict[str, Any]:
    """Keyword arguments for `can.Bus` from the CLI, the environment and the configuration."""
    interface = (
        args.interface
        or os.environ.get("CAN_INTERFACE")
        or config.bus.interface
        or default_interface
    )
    channel: Any = args.channel or os.environ.get("CAN_CHANNEL") or config.bus.channel
    bitrate_env = os.environ.get("CAN_BITRATE")
    bitrate = args.bitrate or (int(bitrate_env) if bitrate_env else None) or config.bus.bitrate
    if interface is None:
        raise ConfigError(
            "bus.interface",
            "expected an interface: give -i/--interface "
            "(e.g. -i socketcan -c vcan0), CAN_INTERFACE or bus.interface",
        )
    if channel is None:
        if interface != "virtual":
            raise ConfigError(
                "bus.channel",
                "expected a channel: give -c/--channel (e.g. -c vcan0), CAN_CHANNEL or bus.channel",
            )
        channel = "canest"
    kw: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate:
        kw["bitrate"] = bitrate
    if interface == "socketcan":
        kw["receive_own_messages"] = False
    return kw


def open_bus(kw: dict[str, Any]) -> Any:
    """`can.Bus(**kw)`, or a BusError saying which bus could not be opened and why
    (`canest.bus.open_bus`)."""
    from canest.bus import open_bus as open_

    return open_(kw)


def default_speed(speed: float) -> float:
    """`--speed X`: a positive, finite multiple of real time, else ValueError."""
    if not (speed > 0.0 and math.isfinite(speed)):
        raise ValueError(f"--speed: expected a positive number, got {speed}")
    return speed


def load(args: argparse.Namespace, vehicle_dbc_needed: bool = True) -> Config:
    """The configuration, with `--estimator` (if the command has it) applied.

    Commands with `add_vehicle_arguments`: `--config` or `--vehicle` (not both), the vehicle DBC
    from `--vehicle-dbc`, next to the YAML or in CANEST_DBC_PATH. Without `vehicle_dbc_needed`
    (a command that reads only canest's own frames) a vehicle DBC that is nowhere to be found
    is not an error: canest's DBC stands in for it.
    """
    from canest.config import load_config
    from canest.core.estimator import estimator_names

    if hasattr(args, "vehicle_dbc"):
        from canest.frames import default_dbc_path
        from canest.vehicles import load_vehicle_config

        try:
            config = load_vehicle_config(args.config, args.vehicle, args.vehicle_dbc)
        except ConfigError as err:
            if vehicle_dbc_needed or err.key != "dbc.vehicle" or args.vehicle_dbc is not None:
                raise
            config = load_vehicle_config(args.config, args.vehicle, default_dbc_path())
    else:
        config = load_config(getattr(args, "config", None))
    name = getattr(args, "estimator", None)
    if name is not None:
        if name not in estimator_names():
            raise ValueError(
                f"unknown estimator {name!r}: expected one of {', '.join(estimator_names())}"
            )
        config = replace(config, estimator=replace(config.estimator, name=name))
    return config


def sim_params(config: Config, noise: str, bias: bool) -> Params:
    """Parameters of the simulated car: the configured vehicle with the chosen sensors."""
    from canest.sim.sensors import BIAS, NOISE_LEVELS

    sensors = NOISE_LEVELS[noise]
    if bias:
        sensors = replace(sensors, **BIAS)
    return replace(config.params, sensors=sensors)


def with_plant(config: Config, spec: PlantSpec) -> Config:
    """The estimator is given the car it drives, as `canest.sim.run.sim_params` gives it: on
    the MB plant the configured vehicle is the car's (`nominal paper` the paper's ratios of
    its m, I_z) with the IMU where the plant's sensors sit; the bicycle plant's tire is linear
    (no friction limit), so there the `ekf` runs the linear tire."""
    if spec.kind == "bicycle":
        ekf = replace(config.params.ekf, tire="linear")
        return replace(config, params=replace(config.params, ekf=ekf))
    from canest.core.params import Nominal
    from canest.sim.run import PAPER_NOMINAL_RATIO
    from canest.sim.sensors import default_mounting

    v = replace(spec.vehicle(), steering_ratio=config.params.vehicle.steering_ratio)
    nominal = Nominal(
        m0=v.m * PAPER_NOMINAL_RATIO[0],
        iz0=v.iz * PAPER_NOMINAL_RATIO[1],
        imu_x=default_mounting(spec.kind).imu_x,
    )
    return replace(config, params=replace(config.params, vehicle=v, nominal=nominal))


def with_nominal(config: Config, nominal: str) -> Config:
    """`--nominal exact`: the estimator's m0, Iz0 are the vehicle's."""
    if nominal == "exact":
        return replace(config, params=config.params.with_exact_nominal())
    return config
