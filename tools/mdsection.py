"""A generated section of a Markdown document, between its start and end markers.

The tools that write their tables into the docs (`ablation.py`, `limit_results.py`,
`mass_results.py`) each own one marked section; `write_section` replaces it in place, or
appends it when the document does not have it yet.
"""

from __future__ import annotations

from pathlib import Path


def write_section(path: Path, section: str, start: str, end: str) -> None:
    """Replace the part of `path` from `start` to `end` (markers included) by `section`, which
    carries the markers itself; append it when the markers are missing."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    if start in text and end in text:
        head, rest = text.split(start, 1)
        tail = rest.split(end, 1)[1]
        text = head + section + tail
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
