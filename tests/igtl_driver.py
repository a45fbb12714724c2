"""Runs one scenario between a reference OpenIGTLink example program and this project's link.

Meant to run inside a loopback-only network namespace (the example servers listen on every
interface), e.g. ``unshare -n sh -c 'ip link set lo up; exec python igtl_driver.py ...'``.
Prints one JSON object: the example's stdout and stderr and what this side saw.

    igtl_driver.py receive BIN SPEC.json   ReceiveServer: write the messages of SPEC, then close
    igtl_driver.py polydata BIN SPEC.json  PolyDataClient: answer its GET_POLYDATA with SPEC's POLYDATA
    igtl_driver.py tracker BIN N           TrackerServer at 100 fps: read N messages (past its disconnect)
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from needle_ompl.live.codec import encode
from needle_ompl.live.connection import Backoff, connect, listen
from needle_ompl.live.messages import Attribute, PointElement, Points, PolyData, String, Transform

PORT = 18944


def build(spec: dict) -> Transform | String | Points | PolyData:
    kind = spec["type"]
    if kind == "TRANSFORM":
        return Transform(spec["device"], np.array(spec["matrix"]), spec.get("timestamp"))
    if kind == "STRING":
        return String(spec["device"], spec["text"], spec.get("timestamp"))
    if kind == "POINT":
        return Points(spec["device"], tuple(PointElement(p["name"], tuple(p["position"]), p["group"],
                                                         tuple(p["rgba"]), p["radius"], p["owner"])
                                            for p in spec["points"]), spec.get("timestamp"))
    if kind == "POLYDATA":
        return PolyData(spec["device"], np.array(spec["points"]), tuple(map(tuple, spec["lines"])),
                        attributes=tuple(Attribute(a["name"], np.array(a["data"]), a["kind"])
                                         for a in spec["attributes"]))
    raise ValueError(kind)


def finish(proc: subprocess.Popen, **seen: object) -> None:
    if proc.poll() is None:
        proc.terminate()
    out, err = proc.communicate(timeout=10)
    print(json.dumps({"stdout": out, "stderr": err, "returncode": proc.returncode, **seen}))


def dial(port: int, timeout: float) -> socket.socket:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), timeout=timeout)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def receive(binary: str, spec_file: str) -> None:
    """Each spec entry is encoded and written on one socket; ``"corrupt_crc": true`` flips a bit
    of the header's CRC (the reference then must not print that message's content)."""
    specs = json.loads(Path(spec_file).read_text())
    proc = subprocess.Popen([binary, str(PORT)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with dial(PORT, 10.0) as sock:
        for spec in specs:
            raw = bytearray(encode(build(spec)))
            if spec.get("corrupt_crc"):
                raw[57] ^= 0x01
            sock.sendall(raw)
        time.sleep(0.5)  # the server prints as it decodes
    time.sleep(0.2)
    finish(proc)


def polydata(binary: str, spec_file: str, answers: int = 3) -> None:
    message = build(json.loads(Path(spec_file).read_text()))
    server = listen(PORT)
    proc = subprocess.Popen([binary, "127.0.0.1", str(PORT)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    requests = []
    while len(requests) < answers:
        r = server.receive(5.0)
        if r is None:
            break
        requests.append([r.header.type, r.header.device, r.header.body_size])
        server.send(message)
    time.sleep(0.3)
    server.close()
    finish(proc, requests=requests)


def tracker(binary: str, count: int) -> None:
    proc = subprocess.Popen([binary, str(PORT), "100"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    link = connect("127.0.0.1", PORT, backoff=Backoff(0.05, 2.0, 0.5))
    readings = []
    deadline = time.monotonic() + 30.0
    while len(readings) < count and time.monotonic() < deadline:
        r = link.receive(max(0.0, deadline - time.monotonic()))
        if r is not None:
            readings.append({"device": r.header.device, "type": r.header.type,
                             "timestamp": r.header.timestamp, "matrix": r.message.matrix.tolist(),
                             "connection": link.stats().connects})
    stats = link.stats()
    link.close()
    finish(proc, readings=readings, connects=stats.connects, disconnects=stats.disconnects,
           skipped=stats.skipped)


if __name__ == "__main__":
    mode, binary, arg = sys.argv[1:4]
    {"receive": receive, "polydata": polydata}.get(mode, lambda b, a: tracker(b, int(a)))(binary, arg)
