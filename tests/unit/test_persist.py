"""The learned state file: atomic, fingerprinted, sanity-checked; a bad file never crashes.

GIVEN a saved state, WHEN it is corrupt, truncated, foreign, of another vehicle or insane, THEN
`load_state` ignores it and says why. (A writer SIGKILLed at random moments:
tests/scenario/test_persist_kill.py.)
"""

from __future__ import annotations

import json
import math
import os
import signal
from dataclasses import replace
from pathlib import Path

import pytest

from canest.config import load_config
from canest.core.estimator import Learned
from canest.core.params import Vehicle
from canest.errors import ConfigError
from canest.persist import (
    StateStore,
    encode_state,
    fingerprint,
    load_state,
    save_state,
    stiffness_bounds,
)

GOOD = Learned(1050.0, 980.0, 40.0, 35.0)


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture
def saved(config, tmp_path):
    path = tmp_path / "state.json"
    save_state(path, GOOD, fingerprint(config))
    return path


def _load(path, config):
    return load_state(path, fingerprint(config), stiffness_bounds(config))


def test_a_saved_state_round_trips(saved, config):
    res = _load(saved, config)
    assert res.learned == GOOD and res.reason == "restored"
    doc = json.loads(saved.read_text())
    assert doc["format"] == "canest-state" and doc["version"] == 4
    assert doc["m0"] is None  # saved without the nominal mass: unknown, null
    assert doc["learned"]["iz_m"] is None  # not learned: null, not left out
    assert doc["learned"]["steer_offset"] is None
    assert oct(saved.stat().st_mode & 0o777) == "0o600"
    assert [p.name for p in saved.parent.iterdir()] == ["state.json"]  # no temp file left


def test_a_learned_inertia_round_trips(tmp_path, config):
    path = tmp_path / "state.json"
    learned = GOOD._replace(iz_m=1.2104248243984117, var_iz_m=0.022467639422384156)
    save_state(path, learned, fingerprint(config))
    res = _load(path, config)
    assert res.learned == learned and res.reason == "restored"  # to the last bit


def test_a_version_1_file_without_the_inertia_is_restored_with_a_note(saved, config, caplog):
    """GIVEN a file written before I_z/m was kept (version 1: the stiffness alone), WHEN it
    is loaded, THEN the stiffness is restored, I_z/m is None (it learns again from I_z0/m0)
    and the log says so."""
    doc = json.loads(saved.read_text())
    doc["version"] = 1
    del doc["learned"]["iz_m"], doc["learned"]["var_iz_m"]
    del doc["learned"]["steer_offset"], doc["learned"]["var_steer_offset"]
    saved.write_text(json.dumps(doc))
    res = _load(saved, config)
    assert res.learned == GOOD and res.learned.iz_m is None
    assert "version 1" in res.reason and "I_z/m" in res.reason
    store = _store_at(config, saved)
    with caplog.at_level("INFO", logger="canest.persist"):
        assert store.load() == GOOD
    assert "I_z/m not learned" in caplog.text and "version 1" in caplog.text
    doc["learned"]["iz_m"] = 1.2  # a version 1 file has no I_z/m: one with it is not ours
    doc["learned"]["var_iz_m"] = 0.02
    saved.write_text(json.dumps(doc))
    assert _load(saved, config).learned is None


def test_a_missing_file_is_no_error(tmp_path, config):
    res = _load(tmp_path / "none.json", config)
    assert res.learned is None and "no state file" in res.reason


@pytest.mark.parametrize("cut", [0, 1, 10, 50, -2])
def test_a_truncated_file_is_ignored(saved, config, cut):
    data = saved.read_bytes()
    saved.write_bytes(data[:cut])
    res = _load(saved, config)
    assert res.learned is None and "corrupt or truncated" in res.reason


@pytest.mark.parametrize(
    "content",
    [
        b"\x00\xff\xfe garbage",
        b"[1, 2, 3]",
        b'"x"',
        b"null",
        b'{"format": "canest-state", "version": 1}',
        b"{" * 100000,
    ],
)
def test_a_corrupt_or_foreign_file_is_ignored(saved, config, content):
    saved.write_bytes(content)
    assert _load(saved, config).learned is None


def test_another_vehicle_estimator_or_dbc_is_ignored(saved, config, tmp_path):
    heavier = replace(
        config, params=replace(config.params, vehicle=replace(Vehicle(), m=Vehicle().m + 100))
    )
    other_est = replace(config, estimator=replace(config.estimator, name="paper"))
    dbc = tmp_path / "copy.dbc"
    dbc.write_bytes(Path(config.dbc.path).read_bytes())
    other_dbc = replace(config, dbc=replace(config.dbc, path=dbc, vehicle=dbc))
    for other in (heavier, other_est, other_dbc):
        assert fingerprint(other) != fingerprint(config)
        res = _load(saved, other)
        assert res.learned is None and "fingerprint" in res.reason


@pytest.mark.parametrize(
    "learned, why",
    [
        ({"cf": 1e9, "cr": 900.0, "var_cf": 1.0, "var_cr": 1.0}, "within"),
        ({"cf": 1000.0, "cr": -5.0, "var_cf": 1.0, "var_cr": 1.0}, "within"),
        ({"cf": 1000.0, "cr": 900.0, "var_cf": 0.0, "var_cr": 1.0}, "variances"),
        ({"cf": 1000.0, "cr": 900.0, "var_cf": 1.0, "var_cr": 1e30}, "variances"),
        ({"cf": "1000", "cr": 900.0, "var_cf": 1.0, "var_cr": 1.0}, "finite"),
        ({"cf": True, "cr": 900.0, "var_cf": 1.0, "var_cr": 1.0}, "finite"),
        ({"cf": 1000.0, "cr": 900.0, "var_cf": 1.0}, "expected learned"),
        ({"iz_m": [1.2], "var_iz_m": 0.02}, "I_z/m"),
        ({"iz_m": 1.2, "var_iz_m": 1e30}, "I_z/m"),
        ({"iz_m": -1.2, "var_iz_m": 0.02}, "I_z/m"),
        ({"iz_m": 1.2, "var_iz_m": 0.0}, "I_z/m"),
        ({"iz_m": 1.2, "var_iz_m": None}, "I_z/m"),
        ({"iz_m": "1.2", "var_iz_m": 0.02}, "I_z/m"),
        ({"steer_offset": 0.5, "var_steer_offset": 1e-8}, "steering offset"),
        ({"steer_offset": 0.002, "var_steer_offset": 0.0}, "steering offset"),
        ({"steer_offset": 0.002, "var_steer_offset": None}, "steering offset"),
        ({"steer_offset": "0.002", "var_steer_offset": 1e-8}, "steering offset"),
    ],
)
def test_insane_values_are_ignored(saved, config, learned, why):
    doc = json.loads(saved.read_text())
    base: dict[str, object] = {  # not learned
        "iz_m": None,
        "var_iz_m": None,
        "steer_offset": None,
        "var_steer_offset": None,
    }
    if "cf" not in learned:  # a case of I_z/m or the offset: a good stiffness beside it
        base.update(cf=1000.0, cr=900.0, var_cf=1.0, var_cr=1.0)
    doc["learned"] = {**base, **learned}
    saved.write_text(json.dumps(doc))
    res = _load(saved, config)
    assert res.learned is None and why in res.reason


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_json_constants_are_ignored(saved, config, token):
    text = saved.read_text().replace("1050.0", token)
    saved.write_text(text)
    res = _load(saved, config)
    assert res.learned is None


def test_non_finite_values_are_never_written(tmp_path, config):
    with pytest.raises(ValueError):
        encode_state(Learned(math.nan, 1.0, 1.0, 1.0), fingerprint(config))


def test_store_never_raises_on_a_failing_disk(tmp_path, config):
    folder = tmp_path / "ro"
    folder.mkdir()
    store = StateStore(replace(config, state=replace(config.state, path=folder / "s.json")))
    folder.rmdir()  # the folder vanishes: every write fails
    assert store.save(GOOD) is False
    assert store.save(GOOD._replace(cf=1.0)) is False
    assert store.errors == 2
    folder.mkdir()
    assert store.save(GOOD) is True and store.saves == 1
    assert store.save(GOOD) is False  # unchanged: not rewritten


def test_store_checks_its_path_at_start(tmp_path, config):
    with pytest.raises(ConfigError, match=r"state\.path"):
        StateStore(replace(config, state=replace(config.state, path=tmp_path / "no" / "s.json")))
    with pytest.raises(ConfigError, match=r"state\.path"):
        StateStore(replace(config, state=replace(config.state, path=tmp_path)))


def test_store_restores_into_the_service(tmp_path, config):
    from canest.service import Service

    path = tmp_path / "s.json"
    cfg = replace(config, state=replace(config.state, path=path, interval=1.0))
    store = StateStore(cfg)
    assert store.load() is None
    store.save(GOOD)
    svc = Service.from_config(cfg)
    learned = StateStore(cfg).load()
    assert learned == GOOD
    svc.restore(learned)
    assert svc.estimator.cf == pytest.approx(GOOD.cf) and svc.good_learned() == GOOD


# --- hostile paths (issue 12: items 5, 13, 14) ---------------------------------------------------


def _store_at(config, path):
    return StateStore(replace(config, state=replace(config.state, path=path)))


def _alarm(signum, frame):  # pragma: no cover - only when the code under test blocks
    raise TimeoutError("blocked")


def test_a_fifo_at_the_state_path_is_refused_at_once(tmp_path, config):
    """Item 5: GIVEN a FIFO at state.path (nobody writing), WHEN the store starts and loads,
    THEN it is a one-line ConfigError at once, not an open() blocked forever."""
    fifo = tmp_path / "state.json"
    os.mkfifo(fifo)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(5)
    try:
        with pytest.raises(ConfigError, match=r"state\.path.*FIFO") as info:
            _store_at(config, fifo).load()
        assert "\n" not in str(info.value)
        res = _load(fifo, config)  # the reader itself never blocks either
        assert res.learned is None and "regular file" in res.reason
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_the_temporary_files_of_killed_saves_are_removed_at_start(tmp_path, config):
    """Item 13: GIVEN .state.json.<pid>.tmp files of writers SIGKILLed mid-save, WHEN the
    store starts, THEN those of processes that no longer run are removed (and only those)."""
    path = tmp_path / "state.json"
    save_state(path, GOOD, fingerprint(config))
    dead = tmp_path / ".state.json.999999999.tmp"  # no such process (beyond pid_max)
    dead.write_bytes(b"{\n half a save")
    alive = tmp_path / f".state.json.{os.getppid()}.tmp"  # a running process's: in progress
    alive.write_bytes(b"x")
    other = tmp_path / ".other.json.999999999.tmp"  # another file's: not ours to judge
    other.write_bytes(b"x")
    store = _store_at(config, path)
    assert store.stale_removed == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, alive.name, other.name])
    assert store.load() == GOOD


@pytest.mark.parametrize(
    "content",
    [
        b"root:x:0:0:root:/root:/bin/bash\n",
        b"\x7fELF\x02\x01",
        b'{"format": "something-else"}',
        b"[1, 2]",
    ],
)
def test_a_foreign_file_at_the_state_path_is_never_overwritten(tmp_path, config, content):
    """Item 14: GIVEN a file that is not a canest state file at state.path (a mistaken path:
    as root a system file), WHEN the service would start, THEN it is refused, the file is
    left as it was and the error does not quote it."""
    path = tmp_path / "passwd"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=r"state\.path.*refusing to overwrite") as info:
        _store_at(config, path)
    assert path.read_bytes() == content
    assert "root:x" not in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content",
    [b"", b'{\n "format": "canest-state", "vers', b'{"format": "canest-state", "version": 99}'],
)
def test_an_empty_or_own_file_at_the_state_path_may_be_replaced(tmp_path, config, content):
    # (an empty file, one of ours cut short, one of another version: ours to overwrite)
    path = tmp_path / "state.json"
    path.write_bytes(content)
    store = _store_at(config, path)
    assert store.load() is None
    assert store.save(GOOD) and _load(path, config).learned == GOOD


def test_the_steering_offset_round_trips_and_a_version_2_file_restores_without_it(
    saved, config, tmp_path
):
    """GIVEN a known steering offset saved, WHEN loaded, THEN it comes back as saved; GIVEN a
    version 2 file (I_z/m but no offset), THEN the rest is restored with a note."""
    path = tmp_path / "offset.json"
    learned = GOOD._replace(steer_offset=0.0021, var_steer_offset=4e-8)
    save_state(path, learned, fingerprint(config))
    res = _load(path, config)
    assert res.learned == learned and res.reason == "restored"
    doc = json.loads(saved.read_text())
    doc["version"] = 2
    del doc["learned"]["steer_offset"], doc["learned"]["var_steer_offset"]
    saved.write_text(json.dumps(doc))
    res = _load(saved, config)
    assert res.learned == GOOD and "version 2" in res.reason and "steering offset" in res.reason


def test_a_stiffness_learned_for_another_nominal_mass_is_rescaled_to_the_new_one(
    tmp_path, config, caplog
):
    """GIVEN a stiffness learned with nominal mass m0 = 1155 kg (the estimator's C is for m0:
    (m0/m)·C), WHEN the service restarts configured with m0 = 1270 kg, THEN C comes back as
    C·1270/1155 (variance × the square), with a note; under the same m0 exactly as saved; a
    version 3 file (no m0 in it) as it is, with a note; a file whose m0 is not a mass is
    ignored, saying why."""
    path = tmp_path / "state.json"
    fp = fingerprint(config)
    bounds = stiffness_bounds(config)
    learned = GOOD._replace(iz_m=1.21, var_iz_m=0.02)
    save_state(path, learned, fp, m0=1155.0)
    assert json.loads(path.read_text())["m0"] == 1155.0
    assert load_state(path, fp, bounds, 1155.0) == (learned, "restored")
    res = load_state(path, fp, bounds, 1270.0)
    k = 1270.0 / 1155.0
    assert res.learned is not None
    assert res.learned.cf == pytest.approx(GOOD.cf * k, rel=1e-12)
    assert res.learned.cr == pytest.approx(GOOD.cr * k, rel=1e-12)
    assert res.learned.var_cf == pytest.approx(GOOD.var_cf * k * k, rel=1e-12)
    assert res.learned.iz_m == 1.21  # kept in m²: independent of m0
    assert "rescaled" in res.reason and "1155" in res.reason and "1270" in res.reason
    # the store passes the configured m0 both ways, and logs the rescale
    cfg = replace(
        config,
        state=replace(config.state, path=path),
        params=replace(config.params, nominal=replace(config.params.nominal, m0=1270.0)),
    )
    with caplog.at_level("INFO", logger="canest.persist"):
        got = StateStore(cfg).load()
    assert got is not None and got.cf == pytest.approx(GOOD.cf * k)
    assert "rescaled" in caplog.text
    StateStore(cfg).save(got)
    assert json.loads(path.read_text())["m0"] == 1270.0
    # a version 3 file has no m0: restored as it is, with a note
    doc = json.loads(path.read_text())
    doc["version"] = 3
    del doc["m0"]
    path.write_text(json.dumps(doc))
    res = load_state(path, fp, bounds, 1155.0)
    assert res.learned is not None and res.learned.cf == pytest.approx(GOOD.cf * k)
    assert "version 3" in res.reason and "m0" in res.reason
    for bad in ("heavy", -1.0, 0.0, True):
        doc["version"] = 4
        doc["m0"] = bad
        path.write_text(json.dumps(doc))
        res = load_state(path, fp, bounds, 1155.0)
        assert res.learned is None and "expected m0" in res.reason, bad


def test_a_rescaled_stiffness_out_of_bounds_is_ignored(tmp_path, config):
    """GIVEN a stiffness near the upper bound, WHEN the new m0 would take it beyond, THEN it
    is ignored as any out-of-bounds value (the estimator would clamp it)."""
    lo, hi = stiffness_bounds(config)
    path = tmp_path / "state.json"
    save_state(path, Learned(0.9 * hi, 0.9 * hi, 40.0, 35.0), fingerprint(config), m0=1000.0)
    res = load_state(path, fingerprint(config), (lo, hi), 1500.0)
    assert res.learned is None and "within" in res.reason
