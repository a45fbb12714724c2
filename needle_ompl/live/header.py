"""The 58-byte OpenIGTLink header, its time stamp, and the one error the wire layer raises.

Layout (big-endian, ``igtl_header.h``)::

    offset size  field
         0    2  version      uint16: 1 (protocol 1-2) or 2 (protocol 3: extended header + metadata)
         2   12  type         char[12], NUL-padded ("TRANSFORM", "STRING", ...)
        14   20  device name  char[20], NUL-padded
        34    8  time stamp   uint32 seconds since 1970 + uint32 fraction in units of 2^-32 s
        42    8  body size    uint64 bytes after the header
        50    8  CRC          uint64 CRC-64/ECMA-182 of the body

A time stamp of 0 means "not given" (the reference TrackerServer sends 0).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from needle_ompl.errors import NeedleOmplError

HEADER_SIZE = 58
TYPE_SIZE = 12
DEVICE_SIZE = 20
_HEADER = struct.Struct(">H12s20sIIQQ")
_FRACTION = 2.0 ** 32
#: header versions this layer can read; it writes version 1
READABLE_VERSIONS = (1, 2)


class WireError(NeedleOmplError, ValueError):
    """An OpenIGTLink message that cannot be decoded or encoded.

    ``reason`` is a short key counted by the stream reader ("crc", "body_size", "unknown_type",
    "truncated", "header", "value"); the message says what is wrong in words.
    """

    def __init__(self, reason: str, problem: str) -> None:
        self.reason = reason
        super().__init__(problem)


@dataclass(frozen=True)
class Header:
    """A parsed header. ``timestamp`` in seconds since 1970 (0.0: none), ``crc`` as sent."""

    version: int
    type: str
    device: str
    timestamp: float
    body_size: int
    crc: int


def split_timestamp(t: float) -> tuple[int, int]:
    """Seconds since 1970 -> (uint32 seconds, uint32 fraction of 2^-32 s), fraction rounded.

    Raises WireError for NaN, negative or beyond-2106 times.
    """
    if not math.isfinite(t) or t < 0.0:
        raise WireError("value", f"time stamp {t!r} is not a finite non-negative time")
    seconds = math.floor(t)
    fraction = round((t - seconds) * _FRACTION)
    if fraction >= 1 << 32:
        seconds, fraction = seconds + 1, 0
    if seconds >= 1 << 32:
        raise WireError("value", f"time stamp {t!r} s does not fit in 32-bit seconds")
    return seconds, fraction


def join_timestamp(seconds: int, fraction: int) -> float:
    """(uint32 seconds, uint32 fraction of 2^-32 s) -> seconds since 1970 as a float."""
    return seconds + fraction / _FRACTION


def _field(name: str, size: int, what: str) -> bytes:
    if not name.isascii():
        raise WireError("value", f"{what} {name!r} is not ASCII")
    raw = name.encode("ascii")
    if len(raw) > size:
        raise WireError("value", f"{what} {name!r} is longer than {size} bytes")
    return raw


def pack_header(type_name: str, device: str, timestamp: float, body_size: int, crc: int,
                version: int = 1) -> bytes:
    """The 58 header bytes. Type and device must be ASCII of at most 12 and 20 bytes."""
    seconds, fraction = split_timestamp(timestamp)
    return _HEADER.pack(version, _field(type_name, TYPE_SIZE, "message type"),
                        _field(device, DEVICE_SIZE, "device name"), seconds, fraction, body_size, crc)


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", errors="replace")


def parse_header(raw: bytes | bytearray | memoryview) -> Header:
    """Decode 58 header bytes (no check of the version: the reader skips unknown versions by size)."""
    if len(raw) < HEADER_SIZE:
        raise WireError("truncated", f"header of {len(raw)} bytes, expected {HEADER_SIZE}")
    version, type_raw, device_raw, seconds, fraction, body_size, crc = _HEADER.unpack_from(raw)
    return Header(version, _text(type_raw), _text(device_raw), join_timestamp(seconds, fraction),
                  body_size, crc)
