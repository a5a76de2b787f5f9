"""Per-message integrity of a real car's frames: checksums, CRCs and alive counters, configured
in the YAML (``integrity:``), not in the DBC. One `MessageIntegrity` per protected message,
the same rules per frame (`check`) and over arrays (`check_array`, `take_array`): it is a
`canest.checks.Integrity`.

A scheme computes the checksum of a frame from its payload (the checksum field's bits zeroed,
or its bytes left out for a CRC), its ID and its alive counter; the frame is good when that
equals the checksum field. The counter (any bit field of the message) then goes through the
receiver's sequence check of `canest.frames.e2e` (repeated, some lost, jumped), modulo 2^bits
(15 for AUTOSAR profile 1, whose counter runs 0..14).

    scheme          checksum (reference)
    counter         none: the alive counter only
    toyota          (len + Σ ID bytes + Σ payload bytes but the last) & 0xFF, in the last
                    byte (opendbc can/common.cc toyota_checksum)
    honda           (8 − Σ ID nibbles − Σ payload nibbles, + 3 if extended) & 0xF, in the
                    last byte's low nibble (opendbc honda_checksum)
    subaru          (Σ ID bytes + Σ payload bytes but byte 0) & 0xFF, in byte 0 (opendbc
                    subaru_checksum)
    xor             XOR of the payload bytes but the checksum's (opendbc xor_checksum)
    hyundai_crc8    CRC-8 poly 0x1D, register init 0x22, xor-out 0xDF over the payload bytes
                    but the checksum's (opendbc car/hyundai/hyundaican.py: crcmod
                    mkCrcFun(0x11D, initCrc=0xFD, xorOut=0xDF), whose initCrc is the register
                    XOR the xor-out)
    hyundai_nibble  (16 − Σ payload nibbles mod 16) mod 16, the checksum nibble zeroed
                    (opendbc safety/modes/hyundai.h)
    hyundai_sum     Σ payload bytes & 0xFF, the checksum byte zeroed (hyundaican.py, LKAS11)
    vw_mqb          AUTOSAR profile 2 with opendbc's per-message "magic bytes" as data IDs:
                    CRC8H2F over bytes 1.., then DataID[counter]; opendbc names the CRC
                    signal CHECKSUM (opendbc volkswagen_mqb_checksum)
    autosar_p1      CRC-8 SAE J1850 (poly 0x1D) started at 0x00, no xor-out, over the data
                    ID's low and high byte, then the payload but the CRC byte; counter 0..14
                    in byte 1's low nibble (AUTOSAR E2E P01, DataIDMode BOTH)
    autosar_p2      CRC8H2F over bytes 1.., then DataID[counter] (`canest.frames.e2e`)
    autosar_p5      CRC-16/CCITT-FALSE over bytes 2.., then the data ID's low, high byte;
                    the CRC little-endian in bytes 0-1, the counter byte 2 (AUTOSAR E2E P05,
                    cantools compute_profile5_crc)

Each scheme's default fields (where the message has no signal of the configured or default
name) are its reference's: Toyota's checksum the last byte, the AUTOSAR CRC byte 0 and the
counter byte 1's low nibble, and so on (`SCHEMES`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from canest.frames.e2e import (
    DEFAULT_MAX_DELTA,
    E2EStatus,
    crc8_table,
    profile2_crc_array,
    profile2_crc_of,
)


def _table16(poly: int) -> tuple[int, ...]:
    out = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        out.append(c)
    return tuple(out)


J1850_TABLE = crc8_table(0x1D)
CCITT_TABLE = _table16(0x1021)


@dataclass(frozen=True)
class Field:
    """A bit field of a payload, as `canest.frames.codec.SignalLayout` places a signal: the
    value is ``int.from_bytes(payload, "big" if big_endian else "little") >> shift & mask``."""

    shift: int
    length: int
    big_endian: bool = False

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def get(self, data: bytes | bytearray) -> int:
        return (
            int.from_bytes(data, "big" if self.big_endian else "little") >> self.shift & self.mask
        )

    def keep(self, n: int) -> bytes:
        """Per byte of an n-byte payload, the bits that are not this field's."""
        x = ((1 << (8 * n)) - 1) ^ (self.mask << self.shift)
        return x.to_bytes(n, "big" if self.big_endian else "little")

    def whole_bytes(self, n: int) -> tuple[int, ...] | None:
        """The byte indices the field fills exactly, or None if it does not fill whole bytes."""
        keep = self.keep(n)
        covered = tuple(i for i, k in enumerate(keep) if k != 0xFF)
        if any(keep[i] != 0 for i in covered):
            return None
        return covered

    def get_array(self, rows: Any) -> Any:
        """`get` of every row of a uint8 matrix (numpy, at most 8 columns)."""
        import numpy as np

        n = rows.shape[1]
        wide = np.zeros((len(rows), 8), dtype=np.uint8)
        if self.big_endian:
            wide[:, 8 - n :] = rows
            x = wide.view(">u8")[:, 0].astype(np.uint64)
        else:
            wide[:, :n] = rows
            x = wide.view("<u8")[:, 0].astype(np.uint64)
        return ((x >> np.uint64(self.shift)) & np.uint64(self.mask)).astype(np.int64)


def byte_field(index: int, n: int, bits: int = 8, low_bit: int = 0) -> Field:
    """The field of `bits` bits from bit `low_bit` of byte `index` of an n-byte payload."""
    del n
    return Field(8 * index + low_bit, bits)


# --- the schemes: per frame (pure Python) and over arrays (numpy), the same arithmetic --------

# per frame: f(frame_id, extended, payload with the checksum field zeroed, bytes left out
# (the checksum's, for a CRC), counter, data IDs) -> the checksum
FrameFn = Callable[[int, bool, bytes, tuple[int, ...], int, tuple[int, ...]], int]
# over arrays: f(frame_id, extended, rows (uint8, checksum zeroed), kept columns, counters
# (int64), data IDs) -> checksums (int64)
ArrayFn = Callable[[int, bool, Any, tuple[int, ...], Any, tuple[int, ...]], Any]


def _id_bytes(frame_id: int) -> int:
    s = 0
    while frame_id:
        s += frame_id & 0xFF
        frame_id >>= 8
    return s


def _id_nibbles(frame_id: int) -> int:
    s = 0
    while frame_id:
        s += frame_id & 0xF
        frame_id >>= 4
    return s


def _toyota(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    return (len(d) + _id_bytes(fid) + sum(d)) & 0xFF


def _toyota_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    return (rows.shape[1] + _id_bytes(fid) + rows.astype("int64").sum(axis=1)) & 0xFF


def _honda(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    s = _id_nibbles(fid) + sum((b & 0xF) + (b >> 4) for b in d)
    return (8 - s + (3 if ext else 0)) & 0xF


def _honda_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    r = rows.astype("int64")
    s = _id_nibbles(fid) + ((r & 0xF) + (r >> 4)).sum(axis=1)
    return (8 - s + (3 if ext else 0)) & 0xF


def _subaru(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    return (_id_bytes(fid) + sum(d)) & 0xFF


def _subaru_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    return (_id_bytes(fid) + rows.astype("int64").sum(axis=1)) & 0xFF


def _xor(fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]) -> int:
    x = 0
    for b in d:
        x ^= b
    return x


def _xor_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    import numpy as np

    return (
        np.bitwise_xor.reduce(rows.astype("int64"), axis=1)
        if rows.shape[1]
        else np.zeros(len(rows), dtype=np.int64)
    )


def _hyundai_nibble(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    s = sum((b & 0xF) + (b >> 4) for b in d)
    return (16 - s % 16) % 16


def _hyundai_nibble_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    r = rows.astype("int64")
    s = ((r & 0xF) + (r >> 4)).sum(axis=1)
    return (16 - s % 16) % 16


def _hyundai_sum(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    return sum(d) & 0xFF


def _hyundai_sum_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    return rows.astype("int64").sum(axis=1) & 0xFF


def _crc8(table: tuple[int, ...], init: int, data: Sequence[int]) -> int:
    crc = init
    for b in data:
        crc = table[crc ^ b]
    return crc


def _crc8_a(table: Any, init: Any, rows: Any, keep: tuple[int, ...]) -> Any:
    """CRC-8 register after the kept columns of each row (table: a numpy uint8 lookup)."""
    crc = init
    for k in keep:
        crc = table.take(crc ^ rows[:, k].astype("int64"))
    return crc


def _hyundai_crc8(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    return _crc8(J1850_TABLE, 0xFD ^ 0xDF, [d[k] for k in keep]) ^ 0xDF


def _hyundai_crc8_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    import numpy as np

    init = np.full(len(rows), 0xFD ^ 0xDF, dtype=np.int64)
    return _crc8_a(_np_table("j1850"), init, rows, keep) ^ 0xDF


def _profile2(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    return profile2_crc_of((d[k] for k in keep), ids[c % len(ids)])


def _profile2_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    import numpy as np

    data_id = np.array(ids, dtype=np.int64).take(c % len(ids))
    return profile2_crc_array([rows[:, k] for k in keep], data_id).astype(np.int64)


def _profile1(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    data_id = ids[0]
    return _crc8(J1850_TABLE, 0x00, [data_id & 0xFF, data_id >> 8 & 0xFF, *(d[k] for k in keep)])


def _profile1_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    import numpy as np

    data_id = ids[0]
    start = _crc8(J1850_TABLE, 0x00, [data_id & 0xFF, data_id >> 8 & 0xFF])
    return _crc8_a(_np_table("j1850"), np.full(len(rows), start, dtype=np.int64), rows, keep)


def _crc16(crc: int, data: Sequence[int]) -> int:
    t = CCITT_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ t[(crc >> 8) ^ b]
    return crc


def _profile5(
    fid: int, ext: bool, d: bytes, keep: tuple[int, ...], c: int, ids: tuple[int, ...]
) -> int:
    data_id = ids[0]
    return _crc16(0xFFFF, [*(d[k] for k in keep), data_id & 0xFF, data_id >> 8 & 0xFF])


def _profile5_a(
    fid: int, ext: bool, rows: Any, keep: tuple[int, ...], c: Any, ids: tuple[int, ...]
) -> Any:
    import numpy as np

    t = _np_table("ccitt")
    crc = np.full(len(rows), 0xFFFF, dtype=np.int64)
    data_id = ids[0]
    cols = [rows[:, k].astype(np.int64) for k in keep]
    for col in [*cols, np.full(len(rows), data_id & 0xFF), np.full(len(rows), data_id >> 8 & 0xFF)]:
        crc = ((crc << 8) & 0xFFFF) ^ t.take((crc >> 8) ^ col)
    return crc


_NP_TABLES: dict[str, Any] = {}


def _np_table(name: str) -> Any:
    """A CRC table as a numpy int64 array (made once, on first use)."""
    if name not in _NP_TABLES:
        import numpy as np

        src = {"j1850": J1850_TABLE, "ccitt": CCITT_TABLE}[name]
        _NP_TABLES[name] = np.array(src, dtype=np.int64)
    return _NP_TABLES[name]


@dataclass(frozen=True)
class Scheme:
    """One checksum scheme: its functions and where its fields sit by default."""

    name: str
    title: str  # what the summaries say
    frame: FrameFn | None  # None: no checksum (counter only)
    array: ArrayFn | None
    crc: bool = False  # the checksum's bytes are left out (else zeroed in place)
    checksum_at: Callable[[int], Field] | None = None  # default checksum field, by length
    counter_at: Callable[[int], Field] | None = None  # default counter field
    counter_modulo: int = 0  # 0: 2^bits of the counter field
    data_ids: int = 0  # how many data IDs it takes: 0 none, 1 one, 16 one or 16 (by counter)
    id_bits: int = 8  # bits of a data ID


def _last_byte(n: int) -> Field:
    return byte_field(n - 1, n)


def _first_byte(n: int) -> Field:
    return byte_field(0, n)


def _byte1_low(n: int) -> Field:
    return byte_field(1, n, 4)


SCHEMES: dict[str, Scheme] = {
    s.name: s
    for s in (
        Scheme("counter", "alive counter", None, None),
        Scheme("toyota", "Toyota checksum", _toyota, _toyota_a, checksum_at=_last_byte),
        Scheme(
            "honda",
            "Honda checksum",
            _honda,
            _honda_a,
            checksum_at=lambda n: byte_field(n - 1, n, 4),
        ),
        Scheme("subaru", "Subaru checksum", _subaru, _subaru_a, checksum_at=_first_byte),
        Scheme("xor", "XOR checksum", _xor, _xor_a),
        Scheme("hyundai_crc8", "Hyundai/Kia CRC8", _hyundai_crc8, _hyundai_crc8_a, crc=True),
        Scheme("hyundai_nibble", "Hyundai/Kia nibble sum", _hyundai_nibble, _hyundai_nibble_a),
        Scheme("hyundai_sum", "Hyundai/Kia byte sum", _hyundai_sum, _hyundai_sum_a),
        Scheme(
            "vw_mqb",
            "VW MQB CRC8 (E2E profile 2)",
            _profile2,
            _profile2_a,
            crc=True,
            checksum_at=_first_byte,
            counter_at=_byte1_low,
            data_ids=16,
        ),
        Scheme(
            "autosar_p1",
            "AUTOSAR E2E profile 1",
            _profile1,
            _profile1_a,
            crc=True,
            checksum_at=_first_byte,
            counter_at=_byte1_low,
            counter_modulo=15,
            data_ids=1,
            id_bits=16,
        ),
        Scheme(
            "autosar_p2",
            "AUTOSAR E2E profile 2",
            _profile2,
            _profile2_a,
            crc=True,
            checksum_at=_first_byte,
            counter_at=_byte1_low,
            data_ids=16,
        ),
        Scheme(
            "autosar_p5",
            "AUTOSAR E2E profile 5",
            _profile5,
            _profile5_a,
            crc=True,
            checksum_at=lambda n: Field(0, 16),
            counter_at=lambda n: byte_field(2, n),
            data_ids=1,
            id_bits=16,
        ),
    )
}
"""Every scheme by its configuration name (``integrity.MESSAGE.kind``)."""


class MessageIntegrity:
    """The receiver's check of one message: its checksum (if the scheme has one) and its
    alive counter (if it has one). `check` per frame; `check_array`, `take_array` over a
    payload matrix; never raises per frame."""

    def __init__(
        self,
        scheme: Scheme,
        frame_id: int,
        extended: bool,
        length: int,
        checksum: Field | None,
        counter: Field | None,
        data_ids: Sequence[int] = (),
        max_delta: int = DEFAULT_MAX_DELTA,
        label: str = "",
    ) -> None:
        self.scheme = scheme
        self.frame_id = frame_id
        self.extended = extended
        self.length = length
        self.checksum = checksum
        self.counter = counter
        self.data_ids = tuple(data_ids)
        self.max_delta = max_delta
        self.modulo = (scheme.counter_modulo or (1 << counter.length)) if counter else 0
        self.label = label or scheme.title
        if checksum is not None:
            keep_mask = checksum.keep(length)
            self._keep_mask = keep_mask
            covered = checksum.whole_bytes(length)
            self._kept = tuple(
                i for i in range(length) if not scheme.crc or covered is None or i not in covered
            )
        else:
            self._keep_mask = b"\xff" * length
            self._kept = tuple(range(length))
        self._keep_int = int.from_bytes(self._keep_mask, "little")  # the mask, as one integer
        self._last = -1

    def describe(self) -> str:
        """What protects the message, for the summaries (`protection`)."""
        parts = [] if self.scheme.frame is None else [self.label]
        if self.counter is not None:
            parts.append(f"{self.counter.length}-bit alive counter")
        return " + ".join(parts) or "none"

    def state(self) -> int:
        """The last good counter (-1: none yet): what the next check depends on."""
        return self._last

    def _good(self, data: bytes | bytearray, counter: int) -> bool:
        fn = self.scheme.frame
        if fn is None or self.checksum is None:
            return True
        n = self.length
        masked = (int.from_bytes(data, "little") & self._keep_int).to_bytes(n, "little")
        want = fn(self.frame_id, self.extended, masked, self._kept, counter, self.data_ids)
        return want == self.checksum.get(data)

    def check(self, data: bytes | bytearray) -> E2EStatus:
        if len(data) != self.length:
            return E2EStatus.CRC_ERROR
        counter = self.counter.get(data) if self.counter is not None else 0
        if self.counter is not None and counter >= self.modulo:
            return E2EStatus.CRC_ERROR  # (profile 1: 15 is no counter value)
        if not self._good(data, counter):
            return E2EStatus.CRC_ERROR
        if self.counter is None:
            return E2EStatus.OK
        last = self._last
        self._last = counter
        if last < 0:
            return E2EStatus.INITIAL
        delta = (counter - last) % self.modulo
        if delta == 1:
            return E2EStatus.OK
        if delta == 0:
            return E2EStatus.REPEATED
        if delta <= self.max_delta:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    # --- over arrays ----------------------------------------------------------------------

    def _rows(self, data: Any) -> tuple[Any, Any]:
        """Each row's counter (0 without one) and whether its checksum (and length) is right."""
        import numpy as np

        rows = np.asarray(data, dtype=np.uint8)
        n = len(rows)
        if rows.ndim != 2 or rows.shape[1] != self.length:
            return np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
        if self.length > 8:  # beyond the uint64 view: row by row, the per-frame rules
            counters = np.array(
                [self.counter.get(bytes(r)) if self.counter else 0 for r in rows], dtype=np.int64
            )
            ok = np.array(
                [
                    (not self.counter or int(c) < self.modulo) and self._good(bytes(r), int(c))
                    for r, c in zip(rows, counters, strict=True)
                ],
                dtype=bool,
            )
            return counters, ok
        counters = (
            self.counter.get_array(rows)
            if self.counter is not None
            else np.zeros(n, dtype=np.int64)
        )
        ok = np.ones(n, dtype=bool)
        if self.counter is not None:
            ok &= counters < self.modulo
        fn = self.scheme.array
        if fn is not None and self.checksum is not None:
            masked = rows & np.frombuffer(self._keep_mask, dtype=np.uint8)
            want = fn(self.frame_id, self.extended, masked, self._kept, counters, self.data_ids)
            ok &= want == self.checksum.get_array(rows)
        return counters, ok

    def check_array(self, data: Any) -> Any:
        """The status `check` would give each row of `data` (a uint8 matrix: this message's
        frames in order), from the state now; the state is unchanged."""
        import numpy as np

        counter, ok = self._rows(data)
        n = len(counter)
        if self.counter is None:
            return np.where(ok, E2EStatus.OK, E2EStatus.CRC_ERROR).astype(np.int8)
        good_at = np.where(ok, np.arange(n), -1)
        prev_at = np.maximum.accumulate(np.r_[-1, good_at[:-1]]) if n else good_at
        prev = np.where(prev_at >= 0, counter[np.maximum(prev_at, 0)], self._last)
        delta = (counter - prev) % self.modulo
        status = np.select(
            [~ok, prev < 0, delta == 1, delta == 0, delta <= self.max_delta],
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

        if self.counter is None:
            return
        counter, ok = self._rows(data)
        good = np.flatnonzero(ok)
        if len(good):
            self._last = int(counter[good[-1]])

    # --- the sender's side (tests, the emulator) -------------------------------------------

    def protect(self, data: bytes | bytearray, counter: int | None = None) -> bytes:
        """`data` with the counter set (if given and the message has one), then the checksum."""
        buf = bytes(data)
        if counter is not None and self.counter is not None:
            buf = _put(buf, self.counter, counter % self.modulo)
        fn = self.scheme.frame
        if fn is None or self.checksum is None:
            return buf
        c = self.counter.get(buf) if self.counter is not None else 0
        masked = (int.from_bytes(buf, "little") & self._keep_int).to_bytes(len(buf), "little")
        value = fn(self.frame_id, self.extended, masked, self._kept, c, self.data_ids)
        return _put(buf, self.checksum, value)


def _put(data: bytes, f: Field, value: int) -> bytes:
    """`data` with field f set to value."""
    big = f.big_endian
    x = (
        int.from_bytes(data, "big" if big else "little") & ~(f.mask << f.shift)
        | (value & f.mask) << f.shift
    )
    return x.to_bytes(len(data), "big" if big else "little")


# --- from the configuration -------------------------------------------------------------------


@dataclass(frozen=True)
class IntegritySpec:
    """One message's protection as the YAML gives it (``integrity.MESSAGE``)."""

    kind: str  # a key of SCHEMES
    checksum_signal: str | None = None  # None: CHECKSUM (or CRC) if the message has it, else
    #                                     the scheme's own place
    counter_signal: str | None = None  # None: COUNTER if the message has it, else the
    #                                    scheme's own place (if any); "": no counter check
    data_ids: tuple[int, ...] = ()  # the scheme's data ID(s): one, or 16 indexed by counter
    max_delta: int = DEFAULT_MAX_DELTA  # largest counter step still accepted (frames lost)


CHECKSUM_NAMES = ("CHECKSUM", "CRC")
COUNTER_NAMES = ("COUNTER",)


def build(spec: IntegritySpec, message: Any, key: str) -> MessageIntegrity:
    """The check of `message` (a cantools message) by `spec`; ConfigError naming `key`
    (``integrity.MESSAGE``) when the message cannot carry it."""
    from canest.errors import ConfigError

    scheme = SCHEMES[spec.kind]
    checksum = _checksum_field(scheme, spec, message, key)
    counter = _counter_field(scheme, spec, message, key)
    modulo = scheme.counter_modulo or (1 << counter.length if counter else 0)
    if counter is not None and not 1 <= spec.max_delta < modulo:
        raise ConfigError(
            f"{key}.max_delta",
            f"expected a counter step from 1 to {modulo - 1}, got {spec.max_delta}",
        )
    ids = _data_ids(scheme, spec, key)
    return MessageIntegrity(
        scheme,
        int(message.frame_id),
        bool(message.is_extended_frame),
        int(message.length),
        checksum,
        counter,
        ids,
        spec.max_delta,
    )


def _signal_field(message: Any, name: str, key: str) -> Field:
    """The bit field of `message`'s signal `name`; ConfigError naming `key` if it has none."""
    from canest.errors import ConfigError, DbcError
    from canest.frames.codec import SignalLayout, did_you_mean

    by_name = {s.name: s for s in message.signals}
    if name not in by_name:
        raise ConfigError(
            key,
            f"expected a signal of message {message.name} "
            f"({', '.join(by_name)}), got {name!r}"
            f"{did_you_mean(name, by_name)}",
        )
    try:
        lay = SignalLayout.from_cantools(by_name[name], int(message.length), message.name)
    except DbcError as err:
        raise ConfigError(key, str(err)) from None
    return Field(lay.shift, lay.length, lay.big_endian)


def _checksum_field(scheme: Scheme, spec: IntegritySpec, message: Any, key: str) -> Field | None:
    """Where the checksum sits: the signal the spec names, else CHECKSUM (or CRC), else the
    scheme's own place; None for a scheme without one. A CRC must fill whole bytes."""
    from canest.errors import ConfigError

    if scheme.frame is None:
        return None
    n = int(message.length)
    names = {s.name for s in message.signals}
    sub = f"{key}.checksum_signal"
    if spec.checksum_signal is not None:
        checksum = _signal_field(message, spec.checksum_signal, sub)
    else:
        named = next((c for c in CHECKSUM_NAMES if c in names), None)
        if named is not None:
            checksum = _signal_field(message, named, sub)
        elif scheme.checksum_at is not None:
            checksum = scheme.checksum_at(n)
        else:
            raise ConfigError(
                sub,
                f"expected the name of the checksum signal of {message.name} "
                f"(it has no {' or '.join(CHECKSUM_NAMES)}), got none",
            )
    if scheme.crc:
        whole = checksum.whole_bytes(n)
        if not whole or checksum.length not in (8, 16):
            raise ConfigError(
                sub,
                f"expected a CRC of whole bytes for {spec.kind}, got "
                f"{checksum.length} bits from bit {checksum.shift}",
            )
    return checksum


def _counter_field(scheme: Scheme, spec: IntegritySpec, message: Any, key: str) -> Field | None:
    """Where the alive counter sits: the signal the spec names ("": none), else COUNTER, else
    the scheme's own place (if any); at most 16 bits, and needed by the counter-only kind."""
    from canest.errors import ConfigError

    names = {s.name for s in message.signals}
    sub = f"{key}.counter_signal"
    counter: Field | None = None
    if spec.counter_signal is None:
        named = next((c for c in COUNTER_NAMES if c in names), None)
        if named is not None:
            counter = _signal_field(message, named, sub)
        elif scheme.counter_at is not None:
            counter = scheme.counter_at(int(message.length))
    elif spec.counter_signal:
        counter = _signal_field(message, spec.counter_signal, sub)
    if scheme.frame is None and counter is None:
        raise ConfigError(
            sub, f"expected the alive counter's signal of {message.name} (kind counter), got none"
        )
    if counter is not None and counter.length > 16:
        raise ConfigError(sub, f"expected a counter of at most 16 bits, got {counter.length}")
    return counter


def _data_ids(scheme: Scheme, spec: IntegritySpec, key: str) -> tuple[int, ...]:
    """The spec's data IDs, as many as the scheme takes (none, one, or one or 16), each of
    the scheme's bits."""
    from canest.errors import ConfigError

    ids = spec.data_ids
    top = (1 << scheme.id_bits) - 1
    if scheme.data_ids == 0 and ids:
        raise ConfigError(
            f"{key}.data_id", f"expected none ({spec.kind} takes no data ID), got {len(ids)}"
        )
    if scheme.data_ids == 1 and len(ids) != 1:
        raise ConfigError(
            f"{key}.data_id",
            f"expected one data ID (0..{top}) for {spec.kind}, got {len(ids) or 'none'}",
        )
    if scheme.data_ids == 16 and len(ids) not in (1, 16):
        raise ConfigError(
            f"{key}.data_id",
            f"expected one data ID or a list of 16 (indexed by "
            f"the counter) for {spec.kind}, got "
            f"{len(ids) or 'none'}",
        )
    bad = [d for d in ids if not 0 <= d <= top]
    if bad:
        raise ConfigError(f"{key}.data_id", f"expected data IDs from 0 to {top}, got {bad[0]}")
    return ids
