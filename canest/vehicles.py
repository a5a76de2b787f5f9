"""Vehicle profiles: the packaged ``canest/data/vehicles/NAME.yaml`` and the vehicle DBC each needs.

A profile names the vehicle DBC it needs (``dbc.vehicle``), but canest does not ship it: it is
found next to the YAML, in a folder of ``CANEST_DBC_PATH``, or given explicitly
(``--vehicle-dbc``). `load_vehicle_config` is what `canest run`, `monitor` and `replay` call for
``--config FILE.yaml`` or ``--vehicle NAME``.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from canest.errors import ConfigError

if TYPE_CHECKING:
    from canest.config import Config

DBC_PATH_ENV = "CANEST_DBC_PATH"
"""Folders (os.pathsep-separated) searched for a vehicle DBC that is not next to its YAML."""


def vehicles_dir() -> Path:
    """The packaged vehicle profiles, ``canest/data/vehicles``."""
    return Path(str(resources.files("canest").joinpath("data", "vehicles")))


def vehicle_names() -> list[str]:
    """Names of the packaged vehicle profiles (``--vehicle NAME``)."""
    return sorted(p.stem for p in vehicles_dir().glob("*.yaml"))


def vehicle_profile_path(name: str) -> Path:
    """The YAML of a packaged profile; ConfigError naming the choices if there is none."""
    p = vehicles_dir() / f"{name}.yaml"
    if not p.is_file():
        from canest.frames.codec import did_you_mean

        names = vehicle_names()
        raise ConfigError(
            "",
            f"expected a vehicle profile, one of {', '.join(names)}, "
            f"got {name!r}{did_you_mean(name, names)}",
        )
    return p


def load_vehicle_config(
    config: str | Path | None = None,
    vehicle: str | None = None,
    vehicle_dbc: str | Path | None = None,
) -> Config:
    """The configuration of a `--config FILE.yaml` or a packaged `--vehicle NAME` profile.

    `vehicle_dbc` replaces the YAML's ``dbc.vehicle``. A relative ``dbc.vehicle`` that is not
    next to the YAML is looked up by name in the folders of $CANEST_DBC_PATH. Neither config
    nor vehicle: the packaged default (canest's own DBC).
    """
    from canest.config import default_config_path, parse_config, read_yaml

    if config is not None and vehicle is not None:
        raise ConfigError("", "expected --config FILE.yaml or --vehicle NAME, got both")
    if vehicle is not None:
        path: Path | None = vehicle_profile_path(vehicle)
    else:
        path = None if config is None else Path(config)
    if path is None:
        path = default_config_path()
    source = str(path)
    data = read_yaml(path)
    base = path.resolve().parent
    if isinstance(data, dict) and isinstance(data.get("dbc"), dict | None):
        dbc = dict(data.get("dbc") or {})
        if vehicle_dbc is not None:
            dbc["vehicle"] = str(Path(vehicle_dbc).expanduser().resolve())
        elif isinstance(dbc.get("vehicle"), str):
            dbc["vehicle"] = _find_dbc(dbc["vehicle"], base, source)
        data = {**data, "dbc": dbc}
    elif vehicle_dbc is not None:
        data = {**(data or {}), "dbc": {"vehicle": str(Path(vehicle_dbc).resolve())}}
    try:
        return parse_config(data, base_dir=base, source=path)
    except ConfigError as err:
        raise ConfigError(err.key, err.detail, source) from None


def _find_dbc(name: str, base: Path, source: str) -> str:
    p = Path(name).expanduser()
    if p.is_absolute() or (base / p).is_file():
        return name
    folders = [
        Path(d).expanduser() for d in os.environ.get(DBC_PATH_ENV, "").split(os.pathsep) if d
    ]
    for d in folders:
        if (d / p).is_file():
            return str((d / p).resolve())
    where = ", ".join(str(d) for d in [base, *folders])
    raise ConfigError(
        "dbc.vehicle",
        f"expected the vehicle DBC {name!r} (not shipped with "
        f"canest), found it in none of: {where}; give "
        f"--vehicle-dbc PATH or add its folder to {DBC_PATH_ENV}",
        source,
    )
