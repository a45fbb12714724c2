"""Does a viewer server's port close by the time the server has exited? Counted under load.

    .venv/bin/python scripts/stress_viewer_lifecycle.py [--runs 100] [--hogs 4]

Each run starts ``needle-ompl view PLAN --no-browser``, SIGKILLs it (its server child then exits
on the parent-death signal), and polls /proc until the server is gone (a zombie or reaped),
recording whether a TCP socket was still LISTENing on the server's web port at that moment
(the state in which the lifecycle test once connected to a port whose server had exited).
``--hogs`` busy-loop processes keep both cores loaded meanwhile. Prints the count of such runs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _hog() -> None:
    while True:
        pass


def listening(port: int) -> bool:
    for row in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = row.split()
        if int(f[1].split(":")[1], 16) == port and f[3] == "0A":
            return True
    return False


def gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except OSError:
        return True


def one_run(plan: Path) -> bool:
    """True when the web port still listened once the server had exited."""
    from needle_ompl.viz import browser

    proc, url = browser.start_view([plan], timeout=120)
    try:
        port = int(url.split(":")[2].split("/")[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/needle-ompl/id", timeout=10) as resp:
            pid = int(json.loads(resp.read())["pid"])
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        deadline = time.monotonic() + 20
        while not gone(pid) and time.monotonic() < deadline:
            time.sleep(0.0005)
        return listening(port)
    finally:
        proc.stdout.close()
        proc.stderr.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--hogs", type=int, default=4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        plan = Path(tmp) / "plan.json"
        subprocess.run([sys.executable, "-m", "needle_ompl.cli", "plan", str(ROOT / "scenes/default.yaml"),
                        "--time", "0.3", "--out", str(plan)], check=True, capture_output=True, cwd=tmp)
        hogs = [mp.Process(target=_hog, daemon=True) for _ in range(args.hogs)]
        for h in hogs:
            h.start()
        try:
            lingering = sum(one_run(plan) for _ in range(args.runs))
        finally:
            for h in hogs:
                h.terminate()
    print(f"{lingering}/{args.runs} runs: the web port still listened after its server had exited "
          f"({args.hogs} busy processes beside)")


if __name__ == "__main__":
    main()
