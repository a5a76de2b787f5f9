"""Logs and outputs by local path or fsspec URL.

A name with ``PROTOCOL://`` (``s3://bucket/car/*.log.gz``, ``gcs://…``, ``file://…``, chained
``simplecache::s3://…``) goes through fsspec, which needs the protocol's package (s3fs, gcsfs,
…) where it is used; anything else is a local path. A remote log is copied to a temporary
local file for its replay (the replay reads local files, by their suffix), then removed.
"""

from __future__ import annotations

import contextlib
import glob as globmod
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path, PurePosixPath
from typing import IO, Any

from canest.errors import CanestError

GLOB_CHARS = frozenset("*?[")
COPY_CHUNK = 1 << 20  # bytes per read of a remote copy


def is_url(name: str) -> bool:
    """An fsspec URL (``PROTOCOL://`` or a chain ``A::B``) rather than a local path."""
    return "://" in name or "::" in name


def _fs(url: str) -> tuple[Any, str]:
    from canest.fleet import require

    require("fsspec")
    import fsspec

    try:
        return fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as err:  # no package for the protocol, a bad URL
        raise CanestError(f"{url!r}: expected a URL fsspec can open, got {err}") from err


def _is_local_fs(fs: Any) -> bool:
    return "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,))


def expand(patterns: Sequence[str]) -> list[tuple[str, str | None]]:
    """The logs of `patterns` (paths, globs, URLs with globs), in order, each once, as
    ``(name, None)``; a glob that matches no file is ``(pattern, why)``. Globs are expanded
    here, where the command runs; a name without one is taken as it is (the task that reads it
    says if it is not there: a cluster's workers may see files the client does not). Local
    names are made absolute (the workers do not share the client's working directory); a
    local ``file://`` URL becomes its path."""
    out: list[tuple[str, str | None]] = []
    seen: set[str] = set()

    def add(name: str) -> None:
        if name not in seen:
            seen.add(name)
            out.append((name, None))

    for pattern in patterns:
        has_glob = any(c in pattern for c in GLOB_CHARS)
        if is_url(pattern):
            fs, path = _fs(pattern)
            local = _is_local_fs(fs)
            try:
                found = sorted(p for p in fs.glob(path) if fs.isfile(p)) if has_glob else [path]
            except OSError as err:
                out.append((pattern, f"cannot be listed: {err}"))
                continue
            names = [p if local else _unstrip(fs, p, pattern) for p in found]
        else:
            base = os.path.expanduser(pattern)
            found = sorted(globmod.glob(base)) if has_glob else [base]
            names = [os.path.abspath(p) for p in found if not has_glob or os.path.isfile(p)]
        if not names:
            out.append((pattern, "no file matches it"))
        for name in names:
            add(name)
    return out


def _unstrip(fs: Any, path: str, pattern: str) -> str:
    """A path fsspec found, as a URL again (with the pattern's chain, if any)."""
    url = fs.unstrip_protocol(path)
    if "::" in pattern:
        return pattern.rsplit("::", 1)[0] + "::" + url
    return url


def suffixes(name: str) -> str:
    """The log's last two suffixes (``.log.gz``), which the replay dispatches on."""
    tail = PurePosixPath(name.split("://", 1)[-1].split("::")[-1]).suffixes[-2:]
    return "".join(tail)


@contextlib.contextmanager
def local_copy(name: str) -> Iterator[Path]:
    """The log `name` as a local path: itself if local (or ``file://``), else a temporary copy
    with the same suffixes, removed afterwards. CanestError if it cannot be read."""
    if not is_url(name):
        yield Path(name)
        return
    fs, path = _fs(name)
    if _is_local_fs(fs):
        yield Path(path)
        return
    with tempfile.TemporaryDirectory(prefix="canest-fleet-") as tmp:
        local = Path(tmp) / ("log" + suffixes(name))
        try:
            with fs.open(path, "rb") as src, local.open("wb") as dst:
                shutil.copyfileobj(src, dst, COPY_CHUNK)
        except (OSError, ValueError) as err:
            raise CanestError(f"log {name!r}: cannot be read: {err}") from err
        yield local


@contextlib.contextmanager
def open_output(name: str, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open an output file (path or URL) for writing, making its folder first."""
    try:
        if is_url(name):
            fs, path = _fs(name)
            parent = path.rsplit("/", 1)[0]
            if parent and parent != path:
                fs.makedirs(parent, exist_ok=True)
            with fs.open(path, mode) as f:
                yield f
        else:
            p = Path(name)
            p.parent.mkdir(parents=True, exist_ok=True)
            with p.open(mode) as f:
                yield f
    except OSError as err:
        raise CanestError(f"cannot write {name!r}: {err.strerror or err}") from err


@contextlib.contextmanager
def open_input(name: str, mode: str = "rb") -> Iterator[IO[Any]]:
    """Open an input file (path or URL) for reading."""
    try:
        if is_url(name):
            fs, path = _fs(name)
            with fs.open(path, mode) as f:
                yield f
        else:
            with Path(name).open(mode) as f:
                yield f
    except FileNotFoundError as err:
        raise CanestError(f"{name!r}: expected an existing file, got no such file") from err
    except OSError as err:
        raise CanestError(f"cannot read {name!r}: {err.strerror or err}") from err


def join(folder: str, name: str) -> str:
    """`name` inside `folder` (a path or a URL)."""
    if is_url(folder):
        return folder.rstrip("/") + "/" + name
    return str(Path(folder) / name)
