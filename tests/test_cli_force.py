"""`needle-ompl force` through the CLI's entry point (tests/clirun.py): contract fields and bad input."""

from __future__ import annotations

import json

import clirun
import numpy as np
import pytest

from needle_ompl import force
from needle_ompl.params import PRESETS


def run(*args, cwd=None):
    return clirun.run("force", *args, cwd=cwd)


def write(path, obj):
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return path


PATH = {"segments": [{"length": 40, "curvature": 0.02, "bend_angle": 0.3},
                     {"length": 30, "curvature": 0.0, "bend_angle": 0},
                     {"length": 25, "curvature": 0.01, "bend_angle": 2.0}]}


def test_json_contract_with_parameter_file(tmp_path):
    params = {"model": "double", "kappa_max": 0.02, "F_p_rot": 80, "F_p_norot": 170,
              "mu_rot": 0.2, "mu_norot": 0.25, "f_c": 45}
    r = run(write(tmp_path / "p.json", PATH), "--params", write(tmp_path / "m.json", params),
            "--shear-force", 12, "--json", "--profile", tmp_path / "prof.csv")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    np.array([0.02, 0.0, 0.01])
    np.array([40.0, 30.0, 25.0])
    # the last segment (0.5 kappa_max) is duty-cycled: insertion force is the larger track
    n_rot = 80 * np.exp(0.2 * (0.02 * 40 + 0.01 * 25))
    assert out["insertion_force"] > n_rot
    assert out["cost"] > 0 and out["shear_depth"] is not None
    prof = np.loadtxt(tmp_path / "prof.csv", delimiter=",", skiprows=1)
    assert prof[0, 0] == 0 and prof[-1, 0] == pytest.approx(95.0)
    assert prof[0, 1] == pytest.approx(out["insertion_force"])


def test_default_preset_text_output(tmp_path):
    r = run(write(tmp_path / "p.json", PATH))
    assert r.returncode == 0
    want = force.bottleneck_cost([0.02, 0, 0.01], [40, 30, 25], PRESETS["shear-double"])
    assert f"{want:.6g}" in r.stdout


BAD = [
    ("{not json", "not valid JSON"),
    ({"segments": []}, "segments"),
    ({"segments": [{"length": -1, "curvature": 0, "bend_angle": 0}]}, "segments[0].length"),
    ({"segments": [{"length": 1, "curvature": -0.01, "bend_angle": 0}]}, "segments[0].curvature"),
    ({"segments": [{"length": 1, "curvature": 0.5, "bend_angle": 0}]}, "segments[0].curvature"),
    ({"segments": [{"length": "x", "curvature": 0, "bend_angle": 0}]}, "segments[0].length"),
    ({"segments": [{"curvature": 0, "bend_angle": 0}]}, "segments[0].length"),
    ('{"segments": [{"length": NaN, "curvature": 0, "bend_angle": 0}]}', "segments[0].length"),
]


@pytest.mark.parametrize("content,field", BAD)
def test_bad_path_files(tmp_path, content, field):
    r = run(write(tmp_path / "bad.json", content))
    assert r.returncode != 0
    assert r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1
    assert "bad.json" in r.stderr and field in r.stderr


@pytest.mark.parametrize("params,field", [
    ({"model": "single", "kappa_max": 0.02, "F_p": 1, "mu": -1, "f_c": 1}, "mu"),
    ({"model": "single", "kappa_max": 0.02, "F_p": 1, "mu": 0.1}, "f_c"),
    ({"model": "triple", "kappa_max": 0.02}, "model"),
    ({"model": "double", "kappa_max": 0.02, "F_p_rot": 1, "F_p_norot": 1, "mu_rot": 0.1,
      "mu_norot": "a", "f_c": 1}, "mu_norot"),
])
def test_bad_parameter_files(tmp_path, params, field):
    r = run(write(tmp_path / "p.json", PATH), "--params", write(tmp_path / "m.json", params))
    assert r.returncode != 0 and r.stdout == ""
    assert "m.json" in r.stderr and field in r.stderr


def test_unknown_preset_and_missing_file(tmp_path):
    r = run(write(tmp_path / "p.json", PATH), "--params", "no-such-preset")
    assert r.returncode != 0 and r.stdout == "" and "no-such-preset" in r.stderr
    r = run(tmp_path / "missing.json")
    assert r.returncode != 0 and r.stdout == "" and "missing.json" in r.stderr
