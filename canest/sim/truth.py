"""One plant run in closed loop, recorded at the sample instants: what is true, and its cache.

`run_truth(scenario, plant, dt)` drives the plant (`canest.sim.plants`) with the driver
(`canest.sim.driver`) through the scenario and records the truth at t_k = k·dt; the sensors
(`canest.sim.sensors`) are applied afterwards, so one plant run serves every noise seed and
estimator. A run that leaves the plant's valid range (a spin, a lifted wheel, a numerical
failure) ends there: the recording stops at the last good sample, flagged `END`, and
`TruthRun.ended` says why.

MB runs are cached on disk (`cache_dir()`: `$CANEST_PLANT_CACHE`, else
`$XDG_CACHE_HOME/canest/plant`, else `~/.cache/canest/plant`; `CANEST_PLANT_CACHE=off` turns it
off), keyed by a hash of everything that determines them: the scenario (name, duration,
description, segments, bank), the plant (kind, car, step, steering rate), the sample interval, the
commonroad-vehicle-models version and the source of the modules that compute them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from canest.core.params import Vehicle
from canest.sim.car import END, PlantState
from canest.sim.driver import Driver, Maneuver, OpenLoop
from canest.sim.plants import PlantSpec
from canest.sim.roads import Road
from canest.sim.scenarios import Scenario

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]  # (samples done, samples total)

STATE_COLUMNS = (
    "s",
    "x",
    "y",
    "psi",
    "vx",
    "vy",
    "r",
    "rdot",
    "ay",
    "delta",
    "roll",
    "roll_rate",
    "roll_acc",
    "vx_wheels",
    "util_f",
    "util_r",
)
COLUMNS = ("t", *STATE_COLUMNS, "mu", "cf", "cr")
"""The float columns of a `TruthRun`, one value per sample (see `canest.sim.car.PlantState`;
`mu`, `cf`, `cr`: the road's friction and the stiffness truth [N/deg per tire] there)."""
CACHE_ENV = "CANEST_PLANT_CACHE"
CACHE_FORMAT = 1
_SOURCES = (
    "car.py",
    "driver.py",
    "limits.py",
    "mb.py",
    "plant.py",
    "plants.py",
    "roads.py",
    "scenarios.py",
    "truth.py",
)


@dataclass
class TruthRun:
    """The truth of one plant run at t_k = k·dt: the `COLUMNS` arrays and the limit `flags`."""

    dt: float
    plant: str  # e.g. "bicycle", "mb car 1 (Ford Escort)"
    columns: dict[str, np.ndarray]
    flags: np.ndarray  # int, `canest.sim.car` limit flags per sample
    ended: str | None  # why the run ended before the scenario's end, None if it did not

    @property
    def n(self) -> int:
        return len(self.flags)

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("columns")
        if cols is not None and name in cols:
            return cols[name]
        raise AttributeError(name)


def maneuver_of(scenario: Scenario) -> Maneuver:
    """The scenario's manoeuvre; an open-loop one (the paper's scenarios) is flown as given:
    its speed through the speed controller, its steering angle by the steering robot."""
    if scenario.maneuver is not None:
        return scenario.maneuver
    vx, steer, ratio = scenario.vx, scenario.steer, scenario.steering_ratio
    eps = 1e-3

    def speed(t: float, s: float) -> tuple[float, float]:
        return vx(t), (vx(t + eps) - vx(t - eps)) / (2.0 * eps)

    def delta(t: float) -> float:
        return steer(t) / ratio

    return Maneuver(v0=vx(0.0), speed=speed, steering=OpenLoop(delta))


def run_truth(
    scenario: Scenario,
    plant: PlantSpec,
    dt: float,
    vehicle: Vehicle | None = None,
    progress: Progress | None = None,
    use_cache: bool = True,
) -> TruthRun:
    """The truth of `scenario` on `plant` at the sample interval dt (cached for the MB plant)."""
    path = None
    if use_cache and plant.kind == "mb":
        folder = cache_dir()
        if folder is not None:
            path = folder / f"{cache_key(scenario, plant, dt)}.npz"
            run = _load(path, dt)
            if run is not None:
                return run
    run = _integrate(scenario, plant, dt, vehicle or Vehicle(), progress)
    if path is not None:
        _save(path, run)
    return run


def _integrate(
    scenario: Scenario, spec: PlantSpec, dt: float, vehicle: Vehicle, progress: Progress | None
) -> TruthRun:
    n = round(scenario.duration / dt)
    sub = spec.substeps(dt)
    h = dt / sub
    plant = spec.make(vehicle)
    man = maneuver_of(scenario)
    road0 = scenario.segment_at(0.0).road
    plant.start(man.v0, road0)
    driver = Driver(man, plant.linear_car(road0))
    cols = {name: np.zeros(n) for name in COLUMNS}
    flags = np.zeros(n, dtype=np.int64)
    stiffness: dict[Road, tuple[float, float]] = {}
    st = plant.state
    ended: str | None = None
    done = 0
    every = max(1, n // 100)
    for k in range(n):
        t_k = k * dt
        for j in range(sub):
            t = t_k + j * h
            st.t = t  # the plant's clock, kept exact
            road = scenario.segment_at(t + 0.5 * h).road
            delta_cmd, a_cmd = driver.command(st, h)
            bank = scenario.bank_at(t + 0.5 * h, st.s)
            reason = plant.prepare(h, delta_cmd, a_cmd, road, bank)
            if reason is None and j == 0:
                if road not in stiffness:
                    stiffness[road] = plant.stiffness(road)
                _record(cols, flags, k, t_k, st, road, stiffness[road])
                done = k + 1
            if reason is None:
                reason = plant.advance()
            if reason is not None:
                ended = f"{reason} at t = {t + h:.3f} s"
                break
        if ended is not None:
            break
        if progress is not None and (k % every == 0 or k == n - 1):
            progress(k + 1, n)
    if ended is not None:
        cols = {name: col[:done].copy() for name, col in cols.items()}
        flags = flags[:done].copy()
        if done:
            flags[-1] |= END
        log.info("%s on %s: %s", scenario.name, spec.label(), ended)
    return TruthRun(dt=dt, plant=spec.label(), columns=cols, flags=flags, ended=ended)


def _record(
    cols: dict[str, np.ndarray],
    flags: np.ndarray,
    k: int,
    t: float,
    st: PlantState,
    road: Road,
    stiffness: tuple[float, float],
) -> None:
    for name in STATE_COLUMNS:
        cols[name][k] = getattr(st, name)
    cols["t"][k] = t
    cols["mu"][k] = road.mu
    cols["cf"][k], cols["cr"][k] = stiffness
    flags[k] = st.flags


def cache_dir() -> Path | None:
    """The plant cache folder (None: caching is off)."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "canest" / "plant"


@cache
def _code_hash() -> str:
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in _SOURCES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    return h.hexdigest()


def cache_key(scenario: Scenario, plant: PlantSpec, dt: float) -> str:
    """The hash of everything that determines an MB plant run."""
    from canest.sim.mb import package_version

    what = {
        "format": CACHE_FORMAT,
        "scenario": [
            scenario.name,
            scenario.duration,
            scenario.description,
            [asdict(s) for s in scenario.segments],
            scenario.steering_ratio,
            *([] if scenario.bank is None else [scenario.bank.label]),
        ],
        "plant": [asdict(plant), plant.step],
        "dt": dt,
        "vehiclemodels": package_version(),
        "code": _code_hash(),
    }
    text = json.dumps(what, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _load(path: Path, dt: float) -> TruthRun | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            cols = {name: z[name] for name in COLUMNS}
            flags = z["flags"]
    except (OSError, KeyError, ValueError) as err:
        if path.exists():
            log.warning("plant cache %s unreadable (%s): recomputing", path, err)
        return None
    if meta.get("dt") != dt:
        return None
    return TruthRun(dt=dt, plant=meta["plant"], columns=cols, flags=flags, ended=meta["ended"])


def _save(path: Path, run: TruthRun) -> None:
    meta = json.dumps({"dt": run.dt, "plant": run.plant, "ended": run.ended})
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        arrays: dict[str, Any] = {"meta": np.array(meta), "flags": run.flags, **run.columns}
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
        tmp = None
    except OSError as err:
        log.warning("cannot write the plant cache %s: %s", path, err)
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
