"""Fixtures for every test: the MB plant cache in a folder of the test session, never the user's.

`CANEST_PLANT_CACHE` points at a session temporary folder, so a test run starts empty (as CI
does), shares its MB plant runs between tests, and leaves ~/.cache alone.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True, scope="session")
def _plant_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    mp = pytest.MonkeyPatch()
    mp.setenv("CANEST_PLANT_CACHE", str(tmp_path_factory.mktemp("plant-cache")))
    yield
    mp.undo()
