"""Opening a python-can bus: a one-line `BusError` saying which bus and why, never a traceback.

`open_bus(kw)` is `can.Bus(**kw)`; a failure names the interface and channel and, where the
operating system's error number tells more than its text, what to do: no CAN in the kernel
at all (EAFNOSUPPORT), no such interface (ENODEV), an interface that is down (ENETDOWN), no
permission.
"""

from __future__ import annotations

import errno
from typing import Any

import can

from canest.errors import BusError

_HINTS: dict[int, str] = {
    errno.EAFNOSUPPORT: "this kernel has no SocketCAN (the CAN address family is not "
    "supported: load the can and can-raw modules, e.g. `modprobe vcan`, or "
    "use -i virtual, python-can's in-process bus)",
    errno.ENODEV: "there is no such interface (create it, e.g. `ip link add dev vcan0 type "
    "vcan && ip link set vcan0 up`)",
    errno.ENXIO: "there is no such interface",
    errno.ENETDOWN: "the interface is down (`ip link set IFACE up`)",
    errno.EPERM: "permission denied",
    errno.EACCES: "permission denied",
}


def explain(err: BaseException) -> str:
    """What a bus error means, in one line (its errno's hint where there is one)."""
    code = getattr(err, "errno", None) or getattr(err, "error_code", None)
    if code is None and err.__cause__ is not None:
        code = getattr(err.__cause__, "errno", None)
    hint = _HINTS.get(code) if isinstance(code, int) else None
    text = str(err).strip() or type(err).__name__
    return f"{hint} [{text}]" if hint else text


def describe(kw: dict[str, Any]) -> str:
    """``socketcan vcan0`` for the keyword arguments of `can.Bus`."""
    return " ".join(str(kw[k]) for k in ("interface", "channel") if kw.get(k) is not None)


def open_bus(kw: dict[str, Any]) -> can.BusABC:
    """`can.Bus(**kw)`, or a BusError saying which bus could not be opened and why."""
    try:
        return can.Bus(**kw)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise BusError(f"cannot open the bus {describe(kw)}: {explain(err)}") from err
