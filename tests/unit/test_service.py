"""The service, I/O-free (frames straight into `Service`) and in short live-loop runs on
fake buses: rejections, faults and recovery, the clock, the outputs against the DBC (fast
feedback; the lock-step simulation and the seconds-long live-loop runs are in
tests/scenario/test_service_bus.py)."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from dataclasses import replace

import can
import pytest
from helpers.service import Car as _Car
from helpers.service import FlakyBus, down
from helpers.service import drive as _drive

from canest.commands._bus import sim_params
from canest.config import load_config
from canest.core import status as st
from canest.core.estimator import make_estimator
from canest.core.status import InputHealth
from canest.demo import report_from_recording, run_lockstep
from canest.frames.codec import Codec, load_dbc
from canest.frames.mapping import AY, YAW_RATE
from canest.live import LiveLoop, RxClock, run_live
from canest.live.ports import Port
from canest.live.socketcan import RawSink, RawSource
from canest.service import REJECT_CODES, Service
from canest.sim.scenarios import get_scenario


@pytest.fixture(scope="module")
def config():
    return load_config()


# --- faults, bad input and recovery (issue 4), I/O-free: frames straight into Service ---------


def _status(svc: Service, config) -> dict[str, float]:
    """The status frame the service would send now."""
    sent: dict[int, bytes] = {}
    for o in svc._outputs:
        o.fill(o.values)
        sent[o.codec.frame_id] = o.codec.pack(o.values, 0)[0]
    codec = svc.codec[config.outputs.status]
    return codec.decode(sent[codec.frame_id])


@pytest.fixture
def fresh(config):
    svc = Service.from_config(config)
    svc.phase_lock = False
    return svc, _Car(config)


def test_every_rejected_frame_is_counted_by_reason_and_the_service_keeps_stepping(fresh, config):
    svc, car = fresh
    _drive(svc, car, 0.0, 1.0)
    steps = svc.counters.steps
    t = 1.0
    nxt = dict(car.frames(t))
    fid, good = 0xA0, nxt[0xA0]
    cases = [
        ("dlc", fid, good[:5]),
        ("crc", fid, bytes([good[0] ^ 0x01]) + good[1:]),
        ("repeated", fid, good),  # the same counter again
        ("wrong_sequence", *car.frame("IMU_YAW_RATE", 1.0, counter=(good[1] + 8) & 0x0F)),
        ("out_of_range", *car.replace((0xA1, nxt[0xA1]), 30.0)),  # > guards.ay_max = 20 m/s²
        ("spoofed", 0x300, bytes(8)),
    ]
    svc.receive(fid, good, t)
    for reason, i, data in cases:
        before = svc.counters.rejected_by[reason]
        svc.receive(i, data, t)
        assert svc.counters.rejected_by[reason] == before + 1, reason
        assert _status(svc, config)["REJECT_REASON"] == REJECT_CODES[reason], reason
    svc.receive(fid, good, t - 0.5)
    assert svc.counters.rejected_by["time_backwards"] == 1
    assert svc.counters.frames_rejected == len(cases) + 1
    assert _status(svc, config)["FRAMES_REJECTED"] == len(cases) + 1
    assert _status(svc, config)["REJECT_REASON"] == 0  # reset once per status frame
    _drive(svc, car, 1.01, 1.5)
    assert svc.counters.steps > steps + 40
    assert svc.status & st.VY_VALID


def test_an_out_of_range_sample_is_dropped_and_the_last_good_one_held(fresh):
    svc, car = fresh
    _drive(svc, car, 0.0, 0.5)
    held = svc.inputs.value[AY]
    svc.receive(*car.frame("IMU_ACCEL_Y", -31.0), 0.5)
    assert svc.inputs.value[AY] == held


def test_a_spike_is_dropped_flagged_and_validity_returns_after_the_hold(fresh):
    """GIVEN a converged service, WHEN one a_y frame jumps by 18 m/s², THEN that sample is
    dropped, AY_FAULT is up for fault_hold_s, v_y/r invalid until recover_s after."""
    svc, car = fresh
    _drive(svc, car, 0.0, 2.0)
    assert svc.status & st.VY_VALID

    def spike(t, frames):
        if abs(t - 2.0) < 1e-9:
            return [car.replace(f, car.value(f) + 18.0) if f[0] == 0xA1 else f for f in frames]
        return frames

    trace = _drive(svc, car, 2.0, 4.0, mutate=spike)
    assert svc.counters.spikes[AY] == 1
    fault = [t for t, _, h in trace if h & InputHealth.AY_FAULT]
    assert fault[0] == pytest.approx(2.0) and fault[-1] == pytest.approx(2.49, abs=0.011)
    invalid = [t for t, w, _ in trace if not w & st.VY_VALID]
    assert invalid[-1] == pytest.approx(2.99, abs=0.011)
    frozen = [t for t, w, _ in trace if w & st.FROZEN]
    assert frozen and frozen[-1] < 2.51
    assert trace[-1][1] & st.VY_VALID and trace[-1][2] == 0


def test_a_real_step_is_accepted_after_spike_accept_samples(fresh):
    svc, car = fresh
    _drive(svc, car, 0.0, 1.0)

    def step(t, frames):
        if t >= 1.0:
            return [car.replace(f, 30.0) if f[0] == 0xA2 else f for f in frames]
        return frames

    _drive(svc, car, 1.0, 1.2, mutate=step)
    assert svc.inputs.value[2] == pytest.approx(30.0)
    assert svc.counters.spikes[2] == svc.checks.spike_accept


def test_a_stuck_yaw_rate_is_detected_while_a_y_moves_and_recovers(fresh):
    svc, car = fresh
    _drive(svc, car, 0.0, 1.0)
    car.stuck_yaw = 3.0  # deg/s
    steps = svc.counters.steps
    trace = _drive(svc, car, 1.0, 3.0)
    fault = [t for t, _, h in trace if h & InputHealth.YAW_FAULT]
    assert fault and 1.5 <= fault[0] < 3.0  # >= 0.5 s unchanged while a_y moves by > 0.5 m/s²
    assert svc.counters.stuck[YAW_RATE] == 1
    # the step is held from the detection on
    assert svc.counters.steps - steps == pytest.approx((fault[0] - 1.0) / 0.01, abs=1)
    assert not svc.status & st.VY_VALID
    car.stuck_yaw = None
    trace = _drive(svc, car, 3.0, 4.5)
    back = [t for t, w, _ in trace if w & st.VY_VALID]
    assert back and back[0] == pytest.approx(4.0, abs=0.03)  # hold 0.5 s + recover 0.5 s


def test_a_constant_input_on_a_straight_is_not_stuck(config):
    """noise none on a straight: every input constant, none moves: no false alarm."""
    params = sim_params(config, "none", False)
    svc = Service.from_config(config)
    car = _Car(config, "straight")
    from canest.emulator import Emulator

    car.emu = Emulator(car.codec, get_scenario("straight", params.vehicle), params, truth=False)
    trace = _drive(svc, car, 0.0, 5.0)
    assert all(h == 0 for _, _, h in trace[1:])
    assert svc.counters.stuck == [0, 0, 0, 0]


def test_valid_bits_come_back_only_after_recover_s_of_fresh_inputs(fresh):
    svc, car = fresh
    _drive(svc, car, 0.0, 1.0)
    _drive(svc, car, 1.0, 1.5, mutate=lambda t, f: [])  # the bus goes quiet
    assert svc.health & 0x0F == 0x0F and not svc.status & st.VY_VALID
    assert svc.status & st.FROZEN
    trace = _drive(svc, car, 1.5, 2.5)
    back = [t for t, w, _ in trace if w & st.VY_VALID]
    assert back[0] == pytest.approx(2.0, abs=0.015)


class _NanAfter:
    """Wraps an estimator: from `at` on, one step leaves v_y and C_f NaN."""

    def __init__(self, est, at):
        self.__dict__["_est"] = est
        self.__dict__["_at"] = at

    def __getattr__(self, name):
        return getattr(self._est, name)

    def __setattr__(self, name, value):
        setattr(self._est, name, value)

    def step(self, t, *inputs):
        word = self._est.step(t, *inputs)
        if self._at <= t < self._at + 0.005:
            self._est.vy = float("nan")
            self._est.cf = float("nan")
        return word


def test_a_non_finite_estimate_resets_to_the_last_good_stiffness_and_says_so(config):
    params = replace(config.params, dt=config.estimator.dt)
    est = _NanAfter(make_estimator(config.estimator.name, params), at=20.0)
    svc = Service.from_config(config, estimator=est)  # type: ignore[arg-type]
    svc.phase_lock = False
    car = _Car(config)
    _drive(svc, car, 0.0, 19.99)
    good = svc.good_learned()
    assert good is not None
    trace = _drive(svc, car, 19.99, 20.5)
    assert svc.counters.estimator_resets == 1
    resets = [t for t, w, _ in trace if w & st.RESET]
    assert resets[0] == pytest.approx(20.0) and resets[-1] < 20.0 + svc.checks.reset_hold_s + 0.02
    import math

    assert math.isfinite(est.vy) and math.isfinite(est.cf)
    assert est.cf == pytest.approx(good.cf, rel=0.05)
    status = _status(svc, config)
    assert status["CF_VALID"] in (0.0, 1.0)


# --- bus faults in the live loop (issue 4, item 6) ---------------------------------------------


def test_a_failing_receive_and_send_are_counted_logged_once_and_never_raise(config, caplog):
    svc = Service.from_config(config)
    bus = FlakyBus(
        recv_errors=[down("ENETDOWN")] * 20,
        send_error=can.CanOperationError("No buffer space available", 105),
    )
    with caplog.at_level("INFO", logger="canest.live"):
        run_live(svc, bus, threading.Event(), duration=0.4)
    c = svc.counters
    assert c.rx_errors == 20 and c.tx_errors > 30 and c.bus_reopens == 0
    text = caplog.text
    assert text.count("receive failed") == 1 and text.count("send failed") == 1
    assert "receiving works again" in text
    assert c.steps == 0 and svc.health & 0x0F == 0x0F  # no inputs: stale, not stepped


# (a link down for long is waited for, not reopened: tests/unit/test_live_loop.py)


def test_error_frames_are_counted_and_bus_off_logged_once(config, caplog):
    svc = Service.from_config(config)
    err = [can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))] * 3
    err += [can.Message(arbitration_id=0x04, is_error_frame=True, data=bytes(8))]
    with caplog.at_level("WARNING", logger="canest.live"):
        run_live(svc, FlakyBus(frames=err), threading.Event(), duration=0.2)
    c = svc.counters
    assert c.error_frames == 4 and c.bus_off == 3
    assert caplog.text.count("bus-off") == 1


def test_a_backlog_is_drained_before_each_step(config):
    """GIVEN a loop that is late (frames queued), WHEN it steps, THEN it first takes every
    frame that arrived: the inputs never go stale just because the loop was busy."""
    svc = Service.from_config(config)
    svc.phase_lock = False
    car = _Car(config)
    frames = []
    for _ in range(30):
        _, fr = car.emu.tick()
        frames += [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in fr]
    bus = FlakyBus(frames=frames)
    run_live(svc, bus, threading.Event(), duration=0.05)
    assert svc.counters.frames_rx == 120 and not bus.frames
    assert svc.health == 0


def test_run_restores_and_saves_the_learned_state(tmp_path, config):
    """`canest run` with state.path: restored at start (fingerprint matches), written at the
    end (the SIGTERM/--duration path), atomically."""
    from canest.cli import main
    from canest.config import load_config as load
    from canest.core.estimator import Learned
    from canest.persist import fingerprint, load_state, save_state, stiffness_bounds

    cfg = tmp_path / "c.yaml"
    cfg.write_text("state:\n  path: s.json\n  interval: 0.2\n")
    conf = load(cfg)
    learned = Learned(600.0, 700.0, 300.0, 400.0)
    save_state(tmp_path / "s.json", learned, fingerprint(conf))
    before = (tmp_path / "s.json").stat().st_mtime_ns
    rc = main(
        ["run", "-i", "virtual", "-c", "test-run-state", "--config", str(cfg), "--duration", "0.5"]
    )
    assert rc == 0
    res = load_state(tmp_path / "s.json", fingerprint(conf), stiffness_bounds(conf))
    assert res.learned == learned  # nothing learned without inputs: the restored values
    assert (tmp_path / "s.json").stat().st_mtime_ns > before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml", "s.json"]


def _inertia(config, learn: bool):
    ekf = replace(config.params.ekf, learn_inertia=learn)
    return replace(config, params=replace(config.params, ekf=ekf))


def test_the_learned_inertia_survives_a_restart(tmp_path, config):
    """GIVEN `learn_inertia` on and 60 s of Test#1 learned (I_z0/m0 11 % above the car's),
    WHEN the state is saved and a new service restores it, THEN it starts from the learned
    I_z/m with the same σ (not from I_z0/m0), valid again only once it learns; and the next
    save writes it back even before it does."""
    from canest.persist import StateStore

    cfg = _inertia(config, True)
    cfg = replace(cfg, state=replace(cfg.state, path=tmp_path / "s.json", interval=1.0))
    svc = Service.from_config(cfg)
    svc.phase_lock = False
    _drive(svc, _Car(cfg), 0.0, 60.0)
    learned = svc.good_learned()
    v, nom = cfg.params.vehicle, cfg.params.nominal
    assert learned is not None and learned.iz_m is not None and learned.var_iz_m is not None
    assert abs(learned.iz_m / (v.iz / v.m) - 1.0) < 0.05  # learned: it started 11 % off
    assert abs(nom.iz0 / nom.m0 / (v.iz / v.m) - 1.0) > 0.1
    assert StateStore(cfg).save(learned)
    again = Service.from_config(cfg)
    restored = StateStore(cfg).load()
    assert restored == learned
    again.restore(restored)
    est = again.estimator
    assert est.iz_m == pytest.approx(learned.iz_m, rel=1e-12)
    assert est.var_iz_m == pytest.approx(learned.var_iz_m, rel=1e-9)
    assert not est.status & st.IZ_M_VALID
    assert again.good_learned() == learned


def test_with_learn_inertia_off_a_saved_inertia_is_neither_used_nor_lost(tmp_path, config):
    """GIVEN a state file with a learned I_z/m, WHEN a service with `learn_inertia` off (the
    default) restores it and runs, THEN its I_z/m is I_z0/m0 with no σ (never IZ_M_VALID),
    what it saves carries the file's I_z/m on; a service that never learned it saves none."""
    from canest.persist import StateStore

    cfg = replace(config, state=replace(config.state, path=tmp_path / "s.json", interval=1.0))
    nom = cfg.params.nominal
    assert not cfg.params.ekf.learn_inertia
    from canest.core.estimator import Learned

    saved = Learned(1000.0, 1100.0, 900.0, 1000.0, 1.2, 0.03)
    assert StateStore(cfg).save(saved)
    svc = Service.from_config(cfg)
    svc.phase_lock = False
    svc.restore(StateStore(cfg).load())
    trace = _drive(svc, _Car(cfg), 0.0, 20.0)
    assert svc.estimator.iz_m == nom.iz0 / nom.m0 and math.isnan(svc.estimator.var_iz_m)
    assert not any(word & st.IZ_M_VALID for _, word, _ in trace)
    good = svc.good_learned()
    assert good is not None and (good.iz_m, good.var_iz_m) == (1.2, 0.03)
    fresh = Service.from_config(cfg)
    fresh.phase_lock = False
    _drive(fresh, _Car(cfg), 0.0, 20.0)
    good = fresh.good_learned()
    assert good is not None and good.iz_m is None and good.var_iz_m is None


class _StalledBus(FlakyBus):
    """The first receive stalls 0.3 s (a loaded machine), then returns the frames that arrived
    meanwhile, each with its kernel time stamp (10 ms apart)."""

    def __init__(self, ticks):
        super().__init__()
        self.ticks = ticks
        self.stalled = False

    def recv(self, timeout=None):
        if not self.stalled:
            self.stalled = True
            base = time.time()
            time.sleep(0.3)
            for k, frames in enumerate(self.ticks):
                for i, d in frames:
                    self.frames.append(
                        can.Message(
                            arbitration_id=i,
                            data=d,
                            timestamp=base + k * 0.01,
                            is_extended_id=False,
                        )
                    )
        return super().recv(timeout)


class _Recorder:
    """Wraps an estimator and records the yaw-rate input of every step."""

    def __init__(self, est):
        self.__dict__["_est"] = est
        self.__dict__["yaw"] = []

    def __getattr__(self, name):
        return getattr(self._est, name)

    def __setattr__(self, name, value):
        setattr(self._est, name, value)

    def step(self, t, yaw, *rest):
        self.yaw.append(yaw)
        return self._est.step(t, yaw, *rest)


def test_after_a_stall_the_late_steps_use_the_samples_of_their_time(config):
    """GIVEN a loop stalled 0.3 s with 30 ticks of frames waiting, WHEN it resumes, THEN each
    late step uses the frames that had arrived by its time (kernel time stamps), not all the
    newest one."""
    params = replace(config.params, dt=config.estimator.dt)
    rec = _Recorder(make_estimator(config.estimator.name, params))
    svc = Service.from_config(config, estimator=rec)  # type: ignore[arg-type]
    svc.phase_lock = False
    car = _Car(config)
    ticks = [car.emu.tick()[1] for _ in range(30)]
    run_live(svc, _StalledBus(ticks), threading.Event(), duration=0.4)
    yaw = [y for y in rec.yaw if y == y]  # the steps that had inputs
    assert len(yaw) >= 25
    assert len(set(yaw)) >= 25  # one new sample per step, as they came
    assert svc.counters.rejected_by["time_backwards"] == 0


def test_a_yaw_sender_faster_than_the_step_does_not_drag_the_schedule(config):
    """GIVEN yaw-rate frames at 5 kHz (a babbling sender) for 1 s, THEN the service still
    runs its 100 steps per second: the phase lock corrects at most once per step."""
    from canest.frames.codec import Codec

    svc = Service.from_config(config)
    yaw = Codec(load_dbc(config.dbc.path))["IMU_YAW_RATE"]
    sent: list[int] = []
    svc.advance(0.0, lambda i, d: sent.append(i))
    for k in range(1, 5001):
        t = k * 0.0002
        data, _ = yaw.pack([0.0] * len(yaw.signal_names), k - 1)
        svc.receive(yaw.frame_id, data, t)
        svc.advance(t, lambda i, d: sent.append(i))
    state = sum(1 for i in sent if i == 0x300)
    assert 98 <= state <= 102, state
    assert svc.next_step is not None and 1.0 <= svc.next_step <= 1.02


# --- the raw SocketCAN fast path and bus-off (issue 5) ------------------------------------------


class _VirtualTime:
    """A clock that advances 10 µs per read, and a wall clock W s ahead of it (no advance)."""

    W = 1_700_000_000.0

    def __init__(self):
        self.now = 100.0

    def clock(self):
        self.now += 1e-5
        return self.now

    def wall(self):
        return self.now + self.W


class _FakeCanSocket(socket.socket):
    """A raw AF_CAN socket as run_live's fast path sees it, on a Unix datagram socketpair (so
    that select() works): one datagram per frame makes it readable; `recvmsg` returns the
    frame with the kernel time stamp it "arrived" at, `cost` s of virtual time after the read
    before (the time the service spends per frame), and stops the loop after the last one."""

    family = property(lambda self: socket.AF_CAN)  # type: ignore[assignment]
    type = property(lambda self: socket.SOCK_RAW)  # type: ignore[assignment]

    def setup(self, peer, vt, frames, cost, stop):
        self.peer, self.vt, self.cost, self.stop = peer, vt, cost, stop
        self.queue = list(frames)
        self.stamps = []  # kernel time stamp (virtual clock) of each frame returned
        for _ in self.queue:
            peer.send(b"x")

    def recvmsg(self, bufsize, ancbufsize=0, flags=0):
        self.recv(1, socket.MSG_DONTWAIT)  # BlockingIOError when nothing is queued
        fid, data = self.queue.pop(0)
        self.vt.now += self.cost
        t = self.vt.now
        self.stamps.append(t)
        if not self.queue:
            self.stop.set()
        sec = int(t + self.vt.W)
        nsec = round((t + self.vt.W - sec) * 1e9)
        anc = [(socket.SOL_SOCKET, 35, struct.pack("@ll", sec, nsec))]
        cf = struct.pack("=IB3x", fid, len(data)) + data + bytes(64 - len(data))
        return cf, anc, 0, ("vcan0",)

    def send(self, data, flags=0):
        return len(data)


class _RawBus:
    """A python-can SocketCAN bus as far as the live loop looks: filters, shutdown; its
    `socket` read by the raw source and sink (`_raw_port`)."""

    def __init__(self, sock):
        self.socket = sock

    def set_filters(self, filters):
        pass

    def shutdown(self):
        pass


def _raw_port(bus, rx: RxClock) -> Port:
    return Port(bus, RawSource(bus.socket, rx), RawSink(bus.socket))


def _run_raw(svc, bus, stop, vt, **kw):
    """The live loop on the raw SocketCAN source and sink of a fake bus, in virtual time."""
    loop = LiveLoop(svc, bus, stop, rx=RxClock(vt.clock, vt.wall), ports=_raw_port, **kw)
    return loop.run()


def test_the_fast_path_runs_a_due_step_before_the_first_frame_after_its_time(config):
    """GIVEN the raw-socket fast path reading a steady stream as it comes (each frame arrives
    just before it is read, 2 ms apart), WHEN a step falls due in the middle of a batch of
    reads, THEN it runs after every frame that arrived before its time and before any frame
    that arrived after it (the kernel time stamps), not at the next batch's clock read."""
    svc = Service.from_config(config)
    svc.phase_lock = False
    car = _Car(config)
    frames = [f for _ in range(40) for f in car.emu.tick()[1]]
    vt, stop = _VirtualTime(), threading.Event()
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock = _FakeCanSocket(fileno=a.detach())
    sock.setup(b, vt, frames, 0.002, stop)
    events: list[tuple[str, float]] = []
    inner_step, inner_receive = svc._step, svc.receive

    def step(t):
        events.append(("step", t))
        inner_step(t)

    def receive(frame_id, data, t):
        events.append(("rx", sock.stamps[-1]))
        inner_receive(frame_id, data, t)

    svc._step = step  # type: ignore[method-assign]
    svc.receive = receive  # type: ignore[method-assign]
    try:
        _run_raw(svc, _RawBus(sock), stop, vt)
    finally:
        sock.close()
        b.close()
    assert svc.counters.frames_rx == len(frames) and not sock.queue
    steps = [t for kind, t in events if kind == "step"]
    assert len(steps) >= 25
    for k, (kind, t) in enumerate(events):
        if kind != "step":
            continue
        before = [s for kind_, s in events[:k] if kind_ == "rx"]
        after = [s for kind_, s in events[k + 1 :] if kind_ == "rx"]
        assert all(s < t + 1e-6 for s in before), (t, max(before))
        assert all(s >= t - 1e-6 for s in after), (t, min(after))
    assert svc.counters.rejected_by["time_backwards"] == 0


def test_the_fast_path_counts_a_bus_off_and_ends_it_with_the_next_frame(config, caplog):
    """GIVEN the raw-socket fast path, WHEN a bus-off error frame comes and input frames after
    it, THEN it is counted and logged once, and the episode ends (no reopen needed)."""
    svc = Service.from_config(config)
    car = _Car(config)
    frames = [(0x20000000 | 0x40, bytes(8))]
    frames += [f for _ in range(10) for f in car.emu.tick()[1]]
    vt, stop = _VirtualTime(), threading.Event()
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock = _FakeCanSocket(fileno=a.detach())
    sock.setup(b, vt, frames, 0.002, stop)
    reopened = []
    with caplog.at_level("INFO", logger="canest.live"):
        try:
            _run_raw(
                svc, _RawBus(sock), stop, vt, reopen=lambda: reopened.append(1) or _RawBus(sock)
            )
        finally:
            sock.close()
            b.close()
    c = svc.counters
    assert c.error_frames == 1 and c.bus_off == 1 and c.frames_rx == 40
    assert not reopened and c.bus_reopens == 0
    assert caplog.text.count("reports bus-off") == 1
    assert "frames received again" in caplog.text


# --- the outputs section against the DBC (issue 12, item 7) --------------------------------------


@pytest.mark.parametrize(
    ("outputs", "key", "expected"),
    [
        ({"state": "IMU_YAW_RATE"}, "outputs.state", "expected a message canest sends"),
        ({"state": "SIM_TRUTH_STATE"}, "outputs.state", "expected a message canest sends"),
        (
            {"stiffness": "CANEST_STATE"},
            "outputs.stiffness",
            "expected a stiffness message with the signals CF, CR, CF_STD, CR_STD, "
            "got CANEST_STATE",
        ),
        ({"status": "STEERING_ANGLE"}, "outputs.status", "expected a message canest sends"),
        ({"status": "CANEST_STIFFNESS"}, "outputs.status", "expected a status message"),
        ({"state": "CANEST_STATUS"}, "outputs.state", "expected a state message"),
        ({"state": "CANEST_STAT"}, "outputs.state", "did you mean"),
    ],
)
def test_an_output_that_is_not_a_canest_message_of_its_kind_is_refused(
    config, outputs, key, expected
):
    """Item 7: GIVEN `outputs` naming an input's message, the truth's, a message of another
    kind or none, THEN the service refuses to start with a ConfigError naming the key (not
    estimates on the IMU's ID, nor an IndexError/KeyError at the first frame)."""
    from canest.errors import ConfigError

    cfg = replace(config, outputs=replace(config.outputs, **outputs))
    with pytest.raises(ConfigError) as info:
        Service.from_config(cfg)
    assert info.value.key == key and expected in str(info.value), str(info.value)


def test_an_input_mapped_onto_an_output_message_is_refused(config):
    """Item 7: an input read from canest's own output message would be dead (every frame of
    it is taken for a spoofed one): refused, naming the input."""
    from canest.errors import ConfigError
    from canest.frames.mapping import InputSpec

    yaw = InputSpec("CANEST_STATE", ("YAW_RATE",), "rad/s")
    cfg = replace(config, inputs=replace(config.inputs, yaw_rate=yaw))
    with pytest.raises(ConfigError, match=r"inputs\.yaw_rate\.message.*outputs\.state") as info:
        Service.from_config(cfg)
    assert info.value.key == "inputs.yaw_rate.message"


def test_the_outputs_are_filled_by_signal_name(config, tmp_path):
    """Item 7: the state and stiffness values go to their signals by name: a DBC with
    YAW_RATE in bits 16-31 and VY in 32-47 (the other way round) still gets v_y in VY."""
    from pathlib import Path

    text = Path(config.dbc.path).read_text()
    vy = ' SG_ VY : 16|16@1- (0.0005,0) [-16.384|16.3835] "m/s" VEHICLE,SIM\n'
    r = ' SG_ YAW_RATE : 32|16@1- (0.0001,0) [-3.2768|3.2767] "rad/s" VEHICLE,SIM\n'
    assert vy + r in text
    p = tmp_path / "swapped.dbc"
    p.write_text(text.replace(vy + r, r.replace(" 32|", " 16|") + vy.replace(" 16|", " 32|")))
    assert tuple(Codec(load_dbc(p))["CANEST_STATE"].signal_names)[:2] == ("YAW_RATE", "VY")
    cfg = replace(config, dbc=replace(config.dbc, path=p, vehicle=p))
    svc = Service.from_config(cfg)
    svc.estimator.vy, svc.estimator.r = 0.5, -0.25
    sent: dict[int, bytes] = {}
    svc.advance(0.0, lambda i, d: sent.__setitem__(i, d))
    values = load_dbc(p).get_message_by_name("CANEST_STATE").decode(sent[0x300])
    assert values["VY"] == pytest.approx(0.5) and values["YAW_RATE"] == pytest.approx(-0.25)


def test_estimate_frames_after_the_truth_ends_make_no_segment_row(config):
    """Issue 12, item 23: GIVEN a real-time demo's recording, whose service sends estimate
    frames for a moment after the emulator (and its truth) stopped at a segment's end, THEN
    the report has no row for the next segment (with the last one's truth held into it)."""
    from canest.sim.scenarios import Segment

    params = sim_params(config, "none", False)
    sc = get_scenario("test1", params.vehicle)
    res = run_lockstep(config, replace(sc, duration=2.5), params, seed=0, channel="t-rows")
    db = load_dbc(config.dbc.path)
    rec = res.recording
    rec.decode(db, Codec(db))
    for name in ("SIM_TRUTH_STATE", "SIM_TRUTH_STIFFNESS"):  # the emulator stopped at 2 s
        cols = rec.columns[name]
        keep = cols["t"] < 2.0 - 1e-6  # (its ticks: 0, 10 ms, ..., 1.99 s)
        rec.columns[name] = {k: v[keep] for k, v in cols.items()}
    assert rec.columns["CANEST_STATE"]["t"][-1] > 2.4
    first = sc.segments[0]
    two = replace(sc, segments=(replace(first, t1=2.0), Segment("wet", 2.0, 4.0, 300.0, 300.0)))
    rep = report_from_recording(rec, two, "ekf", "none", "paper", config.params, None, 0, {})
    assert [s["name"] for s in rep["segments"]] == [first.name]


def test_the_sigmas_and_the_friction_go_out_decodable_and_saturated(config):
    """v_y's and r's σ in CANEST_STATE, μ and its σ in CANEST_GRIP, as the estimator has
    them; a σ beyond its signal's range, or none (NaN: an estimator that gives none), goes
    out at the signal's maximum."""
    db = load_dbc(config.dbc.path)
    svc = Service.from_config(config)
    est = svc.estimator
    est.vy, est.r, est.var_vy, est.var_r = 0.5, -0.25, 0.02**2, 0.003**2
    est.mu, est.var_mu = 0.85, 0.04**2
    sent: dict[int, bytes] = {}
    svc.advance(0.0, lambda i, d: sent.__setitem__(i, d))
    state = db.get_message_by_name("CANEST_STATE").decode(sent[0x300])
    grip = db.get_message_by_name("CANEST_GRIP").decode(sent[0x303])
    assert state["VY_STD"] == pytest.approx(0.02, abs=0.0025)
    assert state["YAW_RATE_STD"] == pytest.approx(0.003, abs=0.00025)
    assert grip["MU"] == pytest.approx(0.85, abs=0.001)
    assert grip["MU_STD"] == pytest.approx(0.04, abs=0.001)
    est.var_vy, est.mu, est.var_mu = 9.0, math.nan, math.nan
    svc.advance(1.0, lambda i, d: sent.__setitem__(i, d))
    state = db.get_message_by_name("CANEST_STATE").decode(sent[0x300])
    grip = db.get_message_by_name("CANEST_GRIP").decode(sent[0x303])
    assert state["VY_STD"] == pytest.approx(1.275)  # saturated, not wrapped
    assert grip["MU"] == 0.0 and grip["MU_STD"] == pytest.approx(0.51)  # unknown


def test_the_handling_figures_go_out_decodable_saturated_and_unknown_as_such(config):
    """K_us, v_char and I_z/m with their σ in CANEST_HANDLING as the estimator has them; none
    (NaN) goes out as 0 with its σ at the maximum, a neutral car's v_char (inf) at V_CHAR's
    maximum, and a σ beyond its range saturated."""
    db = load_dbc(config.dbc.path)
    msg = db.get_message_by_name("CANEST_HANDLING")
    svc = Service.from_config(config)
    est = svc.estimator
    est.k_us, est.var_k_us = 1.66, 0.12**2
    est.v_char, est.var_v_char = 24.5, 1.5**2
    est.iz_m, est.var_iz_m = 1.62, 0.08**2
    sent: dict[int, bytes] = {}
    svc.advance(0.0, lambda i, d: sent.__setitem__(i, d))
    h = msg.decode(sent[0x304])
    assert h["K_US"] == pytest.approx(1.66, abs=0.002)
    assert h["K_US_STD"] == pytest.approx(0.12, abs=0.005)
    assert h["V_CHAR"] == pytest.approx(24.5, abs=0.125)
    assert h["V_CHAR_STD"] == pytest.approx(1.5, abs=0.25)
    assert h["IZ_M"] == pytest.approx(1.62, abs=0.005)
    assert h["IZ_M_STD"] == pytest.approx(0.08, abs=0.01)
    est.k_us, est.var_k_us = -0.8, 9.0  # oversteer: v_char is the critical speed
    est.v_char, est.var_v_char = math.inf, math.inf
    est.iz_m, est.var_iz_m = math.nan, math.nan
    svc.advance(1.0, lambda i, d: sent.__setitem__(i, d))
    h = msg.decode(sent[0x304])
    assert h["K_US"] == pytest.approx(-0.8, abs=0.002)
    assert h["K_US_STD"] == pytest.approx(2.55)  # saturated
    assert h["V_CHAR"] == pytest.approx(255.75) and h["V_CHAR_STD"] == pytest.approx(63.5)
    assert h["IZ_M"] == 0.0 and h["IZ_M_STD"] == pytest.approx(0.62)  # unknown
    est.k_us, est.v_char = math.nan, math.nan
    svc.advance(2.0, lambda i, d: sent.__setitem__(i, d))
    h = msg.decode(sent[0x304])
    assert h["K_US"] == 0.0 and h["V_CHAR"] == 0.0


def _hooked_run(config, hooked: bool):
    """A second of test1 through a service (with the measurement hooks set, if `hooked`):
    the service, the frames it sent, and what its hooks saw."""
    svc = Service.from_config(config)
    svc.phase_lock = False  # (the steps exactly dt apart)
    steps: list[float] = []
    seen: list[tuple[int, bytes]] = []
    if hooked:
        svc.on_step = steps.append
        svc.on_sent = lambda i, d: seen.append((i, d))
    sent: list[tuple[int, bytes]] = []

    def send(i: int, d: bytes) -> None:
        sent.append((i, d))

    car = _Car(config)
    for k in range(100):
        t = k * 0.01
        for fid, data in car.frames(t):
            svc.receive(fid, data, t)
        svc.advance(t, send)
    return svc, sent, steps, seen


def test_the_measurement_hooks_see_every_step_and_sent_frame_and_change_nothing(config):
    # GIVEN two services on the same frames, one with the public hooks a benchmark probes with
    # WHEN both are driven for a second
    plain, plain_sent, _, _ = _hooked_run(config, False)
    svc, sent, steps, seen = _hooked_run(config, True)
    # THEN the hooks saw each step's time and each frame sent, and the frames are the same
    assert len(steps) == svc.counters.steps == plain.counters.steps > 90
    assert steps == pytest.approx([steps[0] + k * svc.dt for k in range(len(steps))])
    assert seen == sent == plain_sent
    assert len(sent) == svc.counters.frames_tx > 0
    # AND the message that paces the step phase is the yaw rate's
    assert svc.phase_id == _Car(config).ids["IMU_YAW_RATE"]


def test_a_restored_steering_offset_is_used_kept_and_survives_a_reset(tmp_path, config):
    """GIVEN a state file with a known steering offset, WHEN a service restores it, THEN the
    estimator corrects the steering by it at once, what the service saves carries it, and a
    divergence reset keeps it (the offset is the estimator's own learned state)."""
    from canest.core.estimator import Learned
    from canest.persist import StateStore

    cfg = replace(config, state=replace(config.state, path=tmp_path / "s.json", interval=1.0))
    saved = Learned(1000.0, 1100.0, 900.0, 1000.0, None, None, 0.0021, 4e-8)
    assert StateStore(cfg).save(saved)
    svc = Service.from_config(cfg)
    restored = StateStore(cfg).load()
    assert restored == saved
    svc.restore(restored)
    steer = svc.estimator.steer
    assert steer.known and steer.correction == 0.0021
    floor = 0.25 * cfg.params.ekf.steer_known_std**2  # a restored σ is at least this
    assert svc.good_learned() == saved._replace(var_steer_offset=max(4e-8, floor))
    svc._reset_estimator("a test")
    assert svc.estimator.steer.correction == 0.0021
    assert svc.good_learned().steer_offset == 0.0021
