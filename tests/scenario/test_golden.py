"""The golden traces (tests/golden, written by tools/golden.py): every estimator on every
scenario gives the rows checked in, within float noise. A tuning change fails here until the
files are regenerated (`python tools/golden.py`), so that it is a diff someone reviews."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "golden.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("golden_tool", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (dataclasses look their module up)
    spec.loader.exec_module(module)
    return module


golden = _tool()


@pytest.mark.parametrize("case", golden.CASES, ids=lambda c: c.path.stem)
def test_the_trace_is_the_golden_one(case) -> None:
    diff = golden.differences(case)
    assert not diff, (
        "a change of the estimates: review it, then `python tools/golden.py` "
        "and commit tests/golden\n" + "\n".join(diff)
    )


def test_a_changed_estimate_shows_as_a_difference(tmp_path, monkeypatch) -> None:
    case = golden.CASES[0]
    rows = golden.run(case)
    monkeypatch.setattr(golden, "GOLDEN", tmp_path)
    case.path.write_text(golden.to_csv(rows), encoding="utf-8")
    assert golden.differences(case, rows) == []
    k = len(rows) // 2
    changed = list(rows)
    changed[k] = (*rows[k][:5], rows[k][5] * 1.001, *rows[k][6:])  # C_f 0.1 % off
    diff = golden.differences(case, changed)
    assert len(diff) == 1 and " cf " in diff[0], diff
