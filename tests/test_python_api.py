"""The Python API example of docs/python-api.md, run as a user's script in a fresh interpreter.

It must plan with both objectives, evaluate the force profile, write a plan, and exit with
no nanobind leak report, no Python thread besides the main one and no child process.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from needle_ompl import force
from needle_ompl.params import from_dict as params_from_dict
from needle_ompl.path import NeedlePath

ROOT = Path(__file__).resolve().parents[1]

AFTERWARDS = """
import os, threading
children = [c for t in os.listdir("/proc/self/task")
            for c in open(f"/proc/self/task/{t}/children").read().split()]
print("THREADS", threading.active_count(), "CHILDREN", len(children))
"""


def readme_example() -> str:
    text = (ROOT / "docs" / "python-api.md").read_text()
    match = re.search(r"<!-- python-api-example -->\n```python\n(.*?)```", text, re.S)
    assert match, "docs/python-api.md lost its Python API example"
    return match.group(1)


@pytest.mark.slow
def test_readme_example_plans_evaluates_writes_and_exits_clean(tmp_path):
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    script = tmp_path / "example.py"
    script.write_text(readme_example() + AFTERWARDS)
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "leaked" not in proc.stderr and "nanobind" not in proc.stderr, proc.stderr
    assert "THREADS 1 CHILDREN 0" in proc.stdout
    printed = dict(re.findall(r"^(force|length): bottleneck ([\d.]+) mN/mm", proc.stdout, re.M))
    assert set(printed) == {"force", "length"}
    plan = json.loads((tmp_path / "force_plan.json").read_text())
    assert plan["format"] == "needle-ompl/plan" and plan["solved"] and plan["objective"] == "force"
    segs = plan["segments"]
    path = NeedlePath(*([s[k] for s in segs] for k in ("curvature", "bend_angle", "length")))
    model = params_from_dict(plan["force_model"], "plan")
    recomputed = force.bottleneck_cost(path.curvature, path.length, model)
    assert abs(recomputed - plan["max_force"]) <= 1e-9 * plan["max_force"]
    assert abs(float(printed["force"]) - plan["max_force"]) < 1e-3
    assert plan["stats"]["setup_time"] > 0
