"""Whole OpenIGTLink messages: a value to the bytes on the wire, and a header + body back to a value.

Sending always writes header version 1 (what the reference library 1.11 and PLUS read). Receiving
also reads version 2 (Slicer's): its body is a 12-byte extended header (uint16 its own size,
uint16 metadata-index size, uint32 metadata size, uint32 message id), the content, then the
metadata: uint16 entry count, per entry uint16 key size, uint16 value encoding, uint32 value
size, then key 0, value 0, key 1, value 1, ... The CRC covers the whole body in both versions.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

from needle_ompl.live.crc64 import crc64
from needle_ompl.live.header import READABLE_VERSIONS, Header, WireError, pack_header
from needle_ompl.live.messages import BODY_TYPES, GetRequest, Message

_EXTENDED = struct.Struct(">HHII")
_META_ENTRY = struct.Struct(">HHI")
_TEXT_CODECS = {3: "ascii", 106: "utf-8"}


@dataclass(frozen=True)
class Received:
    """A decoded message with its header, the v2 metadata and message id (empty, 0 for v1), and the
    wall-clock and monotonic times (``time.time()``, ``time.monotonic()``) it was decoded at."""

    header: Header
    message: Message
    metadata: dict[str, str] = field(default_factory=dict)
    message_id: int = 0
    received_at: float = 0.0
    monotonic: float = 0.0


def encode(message: Message, timestamp: float | None = None) -> bytes:
    """Header (version 1) + body of ``message``; stamped with ``timestamp``, else the message's own,
    else ``time.time()``."""
    body = message.pack_body()
    stamp = timestamp if timestamp is not None else message.timestamp
    return pack_header(message.TYPE, message.device, time.time() if stamp is None else stamp,
                       len(body), crc64(body)) + body


def _metadata(raw: bytes, index_size: int) -> dict[str, str]:
    if index_size < 2:
        raise WireError("body_size", f"metadata index of {index_size} bytes, at least 2")
    (count,) = struct.unpack_from(">H", raw)
    if index_size != 2 + _META_ENTRY.size * count:
        raise WireError("body_size", f"metadata index of {index_size} bytes for {count} entries")
    out, at = {}, index_size
    for i in range(count):
        key_size, encoding, value_size = _META_ENTRY.unpack_from(raw, 2 + _META_ENTRY.size * i)
        key, value = raw[at:at + key_size], raw[at + key_size:at + key_size + value_size]
        at += key_size + value_size
        if at > len(raw):
            raise WireError("body_size", f"metadata entry {i} runs past the body")
        out[key.decode("ascii", errors="replace")] = value.decode(_TEXT_CODECS.get(encoding, "latin-1"),
                                                                  errors="replace")
    if at != len(raw):
        raise WireError("body_size", f"metadata of {len(raw)} bytes, its entries use {at}")
    return out


def split_v2(body: bytes) -> tuple[bytes, dict[str, str], int]:
    """A version-2 body -> (content, metadata, message id)."""
    if len(body) < _EXTENDED.size:
        raise WireError("body_size", f"version-2 body of {len(body)} bytes, shorter than its extended header")
    ext_size, index_size, meta_size, message_id = _EXTENDED.unpack_from(body)
    end = len(body) - index_size - meta_size
    if ext_size < _EXTENDED.size or end < ext_size:
        raise WireError("body_size", f"version-2 body of {len(body)} bytes: extended header {ext_size}, "
                                     f"metadata {index_size} + {meta_size}")
    metadata = _metadata(body[end:], index_size) if index_size + meta_size else {}
    return body[ext_size:end], metadata, message_id


def decode(header: Header, body: bytes, *, check_crc: bool = True) -> Received:
    """The message a header and its body carry.

    Raises WireError: "crc" (checksum differs), "unknown_type", "header" (a version other than
    1 or 2), "body_size" (the body does not fit its type), "value" (e.g. an unknown encoding).
    """
    if len(body) != header.body_size:
        raise WireError("truncated", f"{header.type} {header.device!r}: body of {len(body)} bytes, "
                                     f"header says {header.body_size}")
    if header.version not in READABLE_VERSIONS:
        raise WireError("header", f"{header.type} {header.device!r}: header version {header.version}")
    if check_crc and crc64(body) != header.crc:
        raise WireError("crc", f"{header.type} {header.device!r}: bad CRC (body {crc64(body):#018x}, "
                               f"header {header.crc:#018x})")
    content, metadata, message_id = split_v2(body) if header.version == 2 else (body, {}, 0)
    if header.type.startswith("GET_"):
        message: Message = GetRequest.unpack_body(header.device, header.timestamp, content, header.type[4:])
    elif header.type in BODY_TYPES:
        message = BODY_TYPES[header.type].unpack_body(header.device, header.timestamp, content)
    else:
        raise WireError("unknown_type", f"unknown message type {header.type!r} from {header.device!r}")
    return Received(header, message, metadata, message_id, time.time(), time.monotonic())
