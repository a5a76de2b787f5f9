"""Fixtures for every test: the MB plant and DBC caches in folders of the test session, never
the user's.

`CANEST_PLANT_CACHE` and `CANEST_DBC_CACHE` point at session temporary folders, so a test run
starts empty (as CI does), shares its MB plant runs and parsed DBCs between tests, and leaves
~/.cache alone.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True, scope="session")
def _plant_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    mp = pytest.MonkeyPatch()
    mp.setenv("CANEST_PLANT_CACHE", str(tmp_path_factory.mktemp("plant-cache")))
    mp.setenv("CANEST_DBC_CACHE", str(tmp_path_factory.mktemp("dbc-cache")))
    yield
    mp.undo()
