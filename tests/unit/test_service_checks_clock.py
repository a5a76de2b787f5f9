"""The service's input checks from the YAML (`checks:`) and its re-anchoring after the frames'
clock jumps back for good (a replayed log restarting, a clock step). I/O-free: the emulator's
frames straight into `Service`, as in test_service.py (whose helpers these tests reuse)."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.service import Car as _Car
from helpers.service import drive as _drive

from canest.checks import CLOCK_JUMP_FRAMES, CLOCK_JUMP_S
from canest.config import InputChecks, load_config
from canest.core import status as st
from canest.core.status import InputHealth
from canest.frames.mapping import AY, YAW_RATE
from canest.service import Service


@pytest.fixture(scope="module")
def config():
    return load_config()


def _fresh(config) -> tuple[Service, _Car]:
    svc = Service.from_config(config)
    svc.phase_lock = False
    return svc, _Car(config)


def _yaml(tmp_path: Path, text: str):
    p = tmp_path / "checks.yaml"
    p.write_text(text, encoding="utf-8")
    return load_config(p)


# --- input checks from the YAML -------------------------------------------------------------


def test_the_service_takes_its_checks_from_the_configuration(tmp_path, config):
    # the packaged default: today's values
    assert Service.from_config(config).checks == InputChecks()
    conf = _yaml(tmp_path, "checks: {jump: {ay: 2.0}, fault_hold_s: 0.2}\n")
    svc = Service.from_config(conf)
    assert svc.checks.jump == (1.0, 2.0, 3.0, 0.1) and svc.checks.fault_hold_s == 0.2
    explicit = InputChecks(spike_accept=5)
    assert Service.from_config(conf, checks=explicit).checks is explicit  # given in code: that one


def test_a_smaller_jump_limit_from_the_yaml_flags_a_spike_the_default_does_not(tmp_path, config):
    """GIVEN a_y jumping by 5 m/s² for one frame, THEN the default limit (15 m/s² per 10 ms)
    lets it through and `checks.jump.ay: 2.0` drops it as a spike and sets AY_FAULT."""

    def spike(car: _Car):
        def mutate(t, frames):
            if abs(t - 2.0) < 1e-9:
                return [car.replace(f, car.value(f) + 5.0) if f[0] == 0xA1 else f for f in frames]
            return frames

        return mutate

    seen = {}
    for name, conf in (
        ("default", config),
        ("yaml", _yaml(tmp_path, "checks:\n  jump:\n    ay: 2.0\n")),
    ):
        svc, car = _fresh(conf)
        _drive(svc, car, 0.0, 2.0)
        trace = _drive(svc, car, 2.0, 2.3, mutate=spike(car))
        seen[name] = (svc.counters.spikes[AY], any(h & InputHealth.AY_FAULT for _, _, h in trace))
    assert seen == {"default": (0, False), "yaml": (1, True)}


def test_a_stuck_check_turned_off_in_the_yaml_does_not_fire(tmp_path, config):
    conf = _yaml(tmp_path, "checks: {stuck_s: {yaw_rate: null}}\n")
    svc, car = _fresh(conf)
    _drive(svc, car, 0.0, 1.0)
    car.stuck_yaw = 3.0  # deg/s: found within 2 s by the default check (test_service.py)
    trace = _drive(svc, car, 1.0, 3.0)
    assert svc.counters.stuck[YAW_RATE] == 0
    assert not any(h & InputHealth.YAW_FAULT for _, _, h in trace)


# --- the clock jumping back -----------------------------------------------------------------


def test_out_of_order_frames_are_rejected_and_the_clock_is_kept(config):
    """A single late frame, a burst of late frames arriving at once, and late frames
    interleaved with current ones (a merged log) are all rejected: no re-anchoring."""
    svc, car = _fresh(config)
    _drive(svc, car, 0.0, 1.0)
    c = svc.counters
    (fid, data), *rest = car.frames(1.0)
    svc.receive(fid, data, 0.5)  # one frame, half a second late
    assert c.rejected_by["time_backwards"] == 1
    for i, d in [(fid, data), *rest]:
        svc.receive(i, d, 1.0)
    svc.advance(1.0, lambda i, d: None)
    # a burst: 5 ticks of frames (20, more than CLOCK_JUMP_FRAMES) at once, 0.5 s late, over
    # 0.04 s of their own time: not a new clock; then the same frames in time are taken
    ticks = [(k * 0.01, car.frames(k * 0.01)) for k in range(101, 106)]
    for t, frames in ticks:
        for i, d in frames:
            svc.receive(i, d, t - 0.5)
    assert c.rejected_by["time_backwards"] == 1 + 20 and CLOCK_JUMP_FRAMES < 20
    for t, frames in ticks:
        for i, d in frames:
            svc.receive(i, d, t)
        svc.advance(t, lambda i, d: None)
    # interleaved: before each tick's frames, a copy of a frame 0.3 s older, for 0.5 s
    late = 0

    def interleave(t, frames):
        nonlocal late
        late += 1
        svc.receive(*frames[0], t - 0.3)
        return frames

    _drive(svc, car, 1.06, 1.56, mutate=interleave)
    assert c.rejected_by["time_backwards"] == 1 + 20 + late and late == 50
    assert c.clock_jumps == 0
    assert svc.health == 0 and svc.status & st.VY_VALID


def test_a_permanent_jump_back_is_rejected_first_then_accepted_and_the_steps_go_on(config):
    """GIVEN a converged service, WHEN the frames' clock (and the caller's, `advance`) jumps
    back by 100 s for good, THEN the first frames are rejected (time_backwards), after
    CLOCK_JUMP_S the service re-anchors (one clock jump counted), the steps go on at their
    rate on the new time line, the estimator keeps its learned stiffness through the jump
    (no reset), and the inputs are healthy and v_y, r valid again."""
    svc, car = _fresh(config)
    sent: list[int] = []
    _drive(svc, car, 0.0, 3.0)
    assert svc.status & st.VY_VALID and svc.health == 0
    est = svc.estimator
    c = svc.counters
    cf, cr, steps = est.cf, est.cr, c.steps
    jump = 100.0
    at = None  # when the service re-anchored
    trace = []
    for k in range(300, 600):
        t = k * 0.01
        for fid, data in car.frames(t):
            svc.receive(fid, data, t - jump)
            if at is None and c.clock_jumps:
                at = t
                assert (est.cf, est.cr) == (cf, cr)  # the jump itself changes nothing
                assert c.steps == steps  # no step ran on the rejected stretch
                nxt = svc.next_step
                assert nxt is not None and t - jump < nxt <= t - jump + svc.dt + 1e-9
                assert svc.inputs.health(t - jump) & 0x0F == 0  # the samples are not stale
        svc.advance(t - jump, lambda i, d: sent.append(i))
        trace.append((t, svc.status, svc.health))
    assert at == pytest.approx(3.0 + CLOCK_JUMP_S, abs=0.011)
    assert c.clock_jumps == 1
    assert c.rejected_by["time_backwards"] == pytest.approx(4 * CLOCK_JUMP_S / 0.01, abs=4)
    # the alive counters jumped over the rejected frames: the first frame of each message
    # after them is out of sequence (the E2E check resynchronises on it)
    assert c.rejected_by["wrong_sequence"] <= 4
    assert c.frames_rejected == c.rejected_by["time_backwards"] + c.rejected_by["wrong_sequence"]
    # the steps went on at their rate from the re-anchoring on
    assert c.steps - steps == pytest.approx((6.0 - at) / 0.01, abs=2)
    assert c.overruns == 0 and c.estimator_resets == 0
    assert c.spikes == [0, 0, 0, 0]  # no spike check across the jump
    # no reset: the stiffness goes on from where it was, as on the same drive without a jump
    # (3 s in, it is still learning)
    assert est.resets == 0
    twin, twin_car = _fresh(config)
    _drive(twin, twin_car, 0.0, 6.0)
    tw = twin.estimator
    assert est.cf == pytest.approx(tw.cf, rel=0.1) and est.cr == pytest.approx(tw.cr, rel=0.1)
    after = [(t, w, h) for t, w, h in trace if t > at + 0.05]
    assert all(h == 0 for _, _, h in after)
    assert all(w & st.VY_VALID for _, w, _ in after)
    assert sent.count(0x300) == pytest.approx(300 - CLOCK_JUMP_S / 0.01, abs=2)


# --- time stamps far ahead, or no numbers (issue 12: items 3, 17) ---------------------------------


def test_a_long_gap_in_the_clock_is_skipped_not_stepped_through(config):
    """Item 3: GIVEN frames, then the same drive one day later (a silent bus, a gap in a log),
    WHEN the service advances across the gap, THEN it does not run the 8.6 million steps of
    the gap: it counts the gap, holds the estimator over it (learned stiffness kept), steps on
    at the rate from the first frame after it, and v_y, r are valid again recover_s later."""
    from canest.service import GAP_S

    svc, car = _fresh(config)
    _drive(svc, car, 0.0, 8.0)
    est, c = svc.estimator, svc.counters
    cf, cr, steps = est.cf, est.cr, c.steps
    assert svc.status & st.VY_VALID
    sent: list[int] = []

    def send(i: int, d: bytes) -> None:  # a hang on the gap would fail here, not run away
        sent.append(i)
        assert len(sent) < 10_000, "stepping through the gap"

    gap = 86400.0
    after = []
    for k in range(800, 1100):
        t = k * 0.01
        for fid, data in car.frames(t):
            svc.receive(fid, data, t + gap)
        svc.advance(t + gap, send)
        if k == 800:  # one step after the gap: the stiffness learned before it, stepped once
            assert c.gaps == 1 and c.steps == steps + 1
            assert est.cf == pytest.approx(cf, rel=0.01) and est.cr == pytest.approx(cr, rel=0.01)
        after.append((t, svc.status))
    assert c.gaps == 1 and c.gap_s == pytest.approx(gap, abs=0.02) and gap > GAP_S
    assert c.steps - steps == pytest.approx(300, abs=2)
    assert sent.count(0x300) == pytest.approx(300, abs=2)
    valid = [t for t, w in after if w & st.VY_VALID]
    assert valid and valid[0] >= 8.0 + svc.checks.recover_s - 0.011
    assert est.cf == pytest.approx(cf, rel=0.1) and est.cr == pytest.approx(cr, rel=0.1)


@pytest.mark.parametrize("stamp", [float("nan"), float("inf"), -float("inf"), 1e308, -1e300])
def test_a_time_stamp_that_is_no_number_is_rejected_and_counted(config, stamp):
    """Items 3 and 17: GIVEN one input frame stamped NaN, ±inf or 1e308 among good ones, THEN
    it is rejected and counted (bad_time), the clock is not moved (advance to it runs no step
    and returns), and the checks of later frames still work (a late frame is still late)."""
    svc, car = _fresh(config)
    _drive(svc, car, 0.0, 1.0)
    c = svc.counters
    fid, data = car.frames(1.0)[0]
    svc.receive(fid, data, stamp)
    assert c.rejected_by["bad_time"] == 1 and c.frames_rejected == 1
    assert svc.advance(stamp, lambda i, d: None) == 0
    _drive(svc, car, 1.01, 2.0)
    assert c.frames_rejected == 1 and c.gaps == 0
    fid, data = car.frames(2.0)[0]
    svc.receive(fid, data, 1.5)  # earlier than the frames before it
    assert c.rejected_by["time_backwards"] == 1
