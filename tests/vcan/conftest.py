"""Fixtures for the end-to-end tests on a real kernel SocketCAN vcan.

Every test under tests/vcan gets the ``vcan`` marker (see
``pytest_collection_modifyitems``).  The tests need vcan0 and vcan1 up; on a
machine whose kernel has no CAN, run them through the project's VM::

    tools/vcan-vm -- python3 -m pytest -m vcan tests/vcan

Without a vcan the tests are skipped, except when the environment variable
``CI`` is set: then they fail, so that CI can never pass by skipping them.

Fixtures:

``vcan_channel`` / ``vcan_channels``
    "vcan0" / ("vcan0", "vcan1"), after checking that they really work.
``candump``
    ``candump("vcan0")`` records the bus with ``candump -L`` into a file in
    ``tmp_path``; ``.stop()`` returns that file, ``.frames()`` parses it.
``link_stats``
    ``link_stats("vcan0")`` -> the kernel's interface counters (packets,
    dropped ...) from ``ip -s -j link show``; compare before/after a burst.

Set ``CANEST_CANDUMP_DIR=DIR`` to record every vcan test's traffic on all
interfaces into ``DIR/<test>.log`` (for debugging; off by default because a
recorder costs CPU, which is scarce in the VM).
"""

from __future__ import annotations

import os
import re
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from helpers.candump import CandumpRecording, read_link_stats

CHANNELS = ("vcan0", "vcan1")
_HERE = Path(__file__).resolve().parent
_HINT = "tools/vcan-vm -- python3 -m pytest -m vcan tests/vcan"


# --------------------------------------------------------------- markers ----


@pytest.hookimpl(tryfirst=True)  # before pytest's own -m selection
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Put every test under tests/vcan under the ``vcan`` marker."""
    for item in items:
        if _HERE in Path(str(item.path)).resolve().parents:
            item.add_marker(pytest.mark.vcan)


# ------------------------------------------------------- vcan presence ----


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _vcan_problem(channel: str) -> str | None:
    """Why ``channel`` is not a usable SocketCAN vcan, or None if it is."""
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError) as exc:
        return f"socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {exc} (the kernel has no CAN_RAW)"
    with sock:
        sysdir = Path("/sys/class/net") / channel
        if not sysdir.exists():
            return f"no network interface {channel} ({sysdir} does not exist)"
        if (sysdir / "type").read_text().strip() != "280":  # ARPHRD_CAN
            return f"{channel} is not a CAN interface"
        if not int((sysdir / "flags").read_text(), 16) & 0x1:  # IFF_UP
            return f"{channel} is down (ip link set {channel} up)"
        try:
            sock.bind((channel,))
        except OSError as exc:
            return f"cannot bind a CAN_RAW socket to {channel}: {exc}"
    return None


def _require_vcan(channels: tuple[str, ...]) -> None:
    problem = _vcan_problem(channels[0])
    if problem is None or problem.startswith("socket("):
        problems = [problem] if problem else []
    else:
        problems = [p for p in map(_vcan_problem, channels) if p]
    if not problems:
        return
    msg = "no real SocketCAN vcan here: " + "; ".join(problems)
    if _in_ci():
        pytest.fail(
            f"{msg}. In CI the vcan tests must run, not be skipped; run them with: {_HINT}",
            pytrace=False,
        )
    pytest.skip(f"{msg}. Run them with: {_HINT}")


@pytest.fixture(scope="session")
def _vcan_ready() -> None:
    _require_vcan(CHANNELS)


@pytest.fixture
def vcan_channel(_vcan_ready: None) -> str:
    """The name of a working vcan interface: "vcan0"."""
    return CHANNELS[0]


@pytest.fixture
def vcan_channels(_vcan_ready: None) -> tuple[str, str]:
    """Two separate working vcan interfaces: ("vcan0", "vcan1")."""
    return CHANNELS[0], CHANNELS[1]


# ---------------------------------------------------------- link stats ----


@pytest.fixture
def link_stats(_vcan_ready: None) -> Callable[[str], dict[str, dict[str, int]]]:
    """``link_stats("vcan0")`` -> {"rx": {"packets", "bytes", "errors", "dropped", ...},
    "tx": {...}}: the kernel's counters for the interface (``ip -s -j link show``)."""
    return read_link_stats


@pytest.fixture
def candump(_vcan_ready: None, tmp_path: Path) -> Iterator[Callable[..., CandumpRecording]]:
    """``rec = candump("vcan0")`` starts recording (``candump -L``) and returns once
    candump's socket is registered; ``rec.stop()`` -> path of the log.  Extra
    candump options go in ``args=("-x",)``, ``rcvbuf=``/``line_buffered=`` to
    ``CandumpRecording``.  Recordings still running at the end of the test are
    stopped."""
    started: list[CandumpRecording] = []

    def start(*channels: str, args: tuple[str, ...] = (), **kwargs: Any) -> CandumpRecording:
        chans = channels or (CHANNELS[0],)
        path = tmp_path / f"candump-{'-'.join(chans)}-{len(started)}.log"
        rec = CandumpRecording(path, chans, args, **kwargs)
        started.append(rec)
        return rec

    yield start
    for rec in started:
        rec.stop(drain_timeout=1.0)


@pytest.fixture(autouse=True)
def _record_all_traffic(request: pytest.FixtureRequest) -> Iterator[None]:
    """With CANEST_CANDUMP_DIR set, record each vcan test's traffic (all interfaces)."""
    out = os.environ.get("CANEST_CANDUMP_DIR")
    if not out or _vcan_problem(CHANNELS[0]):
        yield
        return
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid)
    rec = CandumpRecording(outdir / f"{name}.log", ("any",), line_buffered=False)
    try:
        yield
    finally:
        rec.stop()
