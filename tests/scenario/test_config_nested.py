"""A configuration nested 2,000 deep (issue 12, item 10) is a one-line error naming the file,
not a RecursionError traceback (~1.5 s of YAML parsing; the other hostile files are in
tests/unit/test_config.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from canest.config import load_config
from canest.errors import ConfigError


def test_yaml_nested_2000_deep_is_a_one_line_error_naming_the_file(tmp_path: Path) -> None:
    p = tmp_path / "hostile.yaml"
    p.write_bytes(b"a: " + b"[" * 2000 + b"]" * 2000 + b"\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    text = str(info.value)
    assert text.startswith(str(p)) and "expected YAML nested" in text and "\n" not in text, text
    assert len(text) < 300
