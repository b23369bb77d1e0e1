"""Stereo and hand-eye calibration: the real OpenCV sample pairs, synthetic round trips, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import SETUP, marked_line, run_spm, workflow

from spm.calibration.hand_eye import register
from spm.calibration.stereo import Board, calibrate_stereo
from spm.perception.calibration import StereoCalibration

BOARD_DIR = Path(__file__).parent / "data" / "chessboard_stereo_opencv"


def test_real_sample_pairs_through_the_cli(tmp_path):
    out, preview = tmp_path / "calib.yaml", tmp_path / "preview"
    res = run_spm("calibrate", "stereo", "--left", f"{BOARD_DIR}/left*.jpg", "--right", f"{BOARD_DIR}/right*.jpg", "--board", "9x6", "--square-mm", "25", "-o", out, "--preview", preview, "--json")
    assert res.code == 0, res.err
    doc = res.json()
    assert doc["rms_px"] <= 0.5 and doc["row_mismatch_px"] <= 0.2 and doc["pairs_used"] == 13
    calib = StereoCalibration.load(out)
    data = yaml.safe_load(out.read_text())
    assert {"image_size", "left", "right", "R", "T_mm", "E", "F", "R1", "R2", "P1", "P2", "Q", "rms_px", "pairs", "board", "date"} <= set(data)
    assert calib.image_size == [640, 480] and len(calib.pairs) == 13 and all(p.used for p in calib.pairs)
    assert len(list(preview.glob("corners_*.png"))) == 26 and len(list(preview.glob("rectified_*.png"))) == 13


def _board_image(square_px: int = 40, cols: int = 9, rows: int = 6) -> np.ndarray:
    img = np.full(((rows + 3) * square_px, (cols + 3) * square_px), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * square_px, (c + 1) * square_px
                img[y : y + square_px, x : x + square_px] = 0
    return img


def test_synthetic_board_views_recover_intrinsics_and_baseline(tmp_path):
    """A board of 20 mm squares seen by a rig of known K and a 60 mm baseline, 12 poses."""
    sq_px, sq_mm = 40, 20.0
    board_img = _board_image(sq_px)
    K = np.array([[700.0, 0, 319.5], [0, 700.0, 239.5], [0, 0, 1]])
    R_lr, _ = cv2.Rodrigues(np.array([0.0, 0.02, 0.0]))
    T_lr = np.array([-60.0, 0.0, 0.0])
    # board pixel (u, v) -> board mm: corner (c, r) at ((c + 2) * sq_px, (r + 2) * sq_px) px is (c, r) * sq_mm
    to_mm = np.array([[sq_mm / sq_px, 0, -2 * sq_mm], [0, sq_mm / sq_px, -2 * sq_mm], [0, 0, 1]])
    rng = np.random.default_rng(0)
    lefts, rights = [], []
    for i in range(12):
        rvec = rng.uniform(-0.35, 0.35, 3)
        R, _ = cv2.Rodrigues(rvec)
        t = np.array([rng.uniform(-90, -40), rng.uniform(-60, -20), rng.uniform(400, 550)])
        for cam, (Rc, Tc), out in (("l", (np.eye(3), np.zeros(3)), lefts), ("r", (R_lr, T_lr), rights)):
            Rb, tb = Rc @ R, Rc @ t + Tc
            H = K @ np.column_stack([Rb[:, 0], Rb[:, 1], tb]) @ to_mm
            img = cv2.warpPerspective(board_img, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=128)
            path = tmp_path / f"{cam}{i:02d}.png"
            cv2.imwrite(str(path), img)
            out.append(path)
    report = calibrate_stereo(lefts, rights, Board(9, 6, sq_mm))
    a = report.calibration.arrays()
    assert report.rms_px < 0.3
    assert a["K1"][0, 0] == pytest.approx(700, rel=0.01) and a["K2"][1, 1] == pytest.approx(700, rel=0.01)
    assert report.calibration.baseline_mm == pytest.approx(60.0, rel=0.01)
    angle = math.degrees(np.linalg.norm(cv2.Rodrigues(a["R"] @ R_lr.T)[0]))
    assert angle < 0.1


def _hand_eye_case(n=100, noise_mm=0.5, seed=1):
    """Points spread over 300 x 200 x 200 mm. The rotation error scales as noise / spread / sqrt(n):
    with 0.5 mm noise per axis, 40 such points gave 0.12-0.18 deg, 100 points about 0.08 deg."""
    rng = np.random.default_rng(seed)
    R, _ = cv2.Rodrigues(np.array([0.3, -1.2, 0.4]))
    t = np.array([120.0, -35.0, 410.0])
    cam = rng.uniform([-150, -100, 250], [150, 100, 450], (n, 3))
    robot = cam @ R.T + t + rng.normal(0, noise_mm, (n, 3))
    return cam, robot, R, t


def test_hand_eye_recovers_a_known_transform_and_rejects_an_outlier():
    angles, offsets = [], []
    for seed in range(5):
        cam, robot, R, t = _hand_eye_case(seed=seed)
        robot[7] += [15.0, 0, 0]
        result = register(cam, robot)
        angles.append(math.degrees(np.linalg.norm(cv2.Rodrigues(result.R @ R.T)[0])))
        offsets.append(np.linalg.norm(result.t_mm - t))
        assert 7 in np.flatnonzero(~result.used) and result.used.sum() >= 95
        assert result.rms_mm < 1.0
    assert np.median(angles) < 0.1 and np.median(offsets) < 0.5


def test_hand_eye_cli_with_metres_and_bad_input(tmp_path):
    cam, robot, R, t = _hand_eye_case(noise_mm=0.2)
    rows = ["camera_x_mm,camera_y_mm,camera_z_mm,robot_x_m,robot_y_m,robot_z_m"] + [",".join(f"{v:.5f}" for v in (*c, *(r / 1000))) for c, r in zip(cam, robot)]
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    res = run_spm("calibrate", "hand-eye", "--pairs", tmp_path / "pairs.csv", "-o", tmp_path / "he.yaml", "--json")
    assert res.code == 0, res.err
    doc = yaml.safe_load((tmp_path / "he.yaml").read_text())
    assert np.allclose(doc["t_mm"], t, atol=0.5) and doc["rms_mm"] < 0.5 and len(doc["residuals_mm"]) == 100
    (tmp_path / "two.csv").write_text("\n".join(rows[:3]) + "\n")
    res = run_spm("calibrate", "hand-eye", "--pairs", tmp_path / "two.csv", "-o", tmp_path / "x.yaml")
    assert res.code == 2 and "at least 3" in res.err
    line = [",".join(str(v) for v in (i, 2 * i, 3 * i, i, i, i)) for i in range(5)]
    (tmp_path / "line.csv").write_text(rows[0] + "\n" + "\n".join(line) + "\n")
    res = run_spm("calibrate", "hand-eye", "--pairs", tmp_path / "line.csv", "-o", tmp_path / "x.yaml")
    assert res.code == 2 and "collinear" in res.err
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    res = run_spm("calibrate", "hand-eye", "--pairs", tmp_path / "bad.csv", "-o", tmp_path / "x.yaml")
    assert res.code == 2 and "missing column camera_x_mm" in res.err


@pytest.mark.parametrize(
    "left, right, words",
    [
        ("nothing*.jpg", "{B}/right*.jpg", "no files match"),
        ("{B}/left0*.jpg", "{B}/right*.jpg", "9 left images but 13 right images"),
        ("{T}/*.jpg", "{B}/right01.jpg", "not an image"),
        ("{B}/left01.jpg", "{B}/right01.jpg", "no 7x4 board found"),
    ],
)
def test_stereo_bad_input(tmp_path, left, right, words):
    (tmp_path / "broken.jpg").write_text("not a jpeg")
    subst = lambda s: s.replace("{B}", str(BOARD_DIR)).replace("{T}", str(tmp_path))
    board = "7x4" if "7x4" in words else "9x6"
    res = run_spm("calibrate", "stereo", "--left", subst(left), "--right", subst(right), "--board", board, "--square-mm", "25", "-o", tmp_path / "c.yaml")
    assert res.code == 2, res.out + res.err
    assert words in res.err and "Traceback" not in res.err


def test_workflow_files_are_checked_by_validate(write, tmp_path):
    body = """
    id: proc
    phases:
      - id: p
        subtasks: [{id: a, performed_by: surgeon}]
    """
    setup = SETUP.replace(
        "    stereo: {image_size_px: [320, 240], focal_px: 400, baseline_mm: 5}",
        "    stereo: {image_size_px: [320, 240], focal_px: 400, baseline_mm: 5, calibration: missing.yaml}  #!",
    )
    text = workflow(body, setup + "  hand_eye: {psm1: he.yaml}\n")
    (tmp_path / "he.yaml").write_text("R: [[1, 0, 0], [0, 1, 0]]\nt_mm: [0, 0, 0]\n")
    res = run_spm("validate", write(text))
    assert res.code == 2
    lines = res.err.splitlines()
    assert any(f":{marked_line(text)}:" in ln and "missing.yaml" in ln and "cannot read" in ln for ln in lines), res.err
    assert any("setup.hand_eye.psm1" in ln and "he.yaml" in ln for ln in lines), res.err
