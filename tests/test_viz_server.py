"""The viewer's server: loopback only, never a stale server, gone when the command ends.

Real processes and sockets throughout: the server child of needle_ompl.viz.server and the
``needle-ompl view`` command run as subprocesses.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from needle_ompl import scene as scene_mod
from needle_ompl.driver import planning
from needle_ompl.viz import browser
from needle_ompl.viz.server import ID_ROUTE, LOOPBACK, ServerError, ViewerServer

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenes" / "default.yaml"


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory) -> Path:
    plan = planning.plan_to_dict(planning.plan(scene_mod.load(DEFAULT), "force", "rgrrt", 0.5, seed=3))
    plan["scene"]["source"] = str(DEFAULT)
    path = tmp_path_factory.mktemp("server") / "force.json"
    path.write_text(json.dumps(plan))
    return path


@pytest.fixture
def server():
    srv = ViewerServer.start()
    try:
        yield srv
    finally:
        srv.stop()


def non_loopback_addresses() -> list[tuple[int, str]]:
    """(family, address) of this machine's IPv4 and global IPv6 addresses other than loopback."""
    out: set[tuple[int, str]] = set()
    for _, name in socket.if_nameindex():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:  # SIOCGIFADDR
                packed = fcntl.ioctl(s.fileno(), 0x8915, struct.pack("256s", name.encode()[:15]))
            except OSError:
                continue
            out.add((socket.AF_INET, socket.inet_ntoa(packed[20:24])))
    if Path("/proc/net/if_inet6").exists():
        for row in Path("/proc/net/if_inet6").read_text().split():
            if len(row) == 32 and not row.startswith("fe80") and row != "0" * 31 + "1":
                out.add((socket.AF_INET6, socket.inet_ntop(socket.AF_INET6, bytes.fromhex(row))))
    return sorted(a for a in out if not a[1].startswith("127."))


def connects(family: int, address: str, port: int) -> bool:
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.settimeout(3.0)
        try:
            s.connect((address, port))
        except OSError:
            return False
        return True


def listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of TCP sockets listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            addr, hexport = local.split(":")
            if state == "0A" and int(hexport, 16) == port:
                found.append(addr)
    return found


def test_server_listens_on_loopback_only(server):
    others = non_loopback_addresses()
    if not others:
        pytest.skip("this machine has no non-loopback address to try")
    for port in (server.web_port, server.zmq_port):
        assert connects(socket.AF_INET, LOOPBACK, port)
        assert listening(port) == ["0100007F"]  # 127.0.0.1, and nothing on 0.0.0.0 or [::]
        for family, address in others:
            assert not connects(family, address, port), (address, port)
    # control: the same addresses do reach a socket bound to every interface
    for family, any_address in ((socket.AF_INET, "0.0.0.0"), (socket.AF_INET6, "::")):
        wanted = [a for f, a in others if f == family]
        if not wanted:
            continue
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind((any_address, 0))
            probe.listen()
            for address in wanted:
                assert connects(family, address, probe.getsockname()[1]), address


def test_server_answers_with_its_identity(server):
    with urllib.request.urlopen(f"http://{LOOPBACK}:{server.web_port}{ID_ROUTE}", timeout=10) as resp:
        ident = json.loads(resp.read())
    assert ident == {"token": server.token, "pid": server.pid, "version": 0}
    server.verify()


def scene_version(srv: ViewerServer) -> int:
    with urllib.request.urlopen(f"http://{LOOPBACK}:{srv.web_port}{ID_ROUTE}", timeout=10) as resp:
        return int(json.loads(resp.read())["version"])


def websocket_messages(srv: ViewerServer, query: str, quiet: float = 1.0) -> list[bytes]:
    """What a browser's websocket ``ws://.../?QUERY`` receives until ``quiet`` s of silence."""
    import asyncio

    import tornado.websocket

    async def receive() -> list[bytes]:
        ws = await tornado.websocket.websocket_connect(f"ws://{LOOPBACK}:{srv.web_port}/?{query}")
        got = []
        try:
            while (msg := await asyncio.wait_for(ws.read_message(), quiet)) is not None:
                got.append(msg)
        except TimeoutError:
            pass
        ws.close()
        return got

    return asyncio.run(receive())


@pytest.mark.slow
def test_page_carries_the_scene_and_the_websocket_only_what_it_lacks(server):
    import umsgpack

    from needle_ompl.viz.server import ZmqWindow

    client = ZmqWindow(server.zmq_url)
    try:
        for name in ("Grid", "Axes"):
            cmd = {"type": "set_property", "path": f"/{name}", "property": "visible", "value": False}
            client.send_packed("set_property", cmd["path"], umsgpack.packb(cmd))
    finally:
        client.close()
    version = scene_version(server)
    assert version == 2
    with urllib.request.urlopen(server.web_url, timeout=10) as resp:
        page = resp.read().decode()
    assert f"/?v={version}" in page and page.count('"') > 4 and "handle_command_bytearray" in page
    assert websocket_messages(server, f"v={version}") == []  # the page already has it all
    stale = websocket_messages(server, f"v={version - 1}")
    assert [umsgpack.unpackb(m)["path"] for m in stale] == ["/Grid", "/Axes"]
    assert len(websocket_messages(server, "")) == 2  # meshcat's own page: the full replay


@pytest.mark.slow
def test_a_busy_port_is_an_error_never_another_port(server, plan_file):
    with pytest.raises(ServerError, match="cannot listen"):
        ViewerServer.start(port=server.web_port)
    proc = subprocess.run([sys.executable, "-m", "needle_ompl.cli", "view", str(plan_file), "--no-browser",
                           "--hold", "0", "--port", str(server.web_port)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert "--port" in proc.stderr and "cannot listen" in proc.stderr
    server.verify()  # the first server is untouched


def test_a_server_that_is_not_ours_is_refused(server):
    other = ViewerServer.start()
    try:
        other.web_url = server.web_url  # as if a stale server held the port we talk to
        with pytest.raises(ServerError, match="another process"):
            other.verify()
    finally:
        other.stop()
    assert not other.alive()


def process_gone(pid: int, timeout: float = 20.0) -> bool:
    """True once ``pid`` no longer exists or is a zombie (has exited)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


def server_pid(url: str) -> int:
    port = int(url.split(":")[2].split("/")[0])
    with urllib.request.urlopen(f"http://{LOOPBACK}:{port}{ID_ROUTE}", timeout=10) as resp:
        return int(json.loads(resp.read())["pid"])


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "sigkill", "hold"])
@pytest.mark.slow
def test_view_command_takes_its_server_down(plan_file, how):
    extra = ("--hold", "2") if how == "hold" else ()
    proc, url = browser.start_view([plan_file], *extra, timeout=120)
    try:
        pid = server_pid(url)
        port = int(url.split(":")[2].split("/")[0])
        if how == "ctrl-c":  # a terminal's Ctrl-C signals the whole foreground process group
            os.killpg(proc.pid, signal.SIGINT)
        elif how == "sigterm":
            proc.send_signal(signal.SIGTERM)
        elif how == "sigkill":  # no cleanup code runs: the child must notice on its own
            proc.send_signal(signal.SIGKILL)
        code = proc.wait(timeout=60)
        assert code == (-signal.SIGKILL if how == "sigkill" else 0)
        assert process_gone(pid), f"server {pid} still running after {how}"
        assert not connects(socket.AF_INET, LOOPBACK, port)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.slow
def test_plan_view_opens_the_viewer_and_ctrl_c_ends_both():
    proc, url = browser.start_cli(["plan", str(DEFAULT), "--time", "0.3", "--view"], timeout=180)
    try:
        pid = server_pid(url)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)  # (stdout up to the URL was read by start_cli)
        assert proc.returncode == 0, err
        assert b"Traceback" not in err and b"error" not in err
        assert process_gone(pid)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
