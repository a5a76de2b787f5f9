"""Road conditions: the bicycle plant's linear cornering stiffness and the MB plant's friction.

One road, two plants: the linear bicycle plant (`canest.sim.plant`) has no friction limit and
takes the paper's stiffness of the road (§4.1, ERRATA 5); the multibody plant (`canest.sim.mb`)
scales its tires' friction coefficients by `mu` and keeps their small-slip stiffness.
"""

from __future__ import annotations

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
