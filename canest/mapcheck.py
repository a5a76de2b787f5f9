"""The mapping check (`canest check LOG --config …`): does a configuration's mapping of a car's
signals give the four inputs the estimator expects, in its units and signs? Tested against a
recording before the estimates are trusted; each finding names the key to change and the value
to try.

The log's mapped frames are decoded as the service decodes them (`InputMapper`), the four inputs
held on a 20 Hz grid and smoothed over 0.5 s, and these relations tested where the car moves
(V_x > 5 m/s):

    a_y ≈ V_x·r                  kinematics of a car in a steady turn (v̇_y small): the slope
                                 k of a_y on V_x·r is 1; k < 0 is a sign swapped (a_y's, or
                                 the yaw rate's if the steering says so), |k| ≈ 1/57.3 or
                                 57.3 a yaw rate in the other angle unit, ≈ 9.81^±1 a_y in g,
                                 ≈ 3.6^±1 V_x in km/h
    r ~ δ                        positive left both: r correlates positively with the steering
    δ_f ≈ L·r/V_x + K·a_y        the kinematic steering angle plus the understeer term: the
                                 slope c of the mapped front-wheel angle on the right-hand
                                 side is the true over the configured steering ratio (K is
                                 fitted where the speeds vary enough, else 2 deg/g)
    frame rates                  each message's median period against its DBC cycle time, and
                                 its longest gap against the input's timeout
    stuck signals                an input that never changes over the log

`check_inputs` runs on arrays (the replay's trace too: `canest replay` prints a pointer to
`canest check` when the same signs show); `check_log` reads a log first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canest.config import Config, naming_the_file
from canest.frames.mapping import INPUTS, N_INPUTS, UNITS, InputMapper, load_vehicle_dbc

GRID_S = 0.05
"""s, the grid the inputs are compared on."""
SMOOTH_S = 0.5
"""s, the moving average over which they are smoothed (sensor noise; the relations are slow)."""
MOVING = 2.0
"""m/s: the relations are tested only above this speed."""
TURNING = 0.2
"""m/s²: |V_x·r| (or |a_y|) above which a sample counts as in a turn."""
MIN_TURN_S = 2.0
"""s of turning needed before the a_y and steering relations are judged."""
MIN_CORR = 0.5
"""The correlation a relation needs before its slope is judged."""
SLOPE_OK = 1.6
"""a_y / (V_x·r) within [1/SLOPE_OK, SLOPE_OK]: no finding (a sensor ahead of the CG, v̇_y)."""
FACTOR_TOL = 1.45
"""A slope within this factor of 57.3, 9.81 or 3.6 (or their inverses) is that unit mistake."""
RATIO_OK = 1.5
"""Estimated over configured steering ratio within [1/RATIO_OK, RATIO_OK]: no finding."""
K_TYPICAL = 2.0 * math.pi / 180.0 / 9.80665
"""rad/(m/s²): a passenger car's understeer gradient, 2 deg/g, where the log cannot tell."""
RATE_TOL = 1.5
"""A message's median period off its DBC cycle time by more than this factor is a finding."""
FAILED_SHARE = 0.5
"""More than this share of a message's frames failing its integrity check is a finding."""
OUT_OF_ORDER_SHARE = 0.01
"""More than this share of the mapped frames out of time order is a finding (fewer: a note)."""

DEG = math.pi / 180.0
UNIT_FACTORS = (("yaw_rate", 180.0 / math.pi), ("ay", 9.80665), ("vx", 3.6))


@dataclass
class Finding:
    """One thing the check found: what, the key to change and the value to try."""

    what: str
    key: str
    value: str

    def text(self) -> str:
        return f"{self.what}: try {self.key}: {self.value}"


@dataclass
class CheckReport:
    findings: list[Finding] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what was measured, what could not be
    stats: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {
            "findings": [vars(f) for f in self.findings],
            "notes": self.notes,
            "stats": self.stats,
        }


def _grid(t: np.ndarray, v: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The zero-order hold of samples (t, v) at the grid's times (NaN before the first)."""
    k = np.searchsorted(t, grid, side="right") - 1
    out = v[np.maximum(k, 0)].astype(float)
    out[k < 0] = np.nan
    return out


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    return np.convolve(x, np.ones(n) / n, mode="same")


def _fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The slope of y on x with an intercept (biases aside), and their correlation."""
    xc, yc = x - x.mean(), y - y.mean()
    sxx, syy = float(xc @ xc), float(yc @ yc)
    if sxx <= 0.0 or syy <= 0.0:
        return math.nan, 0.0
    sxy = float(xc @ yc)
    return sxy / sxx, sxy / math.sqrt(sxx * syy)


def _near(k: float, factor: float) -> bool:
    return abs(math.log(abs(k)) - math.log(factor)) < math.log(FACTOR_TOL)


def _other_unit(name: str, current: str, factor: float) -> str | None:
    """The unit of input `name` whose SI factor is the current one's times `factor` (within
    FACTOR_TOL): what the signal really is in."""
    f = UNITS[name][current]
    for unit, g in UNITS[name].items():
        if unit != current and _near(g / f, factor):
            return unit
    return None


def check_inputs(config: Config, t: list[np.ndarray], v: list[np.ndarray]) -> CheckReport:
    """The relations of the module docstring on each input's samples: `t[i]`, `v[i]` (s, SI
    as mapped by `config`), in time order."""
    rep = CheckReport()
    _constant_inputs(config, v, rep)
    if any(len(x) < 2 for x in t):
        missing = [n for n, x in zip(INPUTS, t, strict=True) if len(x) < 2]
        rep.notes.append(f"no samples of {', '.join(missing)}: nothing to compare")
        return rep
    t0 = max(float(x[0]) for x in t)
    t1 = min(float(x[-1]) for x in t)
    if t1 - t0 < 5.0:
        rep.notes.append(f"{t1 - t0:.1f} s with all four inputs: too short to compare")
        return rep
    grid = np.arange(t0, t1, GRID_S)
    n = max(1, round(SMOOTH_S / GRID_S))
    r, ay, vx, delta = (_smooth(_grid(t[i], v[i], grid), n) for i in range(N_INPUTS))
    ok = np.isfinite(r) & np.isfinite(ay) & np.isfinite(vx) & np.isfinite(delta)
    moving = ok & (vx > MOVING)
    rep.stats["moving_s"] = float(moving.sum() * GRID_S)
    _speed_unit(config, vx[ok], rep)
    vr = vx * r
    turn = moving & ((np.abs(vr) > TURNING) | (np.abs(ay) > TURNING))
    rep.stats["turning_s"] = float(turn.sum() * GRID_S)
    if turn.sum() * GRID_S < MIN_TURN_S:
        rep.notes.append(
            f"{rep.stats['turning_s']:.1f} s in turns above {MOVING:g} m/s: too "
            f"little to test a_y ≈ V_x·r and the steering"
        )
        return rep
    if _one_sided(config, rep, {"yaw_rate": r, "ay": ay, "steer": delta}, moving, v):
        return rep
    k, rho = _fit(vr[turn], ay[turn])
    rep.stats["ay_per_vx_r"] = k
    rep.stats["ay_vx_r_corr"] = rho
    _, rho_r = _fit(delta[turn], r[turn])
    rep.stats["r_steer_corr"] = rho_r
    if abs(rho) < MIN_CORR and abs(rho_r) < MIN_CORR:
        rep.notes.append(
            f"a_y and V_x·r correlate at {rho:.2f}, the yaw rate and the steering at "
            f"{rho_r:.2f} in {rep.stats['turning_s']:.1f} s of turns (below {MIN_CORR:g}): "
            f"signs, units and the steering ratio not judged"
        )
        return rep
    rep.stats["relations_tested"] = True
    signs_right = _signs_and_units(config, rep, k, rho, rho_r)
    if signs_right and rho >= MIN_CORR and rho_r >= MIN_CORR and 1.0 / SLOPE_OK <= k <= SLOPE_OK:
        _ratio(config, rep, r, ay, vx, delta, turn & (np.abs(ay) < 4.0))
    return rep


def _one_sided(
    config: Config,
    rep: CheckReport,
    lateral: dict[str, np.ndarray],
    moving: np.ndarray,
    v: list[np.ndarray],
) -> bool:
    """A finding (and True) for a lateral input that never takes one sign while the other two
    turn both ways: a magnitude mapped without its sign (a sign-magnitude signal whose sign bit
    is not `sign_signal`)."""
    both = {}
    for name, x in lateral.items():
        x = x[moving]
        big = float(np.percentile(np.abs(x), 95)) if len(x) else 0.0
        if big <= 0.0:
            both[name] = False
            continue
        pos = float((x > 0.2 * big).sum() * GRID_S)
        neg = float((x < -0.2 * big).sum() * GRID_S)
        both[name] = min(pos, neg) >= MIN_TURN_S / 2
    for name in lateral:
        others = [n for n in lateral if n != name]
        raw = v[INPUTS.index(name)]
        if both[name] or not all(both[n] for n in others) or len(raw) < 20:
            continue
        lo, hi = float(np.nanmin(raw)), float(np.nanmax(raw))
        if lo < 0.0 < hi:
            continue
        spec = getattr(config.inputs, name)
        rep.findings.append(
            Finding(
                f"{name} is never {'negative' if lo >= 0.0 else 'positive'} while "
                f"{' and '.join(others)} turn both ways: "
                f"{spec.message}.{'+'.join(spec.signals)} is a magnitude without its sign",
                f"inputs.{name}.sign_signal",
                f"the sign bit of {spec.message} (a 1-bit signal, e.g. *_VZ_*, *_SIGN)",
            )
        )
        return True
    return False


def _constant_inputs(config: Config, v: list[np.ndarray], rep: CheckReport) -> None:
    """A finding per input whose value never changes over the log (20 samples or more)."""
    specs = config.inputs.as_tuple()
    for i, name in enumerate(INPUTS):
        if len(v[i]) >= 20 and float(np.nanmax(v[i]) - np.nanmin(v[i])) == 0.0:
            spec = specs[i]
            rep.findings.append(
                Finding(
                    f"{name} never changes over the log ({len(v[i])} samples of "
                    f"{spec.message}.{'+'.join(spec.signals)} at {float(v[i][0]):.4g} SI): "
                    f"a signal this car does not fill, or the wrong one",
                    f"inputs.{name}.signal",
                    f"another signal of {spec.message} (or another message)",
                )
            )


def _speed_unit(config: Config, vx: np.ndarray, rep: CheckReport) -> None:
    """V_x's 99th percentile (its finite samples `vx`); above 70 m/s, a speed in km/h?"""
    p99 = float(np.percentile(np.abs(vx), 99)) if len(vx) else 0.0
    rep.stats["vx_p99"] = p99
    if p99 > 70.0 and config.inputs.vx.unit != "km/h":
        rep.findings.append(
            Finding(
                f"V_x reaches {p99:.0f} m/s ({p99 * 3.6:.0f} km/h): a "
                f"speed in km/h read as {config.inputs.vx.unit}?",
                "inputs.vx.unit",
                "km/h",
            )
        )


def _signs_and_units(config: Config, rep: CheckReport, k: float, rho: float, rho_r: float) -> bool:
    """The findings of the fits in turns (a_y ≈ k·V_x·r with correlation rho; the yaw rate
    against the steering, correlation rho_r): a wrong sign of a_y, of the yaw rate or of the
    steering, a unit off by a factor. True if no sign is found wrong."""
    yaw_sign_wrong = False
    steer_sign_wrong = False
    if abs(rho) >= MIN_CORR and math.isfinite(k):
        if k < 0:
            if rho_r < -MIN_CORR:  # the yaw rate disagrees with both: it is the yaw rate
                yaw_sign_wrong = True
            else:
                rep.findings.append(
                    Finding(
                        f"a_y ≈ {k:.2f}·V_x·r: a_y has the opposite sign (positive left expected)",
                        "inputs.ay.sign",
                        f"{-config.inputs.ay.sign:g}",
                    )
                )
        mag = abs(k)
        if not 1.0 / SLOPE_OK <= mag <= SLOPE_OK:
            rep.findings.extend(_unit_findings(config, mag))
    if rho_r < -MIN_CORR and not yaw_sign_wrong:
        steer_sign_wrong = True
        rep.findings.append(
            Finding(
                f"the yaw rate falls as the steering angle grows (correlation {rho_r:.2f}): the "
                f"steering has the opposite sign (positive left expected)",
                "inputs.steer.sign",
                f"{-config.inputs.steer.sign:g}",
            )
        )
    if yaw_sign_wrong:
        rep.findings.append(
            Finding(
                f"the yaw rate has the opposite sign (a_y ≈ {k:.2f}·V_x·r and correlation with "
                f"the steering {rho_r:.2f}; positive left expected)",
                "inputs.yaw_rate.sign",
                f"{-config.inputs.yaw_rate.sign:g}",
            )
        )
    return not steer_sign_wrong and not yaw_sign_wrong


def _unit_findings(config: Config, mag: float) -> list[Finding]:
    """|a_y / (V_x·r)| far from 1: which input's unit (by its factor), and the unit to try."""
    out = []
    for name, factor in UNIT_FACTORS:
        for power in (1, -1):
            if not _near(mag, factor**power):
                continue
            # a_y too large by f: a_y's unit factor is f too large; r or V_x too large by f
            # make a_y / (V_x·r) small by f
            too_large = (power == 1) == (name == "ay")
            current = getattr(config.inputs, name).unit
            unit = _other_unit(name, current, 1.0 / factor if too_large else factor)
            what = (
                f"a_y ≈ {mag:.3g}·V_x·r: {name} reads {factor:.3g}× too "
                f"{'large' if too_large else 'small'}"
            )
            if unit is not None:
                out.append(
                    Finding(
                        f"{what} (a signal in {unit} given as {current})",
                        f"inputs.{name}.unit",
                        unit,
                    )
                )
            else:
                out.append(
                    Finding(
                        f"{what}, and no other unit of {name} fits",
                        f"inputs.{name}.unit",
                        "(check the DBC's scale)",
                    )
                )
    if not out:
        out.append(
            Finding(
                f"a_y ≈ {mag:.3g}·V_x·r, no unit mistake explains it: a wrong signal or scale",
                "inputs.ay.signal",
                "(check each input's signal)",
            )
        )
    return out


def _ratio(
    config: Config,
    rep: CheckReport,
    r: np.ndarray,
    ay: np.ndarray,
    vx: np.ndarray,
    delta: np.ndarray,
    sel: np.ndarray,
) -> None:
    """The steering ratio from δ_f ≈ L·r/V_x + K·a_y (module docstring)."""
    p = config.params
    wheelbase = p.vehicle.lf + p.vehicle.lr
    if sel.sum() * GRID_S < MIN_TURN_S:
        return
    kin = wheelbase * r[sel] / vx[sel]
    a = ay[sel]
    d = delta[sel]
    k_us = K_TYPICAL
    spread = float(np.percentile(vx[sel], 90) / max(np.percentile(vx[sel], 10), 1e-9))
    if spread > 1.5:  # the speeds tell kinematics and understeer apart: fit both
        x = np.column_stack([kin - kin.mean(), a - a.mean()])
        coef, *_ = np.linalg.lstsq(x, d - d.mean(), rcond=None)
        if coef[0] > 0 and 0.0 <= coef[1] / coef[0] <= 0.01:
            k_us = float(coef[1] / coef[0])
    c, rho = _fit(kin + k_us * a, d)
    ratio = config.inputs.steer.steering_ratio
    rep.stats["steering_ratio_estimate"] = c * ratio if math.isfinite(c) else math.nan
    rep.stats["understeer_used"] = k_us
    if rho < MIN_CORR or not c > 0.0:
        rep.notes.append(f"steering ratio: no estimate (correlation {rho:.2f})")
        return
    est = c * ratio
    rep.notes.append(
        f"steering ratio ≈ {est:.1f} from the kinematics (configured {ratio:g}; "
        f"understeer {k_us / DEG * 9.80665:.1f} deg/g)"
    )
    unit = config.inputs.steer.unit
    for factor in (180.0 / math.pi, math.pi / 180.0):
        other = _other_unit("steer", unit, 1.0 / factor)
        # within 2× of 57.3^±1: no steering ratio is off by that much (a ratio of 16 reads as
        # 917, or 0.28)
        if abs(math.log(c / factor)) < math.log(2.0) and other is not None:
            rep.findings.append(
                Finding(
                    f"the steering reads {c:.3g}× its kinematic angle (a steering ratio of "
                    f"{est:.1f}, configured {ratio:g}): a signal in {other} given as {unit}",
                    "inputs.steer.unit",
                    other,
                )
            )
            return
    if not 1.0 / RATIO_OK <= c <= RATIO_OK:
        rep.findings.append(
            Finding(
                f"the steering and the yaw rate agree for a steering ratio of {est:.1f}, not "
                f"{ratio:g}",
                "inputs.steer.steering_ratio",
                f"{est:.1f}",
            )
        )


def check_log(config: Config, path: str | Path) -> CheckReport:
    """Read a log's mapped frames (decoded and integrity-checked as the service does: a frame
    failing its CRC or counter check is left out) and check them: the input relations
    (`check_inputs`), each message's integrity rejections, its frame rates against the DBC's
    cycle times and the inputs' timeouts. CanestError for a log that cannot be read or holds
    no frame."""
    import zlib

    from canest.checks import build_integrity
    from canest.errors import CanestError
    from canest.frames.e2e import ACCEPT_MAX, E2EStatus
    from canest.io.logs import read_log
    from canest.service import mapped_integrity

    db = load_vehicle_dbc(config.dbc.vehicle, config.dbc.strict)
    with naming_the_file(config):
        mapper = InputMapper(db, config.inputs, config.timeouts.as_tuple())
        checks, protection = build_integrity(mapper, mapped_integrity(config, db, mapper))
    ts: list[list[float]] = [[] for _ in range(N_INPUTS)]
    vs: list[list[float]] = [[] for _ in range(N_INPUTS)]
    times: dict[int, list[float]] = {fid: [] for fid in mapper.codecs}
    failed: dict[int, dict[str, int]] = {fid: {"crc": 0, "counter": 0} for fid in checks}
    order = _TimeOrder(config, mapper)
    sample = mapper.sample
    read = 0
    try:
        reader: Any = read_log(path)
        try:
            for t, fid, data, _ in reader:
                read += 1
                if fid not in times:
                    continue
                if not order.take(fid, data, t):
                    continue
                times[fid].append(t)
                check = checks.get(fid)
                if check is not None:
                    status = check.check(data)
                    if status > ACCEPT_MAX:
                        failed[fid]["crc" if status == E2EStatus.CRC_ERROR else "counter"] += 1
                        continue
                carried = mapper.decode(fid, data)
                if carried <= 0:
                    continue
                for i in range(N_INPUTS):
                    if carried >> i & 1:
                        ts[i].append(t)
                        vs[i].append(sample[i])
        finally:
            reader.stop()
    except (ValueError, OSError, EOFError, zlib.error) as err:
        detail = err.strerror if isinstance(err, OSError) and err.strerror else err
        if not read:
            raise CanestError(f"log {str(path)!r}: cannot be read: {detail}") from err
        raise CanestError(f"log {str(path)!r}: unreadable after {read} frames: {detail}") from err
    if not read:
        raise CanestError(f"log {str(path)!r}: expected CAN frames, got none")
    t_arr = [np.asarray(x) for x in ts]
    v_arr = [np.asarray(x) for x in vs]
    rep = check_inputs(config, t_arr, v_arr)
    damage = reader.damage
    rep.stats["log_left_out"] = damage.left_out
    if damage.left_out:
        rep.notes.append(f"log: {damage.counted()} ({damage.first}): the frames read checked")
    _order(rep, order, sum(len(x) for x in times.values()))
    _integrity(config, mapper, protection, times, failed, rep)
    _rates(config, mapper, times, rep)
    return rep


class _TimeOrder:
    """The service's time rule over the mapped frames, by its owner (`InputChecker.feed`): a
    frame earlier than the last one taken is rejected (time_backwards), a run of them is a
    clock jump (re-anchored, taken). Counts the rejected ones and their largest step back."""

    def __init__(self, config: Config, mapper: InputMapper) -> None:
        from canest.checks import InputChecker

        self.checker = InputChecker(mapper, config.checks, config.params.guards, check_e2e=False)
        self.backwards = self.jumps = 0
        self.worst = 0.0  # s

    def take(self, fid: int, data: bytes | bytearray, t: float) -> bool:
        """False if the service would reject this frame as out of order."""
        from canest.checks import CLOCK_JUMP, REASON_SHIFT, Reject

        last = self.checker.last_time
        got = self.checker.feed(fid, data, t)
        if got == CLOCK_JUMP:  # the service re-anchors and takes it
            self.jumps += 1
            self.checker.reanchor(0.0)
            got = self.checker.feed(fid, data, t)
        if got >> REASON_SHIFT & 0x0F == Reject.TIME_BACKWARDS:
            self.backwards += 1
            self.worst = max(self.worst, last - t)
            return False
        return True


def _order(rep: CheckReport, order: _TimeOrder, taken: int) -> None:
    """A note of the mapped frames out of time order (the service rejects them as
    time_backwards), a finding when they are more than OUT_OF_ORDER_SHARE of them."""
    backwards, worst, jumps = order.backwards, order.worst, order.jumps
    rep.stats["time_backwards"] = backwards
    rep.stats["time_backwards_max_s"] = worst
    rep.stats["clock_jumps"] = jumps
    if jumps:
        rep.notes.append(
            f"the frames' clock jumps back {jumps} time{'s' if jumps > 1 else ''} for good (a "
            f"restarted or joined log): the service re-anchors on the new time line"
        )
    if not backwards:
        return
    what = (
        f"{backwards} mapped frames come earlier than the one before them (by up to "
        f"{worst * 1e3:.3g} ms): the service rejects them as out of order (time_backwards)"
    )
    if backwards > OUT_OF_ORDER_SHARE * (taken + backwards):
        rep.findings.append(
            Finding(
                f"{what}, {100 * backwards / (taken + backwards):.1f} % of them",
                "(the recording)",
                "its frames in time order (one clock: one interface's candump -L, or the log "
                "sorted by time)",
            )
        )
    else:
        rep.notes.append(what)


def _integrity(
    config: Config,
    mapper: InputMapper,
    protection: dict[int, str],
    times: dict[int, list[float]],
    failed: dict[int, dict[str, int]],
    rep: CheckReport,
) -> None:
    """A finding per checked message of which most frames fail the check (a wrong `kind`,
    `data_id`, checksum or counter signal: the service would reject them all)."""
    specs = config.inputs.as_tuple()
    for fid, counts in failed.items():
        codec = mapper.codecs[fid]
        n = len(times[fid])
        rep.stats[f"integrity_failed.{codec.name}"] = dict(counts)
        bad = counts["crc"] + counts["counter"]
        if n < 10 or bad <= FAILED_SHARE * n:
            continue
        inputs = [INPUTS[i] for i in range(N_INPUTS) if specs[i].message == codec.name]
        what = "checksum/CRC" if counts["crc"] >= counts["counter"] else "alive counter"
        key = "kind" if what == "checksum/CRC" else "counter_signal"
        rep.findings.append(
            Finding(
                f"{codec.name} ({fid:#x}): {bad} of {n} frames fail its {what} check "
                f"({protection[fid]}): the service rejects them and "
                f"{', '.join(inputs)} go{'es' if len(inputs) == 1 else ''} stale",
                f"integrity.{codec.name}.{key}",
                "the scheme (and data_id) this message really carries"
                if key == "kind"
                else "the message's counter signal (or false: no counter check)",
            )
        )


def _rates(
    config: Config, mapper: InputMapper, times: dict[int, list[float]], rep: CheckReport
) -> None:
    """Each mapped message's frame period against its DBC cycle time and its inputs' timeouts."""
    specs = config.inputs.as_tuple()
    for fid, codec in mapper.codecs.items():
        t = np.asarray(times[fid])
        inputs = [INPUTS[i] for i in range(N_INPUTS) if specs[i].message == codec.name]
        if len(t) < 10:
            rep.findings.append(
                Finding(
                    f"{codec.name} ({fid:#x}): {len(t)} frames in the log",
                    f"inputs.{inputs[0]}.message",
                    "a message this bus carries",
                )
            )
            continue
        gaps = np.diff(t)
        period = float(np.median(gaps))
        longest = float(np.percentile(gaps, 99.9))
        rep.stats[f"period_ms.{codec.name}"] = period * 1e3
        cycle = codec.cycle_time_s
        if cycle and not 1.0 / RATE_TOL <= period / cycle <= RATE_TOL:
            rep.findings.append(
                Finding(
                    f"{codec.name} comes every {period * 1e3:.1f} ms, its DBC cycle time is "
                    f"{cycle * 1e3:g} ms (the timeouts are 5 cycles)",
                    f"timeouts.{inputs[0]}",
                    f"{5 * period:.3g}",
                )
            )
        for name in inputs:
            timeout = mapper.timeouts[INPUTS.index(name)]
            if longest > timeout:
                rep.findings.append(
                    Finding(
                        f"{codec.name}: gaps of {longest * 1e3:.0f} ms (99.9th percentile) exceed "
                        f"the {name} timeout of {timeout * 1e3:g} ms: the input goes stale",
                        f"timeouts.{name}",
                        f"{1.5 * longest:.3g}",
                    )
                )


def check_trace(config: Config, trace: Any) -> CheckReport:
    """`check_inputs` on a replay's trace (the inputs the steps used, held)."""
    t = np.asarray(trace.t)
    cols = [np.asarray(getattr(trace, c)) for c in ("yaw_rate", "ay", "vx", "delta")]
    keep = [np.isfinite(c) for c in cols]
    return check_inputs(
        config, [t[k] for k in keep], [c[k] for c, k in zip(cols, keep, strict=True)]
    )
