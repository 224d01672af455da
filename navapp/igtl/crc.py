"""CRC-64/ECMA-182 as OpenIGTLink uses it, fast enough for a real-time image stream.

Polynomial 0x42F0E1EBA9EA3693, initial value 0, no reflection, no final xor;
``crc64(b"123456789") == 0x6C40DF5F0B497347``.

A CRC is sequential, so a byte loop in Python runs at about 5 MB/s. Large buffers
are done with numpy instead, using two facts of a CRC with initial value 0:

1. it is linear over GF(2): ``crc(A || B) = shift(crc(A), len(B)) ^ crc(B)``,
   where ``shift(c, n)`` is the register after feeding ``n`` zero bytes, a fixed
   64x64 GF(2) matrix for a given ``n``;
2. so the buffer is cut into ``M`` equal chunks whose CRCs are computed side by
   side (one numpy operation per 16-bit word position, over all chunks at once,
   with a 65536-entry table), then the chunk CRCs are folded pairwise in a tree,
   each level applying one ``shift`` matrix through eight byte tables.

Tables for a given chunk length are cached, so a stream of equal-sized images
pays for them once.
"""

from __future__ import annotations

import threading
from functools import lru_cache

import numpy as np

__all__ = ["POLY", "crc64", "crc64_bytewise"]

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
_LANES = 4096  # chunks computed side by side (a power of two)


def _crc_lanes(words: np.ndarray, lanes: int) -> int:
    """CRC of big-endian 16-bit ``words`` (length lanes * L) via ``lanes`` parallel chunks."""
    t16 = _table16()
    cols = words.reshape(lanes, -1).T.astype(np.uint16)  # (L, lanes), native order
    crc = np.zeros(lanes, dtype=np.uint64)
    idx = np.empty(lanes, dtype=np.uint64)
    tmp = np.empty(lanes, dtype=np.uint64)
    s48 = np.uint64(48)
    s16 = np.uint64(16)
    for row in cols:
        np.right_shift(crc, s48, out=idx)
        np.bitwise_xor(idx, row, out=idx)
        np.take(t16, idx.view(np.int64), out=tmp)
        np.left_shift(crc, s16, out=crc)
        np.bitwise_xor(crc, tmp, out=crc)
    chunk_bytes = 2 * cols.shape[0]
    while len(crc) > 1:
        tables = _shift_tables(chunk_bytes)
        crc = _apply_shift(crc[0::2], tables) ^ crc[1::2]
        chunk_bytes *= 2
    return int(crc[0])


def crc64(data, crc: int = 0) -> int:
    """CRC-64/ECMA-182 of ``data`` (bytes-like), continuing from ``crc`` (0 to start)."""
    mv = memoryview(data).cast("B")
    n = len(mv)
    if n < _SMALL:
        return crc64_bytewise(mv.tobytes(), crc)
    lanes = _LANES
    while lanes > 64 and n < lanes * 64:
        lanes //= 2
    block = n - n % (2 * lanes)
    words = np.frombuffer(mv[:block], dtype=">u2")
    body = _crc_lanes(words, lanes)
    # Combine: the previous register is followed by the block, then the tail.
    if crc:
        body ^= int(_apply_shift(np.array([crc], dtype=np.uint64), _shift_tables(block))[0])
    return crc64_bytewise(mv[block:].tobytes(), body)
