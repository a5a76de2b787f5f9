"""The driving direction read from yaw rate against steering (`canest.core.direction`)."""

from __future__ import annotations

import math

from canest.core.direction import FORWARD, REVERSE, UNKNOWN, DirectionTracker

L = 2.9
H = 0.01


def tracker() -> DirectionTracker:
    return DirectionTracker(L, H, v_max=7.0, r_evidence=0.05, confirm_time=0.3)


def drive(
    d: DirectionTracker, sign: int, seconds: float, v: float = 3.0, delta: float = 0.3
) -> list[int]:
    out = []
    for k in range(round(seconds / H)):
        dl = delta * math.sin(2.0 * math.pi * k * H / 4.0)
        out.append(d.update(sign * v * math.tan(dl) / L, v, dl))
    return out


def test_unknown_until_the_yaw_rate_and_the_steering_say_which_way():
    d = tracker()
    assert drive(d, 1, 0.2, delta=0.0)[-1] == UNKNOWN  # straight: no evidence either way
    assert drive(d, 1, 2.0)[-1] == FORWARD
    d.stop()
    assert d.direction == UNKNOWN
    seen = drive(d, -1, 2.0)
    assert seen[-1] == REVERSE
    assert FORWARD not in seen  # from a stop, never forward on the way to reverse


def test_reverse_within_half_a_second_of_clear_steering():
    d = tracker()
    seen = drive(d, -1, 3.0, delta=0.4)
    first = seen.index(REVERSE) * H
    # evidence needs |V·δ/L| ≥ 0.05 rad/s: from ~0.12 s of the sine; then 0.3 s of it
    assert first < 0.6, first


def test_a_yaw_rate_lagging_a_steering_reversal_does_not_flip_forward():
    d = tracker()
    drive(d, 1, 2.0)
    assert d.direction == FORWARD
    # 0.25 s of disagreement per half-period (yaw lagging a fast slalom by 0.25 s)
    for k in range(round(20.0 / H)):
        t = k * H
        dl = 0.2 * math.sin(2.0 * math.pi * t / 1.5)
        r = 6.0 * math.tan(0.2 * math.sin(2.0 * math.pi * (t - 0.25) / 1.5)) / L
        assert d.update(r, 6.0, dl) == FORWARD, t


def test_at_speed_forward_whatever_the_yaw_rate():
    d = tracker()
    d.stop()
    # a counter-steered drift at 15 m/s (r against δ) for 5 s: forward throughout
    for _ in range(500):
        assert d.update(-0.5, 15.0, 0.1) == FORWARD
    # below v_max the same signs, held, are read as reverse: after 2·0.3 s of them
    seen = [d.update(-0.5, 6.0, 0.1) for _ in range(100)]
    assert seen[55] == FORWARD and seen[-1] == REVERSE


def test_small_signals_are_no_evidence():
    d = tracker()
    # yaw-rate bias against a barely turned wheel at walking pace: never decides
    for _ in range(1000):
        d.update(-0.01, 2.5, 0.02)
    assert d.direction == UNKNOWN
