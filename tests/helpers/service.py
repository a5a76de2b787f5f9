"""A simulated car's input frames and a lock-step drive of the service with them (shared by
tests/unit/test_service.py and test_service_checks_clock.py)."""

from __future__ import annotations

import time

import can
import pytest

from canest.commands._bus import sim_params
from canest.frames.codec import Codec, load_dbc
from canest.service import Service
from canest.sim.scenarios import get_scenario


class Car:
    """The emulator's input frames (test1, realistic noise), with helpers to alter them."""

    NAMES = ("IMU_YAW_RATE", "IMU_ACCEL_Y", "VEHICLE_SPEED", "STEERING_ANGLE")

    def __init__(self, config, scenario: str = "test1"):
        from canest.emulator import Emulator

        params = sim_params(config, "realistic", False)
        self.codec = Codec(load_dbc(config.dbc.path))
        self.emu = Emulator(
            self.codec, get_scenario(scenario, params.vehicle), params, seed=1, truth=False
        )
        self.stuck_yaw: float | None = None
        self.ids = {n: self.codec[n].frame_id for n in self.NAMES}

    def value(self, frame: tuple[int, bytes]) -> float:
        c = self.codec.by_frame_id[frame[0]]
        return c.decode(frame[1])[c.signal_names[-1]]

    def frame(self, name: str, value: float, counter: int = 0) -> tuple[int, bytes]:
        c = self.codec[name]
        vals = [0.0] * len(c.signal_names)
        vals[-1] = value  # the data signal follows its quality flag
        return c.frame_id, c.pack(vals, counter)[0]

    def replace(self, frame: tuple[int, bytes], value: float) -> tuple[int, bytes]:
        """The same frame (same counter, good CRC) carrying another value."""
        name = self.codec.by_frame_id[frame[0]].name
        return self.frame(name, value, frame[1][1] & 0x0F)

    def frames(self, t: float) -> list[tuple[int, bytes]]:
        te, frames = self.emu.tick()
        assert te == pytest.approx(t)
        if self.stuck_yaw is not None:
            frames = [
                self.replace(f, self.stuck_yaw) if f[0] == self.ids["IMU_YAW_RATE"] else f
                for f in frames
            ]
        return frames


def drive(
    svc: Service, car: Car, t0: float, t1: float, dt: float = 0.01, mutate=None
) -> list[tuple[float, int, int]]:
    """Feed the car's frames and step from t0 to t1; returns (t, status, health) per tick."""
    out = []
    sent: list[tuple[int, bytes]] = []
    k0, k1 = round(t0 / dt), round(t1 / dt)
    for k in range(k0, k1):
        t = k * dt
        frames = car.frames(t)
        if mutate is not None:
            frames = mutate(t, frames)
        for fid, data in frames:
            svc.receive(fid, data, t)
        svc.advance(t, lambda i, d: sent.append((i, d)))
        out.append((t, svc.status, svc.health))
    return out


class FlakyBus:
    """A python-can-like bus whose receive and send fail as told; records what it sent."""

    def __init__(self, recv_errors=(), send_error=None, frames=()):
        self.recv_errors = list(recv_errors)  # exceptions raised by the first recv calls
        self.send_error = send_error
        self.frames = list(frames)  # messages returned by recv after the errors
        self.sent = []
        self.shut = False

    def set_filters(self, filters):
        self.filters = filters

    def recv(self, timeout=None):
        if self.recv_errors:
            raise self.recv_errors.pop(0)
        if self.frames:
            return self.frames.pop(0)
        time.sleep(min(timeout or 0.0, 0.005))
        return None

    def send(self, msg, timeout=None):
        if self.send_error is not None:
            raise self.send_error
        self.sent.append(msg)

    def shutdown(self):
        self.shut = True


def down(code):
    import errno

    return can.CanOperationError("Failed to receive: Network is down", getattr(errno, code))
