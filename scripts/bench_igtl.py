"""Benchmark: OpenIGTLink transport latency on loopback, the project's link beside pyigtl's reader.

    .venv/bin/python scripts/bench_igtl.py [--count 2000] [--interval 0.002] [--out FILE.json]

A TRANSFORM is handed to the socket and timed until the peer has decoded it (CRC checked):

* ``link decoded``: ``Link.send`` (encode + write) until the server link's reader thread has
  decoded it (the message's own monotonic stamp);
* ``link delivered``: the same until ``receive()`` returns it in the consuming thread;
* ``socket floor``: the same bytes written on a plain socket until a thread blocked in a plain
  ``recv()`` has them (no decoding): what waking a reader costs on the machine at the time,
  the floor under the two above;
* ``pyigtl``: the same bytes written on a plain socket until pyigtl's
  ``OpenIGTLinkServer.wait_for_message`` returns them (pyigtl polls every 10 ms), when pyigtl is
  installed (``pip install pyigtl`` or the ``bench`` extra; not a dependency of the project).

One message at a time, ``--interval`` s apart, the same random frames (``--seed``) in each
part. Prints median and p99 in ms (targets: median <= 0.5 ms, p99 <= 2 ms), the load average
(other processes on the machine lengthen every wake-up), and the CRC time of a 4.9 kB POLYDATA
body (300 points, one line).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
import time

import numpy as np
from scipy.spatial.transform import Rotation

from needle_ompl.live.codec import encode
from needle_ompl.live.connection import connect, listen
from needle_ompl.live.crc64 import crc64
from needle_ompl.live.messages import PolyData, Transform


def frames(count: int, seed: int) -> list[np.ndarray]:
    """``count`` random rigid transforms (mm), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(count, random_state=rng).as_matrix()
    out = []
    for R, t in zip(rotations, rng.uniform(-100, 100, (count, 3)), strict=True):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = R, t
        out.append(m)
    return out


def summary(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"n": int(ms.size), "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max())}


def bench_link(matrices: list[np.ndarray], interval: float) -> tuple[dict, dict]:
    decoded, delivered = [], []
    with listen(0) as server, connect("127.0.0.1", server.port) as client:
        assert client.wait_connected(5.0) and server.wait_connected(5.0)
        for i, m in enumerate(matrices):
            message = Transform("NeedleTipToReference", m, float(i + 1))
            t0 = time.monotonic()
            client.send(message)
            got = server.receive(5.0)
            t2 = time.monotonic()
            assert got is not None and got.header.timestamp == i + 1
            decoded.append(got.monotonic - t0)
            delivered.append(t2 - t0)
            time.sleep(interval)
        assert server.stats().skipped == {}
    return summary(decoded), summary(delivered)


def bench_floor(matrices: list[np.ndarray], interval: float) -> dict:
    listener = socket.create_server(("127.0.0.1", 0))
    sender = socket.create_connection(listener.getsockname()[:2])
    receiver, _ = listener.accept()
    listener.close()
    for s in (sender, receiver):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    arrived: list[float] = []
    ready = threading.Event()

    def read() -> None:
        buffered = 0
        while chunk := receiver.recv(1 << 16):
            buffered += len(chunk)
            if buffered >= size:
                buffered -= size
                arrived.append(time.monotonic())
                ready.set()

    data = [encode(Transform("NeedleTipToReference", m, float(i + 1))) for i, m in enumerate(matrices)]
    size = len(data[0])
    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    out = []
    for raw in data:
        ready.clear()
        t0 = time.monotonic()
        sender.sendall(raw)
        assert ready.wait(5.0)
        out.append(arrived[-1] - t0)
        time.sleep(interval)
    sender.close()
    thread.join(5.0)
    receiver.close()
    return summary(out)


def bench_pyigtl(matrices: list[np.ndarray], interval: float) -> dict | None:
    try:
        import pyigtl
    except ImportError:
        return None
    probe = socket.create_server(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    out = []
    try:
        sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        time.sleep(0.2)
        for i, m in enumerate(matrices):
            data = encode(Transform("NeedleTipToReference", m, float(i + 1)))
            t0 = time.monotonic()
            sock.sendall(data)
            got = server.wait_for_message("NeedleTipToReference", timeout=5)
            out.append(time.monotonic() - t0)
            assert got is not None and abs(got.timestamp - (i + 1)) < 1e-6
            time.sleep(interval)
        sock.close()
    finally:
        server.stop()
    return summary(out)


def crc_time(repeat: int = 200) -> dict[str, float]:
    points = np.random.default_rng(0).uniform(-100, 100, (300, 3))  # 4,902 bytes with its line
    body = PolyData("PlannedPath", points, (tuple(range(300)),)).pack_body()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        crc64(body)
        times.append(time.perf_counter() - t)
    return {"bytes": len(body), "median_ms": float(np.median(times) * 1e3)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--interval", type=float, default=0.002, help="s between messages")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args()
    matrices = frames(args.count, args.seed)
    decoded, delivered = bench_link(matrices, args.interval)
    floor = bench_floor(matrices, args.interval)
    theirs = bench_pyigtl(matrices, args.interval)
    crc = crc_time()
    rows = [("link decoded", decoded), ("link delivered", delivered), ("socket floor", floor)]
    rows += [("pyigtl", theirs)] if theirs else []
    for name, s in rows:
        print(f"{name:15s} median {s['median_ms']:7.3f} ms  p99 {s['p99_ms']:7.3f} ms  "
              f"max {s['max_ms']:7.3f} ms  ({s['n']} TRANSFORMs)")
    if theirs is None:
        print("pyigtl          not installed (pip install pyigtl)")
    print(f"CRC-64 of a {crc['bytes']}-byte POLYDATA body: {crc['median_ms']:.3f} ms (median)")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"link_decoded": decoded, "link_delivered": delivered, "socket_floor": floor,
                       "pyigtl": theirs, "crc": crc,
                       "count": args.count, "interval_s": args.interval, "load_average": load}, f, indent=2)


if __name__ == "__main__":
    main()
