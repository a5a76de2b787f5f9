"""The configured integrity schemes (canest/frames/integrity.py) against reference vectors and
implementations, and their array path against their per-frame path.

References: opendbc `opendbc/can/common.cc` (toyota, honda, subaru, xor checksums, the VW MQB
CRC with its per-message constants) and `opendbc/can/tests/test_checksums.py` (recorded VW MQB
frames, every counter value); opendbc `car/hyundai/hyundaican.py` (Hyundai CRC8: crcmod
0x11D, initCrc 0xFD, xorOut 0xDF) and `safety/modes/hyundai.h` (nibble sum); cantools'
`autosar.end_to_end` (profiles 2 and 5); AUTOSAR E2E profile 1 as the `e2e` package
(Drogunow, MIT) computes it: CRC-8 SAE J1850 started at 0x00 over the data ID's low and high
bytes, then the payload but the CRC byte, no final XOR. Toyota: frames of the RAV4 log
(comma2k19, MIT) whose last byte is the checksum.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc, compute_profile5_crc
from crccheck.crc import Crc8Base

from canest.frames.e2e import E2EStatus, Profile2Checker, profile2_crc
from canest.frames.integrity import SCHEMES, Field, IntegritySpec, MessageIntegrity, byte_field


def checker(
    kind: str,
    fid: int,
    n: int = 8,
    ids: tuple[int, ...] = (),
    ext: bool = False,
    checksum: Field | None = None,
    counter: Field | None = None,
    no_counter: bool = False,
) -> MessageIntegrity:
    s = SCHEMES[kind]
    cs = checksum if checksum is not None else (s.checksum_at(n) if s.checksum_at else None)
    co = (
        None
        if no_counter
        else counter
        if counter is not None
        else (s.counter_at(n) if s.counter_at else None)
    )
    return MessageIntegrity(s, fid, ext, n, cs, co, ids)


# --- vectors ------------------------------------------------------------------------------------

RAV4 = [  # (ID, payload) from rav4_2018-08-02_seg40: KINEMATICS, STEER_ANGLE_SENSOR, SPEED
    (0x24, "01FE01D541F980BB"),
    (0x24, "01FE01DA41FA80C1"),
    (0x25, "00001000C00000FD"),
    (0xB4, "000000001D0B7A5E"),
    (0xB4, "00000000210B7D65"),
]


@pytest.mark.parametrize(("fid", "hexdata"), RAV4)
def test_toyota_checksum_matches_real_rav4_frames(fid: int, hexdata: str) -> None:
    data = bytes.fromhex(hexdata)
    c = checker("toyota", fid)
    assert c.check(data) == E2EStatus.OK
    bad = bytes([data[0] ^ 0x01]) + data[1:]
    assert c.check(bad) == E2EStatus.CRC_ERROR


LWI_01 = [  # opendbc test_checksums.py, LWI_01 (0x86, magic byte 0x86), counters 0..15
    "6b00bd0000000000",
    "ee010a0000000000",
    "d802a90000000000",
    "0303bea212000000",
    "7b04312003000000",
    "8b05e28509000000",
    "6306132100000000",
    "6607050000000000",
    "49080d0000000000",
    "5f097e6001000000",
    "af0a722000000000",
    "590b1b0000000000",
    "a80c060000000000",
    "bc0d722000000000",
    "f90e0f0000000000",
    "600f62c000000000",
]
ESP_21 = [  # opendbc test_checksums.py, ESP_21 (0xFD, 16 magic bytes)
    "66d01f8045050000",
    "87d11f8052050000",
    "cdd21f8050060000",
    "fdd31f8035020000",
    "fad41f8022050000",
    "fdd51f8084040000",
    "2ed61f80f0030000",
    "9fd71f8000000000",
    "1ed81f80b3030000",
    "61d91f806d050000",
    "44da1f8047020000",
    "86db1f803a020000",
    "39dc1f80cb010000",
    "19dd1f8000000000",
    "8cde1f80ba040000",
    "fbdf1f8046000000",
]
ESP_21_IDS = (
    0xB4,
    0xEF,
    0xF8,
    0x49,
    0x1E,
    0xE5,
    0xC2,
    0xC0,
    0x97,
    0x19,
    0x3C,
    0xC9,
    0xF1,
    0x98,
    0xD6,
    0x61,
)  # opendbc common.cc crc_mqb_constants[0xFD]


@pytest.mark.parametrize(
    ("fid", "frames", "ids"), [(0x86, LWI_01, (0x86,)), (0xFD, ESP_21, ESP_21_IDS)]
)
def test_vw_mqb_crc_matches_opendbcs_recorded_frames(
    fid: int, frames: list[str], ids: tuple[int, ...]
) -> None:
    c = checker("vw_mqb", fid, ids=ids)
    statuses = [c.check(bytes.fromhex(h)) for h in frames]
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 15
    data = bytearray.fromhex(frames[3])
    data[2] ^= 0x80  # a flipped bit under a stale CRC
    assert checker("vw_mqb", fid, ids=ids).check(bytes(data)) == E2EStatus.CRC_ERROR


def test_autosar_profiles_2_and_5_match_cantools() -> None:
    rng = random.Random(1)
    for _ in range(200):
        payload = bytearray(rng.randbytes(8))
        ids = tuple(rng.randrange(256) for _ in range(16))
        p2 = checker("autosar_p2", 0x123, ids=ids)
        payload[0] = compute_profile2_crc(bytes(payload), ids[payload[1] & 0xF])
        assert p2._good(bytes(payload), payload[1] & 0xF)
        p5 = checker("autosar_p5", 0x123, ids=(data_id := rng.randrange(65536),))
        crc = compute_profile5_crc(bytes(payload), data_id)
        payload[0], payload[1] = crc & 0xFF, crc >> 8
        assert p5.check(bytes(payload)) == E2EStatus.INITIAL
        payload[5] ^= 1 << rng.randrange(8)
        assert p5._good(bytes(payload), payload[2]) is False


def test_the_profile_2_schemes_and_the_dbc_messages_checker_are_one_crc() -> None:
    # GIVEN frames of one message, protected by e2e's profile 2 CRC (byte 0), some corrupted,
    # the counter stepping by 0..9
    rng = random.Random(3)
    ids = tuple(rng.randrange(256) for _ in range(16))
    frames = []
    counter = 0
    for _ in range(200):
        counter = (counter + rng.choice((0, 1, 1, 2, 9))) & 0x0F
        payload = bytearray(rng.randbytes(8))
        payload[1] = (payload[1] & 0xF0) | counter
        payload[0] = profile2_crc(payload, ids[counter])
        if rng.random() < 0.1:
            payload[rng.randrange(8)] ^= 1 << rng.randrange(8)
        frames.append(bytes(payload))
    rows = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(-1, 8)
    # WHEN the configured autosar_p2 scheme and the DBC messages' Profile2Checker check them
    p2, e2e = checker("autosar_p2", 0x123, ids=ids), Profile2Checker(ids)
    # THEN both give each frame the same status, per frame and over arrays
    want = [e2e.check(f) for f in frames]
    assert [p2.check(f) for f in frames] == want
    fresh = checker("autosar_p2", 0x123, ids=ids)
    assert fresh.check_array(rows).tolist() == Profile2Checker(ids).check_array(rows).tolist()
    assert fresh.check_array(rows).tolist() == [int(s) for s in want]
    assert E2EStatus.CRC_ERROR in want and E2EStatus.OK in want
    # AND a CRC in the last byte is the profile 2 CRC of the bytes before it (cantools')
    last = checker("autosar_p2", 0x123, ids=ids, checksum=byte_field(7, 8))
    for f in frames[:50]:
        c = f[1] & 0x0F
        crc = compute_profile2_crc(bytes([0]) + f[:7], ids[c])
        assert last.protect(f[:7] + b"\0")[7] == crc
        assert last.check(f[:7] + bytes([crc])) != E2EStatus.CRC_ERROR
        assert last.check(f[:7] + bytes([crc ^ 0x10])) == E2EStatus.CRC_ERROR
    good = np.array(
        [[*f[:7], compute_profile2_crc(bytes([0]) + f[:7], ids[f[1] & 15])] for f in frames],
        dtype=np.uint8,
    )
    assert E2EStatus.CRC_ERROR not in checker(
        "autosar_p2", 0x123, ids=ids, checksum=byte_field(7, 8)
    ).check_array(good)


def _crccheck(data: bytes, poly: int, init: int, xor: int) -> int:
    """A CRC-8 by crccheck (an implementation independent of ours)."""
    cls: Any = type(
        "C",
        (Crc8Base,),
        {
            "_poly": poly,
            "_initvalue": init,
            "_reflect_input": False,
            "_reflect_output": False,
            "_xor_output": xor,
        },
    )
    return int(cls.calc(data))


def test_autosar_profile_1_and_hyundai_crc8_match_an_independent_crc() -> None:
    rng = random.Random(2)
    for _ in range(200):
        payload = bytearray(rng.randbytes(8))
        payload[1] = payload[1] & 0xF0 | rng.randrange(15)
        data_id = rng.randrange(65536)
        want = _crccheck(
            bytes([data_id & 0xFF, data_id >> 8]) + bytes(payload[1:]), 0x1D, 0x00, 0x00
        )
        payload[0] = want
        assert (
            checker("autosar_p1", 0x10, ids=(data_id,)).check(bytes(payload)) == E2EStatus.INITIAL
        )
        # Hyundai LKAS11: the checksum in byte 6, over bytes 0-5 and 7 (hyundaican.py)
        h = checker("hyundai_crc8", 0x340, checksum=byte_field(6, 8))
        payload[6] = _crccheck(bytes(payload[:6] + payload[7:]), 0x1D, 0xFD ^ 0xDF, 0xDF)
        assert h.check(bytes(payload)) == E2EStatus.OK


def test_profile_1s_counter_runs_0_to_14() -> None:
    c = checker("autosar_p1", 0x10, ids=(0x1234,))
    good = [c.protect(bytes(8), k) for k in range(16)]
    assert [int(g[1] & 0xF) for g in good] == [*range(15), 0]  # 15 wraps to 0 when sent
    seq = [c.check(g) for g in good[:15]] + [c.check(good[0])]
    assert seq == [E2EStatus.INITIAL] + [E2EStatus.OK] * 15
    fifteen = bytearray(good[3])
    fifteen[1] |= 0x0F
    assert c.check(bytes(fifteen)) == E2EStatus.CRC_ERROR


# --- the reference formulas, transcribed from opendbc's common.cc / hyundai.h ---------------------


def ref_honda(fid: int, d: bytes, ext: bool) -> int:
    s = 0
    a = fid
    while a:
        s += a & 0xF
        a >>= 4
    for i, x in enumerate(d):
        if i == len(d) - 1:
            x >>= 4
        s += (x & 0xF) + (x >> 4)
    s = 8 - s
    if ext:
        s += 3
    return s & 0xF


def ref_subaru(fid: int, d: bytes) -> int:
    s = sum(fid.to_bytes(4, "little"))
    return (s + sum(d[1:])) & 0xFF


def ref_hyundai_nibble(d: bytes, at: int) -> int:  # SCC12-like: checksum in byte `at`'s high nibble
    s = 0
    for i, b in enumerate(d):
        if i == at:
            b &= 0x0F
        s += (b % 16) + (b // 16)
    return (16 - s % 16) % 16


@pytest.mark.parametrize("ext", [False, True])
def test_honda_subaru_xor_and_hyundai_sums_match_the_reference_formulas(ext: bool) -> None:
    rng = random.Random(3)
    for _ in range(300):
        d = bytearray(rng.randbytes(8))
        fid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        d[7] = d[7] & 0xF0 | ref_honda(fid, bytes(d), ext)
        assert checker("honda", fid, ext=ext).check(bytes(d)) == E2EStatus.OK
        d[0] = ref_subaru(fid, bytes(d))
        assert checker("subaru", fid).check(bytes(d)) == E2EStatus.OK
        x = 0
        for k in range(7):
            x ^= d[k]
        d[7] = x
        assert checker("xor", fid, checksum=byte_field(7, 8)).check(bytes(d)) == E2EStatus.OK
        d[7] = d[7] & 0x0F | ref_hyundai_nibble(bytes(d), 7) << 4
        nib = checker("hyundai_nibble", 0x421, checksum=byte_field(7, 8, 4, 4))
        assert nib.check(bytes(d)) == E2EStatus.OK
        d[6] = (sum(d[:6]) + d[7]) & 0xFF  # LKAS11, Kia Stinger: bytes 0-5 and 7
        assert (
            checker("hyundai_sum", 0x340, checksum=byte_field(6, 8)).check(bytes(d)) == E2EStatus.OK
        )


# --- the array path gives what the per-frame path gives ------------------------------------------


@pytest.mark.parametrize("kind", sorted(SCHEMES))
def test_every_scheme_over_arrays_gives_the_per_frame_statuses(kind: str) -> None:
    rng = random.Random(kind)
    s = SCHEMES[kind]
    ids = (
        tuple(rng.randrange(256) for _ in range(16))
        if s.data_ids == 16
        else (rng.randrange(1 << s.id_bits),)
        if s.data_ids
        else ()
    )
    checksum = s.checksum_at(8) if s.checksum_at else (byte_field(7, 8) if s.frame else None)
    counter = s.counter_at(8) if s.counter_at else byte_field(6, 8, 4)
    make = lambda: MessageIntegrity(s, 0x2A5, False, 8, checksum, counter, ids)  # noqa: E731
    sender = make()
    rows = []
    k = 0
    for _ in range(400):
        k += rng.choice((1, 1, 1, 0, 2, 7))
        data = sender.protect(rng.randbytes(8), k)
        if rng.random() < 0.1:
            b = bytearray(data)
            b[rng.randrange(8)] ^= 1 << rng.randrange(8)
            data = bytes(b)
        rows.append(data)
    per_frame = make()
    want = [int(per_frame.check(r)) for r in rows]
    arrays = make()
    matrix = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(-1, 8)
    got = arrays.check_array(matrix[:150]).tolist()
    arrays.take_array(matrix[:150])
    got += arrays.check_array(matrix[150:]).tolist()
    arrays.take_array(matrix[150:])
    assert got == want
    assert arrays.state() == per_frame.state()
    assert sum(w == E2EStatus.CRC_ERROR for w in want) > 10 or s.frame is None


# --- the configuration: one-line errors naming the key; dbc.require_protection -------------------


def service_error(tmp_path: Path, text: str) -> str:
    from canest.config import load_config
    from canest.errors import ConfigError
    from canest.service import Service

    p = tmp_path / "car.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        Service.from_config(load_config(p))
    assert "\n" not in str(err.value)
    return str(err.value)


@pytest.mark.parametrize(
    ("text", "key", "says"),
    [
        (
            "integrity: {IMU_YAW_RATE: {kind: crc32}}",
            "integrity.IMU_YAW_RATE.kind",
            "expected one of counter, toyota",
        ),
        (
            "integrity: {IMU_YAW_RATE: {checksum_signal: CRC}}",
            "integrity.IMU_YAW_RATE.kind",
            "missing",
        ),
        (
            "integrity: {IMU_YAW_RATE: {kind: toyota, cheksum_signal: CRC}}",
            "integrity.IMU_YAW_RATE.cheksum_signal",
            "did you mean 'checksum_signal'",
        ),
        (
            "integrity: {IMU_YAW_RATE: {kind: autosar_p2, data_id: [1, 2]}}",
            "integrity.IMU_YAW_RATE.data_id",
            "expected one data ID or a list of 16",
        ),
        (
            "integrity: {IMU_YAW_RATE: {kind: toyota, checksum_signal: CKSUM}}",
            "integrity.IMU_YAW_RATE.checksum_signal",
            "expected a signal of message IMU_YAW_RATE",
        ),
        (
            "integrity: {IMU_YAW_RAT: {kind: toyota}}",
            "integrity.IMU_YAW_RAT",
            "did you mean 'IMU_YAW_RATE'",
        ),
        (
            "integrity: {IMU_YAW_RATE: {kind: autosar_p1, data_id: 70000}}",
            "integrity.IMU_YAW_RATE.data_id",
            "expected data IDs from 0 to 65535",
        ),
    ],
)
def test_a_wrong_integrity_entry_names_its_key(
    tmp_path: Path, text: str, key: str, says: str
) -> None:
    msg = service_error(tmp_path, text)
    assert f"config key {key!r}" in msg and says in msg


def test_require_protection_refuses_a_mapped_message_without_a_check(tmp_path: Path) -> None:
    from canest.checks import build_integrity
    from canest.config import load_config
    from canest.errors import ConfigError
    from canest.service import Service

    # GIVEN canest's own input messages, which carry E2E profile 2 in the DBC: it starts
    p = tmp_path / "ok.yaml"
    p.write_text("dbc: {require_protection: true}\n")
    svc = Service.from_config(load_config(p))
    assert set(svc.inputs.protection.values()) == {
        "AUTOSAR E2E profile 2 (DBC) + 4-bit alive counter"
    }
    # WHEN the same messages have no check (the DBC's E2E not used), THEN it is refused,
    # naming a message, the key and what to set
    with pytest.raises(ConfigError) as err:
        build_integrity(svc.mapper, {}, require=True, check_e2e=False)
    assert err.value.key == "integrity.IMU_YAW_RATE"
    assert "dbc.require_protection" in str(err.value) and "kind: counter" in str(err.value)
    # AND a configured check of each makes it start again
    both = {
        n: IntegritySpec("counter")
        for n in ("IMU_YAW_RATE", "IMU_ACCEL_Y", "VEHICLE_SPEED", "STEERING_ANGLE")
    }
    checks, what = build_integrity(svc.mapper, both, require=True, check_e2e=False)
    assert len(checks) == 4 and set(what.values()) == {"4-bit alive counter"}
