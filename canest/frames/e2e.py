"""AUTOSAR E2E profile 2: CRC8H2F, the sender's alive counter and the receiver's check.

Profile 2 protects a frame with two fields (canest's DBC puts them in every message):

    byte 0        CRC      CRC8H2F over bytes 1..n-1 followed by one data-ID byte
    byte 1, 0..3  COUNTER  alive counter 0..15, incremented by one per sent frame

    CRC = CRC8H2F(data[1] ‖ … ‖ data[n-1] ‖ DataIDList[COUNTER])

CRC8H2F (CRC-8/AUTOSAR) is the CRC with polynomial 0x2F, initial value 0xFF, final XOR 0xFF,
no reflection. The data ID is chosen by the counter from a list of 16 (the profile's
`DataIDList`), so a frame received under another message's ID, or with a corrupted counter,
fails its CRC. This is exactly what `cantools.autosar.end_to_end.compute_profile2_crc`
computes (tests compare the two for random payloads and all counters).

canest's data-ID lists live in the DBC (message attribute ``E2E_DataIDList``, 16 hex bytes
indexed by counter) and are derived from the frame ID by `derive_data_ids`; `tests/unit/
test_dbc.py` checks that every list in ``dbc/canest.dbc`` equals its derivation.

The receiver's check is the profile's, simplified: a wrong CRC or length is CRC_ERROR and
leaves the state alone; a counter equal to the last one is REPEATED (stale data); a step of 1
is OK; a step of 2..max_delta is OK_SOME_LOST; a larger step is WRONG_SEQUENCE, after which the
checker resynchronises on that counter (the profile's SYNC phase is not modelled: the next
consecutive frame is OK again). The first valid frame is INITIAL. Data is usable when the status
is at most `ACCEPT_MAX` (OK, INITIAL, OK_SOME_LOST).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from enum import IntEnum
from typing import Any

CRC8H2F_POLY = 0x2F
COUNTER_MODULO = 16
DEFAULT_MAX_DELTA = 3
"""Largest counter step still accepted (OK_SOME_LOST): up to 2 lost frames, 20 ms at 10 ms."""


def crc8_table(poly: int) -> tuple[int, ...]:
    """T[i] = CRC register after shifting byte i through the polynomial (MSB first)."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


CRC8H2F_TABLE: tuple[int, ...] = crc8_table(CRC8H2F_POLY)


def crc8h2f(data: bytes | bytearray | Sequence[int]) -> int:
    """CRC-8/AUTOSAR of `data`: poly 0x2F, init 0xFF, xor-out 0xFF (check("123456789") = 0xDF)."""
    t = CRC8H2F_TABLE
    crc = 0xFF
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


# The profile 2 CRC has one definition here, per frame and over arrays; canest.frames.integrity's
# autosar_p2 and vw_mqb schemes (a CRC byte anywhere in the frame) use it too.


def profile2_crc_of(protected: Iterable[int], data_id: int) -> int:
    """Profile 2 CRC: CRC8H2F over the `protected` bytes (the frame's bytes but the CRC's, in
    order), then the one data-ID byte."""
    t = CRC8H2F_TABLE
    crc = 0xFF
    for b in protected:
        crc = t[crc ^ b]
    return t[crc ^ data_id] ^ 0xFF


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """Profile 2 CRC of `payload` (byte 0, the CRC itself, excluded) with one data-ID byte."""
    it = iter(payload)
    next(it, None)  # skip byte 0 (no slice: no copy)
    return profile2_crc_of(it, data_id)


def profile2_crc_array(columns: Iterable[Any], data_ids: Any) -> Any:
    """`profile2_crc_of` of many frames at once (numpy, imported here only): `columns` are the
    protected bytes, one uint8 array per byte (a frame per element, in the bytes' order),
    `data_ids` each frame's data-ID byte; the CRCs as uint8."""
    import numpy as np

    table = _crc8_array()
    crc = np.full(len(data_ids), 0xFF, dtype=np.uint8)
    for col in columns:
        crc = table.take(crc ^ np.asarray(col, dtype=np.uint8))
    return table.take(crc ^ np.asarray(data_ids, dtype=np.uint8)) ^ np.uint8(0xFF)


def derive_data_ids(frame_id: int) -> tuple[int, ...]:
    """canest's DataIDList of a frame: DataID[c] = CRC8H2F(frame_id as 4 bytes BE ‖ c).

    Deterministic, different per message, and the 16 values of one message are distinct (a
    CRC-8 tells apart any two inputs differing in one byte).
    """
    head = frame_id.to_bytes(4, "big")
    return tuple(crc8h2f(head + bytes([c])) for c in range(COUNTER_MODULO))


def format_data_ids(data_ids: Sequence[int]) -> str:
    """The DBC attribute text of a DataIDList: ``0x1A 0x2B ...`` (16 bytes)."""
    return " ".join(f"0x{d:02X}" for d in data_ids)


def parse_data_ids(text: str) -> tuple[int, ...]:
    """Parse a DataIDList attribute (16 whitespace- or comma-separated bytes, any base prefix)."""
    tokens = text.replace(",", " ").split()
    if len(tokens) != COUNTER_MODULO:
        raise ValueError(f"expected {COUNTER_MODULO} data IDs, got {len(tokens)}")
    ids = tuple(int(tok, 0) for tok in tokens)
    bad = [d for d in ids if not 0 <= d <= 0xFF]
    if bad:
        raise ValueError(f"expected data IDs 0..255, got {bad[0]}")
    return ids


class E2EStatus(IntEnum):
    """Result of a receiver-side profile 2 check, in order of growing severity."""

    OK = 0  # counter advanced by exactly one
    INITIAL = 1  # first valid frame since start or reset: nothing to compare the counter with
    OK_SOME_LOST = 2  # counter advanced by 2..max_delta: frames were lost, data is good
    REPEATED = 3  # counter unchanged: the sender repeated stale data
    WRONG_SEQUENCE = 4  # counter jumped by more than max_delta: too many lost (or out of order)
    CRC_ERROR = 5  # CRC (or length) wrong: the frame is corrupt, or not from this message


ACCEPT_MAX = E2EStatus.OK_SOME_LOST
"""A frame's data is usable iff its status <= ACCEPT_MAX."""


class Profile2Checker:
    """Receiver side of one protected message: `check(data)` per received frame. Never raises."""

    __slots__ = ("_ids", "_last", "length", "max_delta")

    def __init__(
        self, data_ids: Sequence[int], length: int = 8, max_delta: int = DEFAULT_MAX_DELTA
    ) -> None:
        if len(data_ids) != COUNTER_MODULO:
            raise ValueError(f"expected {COUNTER_MODULO} data IDs, got {len(data_ids)}")
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(f"expected max_delta in 1..{COUNTER_MODULO - 1}, got {max_delta}")
        if length < 2:
            raise ValueError(f"expected a protected length of at least 2 bytes, got {length}")
        self._ids = tuple(data_ids)
        self.length = length
        self.max_delta = max_delta
        self._last = -1  # last accepted counter; -1 before the first valid frame

    def reset(self) -> None:
        """Forget the last counter: the next valid frame is INITIAL."""
        self._last = -1

    def state(self) -> int:
        """What the next check depends on: the last counter (`canest.checks.Integrity`)."""
        return self._last

    @property
    def last_counter(self) -> int:
        """Counter of the last frame with a good CRC, -1 if none yet."""
        return self._last

    def check(self, data: bytes | bytearray) -> E2EStatus:
        if len(data) != self.length:
            return E2EStatus.CRC_ERROR
        counter = data[1] & 0x0F
        if profile2_crc(data, self._ids[counter]) != data[0]:
            return E2EStatus.CRC_ERROR
        last = self._last
        self._last = counter
        if last < 0:
            return E2EStatus.INITIAL
        delta = (counter - last) & 0x0F
        if delta == 1:
            return E2EStatus.OK
        if delta == 0:
            return E2EStatus.REPEATED
        if delta <= self.max_delta:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    # The same check over arrays (numpy, imported here only): `canest.checks.Integrity`.

    def check_array(self, data: Any) -> Any:
        """The status `check` would give each row of `data` (a uint8 matrix: this message's
        frames in order, each `length` bytes), from the state now; the state is unchanged."""
        import numpy as np

        counter, crc_ok = self._counters(data)
        counter = counter.astype(np.int64)
        n = len(counter)
        # each row's previous counter: that of the last row before it with a good CRC
        good_at = np.where(crc_ok, np.arange(n), -1)
        prev_at = np.maximum.accumulate(np.r_[-1, good_at[:-1]]) if n else good_at
        prev = np.where(prev_at >= 0, counter[np.maximum(prev_at, 0)], self._last)
        delta = (counter - prev) & 0x0F
        status = np.select(
            [~crc_ok, prev < 0, delta == 1, delta == 0, delta <= self.max_delta],
            [
                E2EStatus.CRC_ERROR,
                E2EStatus.INITIAL,
                E2EStatus.OK,
                E2EStatus.REPEATED,
                E2EStatus.OK_SOME_LOST,
            ],
            E2EStatus.WRONG_SEQUENCE,
        )
        return status.astype(np.int8)

    def take_array(self, data: Any) -> None:
        """The state `check` of each row of `data` leaves: the last good row's counter."""
        import numpy as np

        counter, crc_ok = self._counters(data)
        good = np.flatnonzero(crc_ok)
        if len(good):
            self._last = int(counter[good[-1]])

    def _counters(self, data: Any) -> tuple[Any, Any]:
        """Each row's alive counter, and whether its CRC (and length) is right."""
        import numpy as np

        rows = np.ascontiguousarray(np.asarray(data, dtype=np.uint8).T)
        counter = rows[1] & 0x0F if len(rows) > 1 else np.zeros(rows.shape[1], np.uint8)
        if rows.shape[0] != self.length:
            return counter, np.zeros(rows.shape[1], dtype=bool)
        ids = np.array(self._ids, dtype=np.uint8)
        crc = profile2_crc_array(rows[1:], ids.take(counter))
        return counter, crc == rows[0]


_CRC8_ARRAY: list[Any] = []


def _crc8_array() -> Any:
    """CRC8H2F_TABLE as a numpy array (made once, on first use)."""
    if not _CRC8_ARRAY:
        import numpy as np

        _CRC8_ARRAY.append(np.array(CRC8H2F_TABLE, dtype=np.uint8))
    return _CRC8_ARRAY[0]


class AliveCounter:
    """Sender side: `next()` returns the counter for this frame, then advances it mod 16."""

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        self.value = start % COUNTER_MODULO

    def next(self) -> int:
        c = self.value
        self.value = (c + 1) & 0x0F
        return c
