"""An OpenIGTLink peer over TCP: a reader thread that decodes as bytes arrive, a sender, and the
two ways to meet a peer (``connect`` as a client with reconnection, ``listen`` as a server).

The reader blocks in ``select()`` on the socket and a wake-up socket pair, so a message is
decoded the moment its last byte arrives (no polling interval) and ``close()`` ends the thread at
once. Decoded messages go to an Inbox (latest-reading-wins for the devices in ``latest``);
``receive(timeout)`` waits on it. Malformed messages are skipped and counted by the stream
decoder; a stream out of step (absurd body size) drops the connection.

When the peer goes away the link reconnects: a client dials again after ``backoff.initial``
seconds, doubling the wait after each failure up to ``backoff.maximum`` (reset by a success); a
server accepts the next client. Messages are never queued while disconnected: ``send`` returns
False and counts them, so a stale command is never delivered late. Sockets use TCP_NODELAY.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass

from needle_ompl.live.codec import Received, encode
from needle_ompl.live.inbox import Inbox
from needle_ompl.live.messages import Message
from needle_ompl.live.stream import StreamDecoder

log = logging.getLogger(__name__)
DEFAULT_PORT = 18944  # Slicer's, PLUS's and the reference examples' default
_CHUNK = 1 << 16


@dataclass(frozen=True)
class Backoff:
    """Reconnection waits: ``initial`` s, times ``factor`` after each failed attempt, at most
    ``maximum`` s."""

    initial: float = 0.05
    factor: float = 2.0
    maximum: float = 2.0


@dataclass(frozen=True)
class LinkStats:
    """Counts since the link was made: messages decoded and sent, messages skipped by reason,
    readings superseded (latest-wins) or overflowed, sends refused while disconnected or failed,
    connections made and lost."""

    received: int
    sent: int
    skipped: dict[str, int]
    superseded: int
    overflowed: int
    unsent: int
    connects: int
    disconnects: int


def _tune(sock: socket.socket) -> socket.socket:
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.settimeout(None)
    return sock


class Link:
    """One OpenIGTLink peer at a time, (re)opened by ``opener`` in the reader thread.

    ``opener(wake)`` returns a connected socket, None when ``wake`` (the read end of the
    wake-up pair) became readable (closing), or raises OSError when the attempt failed (tried
    again after the backoff). ``latest``: devices whose readings are latest-wins (Inbox);
    ``devices``: when given, messages from other devices are skipped as "unknown_device";
    ``reconnect=False``: once the first connection ends the link stays down and ``receive``
    returns None; ``maxlen``: messages kept waiting at most; ``inbox``: one shared with another
    link (``latest`` and ``maxlen`` are then its own), so one consumer waits on both.
    """

    #: a client waits ``backoff.initial`` after losing its peer before dialling again
    PAUSE_AFTER_DISCONNECT = True

    def __init__(self, opener: Callable[[socket.socket], socket.socket | None], *,
                 latest: Collection[str] = (), devices: Collection[str] | None = None,
                 backoff: Backoff = Backoff(), reconnect: bool = True, maxlen: int = 1024,
                 name: str = "OpenIGTLink", inbox: Inbox | None = None) -> None:
        self.name = name
        self.inbox = inbox if inbox is not None else Inbox(latest, maxlen)
        self._opener = opener
        self._devices = devices
        self._backoff = backoff
        self._reconnect = reconnect
        self._skipped: Counter[str] = Counter()
        self._sent = self._received = self._unsent = self._connects = self._disconnects = 0
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._run, name=f"{name} reader", daemon=True)
        self._thread.start()

    # -- consumer side -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout: float | None) -> bool:
        """Wait up to ``timeout`` s for a peer; True when one is connected."""
        return self._connected.wait(timeout)

    def receive(self, timeout: float | None) -> Received | None:
        """The next decoded message, waiting up to ``timeout`` s (None: until the link closes)."""
        return self.inbox.get(timeout)

    def send(self, *messages: Message, timestamp: float | None = None) -> bool:
        """Encode ``messages`` (header v1; ``timestamp`` or each message's own or now) and hand
        them to the socket in one write. False, and nothing sent, when no peer is connected or
        the write fails (the connection is then dropped and reopened)."""
        data = b"".join(encode(m, timestamp) for m in messages)
        with self._send_lock:
            sock = self._sock
            if sock is None:
                self._unsent += len(messages)
                return False
            try:
                sock.sendall(data)
            except OSError as e:
                self._unsent += len(messages)
                log.warning("%s: send failed (%s); reconnecting", self.name, e)
                self._drop(sock)
                return False
            self._sent += len(messages)
            return True

    def drop(self) -> None:
        """End the current connection (the peer sees it close); the link then reconnects."""
        with self._send_lock:
            sock = self._sock
        if sock is not None:
            self._drop(sock)

    def stats(self) -> LinkStats:
        return LinkStats(self._received, self._sent, dict(self._skipped), self.inbox.superseded,
                         self.inbox.overflowed, self._unsent, self._connects, self._disconnects)

    def close(self, timeout: float | None = 2.0) -> None:
        """Stop the reader, close the connection; waiting ``receive`` calls return None."""
        if not self._stop.is_set():
            self._stop.set()
            self._wake_w.send(b"x")
        self._thread.join(timeout)
        self.inbox.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reader thread -------------------------------------------------------------------------
    @staticmethod
    def _drop(sock: socket.socket) -> None:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)  # wakes the reader's select with end-of-stream

    def _run(self) -> None:
        delay = self._backoff.initial
        while not self._stop.is_set():
            try:
                sock = self._opener(self._wake_r)
            except OSError as e:
                log.info("%s: no peer (%s); next attempt in %.3g s", self.name, e, delay)
                if self._stop.wait(delay):
                    break
                delay = min(delay * self._backoff.factor, self._backoff.maximum)
                continue
            if sock is None:
                break
            delay = self._backoff.initial
            self._serve(_tune(sock))
            if not self._reconnect or (self.PAUSE_AFTER_DISCONNECT and self._stop.wait(delay)):
                break
        self.inbox.close()

    def _serve(self, sock: socket.socket) -> None:
        with self._send_lock:
            self._sock = sock
        self._connects += 1
        self._connected.set()
        decoder = StreamDecoder(self._devices, skipped=self._skipped)
        try:
            while True:
                ready, _, _ = select.select([sock, self._wake_r], [], [])
                if self._wake_r in ready:
                    break
                try:
                    data = sock.recv(_CHUNK)
                except OSError as e:
                    log.warning("%s: connection lost (%s)", self.name, e)
                    break
                if not data:
                    decoder.close()
                    break
                messages = decoder.feed(data)
                self._received += len(messages)
                for m in messages:
                    self.inbox.put(m)
                if decoder.out_of_step:
                    log.warning("%s: %s; dropping the connection", self.name, decoder.out_of_step)
                    break
        finally:
            with self._send_lock:
                self._sock = None
                self._connected.clear()
            self._disconnects += 1
            sock.close()


def _dialer(host: str, port: int, connect_timeout: float) -> Callable[[socket.socket], socket.socket]:
    def dial(wake: socket.socket) -> socket.socket:
        return socket.create_connection((host, port), timeout=connect_timeout)
    return dial


def connect(host: str, port: int = DEFAULT_PORT, *, connect_timeout: float = 2.0, **options: object) -> Link:
    """A client link to ``host:port``, dialling again with backoff whenever the peer is gone.
    ``options`` go to Link (``latest``, ``devices``, ``backoff``, ``reconnect``, ``maxlen``)."""
    return Link(_dialer(host, port, connect_timeout), name=f"igtl client {host}:{port}", **options)


class Server(Link):
    """A link that listens on ``host:port`` (``port`` 0: any free one, see ``self.port``) and
    serves one client at a time; when it leaves, the next one is accepted."""

    PAUSE_AFTER_DISCONNECT = False

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", **options: object) -> None:
        self._listener = socket.create_server((host, port), backlog=4)
        self.host, self.port = self._listener.getsockname()[:2]
        super().__init__(self._accept, name=f"igtl server {self.host}:{self.port}", **options)

    def _accept(self, wake: socket.socket) -> socket.socket | None:
        ready, _, _ = select.select([self._listener, wake], [], [])
        if wake in ready:
            return None
        sock, _ = self._listener.accept()
        return sock

    def close(self, timeout: float | None = 2.0) -> None:
        super().close(timeout)
        self._listener.close()


def listen(port: int = DEFAULT_PORT, host: str = "127.0.0.1", **options: object) -> Server:
    """A server link on ``host:port`` (loopback unless told otherwise); see Server."""
    return Server(port, host, **options)


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` -> (host, port); raises ValueError naming the text otherwise."""
    host, sep, port = text.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is not HOST:PORT (port 1-65535)")
    return (host.strip("[]") if sep and host else default_host), int(port)
