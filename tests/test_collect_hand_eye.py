"""spm calibrate collect-hand-eye on the real dry-run backend: the tool-tip marker is rendered, found
and triangulated; the pairs give back the scene's camera-to-arm transform; every motion went through
the guarded arm inside the workspace and the arm ends at its safe pose, on success and on failure."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, events, run_spm

from spm.backend import BackendError
from spm.calibration.collect import CollectSettings, collect_hand_eye, find_board, match_corners, triangulate
from spm.calibration.hand_eye import load_hand_eye
from spm.calibration.stereo import Board
from spm.geometry import Pose
from spm.plan.validate import validate_file

WF = ROOT / "workflows" / "cholecystectomy.yaml"


def _workflow(tmp_path: Path, old: str = "", new: str = "") -> Path:
    """A copy of the cholecystectomy workflow (with its lib/) in tmp_path, ``old`` replaced by ``new``."""
    folder = tmp_path / "wf"
    shutil.copytree(ROOT / "workflows" / "lib", folder / "lib")
    text = WF.read_text()
    if old:
        assert old in text
        text = text.replace(old, new)
    path = folder / "cholecystectomy.yaml"
    path.write_text(text)
    return path


def _with_faults(tmp_path: Path, faults: list[dict]) -> Path:
    return _workflow(tmp_path, "      tracking_noise_mm: 0.05\n", f"      tracking_noise_mm: 0.05\n      faults: {json.dumps(faults)}\n")


def _rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(a.T @ b)) - 1.0) / 2.0))))


def _check_guarded_and_safe(rec: Path, arm: str = "psm1") -> list[dict]:
    """Every move_cp of the record was inside the workspace (target and path from the pose measured
    before it), and the arm's last measured pose is its safe pose."""
    wf = validate_file(WF)
    limits = wf.limits[arm]
    evs = events(rec)
    here = limits.safe_state().pose.position
    moves = 0
    for e in evs:
        if e.get("arm") != arm:
            continue
        if e["type"] == "command" and e["command"] == "move_cp":
            target = np.array(e["target"]["position_mm"]) / 1000.0
            assert not limits.point_violations(target), e
            assert not limits.path_violations(here, target), e
            moves += 1
        elif e["type"] == "measured" and "pose" in e:
            here = np.array(e["pose"]["position_mm"]) / 1000.0
    assert moves > 0
    safe = limits.safe_state().pose.position
    assert np.linalg.norm(here - safe) * 1000.0 < 0.5, "the arm did not end at its safe pose"
    return evs


def test_collect_then_hand_eye_recovers_the_scene_transform(tmp_path):
    pairs, he, rec = tmp_path / "pairs.csv", tmp_path / "handeye.yaml", tmp_path / "record"
    res = run_spm("calibrate", "collect-hand-eye", WF, "--arm", "psm1", "--poses", "12", "-o", pairs, "--seed", "3", "--record", rec, "--json")
    assert res.code == 0, res.err
    doc = res.json()
    assert doc["poses_requested"] == 12 and doc["poses_used"] == 12 and doc["skipped"] == [] and doc["safe_pose_reached"] is True
    with pairs.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and {"camera_x_mm", "camera_z_mm", "robot_x_mm", "robot_z_mm"} <= set(rows[0])

    res = run_spm("calibrate", "hand-eye", "--pairs", pairs, "-o", he, "--json")
    assert res.code == 0, res.err
    assert res.json()["n_points"] == 12 and res.json()["outliers"] == []
    R, t = load_hand_eye(he)
    wf = validate_file(WF)
    backend = wf.registry.backend("dry-run").create(wf.setup, wf.backend_options, 0, scene=wf.scene)
    R_true, t_true = backend.hand_eye("psm1", "stereo")
    rot_err, t_err = _rotation_error_deg(R, R_true), float(np.linalg.norm(t - t_true))
    cam = np.array([[float(r[f"camera_{k}_mm"]) for k in "xyz"] for r in rows])
    map_err = float(np.linalg.norm(cam @ R.T + t - (cam @ R_true.T + t_true), axis=1).max())
    print(f"hand-eye from 12 collected poses: rotation error {rot_err:.4f} deg, translation error {t_err:.3f} mm, "
          f"largest mapping error over the poses {map_err:.3f} mm, fit RMS {res.json()['rms_mm']:.3f} mm")
    # measured over seeds 0-19: rotation <= 0.094 deg, translation <= 0.53 mm, mapping <= 0.14 mm
    assert rot_err < 0.5 and t_err < 1.0 and map_err < 0.3

    evs = _check_guarded_and_safe(rec)
    markers = [e for e in evs if e["type"] == "marker"]
    assert len(markers) == 12 and all(e["corners"] == 9 and e["row_mismatch_px"] < 0.2 for e in markers)
    start = next(e for e in evs if e["type"] == "collect_start")
    targets = np.array(start["targets_mm"])
    cam_z = (targets - t_true) @ R_true  # p_camera = R^T (p_base - t): the poses spread over the planned depths
    assert cam_z[:, 2].min() >= start["depth_mm"][0] - 0.01 and cam_z[:, 2].max() <= start["depth_mm"][1] + 0.01
    assert np.ptp(targets, axis=0).min() > 20.0
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["status"] == "succeeded" and summary["poses_used"] == 12


def test_poses_without_a_frame_are_skipped_and_reported(tmp_path):
    wf = _with_faults(tmp_path, [{"kind": "camera_no_frame", "camera": "stereo", "at_command": 2}, {"kind": "camera_no_frame", "camera": "stereo", "at_command": 5}])
    pairs = tmp_path / "pairs.csv"
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "6", "-o", pairs, "--seed", "1")
    assert res.code == 0, res.err
    assert "pose   2/6: skipped: no frame" in res.out and "pose   5/6: skipped: no frame" in res.out
    assert "4 pairs from 6 poses (2 skipped); psm1 back at its safe pose" in res.out
    assert len(pairs.read_text().splitlines()) == 1 + 4


def test_fewer_than_three_good_poses_is_exit_2_and_the_arm_is_safe(tmp_path):
    wf = _with_faults(tmp_path, [{"kind": "camera_no_frame", "camera": "stereo", "at_command": i} for i in range(1, 5)])
    pairs, rec = tmp_path / "pairs.csv", tmp_path / "record"
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "5", "-o", pairs, "--seed", "1", "--record", rec)
    assert res.code == 2
    assert "the marker was found in both views at only 1 of 5 poses; at least 3 are needed" in res.err
    assert "no frame" in res.err and not pairs.exists()
    _check_guarded_and_safe(rec)
    assert json.loads((rec / "summary.json").read_text())["status"] == "failed"


def test_a_backend_fault_safe_stops_the_arm_and_exits_1(tmp_path):
    wf = _with_faults(tmp_path, [{"kind": "move_timeout", "arm": "psm1", "at_command": 3}])
    pairs, rec = tmp_path / "pairs.csv", tmp_path / "record"
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "6", "-o", pairs, "--seed", "1", "--record", rec)
    assert res.code == 1, res.err
    assert "move did not complete" in res.err and "safe-stopped" in res.err and not pairs.exists()
    evs = _check_guarded_and_safe(rec)
    assert any(e["type"] == "safe_stop" and e["arm"] == "psm1" and not e.get("already_safe") for e in evs)


def test_ctrl_c_safe_stops_the_arm():
    wf = validate_file(WF)
    seen: list[dict] = []

    def listener(event: dict) -> None:
        seen.append(event)
        if event["type"] == "marker" and event["pose"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect_hand_eye(wf, CollectSettings("psm1", 8, seed=2), listener=listener)
    kinds = [e["type"] for e in seen]
    assert kinds.count("marker") == 3 and "safe_stop" in kinds and kinds[-1] == "collect_end"
    assert seen[-1]["status"] == "aborted" and seen[-1]["reason"] == "interrupted by the operator"
    last = [e for e in seen if e["type"] == "measured" and e.get("arm") == "psm1" and "pose" in e][-1]
    safe = wf.limits["psm1"].safe_state().pose.position * 1000.0
    assert np.linalg.norm(np.array(last["pose"]["position_mm"]) - safe) < 0.5


def test_sigterm_mid_collection_safe_stops_and_exits_130(tmp_path):
    """The CLI as an operator stops it: SIGTERM (what Ctrl-C becomes for a service) once poses are being collected."""
    import os
    import signal
    import subprocess
    import sys
    import time

    rec, pairs = tmp_path / "record", tmp_path / "pairs.csv"
    command = [sys.executable, "-m", "spm.cli.main", "calibrate", "collect-hand-eye", str(WF), "--arm", "psm1", "--poses", "300", "-o", str(pairs), "--seed", "1",
               "--record", str(rec), "-q"]
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            log = rec / "events.jsonl"
            if log.exists() and '"type": "marker"' in log.read_text():
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted; the arms were safe-stopped" in err and not pairs.exists()
    _check_guarded_and_safe(rec)
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["status"] == "aborted" and summary["reason"] == "interrupted by the operator"


@pytest.mark.parametrize(
    "args, words",
    [
        (["--arm", "ecm", "--poses", "12"], "unknown arm 'ecm' (known: psm1, psm2)"),
        (["--arm", "psm1", "--poses", "2"], "argument --poses: '2': expected a whole number in [3, 1000] poses"),
        (["--arm", "psm1", "--poses", "12", "--camera", "stereo2"], "unknown camera 'stereo2'"),
        (["--arm", "psm1", "--poses", "12", "--board", "1x3"], "argument --board: '1x3': expected inner corners COLSxROWS"),
        (["--arm", "psm1", "--poses", "12", "--square-mm", "0"], "argument --square-mm: '0' must be in [0.1, 1000] mm"),
        (["--arm", "psm1", "--poses", "12", "--depth-mm", "300"], "argument --depth-mm: '300': expected NEAR,FAR"),
        (["--arm", "psm1", "--poses", "12", "--speed-mm-s", "50"], "at most the limit 30 mm/s of psm1"),
    ],
)
def test_bad_input_exits_2_and_nothing_moves(tmp_path, args, words):
    pairs = tmp_path / "pairs.csv"
    res = run_spm("calibrate", "collect-hand-eye", WF, *args, "-o", pairs)
    assert res.code == 2 and words in res.err and "Traceback" not in res.err, res.err
    assert not pairs.exists()


def test_an_invalid_workflow_gives_its_errors_and_exit_2(tmp_path):
    wf = _workflow(tmp_path, "      tracking_noise_mm: 0.05", "      tracking_noise: 0.05")
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "12", "-o", tmp_path / "pairs.csv", "--json")
    assert res.code == 2
    doc = res.json()
    assert doc["valid"] is False and len(doc["errors"]) == 1 and doc["errors"][0]["file"].endswith("cholecystectomy.yaml")
    assert "unknown field 'tracking_noise' (did you mean 'tracking_noise_mm'?)" in doc["errors"][0]["message"]
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "12", "-o", tmp_path / "pairs.csv")
    assert res.code == 2 and "cholecystectomy.yaml:" in res.err and "1 error; nothing was run" in res.err
    assert not (tmp_path / "pairs.csv").exists()


def test_a_safe_pose_outside_the_workspace_is_refused_before_anything_moves(tmp_path):
    wf = _workflow(tmp_path, "      safe_pose: {position_mm: [0, 0, -40], jaw_deg: 0}\n      safe_stop: {jaw: close",
                   "      safe_pose: {position_mm: [0, 0, -10], jaw_deg: 0}\n      safe_stop: {jaw: close")
    res = run_spm("calibrate", "collect-hand-eye", wf, "--arm", "psm1", "--poses", "12", "-o", tmp_path / "pairs.csv")
    assert res.code == 2 and "safe pose must be inside the workspace" in res.err and "insertion 10.0 mm" in res.err, res.err


def test_the_rendered_marker_is_found_where_it_is():
    """The dry-run camera draws the board where the arm is: corners within a fraction of a pixel of
    the projected truth in both views, the triangulated centre within 0.3 mm of the tip."""
    wf = validate_file(WF)
    scene = type(wf.scene).model_validate({**wf.scene.model_dump(), "tool_marker": {"arm": "psm1", "board": [3, 3], "square_mm": 2.5}})
    backend = wf.registry.backend("dry-run").create(wf.setup, wf.backend_options, 0, scene=scene)
    arm, camera = backend.arms["psm1"], backend.cameras["stereo"]
    arm.enable(1.0)
    arm.home(1.0)
    calib = backend.camera_calibration("stereo")
    P1, P2 = np.array(calib.P1), np.array(calib.P2)
    board = Board(3, 3, 2.5)
    errors, centre_errors = [], []
    for target in ([0.0, 0.0, -90.0], [-30.0, -20.0, -70.0], [20.0, 25.0, -100.0], [-50.0, 10.0, -85.0]):
        arm.move_cp(Pose.from_position(np.array(target) / 1000.0), 0.02).wait(30.0)
        frame = camera.get_stereo(2.0)
        truth = frame.meta["tool_marker"]
        assert truth["visible"] == {"left": True, "right": True}
        found = {}
        for view, img in (("left", frame.left), ("right", frame.right)):
            corners = find_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), board)
            assert corners is not None, (target, view)
            gt = np.array(truth[f"corners_{view}_px"])
            errors += np.linalg.norm(corners[:, None] - gt[None], axis=2).min(axis=1).tolist()
            found[view] = corners
        right, mismatch = match_corners(found["left"], found["right"], board)
        assert mismatch < 0.2
        centre = triangulate(P1, P2, found["left"], right).mean(axis=0)
        centre_errors.append(float(np.linalg.norm(centre - np.array(truth["centre_mm"]))))
        tip = backend.scene.mount("psm1").base_to_camera(arm.actual_pose.position * 1000.0)
        assert np.allclose(truth["centre_mm"], tip)
    assert max(errors) < 0.35 and np.mean(errors) < 0.15
    assert max(centre_errors) < 0.3


def test_no_marker_is_drawn_unless_the_scene_asks_and_a_bad_marker_arm_is_refused():
    wf = validate_file(WF)
    plugin = wf.registry.backend("dry-run")
    backend = plugin.create(wf.setup, wf.backend_options, 0, scene=wf.scene)
    frame = backend.cameras["stereo"].get_stereo(2.0)
    assert "tool_marker" not in frame.meta
    assert find_board(cv2.cvtColor(frame.left, cv2.COLOR_BGR2GRAY), Board(3, 3, 2.5)) is None
    scene = type(wf.scene).model_validate({**wf.scene.model_dump(), "tool_marker": {"arm": "ecm"}})
    with pytest.raises(BackendError, match="tool_marker.arm: 'ecm' is not an arm of the setup"):
        plugin.create(wf.setup, wf.backend_options, 0, scene=scene)


def test_tool_marker_can_be_set_in_yaml_and_is_validated(tmp_path):
    ok = _workflow(tmp_path, "  scene:                       # what the simulated camera sees, and where the arms stand\n",
                   "  scene:\n    tool_marker: {arm: psm1, board: [4, 3], square_mm: 2}\n")
    assert run_spm("validate", ok).code == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(ok.read_text().replace("board: [4, 3]", "board: [1, 3]"))
    shutil.copytree(ok.parent / "lib", tmp_path / "lib")
    res = run_spm("validate", bad)
    assert res.code == 2 and "setup.scene.tool_marker.board" in res.err
