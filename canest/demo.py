"""`canest demo`: the emulator (fake ECU) and the service against each other on a CAN bus.

Two ways to drive them:
- lock-step (default on python-can's in-process `virtual` bus): the emulator sends a tick's
  frames, the service receives them and steps at that tick's time, a recorder bus takes
  every frame. Deterministic and as fast as the machine allows; it feeds the estimator exactly
  the samples `canest simulate --dt 0.01` does, so the two reports differ only by the DBC's
  quantization.
- real time (`--realtime`, and always on a real interface such as `-i socketcan -c vcan0`): the
  emulator and the service run in their own threads with their own bus objects and clocks.

Either way the accuracy report is computed from the frames as recorded on the bus and decoded
with cantools (not with canest's own codec), after checking every frame's counter and CRC.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from canest.bus import open_bus
from canest.config import Config
from canest.core.params import Params
from canest.emulator import Emulator, run_emulator
from canest.frames.codec import Codec, load_dbc
from canest.frames.e2e import E2EStatus
from canest.live import Sender, run_live
from canest.live.pycan import PythonCanSink
from canest.service import Service
from canest.sim import metrics
from canest.sim.plants import PlantSpec
from canest.sim.scenarios import Scenario
from canest.sim.sensors import Mounting

Record = tuple[float, int, bytes]  # (t s, frame id, payload)
Progress = Callable[[int, int], None]


@dataclass
class BusRecording:
    """Frames seen on the bus, decoded with cantools into named columns per message."""

    frames: list[Record] = field(default_factory=list)
    columns: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    e2e_errors: dict[str, int] = field(default_factory=dict)  # message -> frames failing E2E
    undecodable: int = 0

    def decode(self, db: Any, codec: Codec) -> None:
        """cantools decode of every frame; E2E check with canest's checker per message."""
        rows: dict[str, list[dict[str, float]]] = {}
        times: dict[str, list[float]] = {}
        checkers = {c.frame_id: (c.name, c.checker()) for c in codec if c.e2e is not None}
        for t, frame_id, data in self.frames:
            try:
                msg = db.get_message_by_frame_id(frame_id)
                values = msg.decode(data, decode_choices=False)
            except (KeyError, ValueError):
                self.undecodable += 1
                continue
            check = checkers.get(frame_id)
            if check is not None:
                status = check[1].check(data)
                if status not in (E2EStatus.OK, E2EStatus.INITIAL):
                    self.e2e_errors[check[0]] = self.e2e_errors.get(check[0], 0) + 1
            rows.setdefault(msg.name, []).append(values)
            times.setdefault(msg.name, []).append(t)
        for name, rs in rows.items():
            cols = {k: np.array([float(r[k]) for r in rs]) for k in rs[0]}
            cols["t"] = np.array(times[name])
            self.columns[name] = cols


def _latest_before(t_query: np.ndarray, t_src: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x at the latest source sample at or before each query time (zero-order hold)."""
    idx = np.searchsorted(t_src, t_query + 1e-9, side="right") - 1
    return x[np.clip(idx, 0, len(x) - 1)]


def report_from_recording(
    rec: BusRecording,
    scenario: Scenario,
    estimator: str,
    noise: str,
    nominal: str,
    params: Params,
    step_us: float | None,
    steps: int,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """The accuracy report (the keys of `canest simulate`'s) from the decoded bus recording."""
    c = rec.columns
    needed = ("CANEST_STATE", "CANEST_STIFFNESS", "SIM_TRUTH_STATE", "SIM_TRUTH_STIFFNESS")
    missing = [n for n in needed if n not in c]
    if missing:
        raise RuntimeError(f"no {', '.join(missing)} frames were recorded on the bus")
    tru = c["SIM_TRUTH_STATE"]
    est = _until(c["CANEST_STATE"], float(tru["t"][-1]))
    kst, ktr = c["CANEST_STIFFNESS"], c["SIM_TRUTH_STIFFNESS"]
    t = est["t"]
    t0 = float(tru["t"][0])
    # Rows at the estimate-frame rate; truth and stiffness held from their latest frame.
    return metrics.report_from_arrays(
        scenario=scenario.name,
        estimator=estimator,
        noise=noise,
        nominal=nominal,
        segments=scenario.segments,
        t=t - t0,
        vy_true=_latest_before(t, tru["t"], tru["VY"]),
        vy_est=est["VY"],
        r_true=_latest_before(t, tru["t"], tru["YAW_RATE"]),
        r_est=est["YAW_RATE"],
        cf_true=_latest_before(t, ktr["t"], ktr["CF"]),
        cf_est=_latest_before(t, kst["t"], kst["CF"]),
        cr_true=_latest_before(t, ktr["t"], ktr["CR"]),
        cr_est=_latest_before(t, kst["t"], kst["CR"]),
        ident_scale=params.nominal.m0 / params.vehicle.m,
        step_us=step_us,
        steps=steps,
        extra=extra,
    )


def _until(columns: dict[str, np.ndarray], t_end: float) -> dict[str, np.ndarray]:
    """The rows of a message up to `t_end` (the truth's last frame): the estimate frames a
    real-time service sends after the emulator stopped have no truth of their own (held, they
    would make a segment row of the scenario's next road out of the last one's truth)."""
    keep = columns["t"] <= t_end + 1e-9
    return {k: v[keep] for k, v in columns.items()}


@dataclass
class DemoResult:
    recording: BusRecording
    service: Service
    emulator: Emulator
    wall_s: float


def run_lockstep(
    config: Config,
    scenario: Scenario,
    sim_params: Params,
    seed: int,
    channel: str = "canest-demo",
    duration: float | None = None,
    progress: Progress | None = None,
    plant: PlantSpec | None = None,
    mounting: Mounting | None = None,
) -> DemoResult:
    """Emulator, service and recorder on one in-process `virtual` bus, tick by tick."""
    codec = Codec(load_dbc(config.dbc.path))
    emu = Emulator(codec, scenario, sim_params, seed, plant=plant, mounting=mounting)
    svc = Service.from_config(config)
    svc.phase_lock = False  # lock-step: the step already comes right after the samples
    rec = BusRecording()
    kw: dict[str, Any] = {"interface": "virtual", "channel": channel, "receive_own_messages": False}
    ticks = emu.car.n if duration is None else min(emu.car.n, round(duration / emu.dt))
    start = time.perf_counter()
    with can.Bus(**kw) as ecu_bus, can.Bus(**kw) as svc_bus, can.Bus(**kw) as rec_bus:
        send = Sender(svc.counters, PythonCanSink(svc_bus))
        for k in range(ticks):
            t, frames = emu.tick()
            for frame_id, data in frames:
                ecu_bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            while (m := svc_bus.recv(timeout=0.0)) is not None:
                svc.receive(m.arbitration_id, m.data, t)
            svc.advance(t, send)
            while (m := rec_bus.recv(timeout=0.0)) is not None:
                rec.frames.append((t, m.arbitration_id, bytes(m.data)))
            if progress is not None:
                progress(k + 1, ticks)
    return DemoResult(rec, svc, emu, time.perf_counter() - start)


def run_realtime(
    config: Config,
    scenario: Scenario,
    sim_params: Params,
    seed: int,
    bus_kwargs: dict[str, Any],
    duration: float | None = None,
    speed: float = 1.0,
    progress: Progress | None = None,
    plant: PlantSpec | None = None,
    mounting: Mounting | None = None,
) -> DemoResult:
    """Emulator and service in their own threads with their own buses; the main thread records.

    On SocketCAN the recorder uses the kernel's receive timestamps.
    """
    codec = Codec(load_dbc(config.dbc.path))
    emu = Emulator(codec, scenario, sim_params, seed, plant=plant, mounting=mounting)
    if duration is not None:
        emu.car.n = min(emu.car.n, round(duration / emu.dt))
    svc = Service.from_config(config)
    rec = BusRecording()
    stop = threading.Event()
    run_for = emu.duration / speed
    start = time.perf_counter()
    with (
        open_bus(bus_kwargs) as rec_bus,
        open_bus(bus_kwargs) as svc_bus,
        open_bus(bus_kwargs) as ecu_bus,
    ):  # (BusError, one line, if it cannot be opened)
        svc_thread = threading.Thread(
            target=run_live, args=(svc, svc_bus, stop), name="canest-service", daemon=True
        )
        svc_thread.start()
        time.sleep(0.05)  # let the service anchor its schedule before the first frame
        emu_thread = threading.Thread(
            target=run_emulator,
            args=(emu, ecu_bus, stop, speed),
            name="canest-emulator",
            daemon=True,
        )
        emu_thread.start()
        t_first: float | None = None
        end = time.monotonic() + run_for + 0.5
        total = max(1, int(run_for * 10))
        while time.monotonic() < end and (emu_thread.is_alive() or time.monotonic() < end - 0.3):
            msg = rec_bus.recv(timeout=0.05)
            if msg is not None:
                if t_first is None:
                    t_first = msg.timestamp
                rec.frames.append(
                    ((msg.timestamp - t_first) * speed, msg.arbitration_id, bytes(msg.data))
                )
            if progress is not None:
                done = min(total, int((time.perf_counter() - start) * 10))
                progress(done, total)
        stop.set()
        emu_thread.join(2.0)
        svc_thread.join(2.0)
    return DemoResult(rec, svc, emu, time.perf_counter() - start)


def status_words(rec: BusRecording) -> tuple[np.ndarray, np.ndarray]:
    """(t, Status word) rebuilt from the status frames' one-bit signals."""
    from canest.core.status import Status

    c = rec.columns.get("CANEST_STATUS")
    if c is None:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    word = np.zeros(len(c["t"]), dtype=np.int64)
    for name, member in Status.__members__.items():
        if name in c:
            word |= (c[name] > 0.5).astype(np.int64) * int(member)
    return c["t"], word


def plot_recording(
    rec: BusRecording, path: Any, scenario: Scenario, params: Params, title: str
) -> Any:
    """The run figure (`canest.plot.plot_run`) from the frames recorded on the bus."""
    from canest.core.params import DEG
    from canest.plot import plot_run

    c = rec.columns
    tru = c["SIM_TRUTH_STATE"]
    est = _until(c["CANEST_STATE"], float(tru["t"][-1]))
    t = est["t"]
    t0 = float(tru["t"][0])
    ts, words = status_words(rec)
    steer, speed = c["STEERING_ANGLE"], c["VEHICLE_SPEED"]
    ratio = params.vehicle.steering_ratio

    def hold(src: dict[str, np.ndarray], key: str) -> np.ndarray:
        return _latest_before(t, src["t"], src[key])

    return plot_run(
        path,
        t=t - t0,
        delta=hold(steer, "STEER_WHEEL_ANGLE") * DEG / ratio,
        vx=hold(speed, "SPEED"),
        cf_true=hold(c["SIM_TRUTH_STIFFNESS"], "CF"),
        cf_est=hold(c["CANEST_STIFFNESS"], "CF"),
        cr_true=hold(c["SIM_TRUTH_STIFFNESS"], "CR"),
        cr_est=hold(c["CANEST_STIFFNESS"], "CR"),
        vy_true=hold(tru, "VY"),
        vy_est=est["VY"],
        r_true=hold(tru, "YAW_RATE"),
        r_est=est["YAW_RATE"],
        status=_latest_before(t, ts, words) if len(ts) else np.zeros(len(t), dtype=np.int64),
        ident_scale=params.nominal.m0 / params.vehicle.m,
        steering_ratio=ratio,
        segments=scenario.segments,
        title=title,
    )
