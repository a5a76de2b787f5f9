"""The live loop (`canest.live.LiveLoop`) with fake frame sources and sinks, in virtual time.

No bus at all: a scripted source hands frames (or raises) on each drain, a sink records or
fails. What is checked is the loop's own job: steps due before a frame run before it, a
failing sink or source is counted and never raises, a vanished interface is reopened through
the port factory, and a bus-off episode starts, ends and reopens (`BusOff`).
"""

from __future__ import annotations

import errno
import threading

import can
import pytest

from canest.config import load_config
from canest.frames.codec import Codec, load_dbc
from canest.live import LiveLoop, Port, RxClock
from canest.live.loop import BusOff
from canest.service import Counters, Service


class Clock:
    """Virtual time: advances 1 µs per read, and by whatever a fake source sleeps."""

    def __init__(self) -> None:
        self.now = 10.0

    def __call__(self) -> float:
        self.now += 1e-6
        return self.now


class Stop(threading.Event):
    """A stop event whose waits pass in virtual time."""

    def __init__(self, clock: Clock) -> None:
        super().__init__()
        self.clock = clock

    def wait(self, timeout=None):
        self.clock.now += timeout or 0.0
        return self.is_set()


class Source:
    """Each drain: the next scripted item, after sleeping (virtual time) up to `timeout`.
    An item is a list of (frame_id, data, t_offset) frames or an exception to raise; once the
    script ends, drains sleep their timeout (a silent bus)."""

    def __init__(self, clock: Clock, script: list) -> None:
        self.clock, self.script, self.drains = clock, list(script), 0

    def drain(self, handler, timeout, deadline):
        self.drains += 1
        if not self.script:
            self.clock.now += timeout
            return
        item = self.script.pop(0)
        if isinstance(item, BaseException):
            raise item
        handler.rx_ok()
        for frame_id, data, dt in item:
            self.clock.now += dt
            handler.frame(frame_id, data, self.clock.now)


class Sink:
    def __init__(self, error: BaseException | None = None) -> None:
        self.sent: list[int] = []
        self.error = error

    def send(self, frame_id, data):
        if self.error is not None:
            raise self.error
        self.sent.append(frame_id)


class Bus:
    def __init__(self) -> None:
        self.shut = False

    def set_filters(self, filters):
        self.filters = filters

    def shutdown(self):
        self.shut = True


@pytest.fixture(scope="module")
def config():
    return load_config()


def _yaw_frames(config, n: int) -> list[tuple[int, bytes, float]]:
    yaw = Codec(load_dbc(config.dbc.path))["IMU_YAW_RATE"]
    return [(yaw.frame_id, yaw.pack([0.0] * len(yaw.signal_names), k)[0], 0.004) for k in range(n)]


def _loop(config, ports, clock, **kw):
    svc = Service.from_config(config)
    svc.phase_lock = False
    loop = LiveLoop(svc, Bus(), Stop(clock), rx=RxClock(clock, clock), ports=ports, **kw)
    return svc, loop


def test_frames_reach_the_service_with_the_steps_due_before_them(config):
    clock = Clock()
    sink = Sink()
    src = Source(clock, [_yaw_frames(config, 25)])
    svc, loop = _loop(config, lambda bus, rx: Port(bus, src, sink), clock)
    steps: list[float] = []
    frames: list[float] = []
    inner_step, inner_receive = svc._step, svc.receive
    svc._step = lambda t: (steps.append(t), inner_step(t))[1]  # type: ignore[method-assign]
    svc.receive = lambda i, d, t: (
        frames.append(t),  # type: ignore[method-assign]
        inner_receive(i, d, t),
    )[1]
    loop.run(duration=0.2)
    assert svc.counters.frames_rx == 25 and svc.counters.frames_rejected == 0
    # a frame at t comes after every step due at or before t: 4 ms apart, a step per 10 ms
    for t in frames:
        assert [s for s in steps if s <= t] == [s for s in steps if s <= t + 1e-9]
    assert steps[0] < frames[0] < steps[1] and len(steps) >= 19
    assert 0x300 in sink.sent and len(sink.sent) >= len(steps)


def test_a_failing_sink_is_counted_and_logged_once(config, caplog):
    clock = Clock()
    sink = Sink(can.CanOperationError("No buffer space available", errno.ENOBUFS))
    src = Source(clock, [])
    svc, loop = _loop(config, lambda bus, rx: Port(bus, src, sink), clock)
    with caplog.at_level("INFO", logger="canest.live"):
        loop.run(duration=0.3)
    assert svc.counters.tx_errors >= 30 and not loop.send.gone
    assert caplog.text.count("send failed") == 1


def test_a_source_that_says_the_interface_is_gone_is_reopened_through_the_port_factory(
    config, caplog
):
    clock = Clock()
    made: list[Port] = []

    def ports(bus, rx):
        script = [OSError(errno.ENODEV, "No such device")] if not made else []
        made.append(Port(bus, Source(clock, script), Sink()))
        return made[-1]

    buses = [Bus()]
    svc, loop = _loop(config, ports, clock, reopen=lambda: buses.append(Bus()) or buses[-1])
    with caplog.at_level("INFO", logger="canest.live"):
        last = loop.run(duration=0.5)
    assert svc.counters.rx_errors == 1 and svc.counters.bus_reopens == 1
    assert len(made) == 2 and last is buses[-1] and not buses[-1].shut
    assert "interface gone" in caplog.text and "bus reopened after 1 attempts" in caplog.text
    assert len(made[1].sink.sent) > 20  # type: ignore[attr-defined]


def test_a_receive_that_fails_for_long_reopens_but_a_down_link_is_waited_for(config, caplog):
    """Issue 12, item 16: GIVEN the interface down (a receive said ENETDOWN) for longer than
    REOPEN_AFTER_S, THEN the loop keeps its socket (bound, it works again once the link is up)
    instead of reopening the bus: a new socket would receive the old one's last frames, still
    queued in the kernel, as another sender's, and count them spoofed. A receive that keeps
    failing otherwise (EIO) still reopens it."""
    from canest.live.loop import REOPEN_AFTER_S

    for code, reopens in ((errno.EIO, 1), (errno.ENETDOWN, 0)):
        clock = Clock()
        made: list[Port] = []

        def ports(bus, rx, made=made, code=code, clock=clock):
            errs = [OSError(code, "failing")] * 1000 if not made else []
            made.append(Port(bus, Source(clock, errs), Sink()))
            return made[-1]

        svc, loop = _loop(config, ports, clock, reopen=Bus)
        first = loop.port.bus  # type: ignore[union-attr]
        caplog.clear()
        with caplog.at_level("INFO", logger="canest.live"):
            loop.run(duration=REOPEN_AFTER_S + 0.5)
        assert svc.counters.bus_reopens == reopens, code
        assert first.shut == bool(reopens)
        assert svc.counters.rx_errors > 10
        assert caplog.text.count("receive failed") == 1
        assert ("the interface is down" in caplog.text) == (code == errno.ENETDOWN)


def test_bus_off_starts_on_its_error_class_ends_with_a_frame_and_backs_off(monkeypatch):
    import canest.live.loop as loop

    monkeypatch.setattr(loop, "BUSOFF_REOPEN_S", (1.0, 2.0, 5.0))
    c = Counters()
    off = BusOff(c)
    off.error_frame(0x04, 0.0, True)  # another error class: no episode
    assert off.since == float("inf") and c.bus_off == 0
    off.error_frame(0x40, 1.0, True)
    off.error_frame(0x40, 1.5, True)  # the same episode
    assert (off.since, off.reopen_at, off.episodes, c.bus_off) == (1.0, 2.0, 1, 2)
    off.error_frame(0x100, 1.8, True)  # the controller restarted: the reopen postponed
    assert off.reopen_at == pytest.approx(2.8)
    off.reopening(2.8)
    off.reopening(4.8)
    assert off.reopens == 2 and off.reopen_at == pytest.approx(9.8)
    off.check_end(5.0)  # no frame since: still in bus-off
    assert off.since == 1.0
    c.frames_rx += 1
    off.check_end(5.0)
    assert off.since == off.reopen_at == float("inf")
