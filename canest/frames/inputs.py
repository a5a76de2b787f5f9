"""The estimator's four inputs by name and index (no imports: what `canest --help` needs).

Inputs are indexed YAW_RATE, AY, VX, STEER = 0..3, the order of
`canest.core.status.InputHealth`'s STALE bits (bit i) and FAULT bits (bit 4 + i).
"""

INPUTS: tuple[str, ...] = ("yaw_rate", "ay", "vx", "steer")
YAW_RATE, AY, VX, STEER = range(4)
N_INPUTS = len(INPUTS)

__all__ = ["AY", "INPUTS", "N_INPUTS", "STEER", "VX", "YAW_RATE"]
