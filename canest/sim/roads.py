"""Road conditions: the bicycle plant's linear cornering stiffness and the MB plant's friction,
and the road's bank (cross-slope), which both plants take alike.

One road, two plants: the linear bicycle plant (`canest.sim.plant`) has no friction limit and
takes the paper's stiffness of the road (§4.1, ERRATA 5); the multibody plant (`canest.sim.mb`)
scales its tires' friction coefficients by `mu` and keeps their small-slip stiffness.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

# Road conditions of the paper, N/deg per tire (paper §4.1, ERRATA 5)
SNOW = (558.5, 698.0)
WET = (977.4, 1222.0)
DRY = (1400.0, 1745.0)
DRY_TEST2 = (1400.0, 1746.0)  # §4.2 prints 1746 for Test#2


@dataclass(frozen=True)
class Road:
    name: str
    cf: float  # N/deg per tire, the bicycle plant's front stiffness on this road
    cr: float  # N/deg per tire, rear
    mu: float  # -, the MB plant's tire friction scale (p_dy1, p_dx1 times mu)


ROADS: dict[str, Road] = {
    "dry": Road("dry", *DRY, mu=1.0),
    "wet": Road("wet", *WET, mu=0.7),
    "snow": Road("snow", *SNOW, mu=0.3),
}
"""The three roads: dry μ 1.0, wet μ 0.7, snow μ 0.3."""


@dataclass(frozen=True)
class Bank:
    """The road's bank (cross-slope) along a run: θ(t, s) [rad], t [s], s [m travelled].

    Sign (canest's axes, y left): θ > 0 when the road's left side is higher. Gravity then has
    the component −g·sin θ along the car's y axis (down the slope, to the right), which the
    tires hold; the accelerometer measures the specific force (the tire forces / m), so
        a_y,meas = (F_yf + F_yr)/m = v̇_y + V_x·r + g·sin θ,   i.e.
        v̇_y = a_y,meas − V_x·r − g·sin θ.
    A left turn banked toward its inside has θ < 0 (and the reverse for a right turn); a
    crowned road driven in its right-hand lane slopes down to the right: θ > 0. The normal
    component g·cos θ is taken as g (cos 6° = 0.9945).
    """

    label: str  # what it is, for descriptions and the plant cache key
    theta: Callable[[float, float], float]  # rad at (t, s); + left side higher

    @staticmethod
    def constant(deg: float) -> Bank:
        """The same bank everywhere, `deg` degrees (+ left side higher)."""
        rad = math.radians(deg)

        def theta(t: float, s: float) -> float:
            return rad

        return Bank(f"{deg:g}° everywhere", theta)
