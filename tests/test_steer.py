"""``steer`` driving ``virtual-needle`` over loopback TCP, through the CLI: lockstep equals
``simulate`` of the same seed (every executed segment, the target error and the peak f_perp),
the record replays to the same commands and opens in the viewer; faults (lost tracking, NaN
frames, a jump, a disconnect) hold, reject and reconnect without an unsafe command; Ctrl-C
holds and keeps the record; bad input exits 2 with one line; the registration reader against a
transform written as Slicer writes it."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from needle_ompl.errors import InputError
from needle_ompl.live.registration import LPS, read_registration
from needle_ompl.viz.browser import as_foreground_job

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "needle_ompl.cli"]
NOISE = ["--kappa-sd", "0.15", "--kappa-noise", "0.1", "--phi-sd", "0.05", "--sensor-sd", "0.3"]


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("steer") / "plan.json"
    subprocess.run(
        [
            *CLI,
            "plan",
            str(ROOT / "scenes" / "default.yaml"),
            "--iterations",
            "3000",
            "--seed",
            "1",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return out


def start_virtual_needle(plan: Path, *args: str) -> tuple[subprocess.Popen, int]:
    vn = subprocess.Popen(
        [*CLI, "virtual-needle", str(plan), "--listen", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=as_foreground_job,
    )
    line = vn.stdout.readline()
    m = re.search(r"listening on [\d.]+:(\d+)", line)
    assert m, line + vn.stderr.read()
    return vn, int(m.group(1))


def steer_argv(plan: Path, port: int, out: Path, *options: str) -> list[str]:
    """``needle-ompl steer PLAN --tracker 127.0.0.1:PORT OPTIONS --out OUT`` as a child's argv."""
    return [*CLI, "steer", str(plan), "--tracker", f"127.0.0.1:{port}", *options, "--out", str(out)]


def records(folder: Path) -> dict:
    return json.loads((folder / "results.jsonl").read_text().splitlines()[0])


def messages(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "messages.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_lockstep_steer_equals_simulate_and_replays(plan_file, tmp_path):
    vn, port = start_virtual_needle(
        plan_file, "--lockstep", *NOISE, "--seed", "5", "--out", str(tmp_path / "vn")
    )
    steer = subprocess.run(
        steer_argv(plan_file, port, tmp_path / "st", *NOISE, "--seed", "5", "--tracking-timeout", "10"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert vn.wait(60) == 0, vn.stderr.read()
    assert steer.returncode == 0, steer.stdout + steer.stderr
    assert steer.stdout.startswith("done:")
    subprocess.run(
        [
            *CLI,
            "simulate",
            str(ROOT / "scenes" / "default.yaml"),
            "--plan",
            str(plan_file),
            "--runs",
            "1",
            *NOISE,
            "--seed",
            "5",
            "--workers",
            "1",
            "--out",
            str(tmp_path / "sim"),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    live, sim = records(tmp_path / "vn"), records(tmp_path / "sim")
    assert len(live["segments"]) == len(sim["segments"]) > 10
    diff = max(abs(a[k] - b[k]) for a, b in zip(live["segments"], sim["segments"], strict=True) for k in a)
    assert diff <= 1e-9
    assert abs(live["target_error"] - sim["target_error"]) <= 1e-9
    assert abs(live["peak_force"] - sim["peak_force"]) <= 1e-9
    # every executed point: the truth of both, sampled every 0.5 mm
    assert np.abs(np.array(live["points"]) - np.array(sim["points"])).max() <= 1e-9

    replay = subprocess.run(
        [*CLI, "steer", "--replay", str(tmp_path / "st")], capture_output=True, text=True, timeout=300
    )
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "identical" in replay.stdout
    # the controller's record is a simulation folder: its estimated shaft ends near the true one
    est = records(tmp_path / "st")
    assert est["live"] is True and est["state"]["state"] == "done"
    assert np.linalg.norm(np.array(est["points"][-1]) - np.array(live["points"][-1])) < 2.0
    html = tmp_path / "view.html"
    subprocess.run(
        [*CLI, "view", "--simulation", str(tmp_path / "st"), "--html", str(html)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert html.stat().st_size > 10_000


@pytest.mark.slow
def test_a_tampered_record_does_not_replay(plan_file, tmp_path):
    vn, port = start_virtual_needle(plan_file, "--lockstep", *NOISE, "--seed", "2")
    subprocess.run(
        steer_argv(plan_file, port, tmp_path / "st", *NOISE, "--seed", "2", "--tracking-timeout", "10"),
        check=True,
        capture_output=True,
        timeout=300,
    )
    vn.wait(60)
    lines = (tmp_path / "st" / "messages.jsonl").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if '"event": "observe"' in line and i > len(lines) // 2)
    e = json.loads(lines[k])
    e["reading"][0] += 0.5  # a reading half a millimetre off: the controller answers differently
    lines[k] = json.dumps(e)
    (tmp_path / "st" / "messages.jsonl").write_text("\n".join(lines) + "\n")
    replay = subprocess.run(
        [*CLI, "steer", "--replay", str(tmp_path / "st")], capture_output=True, text=True, timeout=300
    )
    assert replay.returncode == 1
    assert "differs" in replay.stdout


@pytest.mark.slow
def test_faults_hold_reject_and_reconnect_without_an_unsafe_command(plan_file, tmp_path):
    faults = [
        "--speed",
        "25",
        "--drop-after",
        "30",
        "--drop-for",
        "0.6",
        "--nan-rate",
        "0.05",
        "--jump-at",
        "60",
        "--jump",
        "20",
        "--disconnect-at",
        "80",
    ]
    vn, port = start_virtual_needle(plan_file, *NOISE, "--seed", "7", *faults, "--out", str(tmp_path / "vn"))
    steer = subprocess.run(
        steer_argv(plan_file, port, tmp_path / "st", *NOISE, "--seed", "7"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert vn.wait(60) == 0, vn.stderr.read()
    assert steer.returncode == 0, steer.stdout + steer.stderr
    assert "not finite" in steer.stdout and "jump" in steer.stdout
    truth = records(tmp_path / "vn")
    assert truth["target_error"] < 1.0 and not truth["contact"]
    plan = json.loads(plan_file.read_text())
    length = sum(s["length"] for s in plan["segments"])
    log = messages(tmp_path / "st")
    sent = [json.loads(m["text"]) for m in log if m.get("dir") == "out" and m["device"] == "NeedleCommand"]
    assert max(c["depth"] for c in sent) <= length + 10.0 + 1e-9
    holds = [e for e in log if e.get("event") == "hold"]
    assert any("no tip reading" in e["reason"] for e in holds)
    # the robot's own reports: while a hold stands (until the next advance) the depth never grows
    holding, depth_at_hold = False, 0.0
    for m in log:
        if m.get("dir") == "out" and m.get("device") == "NeedleCommand":
            c = json.loads(m["text"])
            holding, depth_at_hold = c["hold"], c["depth"]
        elif holding and m.get("dir") == "in" and m.get("device") == "NeedleState":
            s = json.loads(m["text"])
            if s["state"] == "holding":
                assert s["depth"] <= depth_at_hold + 0.5 + 1e-9  # at most the step under way
    links = [e for e in log if e.get("event") == "link"]
    assert links[0]["connects"] >= 2  # reconnected after the disconnect
    status = [json.loads(m["text"]) for m in log if m.get("dir") == "out" and m["device"] == "NeedleStatus"]
    assert status[-1]["state"] == "done" and status[-1]["rejected"] >= 2


@pytest.mark.slow
def test_ctrl_c_holds_and_keeps_the_record(plan_file, tmp_path):
    vn, port = start_virtual_needle(plan_file, "--speed", "2")
    steer = subprocess.Popen(
        steer_argv(plan_file, port, tmp_path / "st"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=as_foreground_job,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        log = tmp_path / "st" / "messages.jsonl"
        if log.exists() and log.read_text().count('"event": "observe"') >= 3:
            break
        time.sleep(0.2)
    steer.send_signal(signal.SIGINT)
    out, err = steer.communicate(timeout=60)
    vn.send_signal(signal.SIGINT)
    vn.wait(30)
    assert steer.returncode == 130, out + err
    log = messages(tmp_path / "st")
    last = [
        json.loads(m["text"]) for m in log if m.get("dir") == "out" and m.get("device") == "NeedleCommand"
    ][-1]
    assert last["hold"] is True
    rec = records(tmp_path / "st")
    assert rec["state"] == {
        "state": "aborted",
        "reason": "interrupted",
        "holds": rec["state"]["holds"],
        "rejected": {},
    }
    assert 1.0 <= rec["length"] < 119.0


@pytest.mark.parametrize(
    "args, words",
    [
        (["steer", "{plan}"], "--tracker"),
        (["steer", "{plan}", "--tracker", "127.0.0.1:1", "--listen", "5"], "--tracker"),
        (["steer", "{plan}", "--tracker", "nowhere"], "HOST:PORT"),
        (["steer", "{plan}", "--listen", "0", "--registration", "{missing}"], "no such registration file"),
        (["steer", "{plan}", "--listen", "0", "--sensor-sd", "nan"], "--sensor-sd"),
        (["virtual-needle", str(ROOT / "scenes" / "default.yaml"), "--listen", "0"], "not a plan file"),
        (["virtual-needle", "{plan}", "--listen", "0", "--nan-rate", "2"], "--nan-rate"),
        (["steer", "--replay", "{missing}"], "not a steer record"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(plan_file, tmp_path, args, words):
    argv = [a.format(plan=plan_file, missing=tmp_path / "missing") for a in args]
    done = subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and words in done.stderr


def _write_slicer_tfm(path: Path, reference_to_ras: np.ndarray, centre: np.ndarray) -> None:
    """As Slicer saves a linear transform: the from-parent matrix, in LPS, with a centre."""
    F = LPS @ np.linalg.inv(reference_to_ras) @ LPS
    A, offset = F[:3, :3], F[:3, 3]
    t = offset - centre + A @ centre  # ITK: y = A (x - c) + c + t
    path.write_text(
        "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
        f"Parameters: {' '.join(repr(float(v)) for v in [*A.ravel(), *t])}\n"
        f"FixedParameters: {' '.join(repr(float(v)) for v in centre)}\n"
    )


def test_registration_reads_slicer_itk_and_json(tmp_path):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [0.4, -0.2, 1.1]).as_matrix()
    T[:3, 3] = [12.0, -40.5, 7.25]
    _write_slicer_tfm(tmp_path / "reg.tfm", T, np.array([3.0, -2.0, 9.0]))
    got = read_registration(str(tmp_path / "reg.tfm"))
    assert np.abs(got - T).max() < 1e-12
    (tmp_path / "reg.json").write_text(json.dumps({"matrix": T.tolist()}))
    assert np.array_equal(read_registration(str(tmp_path / "reg.json")), T)
    bad = T.copy()
    bad[:3, :3] *= 1.01
    (tmp_path / "scaled.json").write_text(json.dumps(bad.tolist()))
    with pytest.raises(InputError, match="rigid"):
        read_registration(str(tmp_path / "scaled.json"))


@pytest.mark.slow
def test_a_moved_target_is_corrected_toward(plan_file):
    """The target moves 1.5 mm across the insertion at 60 mm: the controller (local correction,
    the simulated needle and sensor) ends near the new target, far from the old one; without
    the move the same run ends near the old one."""
    from needle_ompl.commands.live_options import plan_and_problem
    from needle_ompl.simulation.controller import Controller, Loop
    from needle_ompl.simulation.needle import Uncertainty
    from needle_ompl.simulation.outcome import outcome
    from needle_ompl.simulation.plant import SimulatedNeedle, run_streams
    from needle_ompl.simulation.sensing import as_received

    _, _, problem, path = plan_and_problem(str(plan_file), "force")
    u = Uncertainty(0.1, 0.0, 0.0, 0.1)
    end, R_end = path.frames()[-1]
    moved = problem.scene.target + 1.5 * R_end[:, 0]
    tips = {}
    for move in (False, True):
        streams = run_streams(3)
        needle = SimulatedNeedle(
            problem.scene, path.start_position, path.start_rotation, u, streams.needle, streams.sensor
        )
        ctl = Controller(problem, path, u, Loop(5.0, 0.1, False, True), streams.replanner)
        while (cmd := ctl.command()) is not None:
            needle.execute(cmd)
            ctl.observe(as_received(*needle.read()))
            if move and ctl.depth >= 60.0 and not np.array_equal(ctl.target, moved):
                ctl.move_target(moved)
        executed, _ = outcome(problem, needle.path())
        tips[move] = executed.frames()[-1][0]
    assert np.linalg.norm(tips[False] - problem.scene.target) < 0.5
    assert np.linalg.norm(tips[True] - moved) < 0.5
    assert np.linalg.norm(tips[True] - problem.scene.target) > 1.0


def test_a_step_whose_predicted_shaft_crosses_an_obstacle_is_never_commanded(plan_file, tmp_path):
    """The plan's scene gains a sphere on the plan 8 mm in: steer aborts before the step that
    would enter it (exit 1, the reason, a final hold), and no command reaches the sphere."""
    plan = json.loads(plan_file.read_text())
    start = np.array(plan["start"]["position"])
    direction = np.array(plan["start"]["direction"])
    centre = start + 8.0 * direction
    scene = (ROOT / "scenes" / "default.yaml").read_text()
    x, y, z = (float(v) for v in centre)
    scene += f"  - {{type: sphere, center: [{x!r}, {y!r}, {z!r}], radius: 1.5}}\n"
    (tmp_path / "blocked.yaml").write_text(scene)
    plan["scene"]["source"] = str(tmp_path / "blocked.yaml")
    blocked = tmp_path / "plan.json"
    blocked.write_text(json.dumps(plan))
    vn, port = start_virtual_needle(blocked, "--lockstep")
    steer = subprocess.run(
        steer_argv(blocked, port, tmp_path / "st"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    vn.wait(60)
    assert steer.returncode == 1, steer.stdout + steer.stderr
    assert "crosses an obstacle" in steer.stdout
    log = messages(tmp_path / "st")
    sent = [
        json.loads(m["text"]) for m in log if m.get("dir") == "out" and m.get("device") == "NeedleCommand"
    ]
    assert sent[-1]["hold"] is True
    # the deepest advance stops short of the sphere: its tip (on the straight start) outside it
    deepest = max(c["depth"] for c in sent if not c["hold"])
    assert deepest < 8.0 - 1.5 + 0.5 + 1e-9
    assert records(tmp_path / "st")["state"]["state"] == "aborted"


def test_the_reading_gate_rejects_what_a_needle_cannot_do():
    """Not rigid, older than the last, a jump beyond the advance plus 5 sd of the distance of two
    readings: rejected with the
    reason; a reading the needle can reach: accepted."""
    from needle_ompl.live.reading_gate import ReadingGate

    gate = ReadingGate(np.zeros(3), sensor_sd=0.2)
    ok = np.eye(4)
    ok[:3, 3] = [0.0, 0.0, 0.5]
    assert gate.problem(ok, ok[:3, 3], 10.0, 0.0) is None  # within the start's 2 mm slack
    gate.accept(ok[:3, 3], 10.0)
    scaled = ok.copy()
    scaled[:3, :3] *= 1.01
    mirrored = ok.copy()
    mirrored[0, 0] = -1.0
    nan = ok.copy()
    nan[1, 3] = np.nan
    assert gate.problem(scaled, ok[:3, 3], 11.0, 0.5) == "rotation not orthonormal"
    assert gate.problem(mirrored, ok[:3, 3], 11.0, 0.5) == "rotation determinant not 1"
    assert gate.problem(nan, ok[:3, 3], 11.0, 0.5) == "not finite"
    assert gate.problem(ok, ok[:3, 3], 9.0, 0.5) == "older than the last reading"
    allowed = 0.5 + 5 * np.sqrt(6.0) * 0.2  # the distance of two readings has sd sqrt(6) x 0.2 mm
    far = ok[:3, 3] + [0.0, 0.0, allowed + 0.01]
    assert gate.problem(ok, far, 11.0, 0.5).startswith(f"a jump of {allowed + 0.01:.2f} mm")
    near = ok[:3, 3] + [0.0, 0.0, allowed - 0.01]
    assert gate.problem(ok, near, 11.0, 0.5) is None


def test_malformed_and_unknown_messages_are_skipped_and_counted(plan_file, tmp_path):
    """A TRANSFORM with a flipped CRC bit, one of a device steer does not read, a message of an
    unknown type and a STRING whose body size lies: skipped and counted in the record's link
    statistics, never a crash; the link stays up for the next message."""
    import socket

    from needle_ompl.live.codec import encode
    from needle_ompl.live.header import HEADER_SIZE
    from needle_ompl.live.messages import String, Transform

    steer = subprocess.Popen(
        [*CLI, "steer", str(plan_file), "--listen", "0", "--out", str(tmp_path / "st")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=as_foreground_job,
    )
    port = int(re.search(r":(\d+)", steer.stdout.readline()).group(1))
    bad_crc = bytearray(encode(Transform("NeedleTipToReference", np.eye(4), 1.0)))
    bad_crc[HEADER_SIZE - 1] ^= 0x01  # the last byte of the CRC field
    unknown_device = encode(Transform("SomethingElse", np.eye(4), 1.0))
    unknown_type = bytearray(encode(String("NeedleState", "{}")))
    unknown_type[2:14] = b"NOSUCHTYPE\0\0"
    lying = bytearray(encode(String("NeedleState", "abcdef")))
    lying[HEADER_SIZE + 2 : HEADER_SIZE + 4] = (200).to_bytes(2, "big")  # says 200 bytes of text, holds 6
    with socket.create_connection(("127.0.0.1", port)) as s:
        for raw in (bad_crc, unknown_device, unknown_type, lying):
            s.sendall(bytes(raw))
        time.sleep(1.0)
        steer.send_signal(signal.SIGINT)
        _, err = steer.communicate(timeout=60)
    assert steer.returncode == 130, err
    assert "Traceback" not in err
    link = [e for e in messages(tmp_path / "st") if e.get("event") == "link"][0]
    skipped = link["skipped"]
    assert skipped.get("unknown_device") == 1 and skipped.get("unknown_type") == 1, skipped
    assert skipped.get("crc", 0) >= 1 and sum(skipped.values()) == 4, skipped
