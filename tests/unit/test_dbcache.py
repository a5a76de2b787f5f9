"""The DBC cache (canest.frames.dbcache): what a service reads of a DBC is the same whether it
comes from cantools or from the cache, a changed file is parsed afresh, a damaged cache file
is rebuilt, and a start with a warm cache imports neither cantools nor python-can."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from canest.errors import DbcError
from canest.frames import dbcache, default_dbc_path
from canest.frames.codec import Codec, load_dbc
from canest.frames.mapping import load_vehicle_dbc

ROOT = Path(__file__).resolve().parents[2]
OVERLAPPING = """VERSION ""
NS_ :
BS_:
BU_: CAR
BO_ 512 HUD: 8 CAR
 SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ B : 4|8@1+ (1,0) [0|255] "" Vector__XXX
"""


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder, and nothing kept in the process."""
    folder = tmp_path / "dbc-cache"
    monkeypatch.setenv(dbcache.CACHE_ENV, str(folder))
    monkeypatch.setattr(dbcache, "_kept", type(dbcache._kept)())
    return folder


def forget() -> None:
    """As a new process: nothing kept in memory."""
    dbcache._kept.clear()


def no_parsing(*_: object) -> None:
    raise AssertionError("the DBC was parsed, not read from the cache")


def test_what_a_service_reads_is_the_same_from_the_cache_as_from_cantools(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # GIVEN canest's DBC, as cantools loads it
    ref = load_dbc(default_dbc_path())
    # WHEN it is loaded through the cache: once parsed, then (a new process) from the file
    first = dbcache.load(default_dbc_path())
    forget()
    monkeypatch.setattr(dbcache, "parse_dbc", no_parsing)
    cached = dbcache.load(default_dbc_path())
    # THEN both are the cantools database's messages, signal for signal
    assert (
        [m.name for m in first.messages]
        == [m.name for m in cached.messages]
        == [m.name for m in ref.messages]
    )
    for db in (first, cached):
        for m in ref.messages:
            c = db.get_message_by_name(m.name)
            assert (
                c.frame_id,
                c.is_extended_frame,
                c.length,
                c.cycle_time,
                c.comment,
                list(c.senders),
            ) == (
                m.frame_id,
                m.is_extended_frame,
                m.length,
                m.cycle_time,
                m.comment,
                list(m.senders),
            )
            for s in m.signals:
                d = c.get_signal_by_name(s.name)
                assert (
                    d.start,
                    d.length,
                    d.byte_order,
                    d.is_signed,
                    d.is_float,
                    d.scale,
                    d.offset,
                    d.minimum,
                    d.maximum,
                    d.unit,
                    d.is_multiplexer,
                ) == (
                    s.start,
                    s.length,
                    s.byte_order,
                    s.is_signed,
                    s.is_float,
                    s.scale,
                    s.offset,
                    s.minimum,
                    s.maximum,
                    s.unit,
                    s.is_multiplexer,
                )
                assert {k: str(v) for k, v in (s.choices or {}).items()} == dict(d.choices or {})
        # AND the compiled codecs (layouts, generated code, E2E) are the same
        for a, b in zip(Codec(ref), Codec(db), strict=True):
            assert (a.source, a.e2e, a.layouts, a.cycle_time_s, a.bus_id) == (
                b.source,
                b.e2e,
                b.layouts,
                b.cycle_time_s,
                b.bus_id,
            )


def test_a_changed_dbc_is_parsed_afresh_whatever_its_time_stamps(cache: Path) -> None:
    # GIVEN a DBC loaded once (and cached)
    path = cache.parent / "car.dbc"
    path.write_text(OVERLAPPING)
    assert dbcache.load(path, strict=False).get_message_by_name("HUD").frame_id == 512
    # WHEN it changes to the same size and time stamps
    stat = path.stat()
    path.write_text(OVERLAPPING.replace("BO_ 512", "BO_ 513"))
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    forget()
    # THEN the new content is what loads
    assert dbcache.load(path, strict=False).get_message_by_name("HUD").frame_id == 513
    assert len(list(cache.glob("*.json"))) == 2


def test_a_damaged_or_foreign_cache_file_is_rebuilt_and_an_unwritable_one_left(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    dbcache.load(default_dbc_path())
    (file,) = cache.glob("*.json")
    for damage in (
        "{not json",
        json.dumps({"format": dbcache.FORMAT, "messages": [{}]}),
        json.dumps({"format": dbcache.FORMAT + 1, "messages": []}),
    ):
        # GIVEN a cache file that is cut short, holds other data, or is of another format
        file.write_text(damage)
        forget()
        # WHEN the DBC is loaded: THEN it is parsed again, and the file rewritten
        assert len(dbcache.load(default_dbc_path()).messages) > 5
        assert json.loads(file.read_text())["format"] == dbcache.FORMAT
    # AND with the cache off, or its folder not writable, the DBC still loads (parsed)
    monkeypatch.setenv(dbcache.CACHE_ENV, "off")
    assert dbcache.cache_dir() is None
    forget()
    assert len(dbcache.load(default_dbc_path()).messages) > 5
    monkeypatch.setenv(dbcache.CACHE_ENV, str(file))  # a file where the folder would be
    forget()
    assert len(dbcache.load(default_dbc_path()).messages) > 5


def test_a_dbc_refused_strictly_is_refused_from_the_cache_too_and_the_fallback_warns(
    cache: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # GIVEN a DBC with overlapping signals, loaded with dbc.strict unset (cached)
    path = cache.parent / "car.dbc"
    path.write_text(OVERLAPPING)
    with caplog.at_level(logging.WARNING, logger="canest.frames.mapping"):
        load_vehicle_dbc(path)
    first = caplog.text
    # WHEN a new process loads it from the cache (nothing parsed)
    forget()
    monkeypatch.setattr(dbcache, "parse_dbc", no_parsing)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="canest.frames.mapping"):
        db = load_vehicle_dbc(path)
    # THEN the same warning (naming the file and the problem), and the lax database
    assert caplog.text == first and "overlapping" in first and str(path) in first
    assert db.get_message_by_name("HUD").length == 8
    with pytest.raises(DbcError, match=r"car\.dbc'.*overlapping"):
        load_vehicle_dbc(path, strict=True)


def test_a_start_with_a_warm_cache_imports_neither_cantools_nor_python_can(tmp_path: Path) -> None:
    # GIVEN a fresh process that builds canest's service (the default configuration)
    script = (
        "import sys\nfrom canest.config import load_config\n"
        "from canest.service import Service\nService.from_config(load_config())\n"
        "print('cantools' in sys.modules, 'can' in sys.modules)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT), CANEST_DBC_CACHE=str(tmp_path / "c"))

    def run() -> str:
        return subprocess.run(
            [sys.executable, "-c", script], env=env, check=True, capture_output=True, text=True
        ).stdout.strip()

    # WHEN it runs with an empty cache, then again
    # THEN the first parses the DBC with cantools, the second needs neither library
    assert run().startswith("True")
    assert run() == "False False"
