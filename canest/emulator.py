"""The fake ECU: the simulator's plant and sensors, sending canest's input frames and the truth.

Each sample tick (the shortest cycle time among the frames it sends, 10 ms in canest's DBC) the
simulated vehicle is sampled once (`canest.sim.vehicle.VehicleSim`: the same samples
`canest simulate` feeds its estimator) and every message whose cycle time has come is encoded
with its alive counter and CRC. The steering sensor reports a steering-wheel angle: the
scenario's front-wheel angle times the vehicle's steering ratio.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from canest.core.params import DEG, Params
from canest.faults import FaultInjector
from canest.frames.codec import Codec, MessageCodec
from canest.frames.e2e import AliveCounter
from canest.sim.plants import PlantSpec
from canest.sim.scenarios import Scenario
from canest.sim.sensors import Mounting
from canest.sim.vehicle import Sample, VehicleSim

INPUT_MESSAGES = ("IMU_YAW_RATE", "IMU_ACCEL_Y", "VEHICLE_SPEED", "STEERING_ANGLE")
TRUTH_MESSAGES = ("SIM_TRUTH_STATE", "SIM_TRUTH_STIFFNESS")
EMULATOR_MESSAGES = INPUT_MESSAGES + TRUTH_MESSAGES

Frame = tuple[int, bytes]


class _Tx:
    """One message the emulator sends: codec, cycle, counter, and where each value comes from."""

    def __init__(self, codec: MessageCodec, getters: dict[str, Callable[[Sample], float]]) -> None:
        if codec.cycle_time_s is None:
            raise ValueError(f"message {codec.name}: the emulator needs a GenMsgCycleTime")
        self.codec = codec
        self.cycle = codec.cycle_time_s
        self.due = 0.0
        self.counter = AliveCounter()
        self.values = codec.new_buffer()
        # Signals the emulator does not drive (quality flags) stay 0 = valid.
        self.getters = tuple((codec.index(n), g) for n, g in getters.items())


class Emulator:
    """Produces, tick by tick, the frames a vehicle (and the simulator's truth) would send."""

    def __init__(
        self,
        codec: Codec,
        scenario: Scenario,
        params: Params,
        seed: int = 0,
        truth: bool = True,
        plant: PlantSpec | None = None,
        mounting: Mounting | None = None,
    ) -> None:
        ratio_out = params.vehicle.steering_ratio / scenario.steering_ratio
        to_deg = 1.0 / DEG
        sources: dict[str, dict[str, Callable[[Sample], float]]] = {
            "IMU_YAW_RATE": {"YAW_RATE": lambda s: s.r_meas * to_deg},
            "IMU_ACCEL_Y": {"ACCEL_Y": lambda s: s.ay_meas},
            "VEHICLE_SPEED": {"SPEED": lambda s: s.vx_meas},
            "STEERING_ANGLE": {"STEER_WHEEL_ANGLE": lambda s: s.steer_meas * ratio_out * to_deg},
            "SIM_TRUTH_STATE": {"VY": lambda s: s.vy_true, "YAW_RATE": lambda s: s.r_true},
            "SIM_TRUTH_STIFFNESS": {"CF": lambda s: s.cf_true, "CR": lambda s: s.cr_true},
        }
        names = EMULATOR_MESSAGES if truth else INPUT_MESSAGES
        self.tx = [_Tx(codec[n], sources[n]) for n in names]
        self.dt = min(t.cycle for t in self.tx)
        self.car = VehicleSim(scenario, params, self.dt, seed, plant=plant, mounting=mounting)
        self.scenario = scenario
        self.frames_tx = 0

    @property
    def done(self) -> bool:
        return self.car.k >= self.car.n

    @property
    def duration(self) -> float:
        return self.car.n * self.dt

    def tick(self) -> tuple[float, list[Frame]]:
        """Sample the vehicle at the next tick; return its time and the frames due then."""
        s = self.car.sample()
        t = s.t
        frames: list[Frame] = []
        for tx in self.tx:
            if t + 1e-9 < tx.due:
                continue
            tx.due += tx.cycle
            values = tx.values
            for i, get in tx.getters:
                values[i] = get(s)
            data, _ = tx.codec.pack(values, tx.counter.next())
            frames.append((tx.codec.frame_id, data))
        self.frames_tx += len(frames)
        return t, frames


def run_emulator(
    emulator: Emulator,
    bus: can.BusABC,
    stop: threading.Event,
    speed: float = 1.0,
    clock: Callable[[], float] = time.monotonic,
    on_tick: Callable[[float], None] | None = None,
    faults: FaultInjector | None = None,
) -> int:
    """Send the emulator's frames in real time (`speed` times faster) until done or stopped.

    With `faults`, the frames pass through the injector first (`canest.faults`). Returns the
    number of frames that could not be sent (bus errors are counted, not raised).
    """
    start = clock()
    failed = 0
    while not emulator.done and not stop.is_set():
        t, frames = emulator.tick()
        if faults is not None:
            frames = [f for _, f in faults.apply(t, frames)]
        delay = start + t / speed - clock()
        if delay > 0 and stop.wait(delay):
            break
        for frame_id, data in frames:
            try:
                bus.send(
                    can.Message(
                        arbitration_id=frame_id, data=data, is_extended_id=False, dlc=len(data)
                    )
                )
            except (can.CanError, OSError, ValueError):
                failed += 1
        if on_tick is not None:
            on_tick(t)
    return failed
