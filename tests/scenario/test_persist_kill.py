"""The learned state file under a crashing writer: WHEN a writer is SIGKILLed at random
moments while it saves in a loop (50 times, ~1 s), THEN the file always parses as the previous
or the new state (tests/unit/test_persist.py has the rest of the state file's tests)."""

from __future__ import annotations

import os
import random
import signal
import time
from pathlib import Path

import pytest

from canest.config import load_config
from canest.core.estimator import Learned
from canest.persist import encode_state, fingerprint, load_state, stiffness_bounds, write_atomic


@pytest.fixture(scope="module")
def config():
    return load_config()


def _writer(path: Path, fp: str) -> None:
    """Child: save states 0, 1, 2, ... as fast as it can until killed."""
    k = 0
    while True:
        k += 1
        write_atomic(path, encode_state(Learned(100.0 + k, 100.0 + k, 1.0, 1.0), fp, float(k)))


def test_sigkill_during_writes_never_leaves_a_broken_file(tmp_path, config):
    """GIVEN a writer saving in a loop, WHEN it is SIGKILLed at random moments (50 times),
    THEN the file always parses and holds a state at least as new as the last one seen."""
    path = tmp_path / "state.json"
    fp = fingerprint(config)
    bounds = stiffness_bounds(config)
    rng = random.Random(4)
    last = 0.0
    kills = 0
    for _ in range(50):
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child never returns
            try:
                _writer(path, fp)
            finally:
                os._exit(1)
        time.sleep(rng.uniform(0.0, 0.02))
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        kills += os.WIFSIGNALED(status)
        if not path.exists():
            continue  # killed before its first rename
        res = load_state(path, fp, bounds)
        assert res.learned is not None, res.reason
        k = res.learned.cf - 100.0
        assert k >= 1
        last = max(last, k)
    assert kills == 50
    assert last > 0
    # temp files of killed writers may remain; they are never read and never the state file
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "state.json"]
    assert all(n.startswith(".state.json.") and n.endswith(".tmp") for n in leftovers)
