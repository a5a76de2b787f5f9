"""The input checks run over arrays give exactly what they give frame by frame (a property test).

`canest.checks.InputChecker` runs every input check per frame (`feed`, `health`) and over a
block of frames as arrays (`plan`, `at_steps`, `take`). Hypothesis draws random drives with
random faults (spikes, stuck inputs, CRC errors, repeated and jumping counters, flagged and
out-of-range samples, frames out of order, lost, short or doubled, pauses, a clock jumping
back) and random thresholds of every check, and replays each log both ways, in blocks of a
random size (so that a block ends anywhere, with any check's state carried over): the trace,
every estimate frame and every count must be the same, bit for bit. The same holds for the
schemes a configuration gives per message (`integrity:`, canest/frames/integrity.py): drives
whose messages carry random schemes, with faults, replayed both ways; and a corrupted frame of
each scheme is rejected and counted on its message.
"""

from __future__ import annotations

import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from canest.config import Config, InputChecks, load_config
from canest.emulator import INPUT_MESSAGES
from canest.frames.codec import Codec, load_dbc
from canest.frames.integrity import SCHEMES, IntegritySpec, MessageIntegrity, build
from canest.replay import ReplayResult, ReplayTrace, replay

SIGNALS = ("YAW_RATE", "ACCEL_Y", "SPEED", "STEER_WHEEL_ANGLE")
FLAGS = ("YAW_RATE_QF", "ACCEL_Y_QF", "SPEED_QF", "STEER_WHEEL_ANGLE_QF")
FAULTS = (
    "spike",
    "stuck",
    "crc",
    "repeat",
    "jump",
    "flag",
    "range",
    "back",
    "drop",
    "gap",
    "short",
    "double",
    "clock",
)
T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec(load_dbc(load_config().dbc.path), INPUT_MESSAGES)


def drive_log(
    path: Path,
    codec: Codec,
    seed: int,
    cycles: int,
    faults: list[tuple[str, int, int]],
    protect: list[MessageIntegrity] | None = None,
) -> Path:
    """`cycles` of 10 ms of the four inputs (a weaving drive, quantized by the DBC) as a
    candump log of canest's E2E-protected input frames, with `faults` (kind, cycle, input);
    with `protect` (per input), each frame's checksum and counter are those checks' instead
    (the configured schemes, `integrity:`)."""
    rng = random.Random(seed)
    amp = [
        rng.uniform(0.0, 20.0),
        rng.uniform(0.0, 4.0),
        rng.uniform(5.0, 30.0),
        rng.uniform(0.0, 90.0),
    ]  # deg/s, m/s², m/s, deg (steering wheel)
    w = rng.uniform(0.2, 3.0)
    msgs = [codec[n] for n in INPUT_MESSAGES]
    at: dict[tuple[int, int], list[str]] = {}
    for kind, k, j in faults:
        at.setdefault((k, j), []).append(kind)
    held: dict[int, tuple[float, int]] = {}  # input -> (value, cycles left) while stuck
    shift = 0.0
    lines = []
    for k in range(cycles):
        for j in range(4):
            kinds = at.get((k, j), [])
            if "gap" in kinds:
                shift += rng.uniform(1.2, 3.0)
            if "clock" in kinds:
                shift -= 100.0
            t = T0 + k * 0.01 + j * 0.0002 + shift + rng.uniform(0.0, 0.0001)
            x = 0.01 * k
            value = amp[j] * math.sin(w * x + j) if j != 2 else amp[2] + 2.0 * math.sin(0.3 * w * x)
            if j in held:
                value, left = held[j]
                held[j] = (value, left - 1)
                if left <= 1:
                    del held[j]
            if "stuck" in kinds:
                held[j] = (value, rng.randint(5, 150))
            if "spike" in kinds:
                value += rng.choice((-1.0, 1.0)) * (100.0, 18.0, 10.0, 300.0)[j]
            if "range" in kinds:
                value = (170.0, 25.0, 95.0, 700.0)[j]
            if "drop" in kinds:
                continue
            c = msgs[j]
            buf = c.new_buffer()
            buf[c.index(SIGNALS[j])] = value
            buf[c.index(FLAGS[j])] = 1.0 if "flag" in kinds else 0.0
            counter = k
            if "repeat" in kinds:
                counter = k - 1
            if "jump" in kinds:
                counter = k + 6
            if protect is None:
                data, _ = c.pack(buf, counter % 16)
            else:
                data = protect[j].protect(c.encode(buf)[0], counter)
            if "crc" in kinds:
                data = bytes([data[0] ^ 0x5A]) + data[1:]
            if "p5crc" in kinds:
                data = data[:7] + bytes([data[7] ^ 0x5A])
            if "short" in kinds:
                data = data[:6]
            if "back" in kinds:
                t -= 0.02
            line = f"({t:.6f}) vcan0 {c.frame_id:03X}#{data.hex().upper()}\n"
            lines.append(line)
            if "double" in kinds:
                lines.append(line)
    path.write_text("".join(lines))
    return path


@st.composite
def thresholds(draw: Any) -> InputChecks:
    """Every threshold of the input checks, drawn around its default."""
    d = InputChecks()

    def scaled(x: float, lo: float = -1.0, hi: float = 0.5) -> float:
        return x * 10.0 ** draw(st.floats(lo, hi))

    return InputChecks(
        jump=tuple(scaled(j) for j in d.jump),
        spike_accept=draw(st.integers(1, 4)),
        stuck_s=(scaled(0.5, -1.3, 0.3), scaled(0.5, -1.3, 0.3), math.inf, scaled(1.0, -1.5, 0.0)),
        stuck_ref=d.stuck_ref,
        stuck_move=(
            scaled(0.5, -3.0, 0.3),
            scaled(0.05, -3.0, 0.3),
            math.inf,
            scaled(0.05, -3.0, 0.3),
        ),
        stuck_ref_tau=scaled(0.1, -1.5, 0.7),
        fault_hold_s=draw(st.floats(0.0, 1.0)),
        recover_s=draw(st.floats(0.0, 1.0)),
        reset_hold_s=draw(st.floats(0.0, 0.5)),
    )


def config_for(dt: float) -> Config:
    from dataclasses import replace

    c = load_config()
    return replace(c, estimator=replace(c.estimator, name="paper", dt=dt))


def assert_same(fast: ReplayResult, exact: ReplayResult) -> None:
    for col in ReplayTrace.COLUMNS:
        np.testing.assert_array_equal(
            getattr(fast.trace, col), getattr(exact.trace, col), err_msg=col, strict=True
        )
    a, b = fast.summary(), exact.summary()
    for key in ("wall_s", "speed_x_realtime", "method", "fallback", "frames_exact"):
        a.pop(key)
        b.pop(key)
    assert a == b


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    seed=st.integers(0, 2**31),
    cycles=st.integers(20, 400),
    faults=st.lists(
        st.tuples(st.sampled_from(FAULTS), st.integers(0, 399), st.integers(0, 3)), max_size=8
    ),
    checks=thresholds(),
    dt=st.sampled_from((0.01, 0.005, 0.02)),
    chunk=st.integers(1000, 40_000),
)
# found by hypothesis: a yaw rate stuck up to a clock jump back; the block's stuck check saw
# the samples past the jump (not taken) end the run, the per-frame path found it stuck
@example(
    seed=1914,
    cycles=99,
    faults=[("clock", 75, 1)],
    dt=0.01,
    chunk=4618,
    checks=InputChecks(
        jump=(1.0, 15.0, 3.0, 0.1),
        spike_accept=1,
        stuck_s=(0.05, 0.5, math.inf, 1.0),
        stuck_ref=(1, 0, -1, 0),
        stuck_move=(0.05, 0.05, math.inf, 0.05),
        stuck_ref_tau=0.1,
        fault_hold_s=0.0,
        recover_s=0.0,
        reset_hold_s=0.0,
    ),
)
def test_a_random_log_replays_the_same_in_blocks_and_frame_by_frame(
    codec: Codec,
    tmp_path_factory: pytest.TempPathFactory,
    seed: int,
    cycles: int,
    faults: list[tuple[str, int, int]],
    checks: InputChecks,
    dt: float,
    chunk: int,
) -> None:
    # GIVEN a random drive with random faults, and random thresholds of the input checks
    log = drive_log(
        tmp_path_factory.mktemp("prop") / "drive.log",
        codec,
        seed,
        cycles,
        [f for f in faults if f[1] < cycles],
    )
    config = config_for(dt)
    sent: dict[str, list[tuple[float, int, bytes]]] = {"fast": [], "exact": []}
    # WHEN it is replayed in blocks (the clean parts as arrays) and frame by frame
    fast = replay(
        config,
        log,
        checks=checks,
        chunk_bytes=chunk,
        sink=lambda t, i, d: sent["fast"].append((t, i, d)),
    )
    exact = replay(
        config, log, checks=checks, exact=True, sink=lambda t, i, d: sent["exact"].append((t, i, d))
    )
    # THEN every row, every estimate frame and every count is the same
    assert exact.method == "exact"
    assert_same(fast, exact)
    assert sent["fast"] == sent["exact"]


# --- the configured integrity schemes (`integrity:`), both ways -----------------------------------

KINDS = tuple(k for k in SCHEMES if k != "autosar_p5")  # (p5: a 16-bit CRC; its own unit test)


def spec_for(kind: str, rng: random.Random) -> IntegritySpec:
    """A check of one of canest's input messages by `kind`: the checksum in CRC (byte 0), the
    counter in COUNTER."""
    s = SCHEMES[kind]
    ids = (
        tuple(rng.randrange(256) for _ in range(16))
        if s.data_ids == 16
        else (rng.randrange(1 << s.id_bits),)
        if s.data_ids
        else ()
    )
    return IntegritySpec(kind, None if s.frame is None else "CRC", "COUNTER", ids)


def protected(
    codec: Codec, kinds: list[str], seed: int
) -> tuple[dict[str, IntegritySpec], list[MessageIntegrity]]:
    rng = random.Random(seed)
    specs = {n: spec_for(k, rng) for n, k in zip(INPUT_MESSAGES, kinds, strict=True)}
    senders = [build(specs[n], codec[n].message, n) for n in INPUT_MESSAGES]
    return specs, senders


@settings(
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    seed=st.integers(0, 2**31),
    cycles=st.integers(20, 300),
    kinds=st.lists(st.sampled_from(KINDS), min_size=4, max_size=4),
    faults=st.lists(
        st.tuples(
            st.sampled_from(("crc", "repeat", "jump", "drop", "short", "double", "spike")),
            st.integers(0, 299),
            st.integers(0, 3),
        ),
        max_size=8,
    ),
    chunk=st.integers(1000, 40_000),
)
def test_configured_schemes_replay_the_same_in_blocks_and_frame_by_frame(
    codec: Codec,
    tmp_path_factory: pytest.TempPathFactory,
    seed: int,
    cycles: int,
    kinds: list[str],
    faults: list[tuple[str, int, int]],
    chunk: int,
) -> None:
    # GIVEN a drive whose four messages carry configured schemes, with faults
    specs, senders = protected(codec, kinds, seed)
    log = drive_log(
        tmp_path_factory.mktemp("schemes") / "drive.log",
        codec,
        seed,
        cycles,
        [f for f in faults if f[1] < cycles],
        senders,
    )
    from dataclasses import replace

    config = replace(config_for(0.01), integrity=specs)
    # WHEN it is replayed both ways, THEN everything is the same
    fast = replay(config, log, chunk_bytes=chunk)
    exact = replay(config, log, exact=True)
    assert_same(fast, exact)


@pytest.mark.parametrize("kind", sorted(SCHEMES))
def test_a_corrupted_frame_of_each_scheme_is_rejected_and_counted(
    codec: Codec, tmp_path: Path, kind: str
) -> None:
    # GIVEN 2 s of a drive protected by `kind` (on every message), one frame of the yaw rate
    # message with a flipped byte (kind counter: a repeated counter)
    from dataclasses import replace

    n = "IMU_YAW_RATE"
    rng = random.Random(kind)
    config = config_for(0.01)
    if kind == "autosar_p5":  # a 16-bit CRC: in bytes 6-7 (free in canest's input messages),
        # its 8-bit counter in byte 5, declared in a copy of the DBC
        text = config.dbc.path.read_text()
        for fid in (160, 161, 162, 163):
            head = f"BO_ {fid} "
            at = text.index("\n", text.index(head)) + 1
            text = (
                text[:at] + ' SG_ P5_CRC : 48|16@1+ (1,0) [0|65535] "" CANEST\n'
                ' SG_ P5_COUNTER : 40|8@1+ (1,0) [0|255] "" CANEST\n' + text[at:]
            )
        dbc = tmp_path / "canest-p5.dbc"
        dbc.write_text(text)
        config = replace(config, dbc=replace(config.dbc, path=dbc, vehicle=dbc))
        codec = Codec(load_dbc(dbc), INPUT_MESSAGES)
        specs = {m: IntegritySpec(kind, "P5_CRC", "P5_COUNTER", (0x1234,)) for m in INPUT_MESSAGES}
    else:
        specs = {m: spec_for(kind, rng) for m in INPUT_MESSAGES}
    senders = [build(specs[m], codec[m].message, m) for m in INPUT_MESSAGES]
    fault = "repeat" if kind == "counter" else "crc"
    if kind == "autosar_p5":
        fault = "p5crc"
    log = drive_log(tmp_path / "drive.log", codec, 5, 200, [(fault, 100, 0)], senders)
    config = replace(config, integrity=specs)
    # WHEN it is replayed, THEN that one frame is rejected, for that reason, and counted on
    # its message; the rest is accepted
    result = replay(config, log)
    reason = "repeated" if kind == "counter" else "crc"
    assert result.rejected_by[reason] == 1
    assert result.frames_rejected == 1
    msg = {m["message"]: m for m in result.messages}
    assert msg[n]["rejected"] == {reason: 1}
    assert msg[n]["accepted"] == 199
    assert all(m["accepted"] == 200 for k, m in msg.items() if k != n)
    assert SCHEMES[kind].title in msg[n]["protection"] or kind == "counter"
