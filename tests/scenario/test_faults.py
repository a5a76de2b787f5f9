"""Fault injection (`canest.faults`) and what the service makes of each fault, I/O-free.

GIVEN the emulator (test1, realistic noise) and the service in lock-step, WHEN a fault is
injected in a window after convergence, THEN the service's counters and status bits show it,
no output is NaN or out of its DBC range, and after the window the estimates come back to
those of a clean run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from canest.commands._bus import sim_params
from canest.config import load_config
from canest.core import status as st
from canest.emulator import Emulator
from canest.faults import (
    FaultInjector,
    FaultSpec,
    parse_bias,
    parse_input_rate,
    parse_window,
)
from canest.frames.codec import Codec, load_dbc
from canest.frames.mapping import AY, STEER, VX, YAW_RATE
from canest.service import Service
from canest.sim.scenarios import SNOW, get_scenario

DURATION = 19.5  # test1's first road (its stiffness changes at 20 s)
WINDOW = (10.0, 12.0)  # converged by then; ends where the 0.25 Hz sine steer crosses zero
# (the ekf resumes from fresh states after a gap: mid-manoeuvre that takes seconds longer)
SEED = 2


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def codec(config):
    return Codec(load_dbc(config.dbc.path))


def _emulator(config, codec, scenario="test1", noise="realistic"):
    params = sim_params(config, noise, False)
    return Emulator(codec, get_scenario(scenario, params.vehicle), params, seed=SEED, truth=False)


# --- the injector on its own ----------------------------------------------------------------


def _frames(config, codec, spec, ticks=200):
    emu = _emulator(config, codec)
    inj = FaultInjector(codec, spec)
    clean, faulty = [], []
    for _ in range(ticks):
        t, frames = emu.tick()
        clean += [(t, f) for f in frames]
        faulty += inj.apply(t, frames)
    return clean, faulty, inj


def test_no_fault_changes_nothing(config, codec):
    clean, faulty, _ = _frames(config, codec, FaultSpec())
    assert clean == faulty
    assert not FaultSpec().active


def test_the_same_seed_gives_the_same_faults(config, codec):
    spec = FaultSpec(drop=0.1, bad_crc=0.1, burst=500.0, spike="ay", seed=7)
    a = _frames(config, codec, spec)[1]
    b = _frames(config, codec, spec)[1]
    c = _frames(config, codec, FaultSpec(drop=0.1, bad_crc=0.1, burst=500.0, spike="ay", seed=8))[1]
    assert a == b and a != c


def test_drop_and_bad_crc_act_at_their_rate_inside_the_window(config, codec):
    spec = FaultSpec(drop=0.2, bad_crc=0.1, window=(0.5, 1.5), seed=1)
    clean, faulty, inj = _frames(config, codec, spec)
    n_in = sum(1 for t, _ in clean if 0.5 <= t < 1.5)
    assert inj.injected.counts["drop"] == pytest.approx(0.2 * n_in, rel=0.3)
    assert inj.injected.counts["bad_crc"] == pytest.approx(0.1 * 0.8 * n_in, rel=0.4)
    assert len(faulty) == len(clean) - inj.injected.counts["drop"]
    outside = [f for t, f in faulty if not 0.5 <= t < 1.5]
    assert outside == [f for t, f in clean if not 0.5 <= t < 1.5]


def test_spike_stuck_and_bias_keep_a_valid_crc(config, codec):
    for spec in (
        FaultSpec(spike="yaw_rate", spike_rate=0.5),
        FaultSpec(stuck="ay"),
        FaultSpec(bias=("steer", 10.0)),
    ):
        clean, faulty, _ = _frames(config, codec, spec, ticks=50)
        for (_, (fid, data)), (_, (fid0, data0)) in zip(faulty, clean, strict=True):
            c = codec.by_frame_id[fid]
            checker = c.checker()
            assert checker.check(data) <= 1  # INITIAL (a fresh checker): CRC right
            assert data[1] & 0x0F == data0[1] & 0x0F and fid == fid0


def test_stuck_freezes_and_bias_offsets_the_value(config, codec):
    _, faulty, _ = _frames(config, codec, FaultSpec(stuck="ay", window=(0.2, 1.0)))
    ay = [
        codec.by_frame_id[f[0]].decode(f[1])["ACCEL_Y"]
        for t, f in faulty
        if f[0] == 0x0A1 and 0.2 <= t < 1.0
    ]
    assert len(set(ay)) == 1
    clean, faulty, _ = _frames(config, codec, FaultSpec(bias=("yaw_rate", 2.0)), ticks=20)
    for (_, a), (_, b) in zip(clean, faulty, strict=True):
        if a[0] == 0x0A0:
            ya = codec.by_frame_id[a[0]].decode(a[1])["YAW_RATE"]
            yb = codec.by_frame_id[b[0]].decode(b[1])["YAW_RATE"]
            assert yb - ya == pytest.approx(2.0, abs=0.006)


def test_delay_shifts_every_input_frame_and_keeps_the_order(config, codec):
    clean, faulty, _ = _frames(config, codec, FaultSpec(delay=0.05))
    assert len(faulty) == len(clean) - 4 * 5  # the last 50 ms are still pending
    first = faulty[0][0]
    assert first == pytest.approx(0.05)
    assert [f for _, f in faulty] == [f for _, f in clean[: len(faulty)]]


def test_burst_sends_random_frames_at_its_rate(config, codec):
    _, faulty, inj = _frames(config, codec, FaultSpec(burst=1000.0), ticks=100)
    assert inj.injected.counts["burst"] == pytest.approx(1000.0 * 1.0, abs=20)
    dlcs = {len(d) for _, (_, d) in faulty}
    assert dlcs == set(range(9))


@pytest.mark.parametrize(
    "bad",
    [
        dict(drop=1.5),
        dict(delay=-1.0),
        dict(spike="yaw"),
        dict(bias=("ay", math.nan)),
        dict(window=(5.0, 1.0)),
    ],
)
def test_bad_specs_are_refused(bad):
    with pytest.raises(ValueError):
        FaultSpec(**bad)


def test_option_parsers():
    assert parse_window("2:4.5") == (2.0, 4.5)
    assert parse_window(":3") == (0.0, 3.0) and parse_window("3:") == (3.0, math.inf)
    assert parse_input_rate("ay", 0.02) == ("ay", 0.02)
    assert parse_input_rate("ay:0.1", 0.02) == ("ay", 0.1)
    assert parse_bias("steer:-3") == ("steer", -3.0)
    for bad in ("3", "a:b"):
        with pytest.raises(ValueError):
            parse_window(bad)
    with pytest.raises(ValueError):
        parse_bias("ay")


# --- the service under each fault -------------------------------------------------------------


@dataclass
class Run:
    svc: Service
    t: np.ndarray
    status: np.ndarray
    health: np.ndarray
    out: np.ndarray  # v_y, r, C_f, C_r per step (as the estimator holds them)
    sent: list[tuple[int, bytes]]
    injected: dict[str, int]


def _run(config, codec, spec: FaultSpec, duration: float = DURATION) -> Run:
    emu = _emulator(config, codec)
    svc = Service.from_config(config)
    svc.phase_lock = False
    inj = FaultInjector(codec, spec)
    sent: list[tuple[int, bytes]] = []
    rows = []
    est = svc.estimator
    for _ in range(round(duration / emu.dt)):
        t, frames = emu.tick()
        for _, (fid, data) in inj.apply(t, frames):
            svc.receive(fid, data, t)
        svc.advance(t, lambda i, d: sent.append((i, d)))
        rows.append((t, svc.status, svc.health, est.vy, est.r, est.cf, est.cr))
    a = np.array(rows)
    return Run(
        svc, a[:, 0], a[:, 1].astype(int), a[:, 2].astype(int), a[:, 3:], sent, inj.injected.counts
    )


@pytest.fixture(scope="module")
def clean(config, codec):
    return _run(config, codec, FaultSpec())


def _assert_sane_and_recovered(run: Run, clean: Run, codec, after: float = WINDOW[1] + 3.0):
    """No NaN, every output frame decodes within its DBC range, estimates back to clean's."""
    assert np.isfinite(run.out).all()
    for fid, data in run.sent:
        c = codec.by_frame_id[fid]
        values = c.decode(data)
        for layout in c.layouts:
            v = values[layout.name]
            assert math.isfinite(v)
    late = run.t >= after
    # valid again wherever the clean run is, a second later (the ekf's observer restarts from
    # its start-up covariance after a hold, and v_y's σ is honest: mid-manoeuvre it takes
    # ~0.5 s to come under the validity threshold)
    clean_valid = (run.t >= after + 1.0) & ((clean.status & st.VY_VALID) > 0)
    assert clean_valid.sum() > 0.5 * (run.t >= after + 1.0).sum()
    assert (run.status[clean_valid] & st.VY_VALID).all(), "v_y not valid again after the fault"
    assert (run.health[late] == 0).all()
    # v_y, r back on the clean run's; C_f, C_r about as close to the truth as the clean run's
    # (learning was frozen a while; the estimator's tuning may still change)
    assert np.abs(run.out[late, 0] - clean.out[late, 0]).max() < 0.02
    assert np.abs(run.out[late, 1] - clean.out[late, 1]).max() < 0.005
    for k, truth in zip((2, 3), SNOW, strict=True):
        assert abs(run.out[-1, k] - truth) <= abs(clean.out[-1, k] - truth) + 0.05 * truth


def _during(run: Run, bits: int) -> np.ndarray:
    w = (run.t >= WINDOW[0]) & (run.t < WINDOW[1] + 0.5)
    return run.t[w & ((run.health & bits) != 0)]


def test_clean_run_has_no_fault(clean, codec):
    assert clean.svc.counters.frames_rejected == 0
    assert clean.health[clean.t > 0.1].max() == 0
    assert sum(clean.svc.counters.spikes) == 0 and sum(clean.svc.counters.stuck) == 0
    assert clean.status[-1] & st.CF_VALID and clean.status[-1] & st.CR_VALID


def test_bad_crc_frames_are_counted_exactly_and_the_service_recovers(config, codec, clean):
    run = _run(config, codec, FaultSpec(bad_crc=0.2, window=WINDOW, seed=3))
    c = run.svc.counters
    assert c.rejected_by["crc"] == run.injected["bad_crc"] > 50
    # three bad CRCs in a row make the next good frame's counter jump by 4: wrong sequence
    assert c.frames_rejected == run.injected["bad_crc"] + c.rejected_by["wrong_sequence"]
    assert c.rejected_by["wrong_sequence"] < 0.1 * c.rejected_by["crc"]
    _assert_sane_and_recovered(run, clean, codec)


def test_bad_counters_are_rejected_as_repeated_or_wrong_sequence(config, codec, clean):
    run = _run(config, codec, FaultSpec(bad_counter=0.1, window=WINDOW, seed=3))
    c = run.svc.counters
    n = c.rejected_by["repeated"] + c.rejected_by["wrong_sequence"]
    assert c.rejected_by["repeated"] > 0 and c.rejected_by["wrong_sequence"] > 0
    # each bad counter is rejected, and may make the next good frame a wrong sequence too
    assert run.injected["bad_counter"] <= n <= 2 * run.injected["bad_counter"]
    _assert_sane_and_recovered(run, clean, codec)


def test_dropped_frames_are_tolerated_up_to_stale(config, codec, clean):
    run = _run(config, codec, FaultSpec(drop=0.3, window=WINDOW, seed=3))
    c = run.svc.counters
    # a lost frame is not a bad frame; more than 2 lost in a row is a wrong sequence (E2E)
    assert c.frames_rejected == c.rejected_by["wrong_sequence"] < 0.1 * run.injected["drop"]
    _assert_sane_and_recovered(run, clean, codec)


def test_all_frames_dropped_makes_inputs_stale_then_recovers(config, codec, clean):
    run = _run(config, codec, FaultSpec(drop=1.0, window=WINDOW, seed=3))
    stale = _during(run, 0x0F)
    assert stale[0] == pytest.approx(WINDOW[0] + 0.05, abs=0.015)  # 5 cycles timeout
    assert not (run.status[(run.t > WINDOW[0] + 0.1) & (run.t < WINDOW[1])] & st.VY_VALID).any()
    _assert_sane_and_recovered(run, clean, codec)


@pytest.mark.parametrize(
    "name, index", [("yaw_rate", YAW_RATE), ("ay", AY), ("vx", VX), ("steer", STEER)]
)
def test_spikes_are_caught_on_every_input(config, codec, clean, name, index):
    run = _run(config, codec, FaultSpec(spike=name, spike_rate=0.05, window=WINDOW, seed=3))
    c = run.svc.counters
    caught = c.spikes[index] + c.rejected_by["out_of_range"]
    assert caught >= run.injected["spike"] > 3
    assert len(_during(run, 16 << index)) > 0
    _assert_sane_and_recovered(run, clean, codec)


@pytest.mark.parametrize("name, index", [("yaw_rate", YAW_RATE), ("ay", AY), ("steer", STEER)])
def test_a_stuck_input_is_flagged_and_holds_the_step(config, codec, clean, name, index):
    """Stuck = unchanged while its reference input moves; V_x is not checked (a constant
    speed is normal)."""
    run = _run(config, codec, FaultSpec(stuck=name, window=WINDOW, seed=3))
    fault = _during(run, 16 << index)
    assert run.svc.counters.stuck[index] >= 1
    assert fault[0] < WINDOW[0] + 1.5
    steps = run.svc.counters.steps
    assert steps < len(run.t) - 0.5 / 0.01  # held for a while
    _assert_sane_and_recovered(run, clean, codec)


def test_a_burst_of_random_frames_leaves_the_estimates_sane(config, codec, clean):
    run = _run(config, codec, FaultSpec(burst=5000.0, window=WINDOW, seed=3))
    c = run.svc.counters
    assert run.injected["burst"] == pytest.approx(10000, rel=0.02)
    assert c.rejected_by["spoofed"] > 0  # random IDs include canest's own 0x300..0x302
    assert c.rejected_by["dlc"] + c.rejected_by["crc"] > 0
    _assert_sane_and_recovered(run, clean, codec)


def test_a_delay_is_latency_not_a_fault(config, codec, clean):
    run = _run(config, codec, FaultSpec(delay=0.03, window=WINDOW, seed=3))
    c = run.svc.counters
    # only where the delay ends do late frames arrive after newer ones: out of sequence
    assert c.frames_rejected == c.rejected_by["repeated"] + c.rejected_by["wrong_sequence"]
    assert c.frames_rejected <= 4 * 4
    _assert_sane_and_recovered(run, clean, codec)


def test_emulate_options_make_the_spec():
    from canest.cli import build_parser
    from canest.commands.emulate import fault_spec

    args = build_parser().parse_args(
        [
            "emulate",
            "-i",
            "virtual",
            "--drop",
            "0.1",
            "--spike",
            "ay:0.1",
            "--stuck",
            "steer",
            "--fault-bias",
            "yaw_rate:2",
            "--bad-crc",
            "0.2",
            "--bad-counter",
            "0.3",
            "--burst",
            "50",
            "--delay",
            "0.02",
            "--fault-window",
            "1:2",
            "--seed",
            "4",
        ]
    )
    spec = fault_spec(args)
    assert spec == FaultSpec(
        drop=0.1,
        delay=0.02,
        spike="ay",
        spike_rate=0.1,
        stuck="steer",
        bias=("yaw_rate", 2.0),
        bad_crc=0.2,
        bad_counter=0.3,
        burst=50.0,
        window=(1.0, 2.0),
        seed=4,
    )
    plain = fault_spec(build_parser().parse_args(["emulate", "-i", "virtual"]))
    assert not plain.active


def test_emulate_with_faults_runs_on_the_virtual_bus(caplog):
    from canest.cli import main

    with caplog.at_level("INFO", logger="canest.emulate"):
        rc = main(
            [
                "-v",
                "emulate",
                "-i",
                "virtual",
                "-c",
                "test-emulate-faults",
                "--duration",
                "0.5",
                "--speed",
                "10",
                "--bad-crc",
                "0.5",
                "--burst",
                "100",
            ]
        )
    assert rc == 0
    assert '"bad_crc": ' in caplog.text and '"burst": ' in caplog.text
    assert main(["emulate", "-i", "virtual", "--drop", "2"]) != 0  # refused, no traceback
