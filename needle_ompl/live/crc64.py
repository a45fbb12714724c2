"""CRC-64/ECMA-182 as OpenIGTLink computes it over a message body.

The checksum is the remainder of the body's bits, most significant bit of each byte first,
times x^64 divided by the generator polynomial

    P(x) = x^64 + 0x42F0E1EBA9EA3693  (ECMA-182),

with register initialised to 0, no reflection and no final XOR (``CRC64`` of pyigtl and
``crc64`` of the reference library). An empty body has CRC 0.

Two ways to the same number:

* bodies shorter than ``VECTOR_FROM`` bytes (a TRANSFORM's 48, a STRING command) run the
  classic byte-at-a-time table, ``r <- (r << 8) XOR T[(r >> 56) XOR b]``;
* longer ones (a POLYDATA of 5 kB in about 0.04 ms) use linearity
  over GF(2). With B[k, v] = v(x) x^(64+8k) mod P, the contribution of byte value v lying k
  bytes before the end, the CRC of a chunk of ``CHUNK`` bytes is the XOR of B over its bytes
  (one numpy gather and reduction for all chunks, the body front-padded with zero bytes, which
  leave a CRC started at 0 unchanged), and chunks chain by Horner's rule,
  CRC(M1 M2) = CRC(M1) x^(8 |M2|) + CRC(M2) mod P, where multiplying a CRC by x^(8 CHUNK) is
  8 lookups in B.
"""

from __future__ import annotations

import numpy as np

POLY = 0x42F0E1EBA9EA3693
_MASK = (1 << 64) - 1
_TOP = 1 << 63
#: bodies at least this long take the vectorised path: where the two cross for a message now and
#: then (caches cold, 40 Hz), about 200-400 bytes; back to back the table loses from 48 bytes on
VECTOR_FROM = 256


def _byte_table() -> tuple[int, ...]:
    table = []
    for b in range(256):
        r = b << 56
        for _ in range(8):
            r = ((r << 1) ^ POLY) & _MASK if r & _TOP else (r << 1) & _MASK
        table.append(r)
    return tuple(table)


_TABLE = _byte_table()
CHUNK = 512


def _chunk_table() -> np.ndarray:
    """B[::-1] flattened: entry 256 i + v is value v at byte i of a CHUNK-byte chunk (i from the start)."""
    bits = np.empty(8 * CHUNK, dtype=np.uint64)  # bits[j] = x^(64 + j) mod P
    r = POLY
    for j in range(bits.size):
        bits[j] = r
        r = ((r << 1) ^ POLY) & _MASK if r & _TOP else (r << 1) & _MASK
    values = np.arange(256)
    table = np.zeros((CHUNK, 256), dtype=np.uint64)
    for j in range(8):
        table ^= np.where((values >> j) & 1 == 1, bits[j::8][:, None], np.uint64(0))
    return np.ascontiguousarray(table[::-1]).ravel()


_CHUNK_TABLE = _chunk_table()
_ROW_BASE = np.arange(CHUNK, dtype=np.intp) * 256
_HORNER = tuple(tuple(int(v) for v in _CHUNK_TABLE[256 * i:256 * (i + 1)]) for i in range(8))


def crc64_table(data: bytes | bytearray | memoryview) -> int:
    """CRC-64/ECMA-182 of ``data`` by the byte-at-a-time table."""
    r = 0
    table = _TABLE
    for b in bytes(data):
        r = ((r << 8) & _MASK) ^ table[(r >> 56) ^ b]
    return r


def crc64_vector(data: bytes | bytearray | memoryview) -> int:
    """CRC-64/ECMA-182 of ``data`` by chunks: per-chunk XOR of byte contributions, chained by Horner."""
    n = len(data)
    if n == 0:
        return 0
    chunks = -(-n // CHUNK)
    raw = np.zeros(chunks * CHUNK, dtype=np.intp)
    raw[raw.size - n:] = np.frombuffer(bytes(data), dtype=np.uint8)
    per_chunk = np.bitwise_xor.reduce(_CHUNK_TABLE[raw.reshape(chunks, CHUNK) + _ROW_BASE], axis=1)
    acc = 0
    for c in per_chunk.tolist():
        acc = (_HORNER[0][acc >> 56] ^ _HORNER[1][(acc >> 48) & 0xFF] ^ _HORNER[2][(acc >> 40) & 0xFF]
               ^ _HORNER[3][(acc >> 32) & 0xFF] ^ _HORNER[4][(acc >> 24) & 0xFF]
               ^ _HORNER[5][(acc >> 16) & 0xFF] ^ _HORNER[6][(acc >> 8) & 0xFF] ^ _HORNER[7][acc & 0xFF]
               ^ c)
    return acc


def crc64(data: bytes | bytearray | memoryview) -> int:
    """CRC-64/ECMA-182 of an OpenIGTLink body (the faster of the two paths for its length)."""
    return crc64_vector(data) if len(data) >= VECTOR_FROM else crc64_table(data)
