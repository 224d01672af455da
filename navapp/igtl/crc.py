"""CRC-64/ECMA-182 as OpenIGTLink uses it, fast enough for a real-time image stream.

Polynomial 0x42F0E1EBA9EA3693, initial value 0, no reflection, no final xor;
``crc64(b"123456789") == 0x6C40DF5F0B497347``.

A CRC is sequential, so a byte loop in Python runs at about 7 MB/s. Buffers of
2 KiB and more are done with numpy instead, using two facts of a CRC with initial
value 0:

1. it is linear over GF(2): ``crc(A || B) = shift(crc(A), len(B)) ^ crc(B)``,
   where ``shift(c, n)`` is the register after feeding ``n`` zero bytes, a fixed
   64x64 GF(2) matrix for a given ``n`` (applied through eight byte tables);
2. leading zero bytes do not change it.

So the buffer is cut into 128-byte lanes whose CRCs are computed side by side
(one numpy operation per 16-bit word position over all lanes at once, with a
65536-entry table; the running register enters with the first lane), then every
64 consecutive lane registers are folded into one with precomputed tables (lane j
shifted by the 63 - j lanes after it), level after level. Passes of at most 1 MiB
keep the working set in cache. The tables depend on nothing but the constants
above, so they are built once per process (about 50 ms, on first use). Measured
here: about 300 MB/s for a 576x584x2-byte frame, as fast as crcmod's C extension.
"""

from __future__ import annotations

import threading
from functools import lru_cache

import numpy as np

__all__ = ["BACKEND", "POLY", "crc64", "crc64_bytewise", "crc64_numpy"]

POLY = 0x42F0E1EBA9EA3693
_MASK = (1 << 64) - 1


def _make_byte_table() -> list[int]:
    table = []
    for b in range(256):
        c = b << 56
        for _ in range(8):
            c = ((c << 1) ^ POLY) & _MASK if c & (1 << 63) else (c << 1) & _MASK
        table.append(c)
    return table


_TABLE8: list[int] = _make_byte_table()
_TABLE8_NP = np.array(_TABLE8, dtype=np.uint64)


def _make_word_table() -> np.ndarray:
    """T16[w] = register after feeding the 16-bit word w into a zero register."""
    hi = np.arange(65536, dtype=np.uint64) >> np.uint64(8)
    lo = np.arange(65536, dtype=np.uint64) & np.uint64(0xFF)
    c = _TABLE8_NP[hi]  # after the first byte
    idx = (c >> np.uint64(56)) ^ lo
    return (c << np.uint64(8)) ^ _TABLE8_NP[idx]


_TABLE16: np.ndarray | None = None
_TABLE16_LOCK = threading.Lock()


def _table16() -> np.ndarray:
    global _TABLE16
    if _TABLE16 is None:
        with _TABLE16_LOCK:
            if _TABLE16 is None:
                _TABLE16 = _make_word_table()
    return _TABLE16


def crc64_bytewise(data, crc: int = 0) -> int:
    """CRC-64 of ``data`` one byte at a time (pure Python; for short buffers)."""
    t = _TABLE8
    for b in bytes(data) if not isinstance(data, bytes | bytearray) else data:
        crc = t[((crc >> 56) ^ b) & 0xFF] ^ ((crc << 8) & _MASK)
    return crc


# ----------------------------------------------------------- shift operators
def _shift_matrix_bits(n_bytes: int) -> np.ndarray:
    """64x64 GF(2) matrix (uint8 0/1) of feeding ``n_bytes`` zero bytes: out = M @ in."""
    # One zero byte: c -> (c << 8) ^ T8[c >> 56], linear in c; build its columns.
    one = np.zeros((64, 64), dtype=np.uint8)
    for j in range(64):
        c = 1 << j
        c2 = ((c << 8) & _MASK) ^ _TABLE8[c >> 56]
        for i in range(64):
            one[i, j] = (c2 >> i) & 1
    result = np.eye(64, dtype=np.uint8)
    power = one
    n = n_bytes
    while n:
        if n & 1:
            result = (power.astype(np.int64) @ result.astype(np.int64) % 2).astype(np.uint8)
        power = (power.astype(np.int64) @ power.astype(np.int64) % 2).astype(np.uint8)
        n >>= 1
    return result


@lru_cache(maxsize=64)
def _shift_tables(n_bytes: int) -> np.ndarray:
    """(8, 256) uint64: tables[k][b] = shift(b << 8k, n_bytes); shift(c) = XOR_k tables[k][byte k of c]."""
    m = _shift_matrix_bits(n_bytes)
    weights = (np.uint64(1) << np.arange(64, dtype=np.uint64)).astype(np.uint64)
    # Column j of m, as a 64-bit integer: image of bit j.
    cols = np.bitwise_or.reduce(m.astype(np.uint64) * weights[:, None], axis=0)
    tables = np.zeros((8, 256), dtype=np.uint64)
    values = np.arange(256)
    for k in range(8):
        acc = np.zeros(256, dtype=np.uint64)
        for bit in range(8):
            sel = ((values >> bit) & 1).astype(bool)
            acc[sel] ^= cols[8 * k + bit]
        tables[k] = acc
    return tables


def _apply_shift(crcs: np.ndarray, tables: np.ndarray) -> np.ndarray:
    out = np.zeros_like(crcs)
    for k in range(8):
        idx = ((crcs >> np.uint64(8 * k)) & np.uint64(0xFF)).astype(np.intp)
        out ^= tables[k][idx]
    return out


# ------------------------------------------------------------------- driver
_SMALL = 2048  # below this the byte loop wins
_CHUNK = 128  # bytes per lane in the main pass (64 big-endian 16-bit words)
_GROUP = 64  # lanes folded together per combining level
_MAX_LANES = 8192  # lanes per pass (1 MiB of data), larger buffers take several passes
# Index offsets into a level table: lane j of a group, byte k of its register.
_OFFSETS = (np.arange(_GROUP)[:, None] * 2048 + np.arange(8)[None, :] * 256).astype(np.intp)


def _identity_tables() -> np.ndarray:
    """(8, 256): entry [k][b] = b << 8k (the register value of byte b at position k)."""
    b = np.arange(256, dtype=np.uint64)
    return np.stack([b << np.uint64(8 * k) for k in range(8)])


@lru_cache(maxsize=8)
def _level_tables(level: int) -> np.ndarray:
    """Flat (GROUP * 8 * 256,) tables folding GROUP lanes of CHUNK * GROUP**level bytes.

    Lane j of a group is followed by GROUP - 1 - j lanes, so its register is shifted
    by that many lane lengths: entry [j][k][b] = shift(b << 8k, (GROUP-1-j) * unit).
    """
    unit = _CHUNK * _GROUP**level
    step = _shift_tables(unit)
    shifted = np.empty((_GROUP, 8, 256), dtype=np.uint64)
    t = _identity_tables()
    for s in range(_GROUP):
        shifted[s] = t
        t = _apply_shift(t.reshape(-1), step).reshape(8, 256)
    return np.ascontiguousarray(shifted[::-1]).reshape(-1)


def _fold(crcs: np.ndarray, level: int) -> np.ndarray:
    """Combine consecutive groups of GROUP lane registers into one register each."""
    pad = (-len(crcs)) % _GROUP
    if pad:  # leading zero lanes do not change a CRC with initial value 0
        crcs = np.concatenate([np.zeros(pad, dtype=np.uint64), crcs])
    idx = crcs.astype("<u8").view(np.uint8).reshape(-1, _GROUP, 8).astype(np.intp)
    idx += _OFFSETS
    return np.bitwise_xor.reduce(_level_tables(level)[idx].reshape(len(idx), -1), axis=1)


def _crc_lanes(words: np.ndarray, lanes: int, crc: int) -> int:
    """CRC of big-endian 16-bit ``words`` (lanes chunks of CHUNK bytes), starting from ``crc``."""
    t16 = _table16()
    cols = words.reshape(lanes, _CHUNK // 2).T.astype(np.uint16)  # (steps, lanes), native order
    reg = np.zeros(lanes, dtype=np.uint64)
    reg[0] = crc  # the running register enters with the first lane
    idx = np.empty(lanes, dtype=np.uint64)
    tmp = np.empty(lanes, dtype=np.uint64)
    s48 = np.uint64(48)
    s16 = np.uint64(16)
    for row in cols:
        np.right_shift(reg, s48, out=idx)
        np.bitwise_xor(idx, row, out=idx)
        t16.take(idx.view(np.int64), out=tmp)
        np.left_shift(reg, s16, out=reg)
        np.bitwise_xor(reg, tmp, out=reg)
    level = 0
    while len(reg) > 1:
        reg = _fold(reg, level)
        level += 1
    return int(reg[0])


def crc64_numpy(data, crc: int = 0) -> int:
    """CRC-64/ECMA-182 of ``data`` (bytes-like), continuing from ``crc``, numpy lanes only."""
    mv = memoryview(data).cast("B")
    n = len(mv)
    if n < _SMALL:
        return crc64_bytewise(mv.tobytes(), crc)
    lanes = n // _CHUNK
    block = lanes * _CHUNK
    words = np.frombuffer(mv[:block], dtype=">u2")
    per_pass = _MAX_LANES * _CHUNK // 2  # words per pass: keep the working set in cache
    for start in range(0, len(words), per_pass):
        part = words[start : start + per_pass]
        crc = _crc_lanes(part, len(part) * 2 // _CHUNK, crc)
    return crc64_bytewise(mv[block:].tobytes(), crc)


def _crcmod_function():
    """crcmod's C implementation when its extension is built (pyigtl depends on crcmod).

    Under CPU contention it stays at about 2 ms per 576x584x2-byte frame where the
    numpy lanes take 5-6 ms, so it is preferred; crcmod's pure-Python fallback is
    slower than numpy and is not used.
    """
    try:
        import crcmod
        from crcmod import _crcfunext  # noqa: F401  (only present when the C extension built)
    except ImportError:
        return None
    return crcmod.mkCrcFun(0x1_0000_0000_0000_0000 | POLY, initCrc=0, rev=False, xorOut=0)


_CRCMOD = _crcmod_function()
#: Which implementation :func:`crc64` uses: ``"crcmod"`` (C extension) or ``"numpy"``.
BACKEND = "crcmod" if _CRCMOD is not None else "numpy"


def crc64(data, crc: int = 0) -> int:
    """CRC-64/ECMA-182 of ``data`` (bytes-like), continuing from ``crc`` (0 to start)."""
    if _CRCMOD is not None:
        return _CRCMOD(memoryview(data).cast("B"), crc)
    return crc64_numpy(data, crc)
