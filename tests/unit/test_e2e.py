"""AUTOSAR E2E profile 2: CRC8H2F against cantools, the receiver's check, the sender's counter."""

from __future__ import annotations

import random

import pytest
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc

from canest.frames.e2e import (
    ACCEPT_MAX,
    CRC8H2F_TABLE,
    AliveCounter,
    E2EStatus,
    Profile2Checker,
    crc8h2f,
    derive_data_ids,
    format_data_ids,
    parse_data_ids,
    profile2_crc,
)

IDS = derive_data_ids(0x0A0)


def frame(counter: int, data_ids: tuple[int, ...] = IDS, body: bytes = b"\x11" * 6) -> bytes:
    """A valid 8-byte profile 2 frame with this counter."""
    buf = bytearray(b"\x00" + bytes([0x50 | counter]) + body)
    buf[0] = profile2_crc(buf, data_ids[counter])
    return bytes(buf)


def test_crc8h2f_check_value_and_table_match_the_bitwise_definition() -> None:
    # CRC-8/AUTOSAR catalogue check value
    assert crc8h2f(b"123456789") == 0xDF
    for i in (0, 1, 0x80, 0xFF, 0x5A):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        assert CRC8H2F_TABLE[i] == c


def test_profile2_crc_equals_cantools_for_random_payloads_and_all_counters() -> None:
    rng = random.Random(20240601)
    for _ in range(300):
        n = rng.randint(2, 8)
        payload = bytearray(rng.randbytes(n))
        for counter in range(16):
            payload[1] = (payload[1] & 0xF0) | counter
            data_id = IDS[counter]
            ours = profile2_crc(payload, data_id)
            assert ours == compute_profile2_crc(bytes(payload), data_id)
            payload[0] = ours
            assert check_profile2_crc(bytes(payload), data_id) is True


def test_data_ids_are_deterministic_distinct_and_round_trip_through_text() -> None:
    assert derive_data_ids(0x0A0) == IDS
    assert len(set(IDS)) == 16
    assert derive_data_ids(0x0A1) != IDS
    assert parse_data_ids(format_data_ids(IDS)) == IDS
    assert parse_data_ids(",".join(str(d) for d in IDS)) == IDS
    with pytest.raises(ValueError, match="expected 16 data IDs, got 15"):
        parse_data_ids(format_data_ids(IDS[:15]))
    with pytest.raises(ValueError, match=r"0\.\.255"):
        parse_data_ids(" ".join(["0x100"] * 16))


def test_first_frame_is_initial_then_consecutive_counters_are_ok_across_the_wrap() -> None:
    chk = Profile2Checker(IDS)
    assert chk.check(frame(13)) is E2EStatus.INITIAL
    assert [chk.check(frame(c % 16)) for c in range(14, 14 + 20)] == [E2EStatus.OK] * 20


def test_a_repeated_counter_is_reported_repeated() -> None:
    chk = Profile2Checker(IDS)
    chk.check(frame(4))
    assert chk.check(frame(5)) is E2EStatus.OK
    assert chk.check(frame(5)) is E2EStatus.REPEATED
    assert chk.check(frame(6)) is E2EStatus.OK


def test_lost_frames_within_max_delta_are_ok_some_lost_beyond_wrong_sequence_then_resync() -> None:
    chk = Profile2Checker(IDS, max_delta=3)
    chk.check(frame(0))
    assert chk.check(frame(2)) is E2EStatus.OK_SOME_LOST  # 1 lost
    assert chk.check(frame(5)) is E2EStatus.OK_SOME_LOST  # 2 lost
    assert chk.check(frame(9)) is E2EStatus.WRONG_SEQUENCE  # 3 lost > max_delta − 1
    assert chk.check(frame(10)) is E2EStatus.OK  # resynchronised on 9
    assert chk.check(frame(15)) is E2EStatus.WRONG_SEQUENCE
    assert chk.check(frame(1)) is E2EStatus.OK_SOME_LOST  # 15 -> 1 across the wrap: delta 2


def test_any_single_bit_flip_is_a_crc_error_and_leaves_the_state_alone() -> None:
    chk = Profile2Checker(IDS)
    chk.check(frame(7))
    good = frame(8)
    for bit in range(64):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert chk.check(bytes(bad)) is E2EStatus.CRC_ERROR, bit
    assert chk.last_counter == 7
    assert chk.check(good) is E2EStatus.OK


def test_a_frame_of_another_message_fails_the_crc() -> None:
    other = derive_data_ids(0x0A1)
    chk = Profile2Checker(IDS)
    assert all(chk.check(frame(c, other)) is E2EStatus.CRC_ERROR for c in range(16))
    assert chk.last_counter == -1


def test_wrong_length_is_a_crc_error() -> None:
    chk = Profile2Checker(IDS, length=8)
    assert chk.check(frame(0)[:7]) is E2EStatus.CRC_ERROR
    assert chk.check(frame(0) + b"\x00") is E2EStatus.CRC_ERROR


def test_reset_makes_the_next_frame_initial() -> None:
    chk = Profile2Checker(IDS)
    chk.check(frame(0))
    chk.reset()
    assert chk.check(frame(1)) is E2EStatus.INITIAL


def test_accept_max_separates_usable_from_unusable() -> None:
    usable = {s for s in E2EStatus if s <= ACCEPT_MAX}
    assert usable == {E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST}


def test_checker_rejects_bad_configuration() -> None:
    with pytest.raises(ValueError, match="16 data IDs"):
        Profile2Checker(IDS[:8])
    with pytest.raises(ValueError, match="max_delta"):
        Profile2Checker(IDS, max_delta=16)


def test_alive_counter_counts_mod_16_from_its_start() -> None:
    c = AliveCounter()
    assert [c.next() for _ in range(18)] == [*range(16), 0, 1]
    assert AliveCounter(start=15).next() == 15
    # a sender's frames pass a receiver's check in sequence
    sender, chk = AliveCounter(start=9), Profile2Checker(IDS)
    statuses = [chk.check(frame(sender.next())) for _ in range(40)]
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 39


@pytest.mark.parametrize("seed", range(5))
def test_the_array_check_gives_each_frame_the_per_frame_status(seed: int) -> None:
    # GIVEN frames of one message with good and bad CRCs, steps of 0..15 in the counter, and
    # a checker part-way (or fresh)
    import numpy as np

    rng = random.Random(seed)
    ids = derive_data_ids(0x0A2)
    frames = []
    counter = rng.randrange(16)
    for _ in range(300):
        counter = (counter + rng.choice((0, 1, 1, 1, 2, 3, 5, 9))) & 0x0F
        payload = bytearray(rng.randbytes(8))
        payload[1] = (payload[1] & 0xF0) | counter
        payload[0] = profile2_crc(payload, ids[counter])
        if rng.random() < 0.1:
            payload[0] ^= 0x21
        frames.append(bytes(payload))
    for fresh in (True, False):
        a, b = Profile2Checker(ids), Profile2Checker(ids)
        if not fresh:
            a.check(frames[-1])
            b.check(frames[-1])
        before = a.state()
        rows = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(-1, 8)
        # WHEN one checks them over arrays and the other one by one
        got = a.check_array(rows)
        want = [b.check(f) for f in frames]
        # THEN the statuses are the same (the array check changes no state), and so is the
        # state once the array is taken
        assert got.tolist() == [int(s) for s in want]
        assert a.state() == before
        a.take_array(rows)
        assert a.state() == b.state() == b.last_counter
