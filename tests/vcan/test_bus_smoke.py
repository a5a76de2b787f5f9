"""Smoke tests of the real SocketCAN set-up the end-to-end tests rely on.

They check the environment (python-can's socketcan interface, can-utils,
kernel filters, interface isolation, receive buffers) rather than canest, so
that a broken VM or host is told apart from a broken estimator.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import subprocess
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest

_CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: can_id, len, pad, data[8]


@contextlib.contextmanager
def _bus(channel: str, **kwargs: object) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="socketcan", channel=channel, **kwargs)
    try:
        yield bus
    finally:
        bus.shutdown()


def _drain(bus: can.BusABC, quiet: float = 0.2) -> list[can.Message]:
    """All messages until none arrives for ``quiet`` seconds."""
    out = []
    while (msg := bus.recv(timeout=quiet)) is not None:
        out.append(msg)
    return out


def test_python_can_send_receive(vcan_channel: str) -> None:
    with _bus(vcan_channel) as rx, _bus(vcan_channel) as tx:
        sent = [
            can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False),
            can.Message(arbitration_id=0x18FF50E5, data=b"\xca\xfe", is_extended_id=True),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
        ]
        for msg in sent:
            tx.send(msg)
        got = [rx.recv(timeout=2.0) for _ in sent]
        assert all(m is not None for m in got), f"received {got}"
        for s, g in zip(sent, got, strict=True):
            assert g is not None
            assert (g.arbitration_id, g.is_extended_id, bytes(g.data), g.dlc) == (
                s.arbitration_id,
                s.is_extended_id,
                bytes(s.data),
                len(s.data),
            )
            assert g.channel == vcan_channel
            assert not g.is_error_frame and not g.is_remote_frame
        # the sender does not get its own frames back (receive_own_messages=False)
        assert tx.recv(timeout=0.2) is None
        assert rx.recv(timeout=0.2) is None


def test_cansend_seen_by_python_can_and_candump(
    vcan_channel: str, candump: Callable[..., Any]
) -> None:
    rec = candump(vcan_channel)
    with _bus(vcan_channel) as rx:
        subprocess.run(["cansend", vcan_channel, "123#DEADBEEF"], check=True, timeout=10)
        subprocess.run(["cansend", vcan_channel, "1ABCDEF0#01"], check=True, timeout=10)
        a, b = rx.recv(timeout=2.0), rx.recv(timeout=2.0)
    assert a is not None and b is not None
    assert (a.arbitration_id, a.is_extended_id) == (0x123, False)
    assert bytes(a.data) == b"\xde\xad\xbe\xef"
    assert (b.arbitration_id, b.is_extended_id, bytes(b.data)) == (0x1ABCDEF0, True, b"\x01")

    path = rec.stop()
    lines = path.read_text().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].endswith(f" {vcan_channel} 123#DEADBEEF"), lines[0]
    f0, f1 = rec.frames()
    assert (f0.channel, f0.arbitration_id, f0.data, f0.is_extended_id) == (
        vcan_channel,
        0x123,
        b"\xde\xad\xbe\xef",
        False,
    )
    assert (f1.arbitration_id, f1.data, f1.is_extended_id) == (0x1ABCDEF0, b"\x01", True)
    # kernel receive timestamps, in order and recent
    assert f0.timestamp <= f1.timestamp
    assert abs(f1.timestamp - time.time()) < 60


def test_interfaces_are_separate(
    vcan_channels: tuple[str, str], candump: Callable[..., Any]
) -> None:
    ch0, ch1 = vcan_channels
    rec0 = candump(ch0)
    with _bus(ch0) as rx0, _bus(ch1) as rx1, _bus(ch1) as tx1:
        tx1.send(can.Message(arbitration_id=0x321, data=b"\x11\x22", is_extended_id=False))
        got = rx1.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x321 and got.channel == ch1
        assert rx0.recv(timeout=0.3) is None, f"a frame sent on {ch1} arrived on {ch0}"
    assert rec0.stop().read_text() == ""


def test_python_can_filters_are_applied_in_kernel(vcan_channel: str) -> None:
    filters = [
        {"can_id": 0x100, "can_mask": 0x7F0, "extended": False},  # 0x100..0x10F, standard only
        {"can_id": 0x18FF0000, "can_mask": 0x1FFF0000, "extended": True},
    ]
    with _bus(vcan_channel, can_filters=filters) as rx, _bus(vcan_channel) as tx:
        # python-can silently falls back to filtering in Python if the kernel
        # refuses the filter: make sure it is the kernel's
        assert rx._is_filtered, "python-can fell back to software filtering"
        ids = [
            (0x0FF, False),
            (0x100, False),
            (0x10F, False),
            (0x110, False),
            (0x200, False),
            (0x100, True),
            (0x18FF1234, True),
            (0x18FE1234, True),
        ]
        for ident, ext in ids:
            tx.send(can.Message(arbitration_id=ident, data=b"\x00", is_extended_id=ext))
        got = [(m.arbitration_id, m.is_extended_id) for m in _drain(rx)]
    assert got == [(0x100, False), (0x10F, False), (0x18FF1234, True)]


def _raw_socket(channel: str) -> socket.socket:
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    s.bind((channel,))
    return s


def test_kernel_raw_filter_drops_unwanted_ids(vcan_channel: str) -> None:
    with _raw_socket(vcan_channel) as rx, _raw_socket(vcan_channel) as tx:
        # struct can_filter {can_id, can_mask}: only standard id 0x123
        rx.setsockopt(
            socket.SOL_CAN_RAW,
            socket.CAN_RAW_FILTER,
            struct.pack("=II", 0x123, socket.CAN_SFF_MASK | socket.CAN_EFF_FLAG),
        )
        for ident in (0x122, 0x123, 0x124, 0x123 | socket.CAN_EFF_FLAG, 0x123):
            tx.send(_CAN_FRAME.pack(ident, 1, b"\x42"))
        rx.settimeout(0.3)
        got = []
        with contextlib.suppress(TimeoutError):
            while True:
                can_id, length, data = _CAN_FRAME.unpack(rx.recv(_CAN_FRAME.size))
                got.append((can_id, data[:length]))
    assert got == [(0x123, b"\x42"), (0x123, b"\x42")]


def test_receive_buffer_of_8_mib_and_burst_without_drops(
    vcan_channel: str, link_stats: Callable[[str], dict[str, dict[str, int]]]
) -> None:
    """The VM raises net.core.rmem_max so that receivers can get 8 MiB buffers;
    with one, a burst of frames all arrives, and the kernel counters agree."""
    n = 2000
    with _raw_socket(vcan_channel) as rx, _raw_socket(vcan_channel) as tx:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        # the kernel doubles the value for its bookkeeping; it caps it at rmem_max
        rcvbuf = rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if rcvbuf < 2 * (8 << 20):
            pytest.fail(
                f"SO_RCVBUF capped at {rcvbuf // 2} bytes: raise net.core.rmem_max "
                "(tools/vcan-vm does)",
                pytrace=False,
            )
        before = link_stats(vcan_channel)
        for i in range(n):
            tx.send(_CAN_FRAME.pack(0x200 + (i & 0xFF), 2, i.to_bytes(2, "little")))
        rx.settimeout(1.0)
        seq = [
            int.from_bytes(_CAN_FRAME.unpack(rx.recv(_CAN_FRAME.size))[2][:2], "little")
            for _ in range(n)
        ]
        after = link_stats(vcan_channel)
    assert seq == list(range(n))
    for d in ("tx", "rx"):
        assert after[d]["packets"] - before[d]["packets"] >= n, (d, before, after)
        assert after[d]["dropped"] == before[d]["dropped"], (d, before, after)


@pytest.mark.parametrize("line_buffered", [True, False])
def test_candump_records_a_burst_completely(
    vcan_channel: str, candump: Callable[..., Any], line_buffered: bool
) -> None:
    """The recorder's 8 MiB buffer holds a burst candump cannot keep up with, and
    stop() waits until all of it is written."""
    n = 5000
    rec = candump(vcan_channel, line_buffered=line_buffered)
    with _raw_socket(vcan_channel) as tx:
        for i in range(n):
            tx.send(_CAN_FRAME.pack(0x7F0 | (i & 0xF), 4, i.to_bytes(4, "little")))
    rec.stop()
    frames = rec.frames()
    assert [int.from_bytes(f.data, "little") for f in frames] == list(range(n))
    assert {f.arbitration_id for f in frames} == set(range(0x7F0, 0x800))
