"""The run-data format: round trips, derived fields, and loaders that name the bad field."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from needle_ompl.errors import InputError
from needle_ompl.fitting import gelbench, rundata
from needle_ompl.params import PRESETS

GOOD = {
    "format": "needle-ompl/run", "version": 1, "name": "hand",
    "kappa_max": 0.02, "insertion_speed": 5.0,
    "segments": [{"length": 30.0, "rotation": "rotating"},
                 {"length": 40.0, "rotation": "duty-cycled", "duty_fraction": 0.75,
                  "labelled_curvature": 0.016},
                 {"length": 30.0, "rotation": "non-rotating"}],
    "force": {"time": [0.0, 2.0, 8.0, 16.0], "insertion_force": [100.0, 150.0, 260.0, 420.0]},
    "shear_depth": 78.5,
}


def load(obj, tmp_path, name="r.json"):
    f = tmp_path / name
    f.write_text(json.dumps(obj))
    return rundata.load(f)


def test_minimal_file_and_derived_fields(tmp_path):
    r = load(GOOD, tmp_path)
    np.testing.assert_allclose(r.depth, [0, 10, 40, 80])          # speed * time
    np.testing.assert_allclose(r.curvature(), [0.0, 0.015, 0.02])  # duty * kappa_max
    np.testing.assert_allclose(r.curvature("labelled"), [0.0, 0.016, 0.02])
    np.testing.assert_allclose(r.norot_weight(), [0.0, 0.0, 0.75, 1.0])  # no series: duty average
    assert r.total_length == 100.0 and r.shear_depth == 78.5 and not r.synthetic


def test_rotation_series_gives_instantaneous_state(tmp_path):
    obj = copy.deepcopy(GOOD)
    obj["rotation_velocity"] = {"time": [0.0, 7.0, 9.0], "velocity": [2.0, 0.0, 2.0]}
    r = load(obj, tmp_path)
    np.testing.assert_array_equal(r.rotating_at(np.array([0.0, 6.9, 7.0, 8.0, 9.5])),
                                  [True, True, False, False, True])
    np.testing.assert_allclose(r.norot_weight(), [0.0, 0.0, 1.0, 0.0])


def test_round_trip_of_a_bench_run(tmp_path):
    run = gelbench.generate(PRESETS["shear-double"], 1, 4)[0]
    rundata.save(tmp_path / "x.json", run)
    back = rundata.load(tmp_path / "x.json")
    for name in ("depth", "time", "insertion_force", "rotation_time", "rotation_velocity"):
        np.testing.assert_array_equal(getattr(back, name), getattr(run, name))
    assert back.segments == run.segments and back.shear_depth == run.shear_depth and back.synthetic


def _mutate(path, value):
    obj = copy.deepcopy(GOOD)
    *head, last = path
    target = obj
    for k in head:
        target = target[k]
    if value is KeyError:
        del target[last]
    else:
        target[last] = value
    return obj


BAD = [
    (("format",), "needle-ompl/path", "format"),
    (("format",), KeyError, "format"),
    (("version",), 2, "version"),
    (("kappa_max",), 0.0, "kappa_max"),
    (("insertion_speed",), KeyError, "insertion_speed"),
    (("segments",), [], "segments"),
    (("segments", 0, "length"), -1.0, "segments[0].length"),
    (("segments", 0, "rotation"), "spinning", "segments[0].rotation"),
    (("segments", 1, "duty_fraction"), 1.2, "segments[1].duty_fraction"),
    (("segments", 1, "duty_fraction"), KeyError, "segments[1].duty_fraction"),
    (("segments", 2, "duty_fraction"), 0.5, "segments[2].duty_fraction"),
    (("segments", 0, "curvature"), 0.01, "segments[0].curvature"),
    (("segments", 2, "curvature"), 0.05, "segments[2].curvature"),
    (("segments", 1, "labelled_curvature"), "x", "segments[1].labelled_curvature"),
    (("segments", 0, "lenght"), 3.0, "segments[0].lenght"),
    (("force", "insertion_force"), [1.0, 2.0], "force.time"),
    (("force", "time"), [0.0, 3.0, 2.0, 4.0], "force.time[2]"),
    (("force", "time"), [0.0, 2.0, 8.0, 40.0], "force.depth[3]"),
    (("force", "time"), KeyError, "force.depth"),
    (("force", "insertion_force"), [1.0, None, 2.0, 3.0], "force.insertion_force[1]"),
    (("shear_depth",), 120.0, "shear_depth"),
    (("shear_depth",), "deep", "shear_depth"),
    (("rotation_velocity",), {"time": [0.0, 1.0], "velocity": [2.0]}, "rotation_velocity.velocity"),
    (("synthetic",), "yes", "synthetic"),
    (("extra",), 1, "extra"),
]


@pytest.mark.parametrize(("path", "value", "field"), BAD)
def test_bad_files_name_the_field(tmp_path, path, value, field):
    with pytest.raises(InputError) as exc:
        load(_mutate(path, value), tmp_path)
    assert exc.value.field == field
    assert str(tmp_path / "r.json") in str(exc.value)


def test_folder_loading_skips_the_manifest_and_rejects_duplicates(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(GOOD))
    (tmp_path / "bench-manifest.json").write_text(json.dumps({"format": rundata.MANIFEST_FORMAT}))
    (tmp_path / "notes.txt").write_text("ignored")
    runs = rundata.load_runs([tmp_path])
    assert [r.name for r in runs] == ["hand"]
    (tmp_path / "b.json").write_text(json.dumps(GOOD))
    with pytest.raises(InputError, match="name"):
        rundata.load_runs([tmp_path])
    with pytest.raises(InputError, match="no such file"):
        rundata.load_runs([tmp_path / "missing"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no needle-ompl/run files"):
        rundata.load_runs([empty])


def test_kappa_max_must_agree(tmp_path):
    a = load(GOOD, tmp_path, "a.json")
    b = load({**GOOD, "name": "other", "kappa_max": 0.03}, tmp_path, "b.json")
    assert rundata.common_kappa_max([a, a]) == 0.02
    with pytest.raises(InputError, match="kappa_max"):
        rundata.common_kappa_max([a, b])
