"""An input mapping with only its decoding and frame-level checks (shared by
tests/unit/test_mapping.py and test_mapping_features.py)."""

from __future__ import annotations

import math
from typing import Any

from cantools.database.can import Database

from canest.checks import InputChecker
from canest.config import InputChecks
from canest.core.params import Guards
from canest.frames.mapping import InputMapper, InputSpecs


def fed(
    db: Database, specs: InputSpecs, timeouts: Any = None, check_e2e: bool = True
) -> InputChecker:
    """The input checker of a mapping, with the range, spike and stuck checks off (the
    mapping's decoding and the frame-level checks alone)."""
    inf = math.inf
    return InputChecker(
        InputMapper(db, specs, timeouts),
        InputChecks(jump=(inf,) * 4, stuck_s=(inf,) * 4),
        Guards(ay_max=inf, r_in_max=inf, vx_max=inf, delta_max=inf),
        check_e2e=check_e2e,
    )
