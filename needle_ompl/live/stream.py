"""Bytes of a TCP stream in, decoded OpenIGTLink messages out, bad messages skipped and counted.

A message is 58 header bytes then ``body_size`` body bytes, so the stream stays in step by the
header's body size even when a body cannot be decoded: a bad CRC, a body whose size does not
fit its type, an unknown type, or (when ``devices`` is given) a device nobody listens to (GET_*
queries excepted: their device names the asker) is skipped, counted under its reason and logged
(the first ``LOUD`` of each reason as warnings, later ones at debug level), and the next message
is read. Only a header whose body size exceeds ``max_body`` (the stream has lost its framing) is
fatal: it is counted as "header", ``out_of_step`` then says why, later bytes are ignored, and the
connection must be dropped (the messages completed before it are still returned).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Collection

from needle_ompl.live.codec import Received, decode
from needle_ompl.live.header import HEADER_SIZE, WireError, parse_header

log = logging.getLogger(__name__)
#: largest body accepted (64 MiB); a larger size means the stream is out of step
MAX_BODY = 1 << 26
#: skips of one reason logged as warnings before the rest go to debug level
LOUD = 10


class StreamDecoder:
    """Incremental decoder of one connection's byte stream.

    ``feed(data)`` returns the messages completed by ``data`` in order; ``skipped`` (a Counter,
    shared with the caller when given) counts the messages dropped by reason ("crc", "body_size",
    "unknown_type", "unknown_device", "header", "value", "truncated"); ``decoded`` counts the
    ones returned.
    """

    def __init__(self, devices: Collection[str] | None = None, max_body: int = MAX_BODY,
                 check_crc: bool = True, skipped: Counter[str] | None = None) -> None:
        self.devices = None if devices is None else frozenset(devices)
        self.max_body = max_body
        self.check_crc = check_crc
        self.skipped: Counter[str] = Counter() if skipped is None else skipped
        self.decoded = 0
        self.out_of_step: str | None = None
        self._buffer = bytearray()

    @property
    def pending(self) -> int:
        """Bytes received that do not yet make a whole message."""
        return len(self._buffer)

    def _skip(self, reason: str, problem: str) -> None:
        self.skipped[reason] += 1
        log.log(logging.WARNING if self.skipped[reason] <= LOUD else logging.DEBUG,
                "OpenIGTLink message skipped (%s #%d): %s", reason, self.skipped[reason], problem)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Received]:
        if self.out_of_step:
            return []
        buf = self._buffer
        buf += data
        out: list[Received] = []
        at = 0
        while len(buf) - at >= HEADER_SIZE:
            header = parse_header(memoryview(buf)[at:at + HEADER_SIZE])
            if header.body_size > self.max_body:
                self.out_of_step = (f"{header.type!r} {header.device!r}: body size {header.body_size} "
                                    f"beyond {self.max_body}: the stream is out of step")
                self._skip("header", self.out_of_step)
                del buf[:]
                at = 0
                break
            end = at + HEADER_SIZE + header.body_size
            if end > len(buf):
                break
            body = bytes(buf[at + HEADER_SIZE:end])
            at = end
            if (self.devices is not None and header.device not in self.devices
                    and not header.type.startswith("GET_")):
                self._skip("unknown_device", f"{header.type} from unknown device {header.device!r}")
                continue
            try:
                out.append(decode(header, body, check_crc=self.check_crc))
            except WireError as e:
                self._skip(e.reason, str(e))
        del buf[:at]
        self.decoded += len(out)
        return out

    def close(self) -> None:
        """End of stream: a partial message left in the buffer is counted as truncated."""
        if self._buffer:
            self._skip("truncated", f"stream ended {len(self._buffer)} bytes into a message")
            del self._buffer[:]
