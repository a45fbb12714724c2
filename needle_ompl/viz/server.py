"""A meshcat server that listens on loopback only, and its lifecycle.

meshcat 0.3.2's own server (``python -m meshcat.servers.zmqserver``) binds its web port on
every interface, silently moves to the next port when one is busy (so a client can end up
talking to a stale server), and is only cleaned up by an ``atexit`` hook. This module instead:

- runs the child ``python -m needle_ompl.viz.server --token T --parent-pid P`` whose web
  server (HTTP + websocket) and ZMQ socket are bound to ``127.0.0.1`` only, on ports the
  kernel picks (or a ``--port`` the user asks for: busy means an error, never another port);
- the child prints one JSON line ``{"ready": true, "pid", "token", "zmq_url", "web_url"}`` and
  answers ``GET /needle-ompl/id`` with its pid, token and scene version, so :meth:`ViewerServer.start`
  checks it is talking to the process it started, and refuses anything else;
- the child exits when its parent dies (``PR_SET_PDEATHSIG`` on Linux, plus a parent-pid
  watch every 0.5 s), on SIGTERM/SIGHUP, and :meth:`ViewerServer.stop` kills it; every live
  server is also stopped at interpreter exit. It ignores SIGINT: a terminal's Ctrl-C reaches
  the whole process group, and the parent, not the child, decides when the server stops.

It also stores meshcat's ``set_control`` commands (GUI buttons), which the stock server
rejects, so they replay to every browser that connects, and serves the page ``/static/``
with the scene inline (:func:`needle_ompl.viz.page.html_page`): the browser builds it in one
go, then its websocket (``/?v=<scene version>``) gets only later changes, or the whole scene
again if it changed in between.
"""

from __future__ import annotations

import atexit
import json
import os
import secrets
import select
import signal
import subprocess
import sys
import time
import urllib.request
from typing import Any

from ..errors import NeedleOmplError

LOOPBACK = "127.0.0.1"
ID_ROUTE = "/needle-ompl/id"

_LIVE: set[ViewerServer] = set()


class ServerError(NeedleOmplError, RuntimeError):
    """The viewer server could not be started or is not the process we started."""


# --------------------------------------------------------------------------------------------
# Parent side


class ViewerServer:
    """Handle on a loopback-only meshcat server child process.

    ``ViewerServer.start(port=0)`` launches it and returns once it is ready and verified;
    ``stop()`` (idempotent) kills it and reaps it. Use as a context manager. ``port`` 0 lets
    the kernel choose a free web port; a busy explicit port raises :class:`ServerError`.
    """

    def __init__(self, proc: subprocess.Popen, token: str) -> None:
        self.proc = proc
        self.token = token
        self.pid = proc.pid
        self.zmq_url = ""
        self.web_url = ""

    @classmethod
    def launch(cls, port: int = 0) -> ViewerServer:
        """Start the child without waiting for it (pair with :meth:`wait_ready`)."""
        token = secrets.token_hex(16)
        args = [sys.executable, "-u", "-m", "needle_ompl.viz.server", "--token", token,
                "--parent-pid", str(os.getpid()), "--port", str(int(port))]
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        server = cls(proc, token)
        _LIVE.add(server)
        return server

    @classmethod
    def start(cls, port: int = 0, timeout: float = 15.0) -> ViewerServer:
        """Launch, wait until it answers, and verify it is ours."""
        server = cls.launch(port)
        try:
            server.wait_ready(timeout)
        except BaseException:
            server.stop()
            raise
        return server

    @property
    def web_port(self) -> int:
        return int(self.web_url.rsplit(":", 1)[1].split("/", 1)[0])

    @property
    def zmq_port(self) -> int:
        return int(self.zmq_url.rsplit(":", 1)[1])

    def wait_ready(self, timeout: float = 15.0) -> None:
        """Read the child's ready line and check its identity over HTTP."""
        deadline = time.monotonic() + timeout
        out = self.proc.stdout
        assert out is not None
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0:
                raise ServerError(f"viewer server (pid {self.pid}) not ready after {timeout:g} s")
            ready, _, _ = select.select([out], [], [], min(left, 0.2))
            if ready:
                chunk = os.read(out.fileno(), 4096)
                if not chunk:
                    break
                line += chunk
            elif self.proc.poll() is not None:
                break
        try:
            info = json.loads(line.decode("utf-8", "replace"))
        except json.JSONDecodeError:
            self.proc.wait(timeout=5)
            err = self.proc.stderr.read().decode("utf-8", "replace") if self.proc.stderr else ""
            last = err.strip().splitlines()[-1] if err.strip() else f"exit code {self.proc.returncode}"
            raise ServerError(f"viewer server failed to start: {last}") from None
        if info.get("token") != self.token or info.get("pid") != self.pid:
            raise ServerError("viewer server reported a different identity")
        self.zmq_url, self.web_url = str(info["zmq_url"]), str(info["web_url"])
        if not (self.zmq_url.startswith(f"tcp://{LOOPBACK}:")
                and self.web_url.startswith(f"http://{LOOPBACK}:")):
            raise ServerError(f"viewer server is not on loopback: {self.web_url}, {self.zmq_url}")
        self.verify(timeout=max(1.0, deadline - time.monotonic()))

    def verify(self, timeout: float = 5.0) -> None:
        """Ask the web port who it is; the answer must carry our token and child pid."""
        url = f"http://{LOOPBACK}:{self.web_port}{ID_ROUTE}"
        try:
            with urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310 (loopback)
                ident = json.loads(resp.read())
        except (OSError, ValueError) as exc:
            raise ServerError(f"viewer server at {url} did not answer: {exc}") from None
        if ident.get("token") != self.token or ident.get("pid") != self.pid:
            raise ServerError(f"{url} is served by another process (a stale viewer?)")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        """Kill the child and reap it; safe to call more than once."""
        _LIVE.discard(self)
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()

    def __enter__(self) -> ViewerServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _stop_all() -> None:
    for server in list(_LIVE):
        server.stop()


atexit.register(_stop_all)


class ZmqWindow:
    """The parent's ZMQ client, a drop-in for ``meshcat.visualizer.ViewerWindow``.

    Every request has a timeout (meshcat's window can block forever); a dead or silent server
    raises :class:`ServerError`.
    """

    def __init__(self, zmq_url: str, timeout_ms: int = 10_000) -> None:
        import zmq

        self._zmq = zmq
        self.context = zmq.Context.instance()
        self.socket = self.context.socket(zmq.REQ)
        self.socket.setsockopt(zmq.RCVTIMEO, timeout_ms)
        self.socket.setsockopt(zmq.SNDTIMEO, timeout_ms)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(zmq_url)
        self.zmq_url = zmq_url

    def _recv(self) -> bytes:
        try:
            return self.socket.recv()
        except self._zmq.error.Again:
            raise ServerError(f"viewer server at {self.zmq_url} stopped answering") from None

    def request_web_url(self) -> str:
        self.socket.send(b"url")
        return self._recv().decode("utf-8")

    def send(self, command: Any) -> None:
        import umsgpack

        data = command.lower()
        self.send_packed(data["type"], data.get("path", ""), umsgpack.packb(data))

    def send_packed(self, cmd: str, path: str, packed: bytes) -> None:
        self.socket.send_multipart([cmd.encode("utf-8"), path.encode("utf-8"), packed])
        reply = self._recv()
        if reply != b"ok":
            raise ServerError(f"viewer server refused {cmd} {path}: {reply[:80]!r}")

    def close(self) -> None:
        self.socket.close(linger=0)


# --------------------------------------------------------------------------------------------
# Child side


def _child_main(argv: list[str]) -> int:
    import argparse
    import contextlib
    import ctypes
    import socket

    import tornado.httpserver
    import tornado.ioloop
    import tornado.netutil
    import tornado.web
    import zmq
    from meshcat.servers import zmqserver
    from meshcat.servers.tree import SceneTree
    from zmq.eventloop.zmqstream import ZMQStream

    from .page import SCENE_COMMANDS, apply_command, commands, html_page

    parser = argparse.ArgumentParser(prog="needle_ompl.viz.server")
    parser.add_argument("--token", required=True)
    parser.add_argument("--parent-pid", type=int, required=True)
    parser.add_argument("--port", type=int, default=0)
    args = parser.parse_args(argv)

    # Ctrl-C in a terminal signals the whole process group: the parent handles it and stops
    # this child, which must not die first (the parent would see a crashed server)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):  # die with the parent, even on SIGKILL
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != args.parent_pid:
        return 1

    class IdHandler(tornado.web.RequestHandler):
        def get(self) -> None:
            self.set_header("Content-Type", "application/json")
            self.write(json.dumps({"token": args.token, "pid": os.getpid(), "version": bridge.version}))

    class PageHandler(tornado.web.RequestHandler):
        """The viewer page with the current scene inline (see page.html_page)."""

        def initialize(self, bridge: LoopbackBridge) -> None:
            self.bridge = bridge

        def get(self) -> None:
            self.set_header("Cache-Control", "no-store")
            self.write(html_page(self.bridge.tree, "needle-ompl viewer", self.bridge.version))

    class SceneSocket(zmqserver.WebSocketHandler):
        """meshcat's websocket; a page already holding the current version gets no replay."""

        def open(self) -> None:
            self.bridge.websocket_pool.add(self)
            if self.get_argument("v", None) != str(self.bridge.version):
                self.bridge.send_scene(self)

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        """meshcat's bridge with both sockets on loopback, set_control support, and the
        scene served inline with the page (one synchronous replay instead of one websocket
        message per command, each followed by a redraw)."""

        def __init__(self) -> None:  # noqa: D107 - replaces the parent's binding logic
            self.host = LOOPBACK
            self.version = 0
            self.websocket_pool = set()
            self.app = self.make_app()
            self.ioloop = tornado.ioloop.IOLoop.current()
            sock = self.context.socket(zmq.REP)
            zport = sock.bind_to_random_port(f"tcp://{LOOPBACK}")
            self.zmq_socket, self.zmq_url = sock, f"tcp://{LOOPBACK}:{zport}"
            self.zmq_stream = ZMQStream(sock)
            self.zmq_stream.on_recv(self.handle_zmq)
            sockets = tornado.netutil.bind_sockets(args.port, address=LOOPBACK, family=socket.AF_INET)
            self.http = tornado.httpserver.HTTPServer(self.app)
            self.http.add_sockets(sockets)
            self.fileserver_port = sockets[0].getsockname()[1]
            self.web_url = f"http://{LOOPBACK}:{self.fileserver_port}/static/"
            self.tree = SceneTree()

        def make_app(self) -> tornado.web.Application:
            return tornado.web.Application([
                (r"/static/(?:index\.html)?", PageHandler, {"bridge": self}),
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (ID_ROUTE, IdHandler),
                (r"/", SceneSocket, {"bridge": self}),
            ])

        def close(self) -> None:
            """Close both listening sockets now, while this process runs.

            Left to process exit, the kernel may finish closing a listening socket a few ms
            after the process is already a zombie (under load it was seen to accept a
            connection then), so "server gone" would not yet mean "port closed".
            """
            self.http.stop()
            self.zmq_stream.close(linger=0)
            self.context.term()  # returns once libzmq's I/O thread has closed the ZMQ port

        def send_scene(self, websocket: Any) -> None:
            for _, _, data in commands(self.tree):
                websocket.write_message(data, binary=True)

        def handle_zmq(self, frames: list[bytes]) -> None:
            if frames[0].decode("utf-8", "replace") in SCENE_COMMANDS:
                self.version += 1
            if frames[0] == b"set_control" and len(frames) == 3:
                apply_command(self.tree, "set_control", [], frames[2])
                self.forward_to_websockets(frames)
                self.zmq_socket.send(b"ok")
            else:
                super().handle_zmq(frames)

    try:
        bridge = LoopbackBridge()
    except OSError as exc:
        print(f"cannot listen on {LOOPBACK}:{args.port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(json.dumps({"ready": True, "pid": os.getpid(), "token": args.token,
                      "zmq_url": bridge.zmq_url, "web_url": bridge.web_url}), flush=True)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # nobody reads these pipes any more: never block on them
    os.dup2(devnull, 2)
    loop = tornado.ioloop.IOLoop.current()

    def watch_parent() -> None:
        if os.getppid() != args.parent_pid:
            loop.stop()

    tornado.ioloop.PeriodicCallback(watch_parent, 500).start()
    for sig in (signal.SIGTERM, signal.SIGHUP):
        loop.asyncio_loop.add_signal_handler(sig, loop.stop)
    loop.start()
    bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
