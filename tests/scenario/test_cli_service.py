"""`canest run` as its own process on python-can's virtual bus: it says it runs without -v,
and stops cleanly on SIGHUP with its final save (seconds of wall clock each, with the
interpreter's start-up; tests/unit/test_cli.py has the in-process command tests)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from canest.core.estimator import Learned


def _canest(*args: str) -> list[str]:
    return [sys.executable, "-m", "canest", *args]


def _wait_line(proc: subprocess.Popen[str], needle: str, timeout: float = 30.0) -> list[str]:
    import time

    lines: list[str] = []
    deadline = time.monotonic() + timeout
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"{needle!r} not in the service's stderr: {''.join(lines)}")


def test_sighup_stops_the_service_cleanly_with_its_final_save(tmp_path: Path) -> None:
    """Item 15: GIVEN `canest run` with a state file, WHEN it gets SIGHUP (its terminal
    closed), THEN it stops as on SIGTERM: exit 0, the learned state saved once more."""
    import signal

    from canest.config import load_config
    from canest.persist import fingerprint, save_state

    cfg = tmp_path / "canest.yaml"
    cfg.write_text("state: {path: state.json, interval: 600}\n")
    state = tmp_path / "state.json"
    save_state(state, Learned(900.0, 800.0, 40.0, 30.0), fingerprint(load_config(cfg)))
    doc = json.loads(state.read_text())
    doc["saved_unix"] = 1.0
    state.write_text(json.dumps(doc))  # (the restore ignores the time; the save rewrites it)
    proc = subprocess.Popen(
        _canest("-v", "run", "-i", "virtual", "-c", "canest-sighup", "--config", str(cfg)),
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        _wait_line(proc, "running ekf")
        proc.send_signal(signal.SIGHUP)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rest = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, rest
    assert "stopped:" in rest and "Traceback" not in rest
    assert json.loads(state.read_text())["saved_unix"] > 1.0  # the final save ran


def test_the_service_says_it_runs_without_v(tmp_path: Path) -> None:
    """Item 23: `canest run` without -v prints one line at start, a periodic summary and a
    line at the end (it printed nothing at all)."""
    res = subprocess.run(
        _canest(
            "run", "-i", "virtual", "-c", "canest-quiet", "--duration", "1.3", "--summary", "0.5"
        ),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    assert lines[0].startswith("canest.run: INFO: running ekf at dt 0.01 s on virtual"), lines
    assert sum(" last 0.5 s: " in ln for ln in lines) >= 1
    assert "stopped:" in lines[-1] and not any("DEBUG" in ln for ln in lines)
