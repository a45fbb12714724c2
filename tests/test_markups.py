"""Points from 3D Slicer markups files: the reader, the scene command's flags and scene files.

Every markups file here is written by hand as JSON or CSV text (not by the project's own
writer), and the expected RAS point is computed here: (x, y, z)_RAS = (-x, -y, z)_LPS.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from needle_ompl import scene as scene_mod
from needle_ompl.anatomy import markups_points as mp
from needle_ompl.cli import main
from needle_ompl.errors import InputError

SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/" \
         "Schema/markups-schema-v1.0.3.json#"
FCSV_HEADER = ("# Markups fiducial file version = 4.11\n# CoordinateSystem = {system}\n"
               "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n")
ENTRY_RAS = np.array([-102.846, -84.2649, -12.5])
TARGET_RAS = np.array([-65.564, -8.6354, -14.1019])
"""The seed-0 lung phantom's insertion site and target (clear of its obstacles)."""


def lps(p) -> list[float]:
    return [-float(p[0]), -float(p[1]), float(p[2])]


def mrk(*markups: dict) -> str:
    return json.dumps({"@schema": SCHEMA, "markups": list(markups)})


def points(system: str | None, *labelled, kind: str = "Fiducial") -> dict:
    """A markup whose control points are (label, position as written in ``system``)."""
    out = {"type": kind, "controlPoints": [{"id": str(i + 1), "label": label,
                                            "position": [v if isinstance(v, str) else float(v) for v in p]}
                                           for i, (label, p) in enumerate(labelled)]}
    if system is not None:
        out["coordinateSystem"] = system
    return out


def fcsv(system: str, *labelled) -> str:
    rows = [f"vtkMRMLMarkupsFiducialNode_{i},{','.join(repr(float(v)) for v in p)},0,0,0,1,1,1,0,{label},,"
            for i, (label, p) in enumerate(labelled)]
    return FCSV_HEADER.format(system=system) + "\n".join(rows) + "\n"


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------
# One physical point in every format and coordinate system


def same_point_files(folder: Path) -> dict[str, Path]:
    e, t = ENTRY_RAS, TARGET_RAS
    return {
        "lps.mrk.json": write(folder, "lps.mrk.json",
                              mrk(points("LPS", ("entry", lps(e)), ("target", lps(t))))),
        "ras.mrk.json": write(folder, "ras.mrk.json",
                              mrk(points("RAS", ("entry", list(e)), ("target", list(t))))),
        "default.mrk.json": write(folder, "default.mrk.json",
                                  mrk(points(None, ("entry", lps(e)), ("target", lps(t))))),
        "lps.fcsv": write(folder, "lps.fcsv", fcsv("LPS", ("entry", lps(e)), ("target", lps(t)))),
        "one.fcsv": write(folder, "one.fcsv", fcsv("1", ("entry", lps(e)), ("target", lps(t)))),
        "ras.fcsv": write(folder, "ras.fcsv", fcsv("RAS", ("entry", list(e)), ("target", list(t)))),
        "zero.fcsv": write(folder, "zero.fcsv", fcsv("0", ("entry", list(e)), ("target", list(t)))),
    }


def test_one_point_in_lps_and_ras_json_and_fcsv_lands_on_the_same_ras_point(tmp_path):
    for name, path in same_point_files(tmp_path).items():
        assert np.array_equal(mp.resolve(f"{path}#target"), TARGET_RAS), name
        assert np.array_equal(mp.resolve(f"{path}#0"), ENTRY_RAS), name
        insertion, target = mp.insertion_and_target(path)
        assert np.array_equal(insertion, ENTRY_RAS) and np.array_equal(target, TARGET_RAS), name


def test_slicerio_example_fcsv():
    import slicerio

    path = Path(slicerio.__file__).parent / "data" / "F_1.fcsv"
    if not path.is_file():
        pytest.skip("slicerio ships no F_1.fcsv")
    pts = mp.read_points(path)
    assert len(pts) == 12  # rows carry extra columns after associatedNodeID: ignored
    assert pts[1].label == "F_1-2"
    # "8,49.698263286052025,7.03712104018912,-10.2143,...,Different name,..." in LPS
    want = np.array([-49.698263286052025, -7.03712104018912, -10.2143])
    assert np.array_equal(mp.resolve(f"{path}#Different name"), want)
    assert np.array_equal(mp.resolve(f"{path}#3"), want)
    assert np.array_equal(mp.resolve(f"{path}#11"), [-77.41355846390559, 17.021116613493888,
                                                      -10.214302062988281])


# --------------------------------------------------------------------------------------------
# Selection


@pytest.fixture
def mixed(tmp_path) -> Path:
    """A Curve (not a point list), then two point lists: 3 + 1 control points."""
    curve = points("RAS", ("c0", [0.0, 0.0, 0.0]), ("c1", [1.0, 1.0, 1.0]), kind="Curve")
    first = points("LPS", ("F-1", [1.0, 2.0, 3.0]), ("tumour", [4.0, 5.0, 6.0]), ("7", [7.0, 8.0, 9.0]))
    second = points("RAS", ("extra", [10.0, 11.0, 12.0]))
    return write(tmp_path, "mixed.mrk.json", mrk(curve, first, second))


def test_label_and_index_select_over_the_point_lists_in_file_order(mixed):
    assert np.array_equal(mp.resolve(f"{mixed}#tumour"), [-4.0, -5.0, 6.0])
    assert np.array_equal(mp.resolve(f"{mixed}#F-1"), [-1.0, -2.0, 3.0])
    assert np.array_equal(mp.resolve(f"{mixed}#0"), [-1.0, -2.0, 3.0])
    assert np.array_equal(mp.resolve(f"{mixed}#2"), [-7.0, -8.0, 9.0])  # digits: an index
    assert np.array_equal(mp.resolve(f"{mixed}#3"), [10.0, 11.0, 12.0])  # across lists, Curve skipped
    assert np.array_equal(mp.resolve(f"{mixed}#extra"), [10.0, 11.0, 12.0])
    with pytest.raises(InputError, match="no control point labelled 'Tumour'"):  # exact match
        mp.resolve(f"{mixed}#Tumour")
    with pytest.raises(InputError, match="c0"):
        mp.resolve(f"{mixed}#c0")


def test_relative_references_and_a_bare_file(tmp_path):
    (tmp_path / "marks").mkdir()
    write(tmp_path / "marks", "one.mrk.json", mrk(points("RAS", ("only", [1.5, 2.5, 3.5]))))
    assert np.array_equal(mp.resolve("marks/one.mrk.json", tmp_path), [1.5, 2.5, 3.5])
    assert np.array_equal(mp.resolve("marks/one.mrk.json#only", tmp_path), [1.5, 2.5, 3.5])
    hashed = write(tmp_path, "a#b.mrk.json", mrk(points("RAS", ("p", [1.0, 1.0, 1.0]))))
    assert np.array_equal(mp.resolve(str(hashed)), [1.0, 1.0, 1.0])  # an existing file is whole


def test_insertion_and_target_rules(tmp_path):
    f = write(tmp_path, "cased.mrk.json", mrk(points("RAS", ("F-1", [9.0, 9.0, 9.0]),
                                                     (" TARGET ", [1.0, 0, 0]), ("Insertion", [2.0, 0, 0]))))
    assert [list(p) for p in mp.insertion_and_target(f)] == [[2.0, 0, 0], [1.0, 0, 0]]
    f = write(tmp_path, "two.fcsv", fcsv("RAS", ("F-1", [1.0, 2.0, 3.0]), ("F-2", [4.0, 5.0, 6.0])))
    assert [list(p) for p in mp.insertion_and_target(f)] == [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    bad = {
        "three.mrk.json": (mrk(points("RAS", ("a", [0, 0, 0]), ("b", [1, 0, 0]), ("c", [2, 0, 0]))),
                           "exactly two points"),
        "twice.mrk.json": (mrk(points("RAS", ("target", [0, 0, 0]), ("entry", [1, 0, 0]),
                                      ("Target", [2, 0, 0]))), "2 points labelled target"),
        "notarget.mrk.json": (mrk(points("RAS", ("entry", [0, 0, 0]), ("b", [1, 0, 0]))),
                              "no point labelled target"),
        "both.mrk.json": (mrk(points("RAS", ("entry", [0, 0, 0]), ("insertion", [1, 0, 0]),
                                     ("target", [2, 0, 0]))), "2 points labelled insertion or entry"),
    }
    for name, (text, words) in bad.items():
        with pytest.raises(InputError, match=words) as info:
            mp.insertion_and_target(write(tmp_path, name, text))
        assert name in str(info.value)


# --------------------------------------------------------------------------------------------
# The scene command


@pytest.fixture(scope="module")
def phantom(tmp_path_factory) -> Path:
    """The seed-0 lung phantom, written into a folder that does not exist yet."""
    folder = tmp_path_factory.mktemp("phantom") / "new" / "deeper"
    assert main(["scene", "lung-phantom", "--seed", "0", "--out", str(folder)]) == 0
    assert (folder / "scene.yaml").is_file() and (folder / "lung_phantom.nii.gz").is_file()
    return folder


def from_segmentation(phantom: Path, out: Path, *flags: str) -> int:
    return main(["scene", "from-segmentation", str(phantom / "lung_phantom.nii.gz"),
                 "--label-names", str(phantom / "lung_phantom_labels.json"),
                 "--obstacle-labels", "rib,airway,artery,vein,mediastinum", *flags, "--out", str(out)])


@pytest.mark.slow
def test_cli_takes_markups_points_in_any_format(phantom, tmp_path, capsys):
    files = same_point_files(tmp_path)
    runs = [("--insertion", f"{files['lps.mrk.json']}#entry", "--target", f"{files['ras.fcsv']}#1"),
            ("--insertion", ",".join(map(str, ENTRY_RAS)), "--target", f"{files['lps.fcsv']}#target"),
            ("--points", str(files["default.mrk.json"]))]
    for i, flags in enumerate(runs):
        out = tmp_path / f"scene{i}.yaml"
        assert from_segmentation(phantom, out, *flags) == 0, capsys.readouterr().err
        obj = yaml.safe_load(out.read_text())
        assert obj["insertion"]["position"] == ENTRY_RAS.tolist(), flags
        assert obj["target"]["position"] == TARGET_RAS.tolist(), flags
        scene = scene_mod.load(out)
        assert np.array_equal(scene.target, TARGET_RAS)


def one_line(capsys, *words: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


BAD_FILES = [  # (file name, text, selector, words in the message)
    ("text.mrk.json", "not json {", "#0", ["not valid JSON"]),
    ("plain.mrk.json", json.dumps({"points": []}), "#0", ["markups", "no top-level 'markups' list"]),
    ("list.mrk.json", json.dumps([1, 2]), "", ["markups"]),
    ("empty.mrk.json", mrk(points("LPS")), "#0", ["no control points"]),
    ("curve.mrk.json", mrk(points("LPS", ("a", [0, 0, 0]), kind="Curve")), "", ["no control points"]),
    ("label.mrk.json", mrk(points("LPS", ("a", [0, 0, 0]))), "#tumour", ["#tumour", "no control point"]),
    ("shared.mrk.json", mrk(points("LPS", ("a", [0, 0, 0]), ("a", [1, 1, 1]))), "#a",
     ["#a", "ambiguous", "0, 1"]),
    ("range.mrk.json", mrk(points("LPS", ("a", [0, 0, 0]), ("b", [1, 1, 1]))), "#2",
     ["#2", "out of range", "0..1"]),
    ("several.mrk.json", mrk(points("LPS", ("a", [0, 0, 0]), ("b", [1, 1, 1]))), "",
     ["holds 2 control points", "FILE#LABEL"]),
    ("short.mrk.json", mrk(points("LPS", ("a", [0, 0])), ), "#a",
     ["controlPoints[0].position", "3 finite numbers"]),
    ("word.mrk.json", mrk(points("LPS", ("a", [0, "x", 0]))), "#a", ["position", "3 finite numbers"]),
    ("nan.mrk.json", mrk(points("LPS", ("a", [0, float("nan"), 0]))), "#a", ["3 finite numbers"]),
    ("ijk.mrk.json", mrk(points("IJK", ("a", [0, 0, 0]))), "#a",
     ["coordinateSystem", "unknown coordinate system 'IJK'"]),
    ("micro.mrk.json", mrk({**points("LPS", ("a", [0, 0, 0])), "coordinateUnits": "um"}), "#a",
     ["coordinateUnits", "only mm"]),
    ("nan.fcsv", fcsv("LPS", ("a", [0.0, float("nan"), 0.0])), "#a", ["line 4", "3 finite numbers"]),
    ("word.fcsv", FCSV_HEADER.format(system="LPS") + "1,0,zero,0,0,0,0,1,1,1,0,a,,\n", "#a",
     ["line 4", "3 numbers"]),
    ("ijk.fcsv", fcsv("2", ("a", [0.0, 0.0, 0.0])), "#a", ["CoordinateSystem", "unknown coordinate system"]),
    ("old.fcsv", "a,1,2,3,1,1\n", "#a", ["version"]),
    ("far.mrk.json", mrk(points("RAS", ("a", [500.0, 0.0, 0.0]))), "#a",
     ["--target", "#a", "outside the segmentation image"]),
]


@pytest.mark.parametrize("name,text,selector,words", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_markups_exit_2_with_one_line_and_write_nothing(phantom, tmp_path, capsys, name, text,
                                                            selector, words):
    bad = write(tmp_path, name, text)
    out = tmp_path / "scenes" / "s.yaml"
    code = from_segmentation(phantom, out, "--insertion", ",".join(map(str, ENTRY_RAS)),
                             "--target", f"{bad}{selector}")
    assert code == 2
    one_line(capsys, "--target", name, *words)
    assert not out.exists()
    if name != "far.mrk.json":  # refused before the image is opened (which caches its catalogue)
        assert not out.parent.exists()


def test_missing_file_and_flag_rules(phantom, tmp_path, capsys):
    out = tmp_path / "s.yaml"
    entry = ",".join(map(str, ENTRY_RAS))
    missing = str(tmp_path / "no.mrk.json")
    assert from_segmentation(phantom, out, "--insertion", entry, "--target", missing) == 2
    one_line(capsys, "--target", "no.mrk.json", "no such file")
    assert from_segmentation(phantom, out, "--points", str(tmp_path / "no.fcsv")) == 2
    one_line(capsys, "--points", "no.fcsv", "no such file")
    files = same_point_files(tmp_path)
    assert from_segmentation(phantom, out, "--points", str(files["ras.fcsv"]), "--insertion", entry) == 2
    one_line(capsys, "--points", "--insertion")
    assert from_segmentation(phantom, out, "--target", f"{files['ras.fcsv']}#target") == 2
    one_line(capsys, "--insertion", "required")
    assert from_segmentation(phantom, out, "--insertion", "1,2", "--target", "3,4,5") == 2
    one_line(capsys, "--insertion", "expected 3 numbers")
    with pytest.raises(SystemExit) as info:  # argparse: --points excludes --target, --target-structure
        from_segmentation(phantom, out, "--points", str(files["ras.fcsv"]), "--target", "1,2,3")
    assert info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert not out.exists()


def test_points_outside_the_image_name_the_flag_and_the_file(phantom, tmp_path, capsys):
    f = write(tmp_path, "far.fcsv", fcsv("LPS", ("insertion", lps(ENTRY_RAS)), ("target", [0.0, 0.0, 900.0])))
    assert from_segmentation(phantom, tmp_path / "s.yaml", "--points", str(f)) == 2
    one_line(capsys, "--points", "far.fcsv", "outside the segmentation image")
    assert not (tmp_path / "s.yaml").exists()


# --------------------------------------------------------------------------------------------
# Scene files


def test_scene_file_positions_may_name_markups_points(phantom, tmp_path, capsys):
    marks = tmp_path / "marks"
    marks.mkdir()
    write(marks, "plan.mrk.json", mrk(points("LPS", ("entry", lps(ENTRY_RAS)), ("tumour", lps(TARGET_RAS)))))
    obj = yaml.safe_load((phantom / "scene.yaml").read_text())
    for entry in obj["obstacles"]:
        entry["image"] = str(phantom / entry["image"])
        entry["label_names"] = str(phantom / entry["label_names"])
    obj["insertion"]["position"] = "marks/plan.mrk.json#0"
    obj["target"] = {"position": "marks/plan.mrk.json#tumour"}
    obj.pop("bounds")
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(obj))
    scene = scene_mod.load(path)
    assert np.array_equal(scene.insertion, ENTRY_RAS) and np.array_equal(scene.target, TARGET_RAS)
    scene_mod.save(tmp_path / "saved.yaml", scene)
    saved = yaml.safe_load((tmp_path / "saved.yaml").read_text())
    assert saved["insertion"]["position"] == ENTRY_RAS.tolist()
    assert saved["target"]["position"] == TARGET_RAS.tolist()
    obj["target"]["position"] = "marks/plan.mrk.json#nodule"
    path.write_text(yaml.safe_dump(obj))
    assert main(["plan", str(path), "--time", "0.1", "--out", str(tmp_path / "p.json")]) == 2
    one_line(capsys, "scene.yaml", "target.position", "plan.mrk.json", "#nodule")
    assert not (tmp_path / "p.json").exists()


# --------------------------------------------------------------------------------------------
# Output folders are created


def test_file_outputs_create_their_folder_and_refuse_a_file_in_the_way(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "s.yaml"
    assert main(["scene", "random-spheres", "--seed", "1", "--out", str(out)]) == 0
    assert out.is_file()
    capsys.readouterr()
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["scene", "random-spheres", "--seed", "1", "--out", str(blocker / "c" / "s.yaml")]) == 2
    one_line(capsys, "--out", "is not a folder")
    assert main(["scene", "lung-phantom", "--seed", "0", "--out", str(blocker / "dir")]) == 2
    one_line(capsys, "--out", "is not a folder")
