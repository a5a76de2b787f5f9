"""Forward or reverse, from the data: most vehicle buses send the speed without a sign.

A car reversing at parking speed turns the other way for the same steering: the kinematic
(low-speed) yaw rate of the bicycle is

  r_kin = s·V·δ/L,   s = +1 forward, −1 reverse                                     (D1)

(V the unsigned speed [m/s], δ the front-wheel angle [rad], L the wheelbase [m]; at parking
speed the understeer term K_us·V² of the steady-state gain is negligible). So the sign of
r_m·V·δ says the direction, once the steering and the measured yaw rate are both clearly off
zero: |V·δ/L| ≥ r_evidence and |r_m| ≥ r_evidence/2. Each such step adds ±h to a score kept
in [−T, T] (T = `confirm_time`); the direction is forward at +T, reverse at −T, and stays
what it was in between (a yaw rate lagging a quick steering reversal does not flip it).

The direction can change only through a stop: below the guards' `vx_min` the score is
cleared and the direction unknown. Above `v_max` the car is taken as going forward (nobody
reverses at that speed; at speed a counter-steered drift has r·δ < 0 too, and must not read
as reverse). A speed sent with its sign (V_x < 0) is reverse without this test.

A bicycle model stepped forward on reverse driving sees its tires push the wrong way: the
learner drags the stiffness to its bounds and the observer's v_y to its clamp. While the
direction is reverse the estimator holds (REVERSING), and while it is unknown it does not
learn.
"""

from __future__ import annotations

FORWARD = 1
UNKNOWN = 0
REVERSE = -1


class DirectionTracker:
    """The driving direction (`FORWARD`, `UNKNOWN`, `REVERSE`) from yaw rate and steering."""

    def __init__(
        self, wheelbase: float, h: float, v_max: float, r_evidence: float, confirm_time: float
    ) -> None:
        self.inv_wheelbase = 1.0 / wheelbase
        self.h = h
        self.v_max = v_max
        self.r_evidence = r_evidence
        self.r_measured = 0.5 * r_evidence
        self.confirm = confirm_time
        self.direction = UNKNOWN
        self.score = 0.0

    def stop(self) -> None:
        """The car (nearly) stopped: the gear may change, the direction is unknown."""
        self.direction = UNKNOWN
        self.score = 0.0

    def forward(self) -> None:
        """At `v_max` or faster: forward, with the full score."""
        self.direction = FORWARD
        self.score = self.confirm

    def update(self, yaw_rate: float, vx: float, delta: float) -> int:
        """One step at the unsigned speed `vx` ≥ vx_min [m/s]: the direction after it."""
        if vx >= self.v_max:
            self.forward()
            return FORWARD
        r_kin = vx * delta * self.inv_wheelbase
        ev = self.r_evidence
        rm = self.r_measured
        if (r_kin >= ev or r_kin <= -ev) and (yaw_rate >= rm or yaw_rate <= -rm):
            s = self.score + (self.h if (r_kin > 0.0) == (yaw_rate > 0.0) else -self.h)
            if s >= self.confirm:
                s = self.confirm
                self.direction = FORWARD
            elif s <= -self.confirm:
                s = -self.confirm
                self.direction = REVERSE
            self.score = s
        return self.direction
