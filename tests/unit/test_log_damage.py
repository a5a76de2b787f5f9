"""A log cut short (a recorder killed mid-write) or damaged after its first frame: the frames
read are used, the damage is counted and said (a warning naming the file and the line or
record, the count in the replay's summary and JSON, a note of `canest check`), in each format
canest reads: candump .log and .log.gz, .asc, .blf (and their .gz). A log unreadable from its
start is still a one-line error."""

from __future__ import annotations

import gzip
import logging
from pathlib import Path

import can
import pytest

from canest.cli import main
from canest.config import load_config
from canest.errors import CanestError
from canest.mapcheck import check_log
from canest.replay import replay

N = 2000


def write(path: Path) -> Path:
    """N frames of three IDs canest does not map, 10 ms apart, in the format of the suffix
    (a .gz: the file written, then compressed)."""
    inner = path.with_suffix("") if path.suffix == ".gz" else path
    # (a .blf in containers of 8 KiB: a long recording has many)
    w = (
        can.BLFWriter(inner, max_container_size=8192)
        if inner.suffix == ".blf"
        else can.Logger(inner)
    )
    for k in range(N):
        w.on_message_received(
            can.Message(
                timestamp=1e9 + 0.01 * k,
                arbitration_id=0x5A0 + k % 3,
                data=bytes([k % 256] * 8),
                is_extended_id=False,
                channel=0,
            )
        )
    w.stop()
    if inner != path:
        path.write_bytes(gzip.compress(inner.read_bytes()))
    return path


def cut(path: Path, share: float = 0.7) -> Path:
    """The file cut at `share` of its bytes (a few bytes into a line or record)."""
    raw = path.read_bytes()
    out = path.with_name("cut-" + path.name)
    out.write_bytes(raw[: int(len(raw) * share) + 3])
    return out


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".blf", ".asc.gz", ".blf.gz"])
def test_a_log_cut_short_is_used_up_to_the_cut_and_the_damage_counted(
    tmp_path: Path, suffix: str, caplog: pytest.LogCaptureFixture
) -> None:
    config = load_config()
    # GIVEN a whole log: nothing is left out, nothing said
    whole = write(tmp_path / f"x{suffix}")
    with caplog.at_level(logging.WARNING):
        full = replay(config, whole)
    assert (full.frames_read, full.log_left_out, caplog.records) == (N, 0, [])
    # WHEN it is cut 70 % of the way in
    log = cut(whole)
    with caplog.at_level(logging.WARNING):
        result = replay(config, log)
    # THEN the frames before the cut are replayed, one line or record is left out, and a
    # warning names the file and where
    assert 0.5 * N < result.frames_read < 0.8 * N
    assert result.log_left_out == 1 and result.log_damage
    s = result.summary()
    assert (s["log_left_out"], s["log_damage"]) == (1, result.log_damage)
    (warning,) = [r.getMessage() for r in caplog.records]
    assert warning.startswith(f"log {str(log)!r}: ") and result.log_damage in warning
    if suffix in (".log", ".log.gz", ".asc"):
        assert "line " in result.log_damage  # (a .blf has no lines: "after frame N")
    # and `canest check` checks the frames read and notes the rest
    report = check_log(config, log)
    assert report.stats["log_left_out"] == 1
    assert any(result.log_damage in n for n in report.notes)


def test_a_candump_log_cut_mid_line_replays_with_one_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    log = cut(write(tmp_path / "x.log"))
    with caplog.at_level(logging.WARNING):
        assert main(["replay", str(log), "--json", str(tmp_path / "r.json")]) == 0
    (warning,) = [r.getMessage() for r in caplog.records]  # (stderr, outside pytest)
    assert warning.startswith(f"log {str(log)!r}: line 1401: expected a candump line")
    assert "1 unreadable line/record left out" in capsys.readouterr().out.splitlines()[0]
    assert '"log_left_out": 1' in (tmp_path / "r.json").read_text()


def test_a_bad_line_inside_a_candump_log_is_left_out_and_the_rest_read(tmp_path: Path) -> None:
    lines = [f"({1e9 + 0.01 * k:.6f}) can0 5A0#{k % 256:02X}\n" for k in range(N)]
    lines[700] = lines[700][:20] + "\x00\xff binary \n"  # damaged on the disk
    lines[900] = "\n"  # (a blank line is no damage)
    log = tmp_path / "x.log"
    log.write_bytes("".join(lines).encode("latin-1"))
    for exact in (False, True):
        result = replay(load_config(), log, exact=exact)
        assert result.frames_read == N - 2 and result.log_left_out == 1
        assert result.log_damage.startswith("line 701: expected")


@pytest.mark.parametrize(
    ("name", "text", "said"),
    [
        ("bad.log", b"root:x:0:0:root\n(1.0) can0 0A0#00\n", "line 1: expected"),
        ("bad.log.gz", b"not gzip at all", "cannot be read"),
        ("bad.log", b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8, "cannot be read"),
    ],
)
def test_a_log_unreadable_from_its_start_is_still_an_error(
    tmp_path: Path, name: str, text: bytes, said: str
) -> None:
    log = tmp_path / name
    log.write_bytes(text)
    for run in (lambda: replay(load_config(), log), lambda: check_log(load_config(), log)):
        with pytest.raises(CanestError, match=said) as err:
            run()
        assert str(log) in str(err.value) and "\n" not in str(err.value)


def test_a_gz_cut_inside_its_first_block_gives_the_frames_before_the_cut(tmp_path: Path) -> None:
    # (the reader decompresses 1 MiB at a time: the frames before the cut are not lost with
    # the block the cut falls in)
    whole = write(tmp_path / "x.log")
    log = tmp_path / "x.log.gz"
    log.write_bytes(gzip.compress(whole.read_bytes())[:2000])
    result = replay(load_config(), log)
    assert result.frames_read > 100 and result.log_left_out == 1
