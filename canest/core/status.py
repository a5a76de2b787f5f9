"""Status bits: health is data, not exceptions.

One source of truth for the meaning of every bit. The estimator core sets `Status` bits in
its `status` word after each step; the service adds `InputHealth` bits per input. The DBC's
value tables and the status frame's signals are laid out from these.

The core keeps its status word as a plain ``int`` (``int(Status.X)`` constants are folded at
import), so a step never builds an ``IntFlag`` object; wrap it with ``Status(word)`` at the edge.
"""

from __future__ import annotations

from enum import IntFlag


class Status(IntFlag):
    """Estimator status word (16 bits; bit 0 is the least significant)."""

    VY_VALID = 1 << 0  # lateral velocity estimate is usable
    R_VALID = 1 << 1  # yaw rate estimate is usable
    CF_VALID = 1 << 2  # front cornering stiffness is learned (converged and excited at least once)
    CR_VALID = 1 << 3  # rear cornering stiffness is learned
    LEARNING = 1 << 4  # the stiffness update ran this step (KF update on)
    EXCITED = 1 << 5  # lateral excitation is high enough to learn from
    SPEED_LOW = 1 << 6  # |V_x| below the minimum: states held
    REVERSING = 1 << 7  # V_x < 0, or reverse read from yaw against steering: states held
    INPUT_INVALID = 1 << 8  # a non-finite or out-of-range input sample: step held
    CLAMPED = 1 << 9  # a state, gain or stiffness hit its bound this step
    RESET = 1 << 10  # the state was reset to the last good learned values (divergence)
    FROZEN = 1 << 11  # learning frozen from outside (stale inputs, service decision)
    INNOVATION_HIGH = 1 << 12  # a measurement failed its innovation gate and was not fused
    MU_VALID = 1 << 13  # the road friction coefficient μ is known (the tires were near the limit)
    KUS_VALID = 1 << 14  # the understeer gradient and the characteristic speed are known
    IZ_M_VALID = 1 << 15  # the yaw inertia over the mass is learned


class InputHealth(IntFlag):
    """Per-input health bits set by the service (the edge), one group per input."""

    YAW_STALE = 1 << 0
    AY_STALE = 1 << 1
    VX_STALE = 1 << 2
    STEER_STALE = 1 << 3
    YAW_FAULT = 1 << 4  # stuck, spike or flagged invalid by the sender
    AY_FAULT = 1 << 5
    VX_FAULT = 1 << 6
    STEER_FAULT = 1 << 7


# Plain-int aliases for the hot path (no enum machinery per step).
VY_VALID = int(Status.VY_VALID)
R_VALID = int(Status.R_VALID)
CF_VALID = int(Status.CF_VALID)
CR_VALID = int(Status.CR_VALID)
LEARNING = int(Status.LEARNING)
EXCITED = int(Status.EXCITED)
SPEED_LOW = int(Status.SPEED_LOW)
REVERSING = int(Status.REVERSING)
INPUT_INVALID = int(Status.INPUT_INVALID)
CLAMPED = int(Status.CLAMPED)
RESET = int(Status.RESET)
FROZEN = int(Status.FROZEN)
INNOVATION_HIGH = int(Status.INNOVATION_HIGH)
MU_VALID = int(Status.MU_VALID)
KUS_VALID = int(Status.KUS_VALID)
IZ_M_VALID = int(Status.IZ_M_VALID)

HOLD_MASK = SPEED_LOW | REVERSING | INPUT_INVALID
"""Bits under which the step held its states instead of integrating."""
