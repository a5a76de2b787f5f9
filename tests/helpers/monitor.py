"""3 s of test1 in lock-step, every frame on the bus: what the monitor tests watch (shared by
tests/unit/test_monitor.py and tests/scenario/test_monitor_bus.py)."""

from __future__ import annotations

from canest.config import Config
from canest.emulator import Emulator
from canest.frames.codec import Codec, load_dbc
from canest.service import Service
from canest.sim.scenarios import get_scenario

Frames = list[tuple[float, int, bytes]]


def lockstep_drive(config: Config) -> tuple[Frames, Service]:
    """3 s of test1 in lock-step: every frame on the bus (inputs, truth, estimates) with its t."""
    db = load_dbc(config.dbc.path)
    emu = Emulator(Codec(db), get_scenario("test1"), config.params, seed=0)
    svc = Service.from_config(config)
    svc.phase_lock = False
    frames: Frames = []
    now = [0.0]

    def sent(fid: int, data: bytes) -> None:
        frames.append((now[0], fid, data))

    for _ in range(300):
        t, tick = emu.tick()
        now[0] = t
        for fid, data in tick:
            svc.receive(fid, data, t)
            frames.append((t, fid, data))
        svc.advance(t, sent)
    return frames, svc
