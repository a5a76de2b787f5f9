"""A fleet made up by the emulator: candump logs of cars that differ, for tests and benchmarks.

Each car of the model (the configuration's vehicle) has its own load (mass and yaw inertia
scaled together) and may have its own tires (C_f, C_r of every road scaled: worn or
under-inflated ones); its logs are drives of the packaged scenarios on their roads
(`SCENARIOS`: Test#1's sine over snow, wet and dry roads, lane changes and the Test#2 circle on
a dry road), each
with its own sensor-noise seed and start time, written as the emulator's frames by
`canest emulate --log` would write them. A log may have corrupted CRCs (`bad_crc`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from canest.config import Config

SCENARIOS = ("test1", "lane-change", "test2")
"""The drives a car's logs cycle through: the paper's Test#1 (snow, wet, then dry road; cut
short, less of each), lane changes and the Test#2 circle on a dry road."""
DAY_S = 86400.0
EPOCH = 1.7e9  # s, the first log's start (2023-11-14 UTC)


@dataclass(frozen=True)
class SynthLog:
    car: str
    name: str  # file name, e.g. "drive-03.log"
    scenario: str
    duration: float  # s
    seed: int
    start: float  # s since the epoch, the first frame's time stamp
    mass_scale: float = 1.0  # the car's load: m and I_z times this
    cf_scale: float = 1.0  # the car's tires: every road's C_f times this
    cr_scale: float = 1.0
    bad_crc: float = 0.0  # probability per input frame of a corrupted CRC

    @property
    def path(self) -> str:
        """Where it goes under the fleet's folder: ``CAR/NAME``."""
        return f"{self.car}/{self.name}"


def plan(
    cars: int,
    logs_per_car: int,
    duration: float,
    seed: int = 0,
    tires: dict[int, tuple[float, float]] | None = None,
    suffix: str = ".log",
) -> list[SynthLog]:
    """`cars` × `logs_per_car` logs of `duration` s. Car k's load is 0.94 … 1.06 of the model's
    (a fixed spread), its tires the model's unless `tires[k]` = (C_f scale, C_r scale); log j
    of a car drives SCENARIOS[j % 3] on day 7·j + k."""
    tires = tires or {}
    out = []
    for k in range(cars):
        mass = 0.94 + 0.12 * ((k * 7) % cars) / max(cars - 1, 1)
        cf, cr = tires.get(k, (1.0, 1.0))
        for j in range(logs_per_car):
            out.append(
                SynthLog(
                    car=f"car-{k:02d}",
                    name=f"drive-{j:02d}{suffix}",
                    scenario=SCENARIOS[j % len(SCENARIOS)],
                    duration=duration,
                    seed=seed + 1000 * k + j,
                    start=EPOCH + DAY_S * (7 * j + k),
                    mass_scale=mass,
                    cf_scale=cf,
                    cr_scale=cr,
                )
            )
    return out


def write_log(config: Config, log: SynthLog, path: str | Path) -> Path:
    """Emulate `log` with `config`'s vehicle (realistic sensor noise) into a candump log."""
    from canest.emulator import Emulator
    from canest.faults import FaultInjector, FaultSpec
    from canest.frames.codec import Codec, load_dbc
    from canest.io.candump import CandumpWriter
    from canest.sim.scenarios import get_scenario
    from canest.sim.sensors import NOISE_LEVELS

    p = config.params
    vehicle = replace(p.vehicle, m=p.vehicle.m * log.mass_scale, iz=p.vehicle.iz * log.mass_scale)
    params = replace(p, vehicle=vehicle, sensors=NOISE_LEVELS["realistic"])
    scenario = get_scenario(log.scenario, vehicle)
    segments = tuple(
        replace(s, cf=s.cf * log.cf_scale, cr=s.cr * log.cr_scale) for s in scenario.segments
    )
    scenario = replace(scenario, duration=log.duration, segments=segments)
    codec = Codec(load_dbc(config.dbc.path))
    emu = Emulator(codec, scenario, params, log.seed)
    faults = (
        FaultInjector(codec, FaultSpec(bad_crc=log.bad_crc, seed=log.seed))
        if log.bad_crc > 0.0
        else None
    )
    out = Path(path)
    with CandumpWriter(out) as w:
        while not emu.done:
            t, frames = emu.tick()
            if faults is not None:
                frames = [f for _, f in faults.apply(t, frames)]
            for frame_id, data in frames:
                w(log.start + t, frame_id, data)
    return out
