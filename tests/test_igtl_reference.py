"""The OpenIGTLink link against the protocol's reference implementation: Debian's
libopenigtlink (1.11) and its example programs, built here with the system compiler.

* ReceiveServer decodes the project's TRANSFORM, STRING and POINT messages to the values sent
  (it prints a TRANSFORM only when its own CRC check passes, so a printed matrix also checks
  the CRC; a message with a flipped CRC bit must not be printed);
* PolyDataClient asks GET_POLYDATA and reads the project's POLYDATA ``PlannedPath``: its
  points, its line cell and its point scalar;
* TrackerServer drives ``steer``: its circling "tracker" is not a needle, so every reading is
  rejected and nothing advances;
* TrackerServer's 100-message stream is read by the project's client, which reconnects when the
  server drops it and reads on: each reading is compared to the matrix the server printed as it
  sent it, and to the motion it follows (rotations orthonormal, translation
  (50 cos phi, 50 sin phi, 50 cos phi) with phi += 0.2 rad per message).

The example servers listen on every interface, so each scenario runs inside a network namespace
that has only loopback (``unshare -n``, as root), never on the machine's other interfaces.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from needle_ompl.viz.browser import as_foreground_job

EXAMPLES = Path("/usr/share/doc/openigtlink-examples/examples")
HEADERS = Path("/usr/include/openigtlink")
DRIVER = Path(__file__).with_name("igtl_driver.py")
PROGRAMS = {"ReceiveServer": "Receiver", "PolyDataClient": "PolyData", "TrackerServer": "Tracker"}
DIGITS6 = 5.01e-6  # relative error of a value printed with 6 significant digits


def _missing() -> str | None:
    if not HEADERS.is_dir():
        return "Debian's libopenigtlink-dev is not installed (apt-get install libopenigtlink-dev)"
    if not EXAMPLES.is_dir():
        return "Debian's openigtlink-examples is not installed (apt-get install openigtlink-examples)"
    for tool in ("g++", "unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not on PATH"
    if subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        return "cannot make a loopback-only network namespace (unshare -n needs root)"
    return None


@pytest.fixture(scope="session")
def programs(tmp_path_factory) -> dict[str, Path]:
    reason = _missing()
    if reason:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("igtl_examples")
    jobs = {name: subprocess.Popen(["g++", f"-I{HEADERS}", str(EXAMPLES / folder / f"{name}.cxx"),
                                    "-lOpenIGTLink", "-o", str(out / name)],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for name, folder in PROGRAMS.items()}
    for name, job in jobs.items():
        log, _ = job.communicate(timeout=300)
        assert job.returncode == 0, f"building {name}: {log}"
    return {name: out / name for name in PROGRAMS}


def run_driver(mode: str, *args: str) -> dict:
    """One driver scenario inside a fresh loopback-only network namespace."""
    cmd = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$0" "$@"', sys.executable,
           str(DRIVER), mode, *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def numbers(text: str) -> list[float]:
    return [float(v) for v in re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?", text)]


def printed_matrices(stdout: str) -> list[np.ndarray]:
    """igtl::PrintMatrix blocks: ``=============``, 4 rows ``a, b, c, d``, ``=============``."""
    blocks = re.findall(r"=============\n((?:.*\n){4})=============", stdout)
    return [np.array([numbers(row) for row in block.strip().split("\n")]) for block in blocks]


def assert_printed(printed, sent) -> None:
    sent = np.asarray(sent, dtype=np.float32).astype(float)
    assert np.allclose(printed, sent, rtol=DIGITS6, atol=1e-30), (printed, sent)


def rigid(seed: int, scale: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-scale, scale, 3)
    return m


def test_receive_server_decodes_transform_string_and_point(programs, tmp_path):
    first, corrupt, last = rigid(11, 150.0), rigid(12, 150.0), rigid(13, 2000.0)
    points = [{"name": "Target", "group": "Target", "rgba": [255, 64, 0, 200],
               "position": [12.345678, -98.765432, 150.5], "radius": 2.75, "owner": "Scene"},
              {"name": "Entry", "group": "Landmark", "rgba": [0, 0, 255, 255],
               "position": [-0.015625, 3.0, -40.25], "radius": 0.0, "owner": ""}]
    command = '{"seq": 7, "depth": 42.125, "bevel": 1.5707963, "hold": false}'
    spec = [{"type": "TRANSFORM", "device": "NeedleTipToReference", "matrix": first.tolist(),
             "timestamp": 1700000000.123456789},
            {"type": "TRANSFORM", "device": "Broken", "matrix": corrupt.tolist(), "corrupt_crc": True},
            {"type": "TRANSFORM", "device": "PredictedTipToRAS", "matrix": last.tolist()},
            {"type": "STRING", "device": "NeedleCommand", "text": command},
            {"type": "STRING", "device": "NeedleStatus", "text": "Tiefe 3 mm, Fehler 0.2 µm"},
            {"type": "POINT", "device": "TargetToRAS", "points": points}]
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    seen = run_driver("receive", str(programs["ReceiveServer"]), str(tmp_path / "spec.json"))
    err = seen["stderr"]

    matrices = printed_matrices(seen["stdout"])
    assert len(matrices) == 2  # the corrupted message failed the reference's CRC check
    assert_printed(matrices[0], first)
    assert_printed(matrices[1], last)
    assert err.count("Receiving TRANSFORM data type.") == 3

    stamp = re.search(r"Time stamp: (\d+)\.(\d{9})", err)
    sent_ns = (spec[0]["timestamp"] - 1700000000) * 1e9  # 123456716.5: the float64 nearest .123456789
    assert int(stamp[1]) == 1700000000 and abs(int(stamp[2]) - sent_ns) < 10  # its fraction-to-ns rounds

    assert f"Encoding: 3; String: {command}\n" in err
    assert "Encoding: 106; String: Tiefe 3 mm, Fehler 0.2 µm\n" in err

    elements = re.findall(r"Element #(\d+) =+\n Name {6}: (.*)\n GroupName : (.*)\n RGBA {6}: \((.*)\)\n"
                          r" Position  : \((.*)\)\n Radius {4}: (.*)\n Owner {5}: (.*)\n", err)
    assert len(elements) == 2
    for i, (index, name, group, rgba, position, radius, owner), p in zip(range(2), elements, points,
                                                                         strict=True):
        assert int(index) == i and (name, group, owner) == (p["name"], p["group"], p["owner"])
        assert numbers(rgba) == p["rgba"]
        assert np.allclose(numbers(position), np.float32(p["position"]), rtol=0, atol=5.1e-7)
        assert abs(float(radius) - p["radius"]) <= 5e-7


def test_polydata_client_reads_the_planned_path(programs, tmp_path):
    s = np.linspace(0.0, 60.0, 9)
    kappa = 0.01
    path = np.stack([(1 - np.cos(kappa * s)) / kappa, 0.1 * s, np.sin(kappa * s) / kappa], axis=1)
    path += [10.5, -20.25, 3.0]
    spec = {"type": "POLYDATA", "device": "PlannedPath", "points": path.tolist(),
            "lines": [list(range(len(s)))], "attributes": [{"name": "Depth", "kind": 0, "data": s.tolist()}]}
    (tmp_path / "path.json").write_text(json.dumps(spec))
    seen = run_driver("polydata", str(programs["PolyDataClient"]), str(tmp_path / "path.json"))
    assert seen["requests"] == [["GET_POLYDATA", "Client", 0]] * 3
    dumps = seen["stderr"].split("Receiving POLYDATA data type.")[1:]
    assert len(dumps) == 3 and dumps[0].strip() == dumps[1].strip()
    dump = dumps[0]
    got = {int(i): numbers(v) for i, v in re.findall(r"point\[(\d+)\] = \((.*)\)", dump)}
    assert sorted(got) == list(range(len(s)))
    assert_printed(np.array([got[i] for i in range(len(s))]), path)
    lines = dump.split("------ Lines ------")[1].split("------ Polygons ------")[0]
    cells = re.findall(r"cell\[(\d+)\] = \((.*)\)", lines)
    assert len(cells) == 1 and numbers(cells[0][1]) == [0, *range(len(s))]  # the reference prints i0 twice
    assert re.search(r"------ Vertices ------\n  ------ Lines", dump)  # no vertex cells
    assert "Name = Depth\n  Type = POINT_SCALAR\n" in dump
    data = {int(j): numbers(v) for j, v in re.findall(r"data\[(\d+)\] = \((.*)\)", dump)}
    assert_printed(np.array([data[j] for j in range(len(s))]).ravel(), s)


def tracker_motion(count: int) -> tuple[np.ndarray, np.ndarray]:
    """TrackerServer's GetRandomTestMatrix replayed: float32 angles phi += 0.2, theta += 0.1;
    translation 50 (cos phi, sin phi, cos phi); rotation of the normalised quaternion
    (x, y, z, w) = (0, 0.667 cos theta, 0.577, 0.667 sin theta)."""
    phi = theta = np.float32(0.0)
    t, R = [], []
    for _ in range(count):
        x, y = np.float32(50.0 * math.cos(phi)), np.float32(50.0 * math.sin(phi))
        t.append([x, y, x])
        c, s = 0.6666666666 * math.cos(theta), 0.6666666666 * math.sin(theta)
        q = np.float32([0.0, c, 0.577350269189626, s])
        R.append(Rotation.from_quat(q.astype(float)).as_matrix())
        phi, theta = np.float32(float(phi) + 0.2), np.float32(float(theta) + 0.1)
    return np.array(t, dtype=float), np.array(R)


def test_our_client_reads_the_tracker_server_past_its_disconnect(programs):
    count = 130
    seen = run_driver("tracker", str(programs["TrackerServer"]), str(count))
    readings = seen["readings"]
    assert len(readings) == count and seen["skipped"] == {}
    assert seen["connects"] >= 2 and seen["disconnects"] >= 1
    assert [r["connection"] for r in readings[:100]] == [1] * 100  # 100 messages per connection
    assert all(r["connection"] >= 2 for r in readings[100:])
    assert {(r["device"], r["type"]) for r in readings} == {("Tracker", "TRANSFORM")}

    matrices = np.array([r["matrix"] for r in readings])
    printed = printed_matrices(seen["stdout"])
    assert len(printed) >= count
    for ours, theirs in zip(matrices, printed[:count], strict=True):
        assert np.allclose(ours, theirs, rtol=DIGITS6, atol=5e-7)

    R, t = matrices[:, :3, :3], matrices[:, :3, 3]
    assert np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() < 1e-5
    assert np.abs(np.linalg.det(R) - 1.0).max() < 1e-5
    assert np.allclose(matrices[:, 3], [0, 0, 0, 1])
    expected_t, expected_R = tracker_motion(count)  # the motion goes on across the reconnection
    assert np.abs(t - expected_t).max() < 1e-5  # one float32 step at 50 mm is 3.8e-6
    assert np.abs(R - expected_R).max() < 2e-6


@pytest.mark.slow
def test_the_tracker_server_drives_steer_and_nothing_advances(programs, tmp_path):
    """The reference TrackerServer's circling 'tracker' (50 mm around its origin) as the tip:
    every reading is rejected (a jump from the insertion point), steer holds, never commands an
    advance, and on Ctrl-C exits 130 with its record; nothing crashes."""
    root = Path(__file__).resolve().parents[1]
    plan = tmp_path / "plan.json"
    subprocess.run([sys.executable, "-m", "needle_ompl.cli", "plan", str(root / "scenes" / "default.yaml"),
                    "--iterations", "2000", "--out", str(plan)], check=True, capture_output=True, timeout=300)
    out = tmp_path / "run"
    script = (f'ip link set lo up && "{programs["TrackerServer"]}" 18944 20 >/dev/null 2>&1 & sleep 0.5; '
              f'timeout --preserve-status -s INT 6 "{sys.executable}" -m needle_ompl.cli steer "{plan}" '
              f'--tracker 127.0.0.1:18944 --tip-device Tracker --out "{out}"; echo "exit $?"; '
              'kill %1 2>/dev/null; true')
    done = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=120,
                          preexec_fn=as_foreground_job)  # Ctrl-C reaches steer even under a background job
    assert "Traceback" not in done.stderr, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "exit 130", done.stdout + done.stderr
    log = [json.loads(line) for line in (out / "messages.jsonl").read_text().splitlines()]
    readings = [m for m in log if m.get("dir") == "in" and m.get("device") == "Tracker"]
    assert len(readings) >= 20
    assert all(abs(np.linalg.det(np.array(m["matrix"])[:3, :3]) - 1.0) < 1e-3 for m in readings)
    rejected = [e for e in log if e.get("event") == "rejected"]
    assert len(rejected) == len(readings) and all("jump" in e["reason"] for e in rejected)
    commands = [json.loads(m["text"]) for m in log
                if m.get("dir") == "out" and m.get("device") == "NeedleCommand"]
    assert commands and all(c["hold"] and c["depth"] == 0.0 for c in commands)
    record = json.loads((out / "results.jsonl").read_text())
    assert record["state"]["reason"] == "interrupted" and record["length"] == 0.0
