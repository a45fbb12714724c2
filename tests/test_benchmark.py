"""Every planner inside ompl.tools.Benchmark; the enriched log converts to SQLite."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_command_writes_database_with_extra_columns(tmp_path):
    r = subprocess.run([sys.executable, "-m", "needle_ompl.cli", "bench", str(ROOT / "scenes/default.yaml"),
                        "--planners", "rgrrt,ompl-rrt,ompl-est,ompl-kpiece", "--runs", "2", "--time", "0.6",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    con = sqlite3.connect(tmp_path / "benchmark.db")
    cols = {row[1] for row in con.execute("PRAGMA table_info(runs)")}
    assert {"max_force", "path_length", "first_solution_time", "improvements", "iterations"} <= cols
    names = dict(con.execute("SELECT id, name FROM plannerConfigs").fetchall())
    assert sorted(names.values()) == sorted(f"control_force-{p}" for p in
                                             ("rgrrt", "ompl-rrt", "ompl-est", "ompl-kpiece"))
    rows = con.execute("SELECT plannerid, solved, max_force, path_length, improvements, iterations "
                       "FROM runs").fetchall()
    assert len(rows) == 8
    for pid, solved, max_force, length, improvements, iterations in rows:
        if solved:
            assert 0 < max_force < 1e3 and 100 < length < 200 and improvements >= 1
        if names[pid].endswith("rgrrt"):
            assert iterations > 0
