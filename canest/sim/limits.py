"""Scenarios at the limit, named after the tests vehicle engineers run; closed loop, either plant.

Each is built for the plant it runs on: its amplitudes and speeds follow that plant's own
linear model (`LinearCar`: the stiffness truth, the nominal m, I_z, l_f, l_r) and its tires'
peak friction μ_peak (MB: p_dy1·μ; bicycle, which has no limit: the road's μ). The driver
(`canest.sim.driver`) flies them; the bicycle plant takes the road's linear stiffness, the MB
plant its μ. Every one has a short variant for the tests (`short=True`).

- `iso4138-ramp`  ISO 4138 steady-state circular driving, constant-speed method: 100 km/h, the
  front-wheel angle ramped slowly from 0 to 1.6 × the linear model's angle for μ_peak·g
  (40 s; short 8 s), so the car goes through its limit (dry).
- `iso3888-2`     an ISO 3888-2-like double lane change (obstacle avoidance) at 75 km/h: the
  throttle released at the entry gate, a 2.9 m path shift out over 25 m, 5.5 m in the side
  lane, back over 24.5 m; a path-following driver (5 runs 200 m apart; short 1) (dry).
- `sine-dwell`    UN R140 / FMVSS 126 sine with dwell at 80 km/h, coasting: 0.7 Hz, a 500 ms
  dwell at the second peak, amplitudes 1.5, 3, 4.5, 6.5 × A (A: the angle of 0.3 g in the
  linear model), each left-first then right-first, 7 s apart (short: 3 A left-first) (dry).
- `track`         a lap of straights and six corners at sustained 0.6–0.9 g (the corner's speed
  held through its clothoid entry and exit), 23–40 m/s, braking at 4 m/s² and the acceleration
  a small car's power allows (short: the first 20 s, straight and a 0.9 g corner) (dry).
  `track_bank` banks its corners and crowns its straights (`canest.sim.scenarios.with_bank`).
- `grip-change`   a steady 80 m corner at 0.8 μ_peak g on a dry road that turns wet mid-corner:
  the driver slows to 0.8 of the wet limit 0.5 s later (30 s, change at 15 s; short 10 s, 6 s).
- `snow-limit`    a slalom on snow at 54 km/h, 0.2 Hz, its lateral acceleration demand rising
  from 0.5 to 1.3 × μ_peak g (60 s; short 12 s, from 0.8).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from canest.core.params import Vehicle
from canest.sim.car import G, LinearCar
from canest.sim.driver import FollowCurvature, FollowPath, Maneuver, OpenLoop
from canest.sim.plants import PlantSpec
from canest.sim.roads import ROADS, Bank
from canest.sim.scenarios import Scenario, Segment

LIMIT_SCENARIOS = ("iso4138-ramp", "iso3888-2", "sine-dwell", "track", "grip-change", "snow-limit")
STEERING_RATIO = 16.0  # -, the steering sensor reports the steering-wheel angle 16·δ
LEAD = 2.0  # s of straight driving before the first manoeuvre (the estimators start)


@dataclass(frozen=True)
class CarFacts:
    """What a scenario needs to know of the plant it is built for."""

    plant: str  # the plant's label
    car: dict[str, LinearCar]  # road name -> the plant's linear model there
    mu_peak: dict[str, float]  # road name -> the tires' peak friction coefficient


def car_facts(vehicle: Vehicle, plant: PlantSpec | None) -> CarFacts:
    spec = plant or PlantSpec()
    p = spec.make(vehicle)
    return CarFacts(
        plant=spec.label(),
        car={n: p.linear_car(r) for n, r in ROADS.items()},
        mu_peak={n: p.peak_mu(r) for n, r in ROADS.items()},
    )


def _segment(facts: CarFacts, road: str, t0: float, t1: float) -> Segment:
    c = facts.car[road]
    return Segment(road, t0, t1, c.cf, c.cr, mu=ROADS[road].mu)


def _nan(t: float) -> float:
    return math.nan


def _constant(v: float) -> Callable[[float, float], tuple[float, float]]:
    def speed(t: float, s: float) -> tuple[float, float]:
        return v, 0.0

    return speed


def _scenario(
    name: str,
    description: str,
    duration: float,
    man: Maneuver,
    segments: Sequence[Segment],
    vx: Callable[[float], float] | None = None,
) -> Scenario:
    steer = _nan
    task = man.steering
    if isinstance(task, OpenLoop):
        program = task.delta

        def steer(t: float) -> float:
            return STEERING_RATIO * program(t)

    return Scenario(
        name,
        description,
        duration,
        vx or (lambda t: man.speed(t, math.nan)[0]),
        steer,
        STEERING_RATIO,
        tuple(segments),
        maneuver=man,
    )


def _iso4138(facts: CarFacts, short: bool) -> Scenario:
    v = 100.0 / 3.6
    ramp = 8.0 if short else 40.0
    duration = LEAD + ramp + 1.0
    d_end = 1.6 * facts.car["dry"].steer_for(facts.mu_peak["dry"] * G, v)

    def delta(t: float) -> float:
        return d_end * min(1.0, max(0.0, (t - LEAD) / ramp))

    man = Maneuver(v0=v, speed=_constant(v), steering=OpenLoop(delta))
    return _scenario(
        "iso4138-ramp",
        f"ISO 4138 constant-speed ramp steer at 100 km/h to {d_end:.3f} rad front wheel in "
        f"{ramp:g} s, through the limit, dry ({facts.plant})",
        duration,
        man,
        [_segment(facts, "dry", 0.0, duration)],
    )


SINE_FREQ = 0.7  # Hz
DWELL = 0.5  # s
SINE_LENGTH = 1.0 / SINE_FREQ + DWELL  # s, one manoeuvre
SINE_SPACING = 7.0  # s between manoeuvre starts
SINE_MULTIPLES = (1.5, 3.0, 4.5, 6.5)  # × A, each left-first then right-first
SINE_SHORT = (3.0,)  # × A, left-first: the short variant


def sine_with_dwell(tau: float, amp: float) -> float:
    """The sine-with-dwell profile [rad] at τ s into it: up to the second peak, the dwell
    there (500 ms), then back to zero; 0 outside [0, SINE_LENGTH)."""
    w = 2.0 * math.pi * SINE_FREQ
    t_peak = 0.75 / SINE_FREQ
    if tau < 0.0 or tau >= SINE_LENGTH:
        return 0.0
    if tau < t_peak:
        return amp * math.sin(w * tau)
    if tau < t_peak + DWELL:
        return -amp
    return amp * math.sin(w * (tau - DWELL))


def _sine_dwell(facts: CarFacts, short: bool) -> Scenario:
    v = 80.0 / 3.6
    a_ref = facts.car["dry"].steer_for(0.3 * G, v)  # A: 0.3 g in the linear model
    mults = SINE_SHORT if short else SINE_MULTIPLES
    signs = (1.0,) if short else (1.0, -1.0)
    runs = [
        (sign * m * a_ref, LEAD + i * SINE_SPACING)
        for i, (m, sign) in enumerate((m, s) for m in mults for s in signs)
    ]
    duration = runs[-1][1] + SINE_LENGTH + 3.0

    def delta(t: float) -> float:
        for amp, t0 in runs:
            if t0 <= t < t0 + SINE_LENGTH:
                return sine_with_dwell(t - t0, amp)
        return 0.0

    def coast(t: float, s: float) -> bool:
        return any(t0 <= t < t0 + SINE_LENGTH + 1.0 for _, t0 in runs)

    man = Maneuver(v0=v, speed=_constant(v), steering=OpenLoop(delta), coast=coast)
    amps = ", ".join(f"{m:g}" for m in mults)
    return _scenario(
        "sine-dwell",
        f"sine with dwell (UN R140 / FMVSS 126) at 80 km/h coasting, 0.7 Hz, {amps} × A "
        f"(A = {a_ref:.4f} rad front wheel for 0.3 g){'' if short else ', both directions'}, "
        f"dry ({facts.plant})",
        duration,
        man,
        [_segment(facts, "dry", 0.0, duration)],
    )


LC_SHIFT = 2.9  # m, lateral path shift (to the left)
LC_OUT = (6.0, 31.0)  # m from the entry gate: the path moves out over this span
LC_BACK = (36.5, 61.0)  # m, and back over this one
LC_END = 73.0  # m, the end of the exit lane: the throttle is released from 0 to here
LC_SPACING = 200.0  # m between the runs' entry gates


def _blend(xi: float, x0: float, x1: float, y0: float, y1: float) -> tuple[float, float, float]:
    """Cosine blend from y0 at x0 to y1 at x1: (y, ψ, κ) at xi in [x0, x1]."""
    length = x1 - x0
    u = (xi - x0) / length
    dy = y1 - y0
    y = y0 + dy * 0.5 * (1.0 - math.cos(math.pi * u))
    d1 = dy * 0.5 * math.pi / length * math.sin(math.pi * u)
    d2 = dy * 0.5 * (math.pi / length) ** 2 * math.cos(math.pi * u)
    return y, math.atan(d1), d2 / (1.0 + d1 * d1) ** 1.5


def lane_change_path(xi: float) -> tuple[float, float, float]:
    """(y, ψ, κ) of one double lane change at xi m after its entry gate."""
    if LC_OUT[0] <= xi < LC_OUT[1]:
        return _blend(xi, *LC_OUT, 0.0, LC_SHIFT)
    if LC_OUT[1] <= xi < LC_BACK[0]:
        return LC_SHIFT, 0.0, 0.0
    if LC_BACK[0] <= xi < LC_BACK[1]:
        return _blend(xi, *LC_BACK, LC_SHIFT, 0.0)
    return 0.0, 0.0, 0.0


def _iso3888(facts: CarFacts, short: bool) -> Scenario:
    v = 75.0 / 3.6
    runs = 1 if short else 5
    gates = [v * LEAD + i * LC_SPACING for i in range(runs)]
    duration = (gates[-1] + LC_END) / v + 3.0

    def path(x: float) -> tuple[float, float, float]:
        for g in gates:
            if g <= x < g + LC_END:
                return lane_change_path(x - g)
        return 0.0, 0.0, 0.0

    def coast(t: float, s: float) -> bool:
        return any(g <= s < g + LC_END for g in gates)

    man = Maneuver(v0=v, speed=_constant(v), steering=FollowPath(path), coast=coast)
    return _scenario(
        "iso3888-2",
        f"ISO 3888-2-like double lane change at 75 km/h, throttle released at the gate, "
        f"{LC_SHIFT:g} m shift, {runs} run{'s' if runs > 1 else ''}, dry ({facts.plant})",
        duration,
        man,
        [_segment(facts, "dry", 0.0, duration)],
    )


# The lap: (straight m, radius m (+ left, − right), angle deg, lateral acceleration in g)
TRACK = (
    (150.0, -60.0, 110.0, 0.9),
    (250.0, 150.0, 90.0, 0.8),
    (120.0, -100.0, 70.0, 0.7),
    (0.0, 250.0, 100.0, 0.6),
    (350.0, -80.0, 160.0, 0.85),
    (300.0, 120.0, 120.0, 0.75),
    (200.0, 0.0, 0.0, 0.0),
)
TRACK_TRANSITION = 30.0  # m, curvature ramps (clothoids) into and out of every corner
TRACK_V_MAX = 40.0  # m/s
TRACK_BRAKE = 4.0  # m/s², braking into the corners
TRACK_POWER = 45.0  # m²/s³, acceleration ≤ min(2 m/s², this / V_x): a small car's power
TRACK_GRID = 0.5  # m


def track_profile(mu: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, κ(s), v_ref(s)) of the lap on a grid: curvature with its transitions, and the speed
    from the corners' lateral acceleration (× the road's μ), braking and power limits."""
    pieces: list[tuple[float, float, float, float]] = []  # (length, κ start, κ end, v max)
    for straight, radius, angle, g_lat in TRACK:
        if straight > 0.0:
            pieces.append((straight, 0.0, 0.0, TRACK_V_MAX))
        if radius:
            k = 1.0 / radius
            arc = abs(radius) * math.radians(angle)
            # The corner's speed holds over its transitions too: braking ends before turn-in.
            v_corner = math.sqrt(g_lat * mu * G * abs(radius))
            pieces += [
                (TRACK_TRANSITION, 0.0, k, v_corner),
                (arc - TRACK_TRANSITION, k, k, v_corner),
                (TRACK_TRANSITION, k, 0.0, v_corner),
            ]
    ends = np.cumsum([p[0] for p in pieces])
    s = np.arange(0.0, ends[-1], TRACK_GRID)
    kappa = np.zeros_like(s)
    v_lim = np.zeros_like(s)
    start = 0.0
    for (length, k0, k1, v_max), end in zip(pieces, ends, strict=True):
        sel = (s >= start) & (s < end)
        kappa[sel] = k0 + (k1 - k0) * (s[sel] - start) / length
        v_lim[sel] = v_max
        start = end
    v = np.minimum(v_lim, TRACK_V_MAX)
    ds = TRACK_GRID
    for i in range(len(v) - 2, -1, -1):  # braking: v² ≤ v_next² + 2·a·ds
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * TRACK_BRAKE * ds))
    for i in range(1, len(v)):  # power: dv = a/v·ds
        a = min(2.0, TRACK_POWER / v[i - 1])
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * a * ds))
    return s, kappa, v


def track_bank(corner_deg: float, crown_deg: float) -> Bank:
    """The lap's road banked `corner_deg` toward the inside of every corner and crowned
    `crown_deg` on the straights (driven in the right-hand lane: the road falls to the right,
    θ > 0). Over a corner's transitions θ blends with the curvature, κ(s)/κ_corner from 0 to 1:
    θ = (1 − w)·crown − sign(κ)·w·corner. Beyond the lap: the crown."""
    s_grid, k_grid, _ = track_profile(ROADS["dry"].mu)
    w = np.zeros_like(s_grid)  # κ/|κ_corner|: ±1 in a corner (+ left), 0 on the straights
    pos = 0.0
    for straight, radius, angle, _g in TRACK:
        pos += straight
        if radius:
            span = abs(radius) * math.radians(angle) + TRACK_TRANSITION
            sel = (s_grid >= pos) & (s_grid < pos + span)
            w[sel] = k_grid[sel] * abs(radius)
            pos += span
    crown, corner = math.radians(crown_deg), math.radians(corner_deg)
    # A left corner (κ > 0) banked inward has its left side lower: θ < 0.
    theta_grid = (1.0 - np.abs(w)) * crown - w * corner
    s_end = float(s_grid[-1])

    def theta(t: float, s: float) -> float:
        return float(np.interp(s, s_grid, theta_grid)) if s < s_end else crown

    return Bank(f"corners {corner_deg:g}° inward, straights crowned {crown_deg:g}°", theta)


def limit_bank(name: str, corner_deg: float, crown_deg: float) -> Bank:
    """The bank of limit scenario `name`: the track's corners banked `corner_deg` inward and
    its straights crowned `crown_deg` (`track_bank`); any other scenario, a road crowned
    `crown_deg` throughout (it has no corners to bank: ValueError if `corner_deg` is not 0)."""
    if name == "track":
        return track_bank(corner_deg, crown_deg)
    if corner_deg:
        raise ValueError(f"bank: only the track has corners to bank, not {name!r}")
    return Bank(f"crowned {crown_deg:g}°", Bank.constant(crown_deg).theta)


def _track(facts: CarFacts, short: bool) -> Scenario:
    s_grid, k_grid, v_grid = track_profile(ROADS["dry"].mu)
    dvds = np.gradient(v_grid, s_grid)
    lap_time = float(np.sum(TRACK_GRID / v_grid))
    duration = 20.0 if short else math.floor(lap_time)
    s_end = float(s_grid[-1])

    def kappa(s: float) -> float:
        return float(np.interp(s, s_grid, k_grid)) if s < s_end else 0.0

    def speed(t: float, s: float) -> tuple[float, float]:
        if math.isnan(s):
            return float(v_grid[0]), 0.0
        v = float(np.interp(s, s_grid, v_grid))
        return v, v * float(np.interp(s, s_grid, dvds))

    man = Maneuver(v0=float(v_grid[0]), speed=speed, steering=FollowCurvature(kappa))
    return _scenario(
        "track",
        f"a track lap ({s_end / 1000:.2f} km, {lap_time:.0f} s): six corners at 0.6–0.9 g, "
        f"{v_grid.min():.0f}–{v_grid.max():.0f} m/s"
        f"{', the first 20 s' if short else ''}, dry ({facts.plant})",
        duration,
        man,
        [_segment(facts, "dry", 0.0, duration)],
    )


GRIP_RADIUS = 80.0  # m
GRIP_SHARE = 0.8  # -, of the road's μ_peak·g
GRIP_REACTION = 0.5  # s from the change until the driver slows
GRIP_DECEL = 0.5  # m/s²


def _grip_change(facts: CarFacts, short: bool) -> Scenario:
    t_change, duration = (6.0, 10.0) if short else (15.0, 30.0)
    v1 = math.sqrt(GRIP_SHARE * facts.mu_peak["dry"] * G * GRIP_RADIUS)
    v2 = math.sqrt(GRIP_SHARE * facts.mu_peak["wet"] * G * GRIP_RADIUS)
    s_in, s_ramp = 40.0, 40.0

    def kappa(s: float) -> float:
        return min(1.0, max(0.0, (s - s_in) / s_ramp)) / GRIP_RADIUS

    t_slow = t_change + GRIP_REACTION

    def speed(t: float, s: float) -> tuple[float, float]:
        if t < t_slow:
            return v1, 0.0
        v = v1 - GRIP_DECEL * (t - t_slow)
        return (v, -GRIP_DECEL) if v > v2 else (v2, 0.0)

    man = Maneuver(v0=v1, speed=speed, steering=FollowCurvature(kappa))
    return _scenario(
        "grip-change",
        f"a {GRIP_RADIUS:g} m corner at {v1:.1f} m/s ({GRIP_SHARE:g} μ_peak g dry), the road "
        f"turns wet at {t_change:g} s, the driver slows to {v2:.1f} m/s ({facts.plant})",
        duration,
        man,
        [_segment(facts, "dry", 0.0, t_change), _segment(facts, "wet", t_change, duration)],
    )


SNOW_SPEED = 15.0  # m/s
SNOW_FREQ = 0.2  # Hz


def _snow_limit(facts: CarFacts, short: bool) -> Scenario:
    v = SNOW_SPEED
    duration = 12.0 if short else 60.0
    first = 0.8 if short else 0.5
    last = 1.3
    a_lim = facts.mu_peak["snow"] * G
    wavelength = v / SNOW_FREQ
    s0 = v * LEAD
    s1 = v * duration

    def kappa(s: float) -> float:
        if s < s0:
            return 0.0
        share = first + (last - first) * min(1.0, (s - s0) / (s1 - s0))
        return share * a_lim / (v * v) * math.sin(2.0 * math.pi * (s - s0) / wavelength)

    man = Maneuver(v0=v, speed=_constant(v), steering=FollowCurvature(kappa))
    return _scenario(
        "snow-limit",
        f"a slalom on snow at {v * 3.6:.0f} km/h, {SNOW_FREQ:g} Hz, demand {first:g} → {last:g}"
        f" × μ_peak g ({facts.plant})",
        duration,
        man,
        [_segment(facts, "snow", 0.0, duration)],
    )


_BUILDERS: dict[str, Callable[[CarFacts, bool], Scenario]] = {
    "iso4138-ramp": _iso4138,
    "iso3888-2": _iso3888,
    "sine-dwell": _sine_dwell,
    "track": _track,
    "grip-change": _grip_change,
    "snow-limit": _snow_limit,
}


def limit_scenario(
    name: str, vehicle: Vehicle, plant: PlantSpec | None = None, short: bool = False
) -> Scenario:
    """The scenario `name` at the limit, built for `plant` (default: the bicycle of `vehicle`)."""
    try:
        build = _BUILDERS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}: expected one of {', '.join(LIMIT_SCENARIOS)}"
        ) from None
    return build(car_facts(vehicle, plant), short)
