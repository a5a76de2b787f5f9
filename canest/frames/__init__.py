"""The edge between frames and numbers: DBC codec, AUTOSAR E2E, vehicle signal mapping.

`frames` may import `canest.core`; the core never imports `frames`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "canest.dbc"


def default_dbc_path() -> Path:
    """canest's own DBC: the packaged copy (``canest/data/canest.dbc``), else the repo's ``dbc/``.

    In a source tree the packaged path is a symlink to ``dbc/canest.dbc`` (one file); in an
    installed wheel it is a copy of it.
    """
    packaged = Path(str(resources.files("canest").joinpath("data", DBC_NAME)))
    if packaged.is_file():
        return packaged
    return Path(__file__).resolve().parents[2] / "dbc" / DBC_NAME


__all__ = ["DBC_NAME", "default_dbc_path"]
