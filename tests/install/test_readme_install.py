"""The README's first command, as written, on the distribution's python3 in a fresh checkout.

GIVEN a copy of the repository's tracked files (a fresh clone, nothing installed in it) and
Debian's or Ubuntu's /usr/bin/python3 first on PATH (PEP 668: it refuses `pip install`),
WHEN the first line of the README's "Two commands" is run exactly as written, THEN it
installs canest and runs the demo: the accuracy table and canest-demo.png (issue 12, item 18).
Slow (a real pip install, ~1 min); it needs /usr/bin/python3 (under CI it must be there).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SYSTEM_PYTHON = Path("/usr/bin/python3")


def first_command() -> str:
    """The first command of the README's "Two commands" block (its comment cut off)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"## Two commands.*?```sh\n(.*?)```", text, re.S)
    assert block is not None, "the README has no Two commands block"
    lines = [ln for ln in block.group(1).splitlines() if ln.strip()]
    assert len(lines) == 2, lines  # two commands, still
    return lines[0].split("#", 1)[0].strip()


def fresh_checkout(dest: Path) -> Path:
    """The tracked files of the repository (as they are in the work tree), nothing else."""
    files = (
        subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True)
        .stdout.decode()
        .split("\0")
    )
    for name in filter(None, files):
        src = ROOT / name
        if src.is_symlink() or src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name, follow_symlinks=False)
    return dest


@pytest.mark.slow
def test_the_readmes_first_command_works_as_written_on_the_system_python3(tmp_path: Path):
    if not SYSTEM_PYTHON.exists():
        if os.environ.get("CI"):
            pytest.fail("CI has no /usr/bin/python3: the README's first command is untested")
        pytest.skip("no /usr/bin/python3 (the distribution's python3) on this machine")
    command = first_command()
    repo = fresh_checkout(tmp_path / "canest")
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PIP_BREAK_SYSTEM_PACKAGES")
    }
    env["PATH"] = "/usr/bin:/bin"  # the distribution's python3 first, nothing of ours
    res = subprocess.run(
        ["bash", "-c", command],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        stdin=subprocess.DEVNULL,
    )
    assert res.returncode == 0, f"{command!r}:\n{res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    assert "externally-managed-environment" not in res.stderr
    assert "scenario   test1" in res.stdout and "bus        virtual:canest" in res.stdout
    assert (repo / "canest-demo.png").read_bytes()[:4] == b"\x89PNG"
