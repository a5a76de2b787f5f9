"""The live service on a bus: frame sources and sinks (`ports`: python-can's in `pycan`, the
raw SocketCAN socket's in `socketcan`) and the loop that holds the bus's health (`loop`)."""

from canest.live.loop import LiveLoop, install_stop_signals, run_live
from canest.live.ports import Port, RxClock, Sender, port_for, prepare_bus

__all__ = [
    "LiveLoop",
    "Port",
    "RxClock",
    "Sender",
    "install_stop_signals",
    "port_for",
    "prepare_bus",
    "run_live",
]
