"""Helpers of the tests that run long jobs in a child process and interrupt them."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path


def wait_for_lines(path: Path, n: int, proc: subprocess.Popen, timeout: float = 180) -> None:
    """Wait until ``path`` holds ``n`` lines, failing if ``proc`` ends first or time runs out."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and len(path.read_bytes().splitlines()) >= n:
            return
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {n} lines")
