"""The one exception hierarchy of canest, raised only at the edges (start-up, I/O).

    CanestError
    ├── ConfigError   a configuration value or key is wrong; the message names the key path
    ├── DbcError      a DBC file is missing, unreadable or lacks a frame/signal canest needs
    └── BusError      the CAN bus cannot be opened or fails while sending/receiving

Messages say what was expected and what came, e.g.
``config key 'inputs.yaw_rate.unit': expected one of deg/s, rad/s, got 'degs'``.
The step loop never raises these: health is data (`canest.core.status`).
"""

from __future__ import annotations


class CanestError(Exception):
    """Base of every error canest raises on purpose."""


class ConfigError(CanestError):
    """Invalid configuration: a wrong value, a wrong type, an unknown or missing key."""

    def __init__(self, key: str, message: str, source: str | None = None) -> None:
        self.key = key  # dotted key path, e.g. 'inputs.yaw_rate.unit'; '' for the whole file
        self.source = source  # the YAML file, when known
        self.detail = message  # the message without the key and file
        text = f"config key {key!r}: {message}" if key else message
        super().__init__(f"{source}: {text}" if source else text)


class DbcError(CanestError):
    """A DBC that cannot be loaded, or lacks or mis-defines a message or signal canest needs."""


class BusError(CanestError):
    """The CAN bus could not be opened, or failed while sending or receiving."""
