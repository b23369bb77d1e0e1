"""Generic stereo perception on real images: Middlebury Cones (ground truth), Open-CAS, Hamlyn."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_spm

from spm.perception.calibration import StereoCalibration, pinhole_q
from spm.perception.confidence import region_confidence
from spm.perception.disparity import compute_disparity, depth_mm, points_mm, warp_consistency
from spm.perception.params import DisparityParams
from spm.perception.rectify import Rectifier

DATA = Path(__file__).parent / "data"
CONES = DATA / "middlebury_cones"
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def cones():
    read = lambda name: cv2.imread(str(CONES / name), cv2.IMREAD_UNCHANGED)
    return read("cones_left_gray.tif"), read("cones_right_gray.tif"), read("cones_disp_left_gt.tif")


def scores(disp, gt):
    valid = gt > 0
    err = np.abs(disp - gt)
    matched = np.isfinite(disp) & valid
    return {
        "bad2_all": float(((err > 2) | ~np.isfinite(disp))[valid].mean()),
        "bad2_matched": float((err[matched] > 2).mean()),
        "mae_matched": float(err[matched].mean()),
        "coverage": float(matched.sum() / valid.sum()),
    }


def test_cones_accuracy_beats_plain_sgbm_measured_in_the_same_run():
    left, right, gt = cones()
    ours = scores(compute_disparity(left, right).disparity, gt)
    plain = cv2.StereoSGBM_create(0, 64, 5, P1=8 * 3 * 25, P2=32 * 3 * 25, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2)
    raw = plain.compute(left, right)
    base = raw.astype(np.float32) / 16
    base[raw < 0] = np.nan
    plain_s = scores(base, gt)
    assert ours["bad2_all"] < plain_s["bad2_all"] - 0.03  # the matched left strip
    assert ours["bad2_matched"] <= plain_s["bad2_matched"]
    assert ours["mae_matched"] <= plain_s["mae_matched"]
    assert ours["mae_matched"] < 0.6 and ours["bad2_matched"] < 0.06


def test_disparity_contract_shape_dtype_nan():
    left, right, _ = cones()
    d = compute_disparity(left, right).disparity
    assert d.shape == left.shape and d.dtype == np.float32
    assert np.isnan(d).any() and np.nanmin(d) >= 0
    colour = cv2.cvtColor(left, cv2.COLOR_GRAY2BGR)
    assert np.allclose(compute_disparity(colour, cv2.cvtColor(right, cv2.COLOR_GRAY2BGR)).disparity, d, equal_nan=True)
    with pytest.raises(ValueError, match="must match"):
        compute_disparity(left, right[:, :-1])


def test_full_lr_check_is_stricter_than_none():
    left, right, gt = cones()
    none = scores(compute_disparity(left, right, DisparityParams(lr_check="none")).disparity, gt)
    full = scores(compute_disparity(left, right, DisparityParams(lr_check="full")).disparity, gt)
    assert full["coverage"] < none["coverage"] and full["bad2_matched"] < none["bad2_matched"]


def test_warp_consistency_removes_the_occluded_pixels():
    # a near square (d = 20) in front of a far plane (d = 5): left of the square, the background
    # pixels the square hides in the right view are occluded
    d = np.full((10, 100), 5.0, np.float32)
    d[:, 50:60] = 20.0
    keep = warp_consistency(d, 1.0)
    hidden = [x for x in range(100) if not keep[0, x]]
    # background x lands at x - 5; the square covers right-view x in [30, 40): background 35..44
    # is hidden; x < 5 lands outside the right image
    assert hidden == list(range(0, 5)) + list(range(35, 45))
    assert keep[0, 50:60].all()


def test_params_validation():
    with pytest.raises(ValueError, match="multiple of 16"):
        DisparityParams(num_disparities=50)
    with pytest.raises(ValueError, match="odd"):
        DisparityParams(block_size=4)


def test_pinhole_q_reprojects_depth():
    f, b, cx, cy = 700.0, 50.0, 319.5, 239.5
    disp = np.full((480, 640), 100.0, np.float32)
    disp[0, 0] = np.nan
    pts = points_mm(disp, pinhole_q(f, b, cx, cy))
    assert np.allclose(pts[240, 320], [(320 - cx) * 350 / f, (240 - cy) * 350 / f, 350.0], atol=1e-3)
    assert np.isnan(pts[0, 0]).all()
    assert np.allclose(depth_mm(disp, f, b)[1:, 1:], 350.0)


def _text_calib(folder: Path, intr: str, dist: str, l2r: str, size) -> StereoCalibration:
    load = lambda name: np.loadtxt(folder / name)
    T = load(l2r)
    return StereoCalibration.from_arrays(size, load(intr.format("left")), load(dist.format("left")), load(intr.format("right")), load(dist.format("right")), T[:3, :3], T[:3, 3])


def test_calibration_yaml_round_trip(tmp_path):
    calib = _text_calib(DATA / "opencas_porcine_stereo", "calib.{}.intrinsics.txt", "calib.{}.distortion.txt", "calib.l2r.txt", (720, 576))
    calib.save(tmp_path / "c.yaml")
    again = StereoCalibration.load(tmp_path / "c.yaml")
    assert again == calib and again.baseline_mm == pytest.approx(4.37, abs=0.05)
    (tmp_path / "bad.yaml").write_text("image_size: [1, 2]\nleft: {K: [[1]]}\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        StereoCalibration.load(tmp_path / "bad.yaml")


def _row_mismatch(a, b):
    """Median |dy| (px) of ORB matches between two images, and their median dx."""
    orb = cv2.ORB_create(2000)
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
    dy = np.array([ka[m.queryIdx].pt[1] - kb[m.trainIdx].pt[1] for m in matches])
    dx = np.array([ka[m.queryIdx].pt[0] - kb[m.trainIdx].pt[0] for m in matches])
    good = np.abs(dy) < 15
    return float(np.median(np.abs(dy[good]))), float(np.median(dx[good]))


def test_rectification_undoes_a_known_camera_rotation():
    """Turn the right camera of the (rectified) Cones pair by a known rotation: the calibration
    that says so must rectify the pair back to aligned rows."""
    left, right, _ = cones()
    h, w = left.shape
    f, cx, cy = 400.0, (w - 1) / 2, (h - 1) / 2
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    rot, _ = cv2.Rodrigues(np.array([0.02, -0.03, 0.015]))
    # a pixel of the rotated camera sees the ray R^T K^-1 p of the original one
    H = K @ rot @ np.linalg.inv(K)
    raw_right = cv2.warpPerspective(right, H, (w, h), flags=cv2.INTER_LINEAR)
    calib = StereoCalibration.from_arrays((w, h), K, np.zeros(5), K, np.zeros(5), rot, rot @ np.array([-50.0, 0, 0]))
    before, _ = _row_mismatch(left, raw_right)
    rl, rr = Rectifier(calib).rectify(left, raw_right)
    after, dx = _row_mismatch(rl, rr)
    assert before > 2.0 and after < 0.5
    assert dx > 0  # x_right = x_left - d with d > 0
    pts = Rectifier(calib).rectify_points(np.array([[cx, cy]]), camera="left")
    assert pts.shape == (1, 2)


def test_feature_poor_and_specular_regions_are_named():
    rng = np.random.default_rng(0)
    plain = np.clip(240 + rng.normal(0, 0.8, (200, 200)), 0, 255).astype(np.uint8)
    d = compute_disparity(plain, np.roll(plain, -8, axis=1)).disparity
    conf = region_confidence(plain, d)
    assert conf.reason and "feature-poor" in conf.reason
    textured = (rng.random((200, 200)) * 255).astype(np.uint8)
    textured = cv2.GaussianBlur(textured, (3, 3), 0)
    shiny = cv2.cvtColor(textured, cv2.COLOR_GRAY2BGR)
    cv2.circle(shiny, (100, 100), 65, (255, 255, 255), -1)
    d2 = compute_disparity(shiny, np.roll(shiny, -8, axis=1)).disparity
    conf2 = region_confidence(shiny, d2)
    assert conf2.reason and "specular" in conf2.reason
    good = region_confidence(textured, compute_disparity(textured, np.roll(textured, -8, axis=1)).disparity)
    assert good.reason is None and good.confidence > 0.5


# ------------------------------------------------------------------ the CLI


def test_cli_disparity_on_cones(tmp_path):
    out, preview = tmp_path / "d.npy", tmp_path / "d.png"
    res = run_spm("disparity", CONES / "cones_left_gray.tif", CONES / "cones_right_gray.tif", "-o", out, "--preview", preview, "--json")
    assert res.code == 0, res.err
    d = np.load(out)
    assert d.shape == (375, 450) and d.dtype == np.float32 and np.isnan(d).any()
    _, _, gt = cones()
    assert scores(d, gt)["mae_matched"] < 0.6
    assert cv2.imread(str(preview)).shape == (375, 450, 3)
    assert res.json()["valid_fraction"] > 0.8


def test_cli_disparity_with_calibration_rectifies(tmp_path):
    folder = DATA / "hamlyn_heart_phantom"
    load = lambda name: np.loadtxt(folder / name)
    T = load("calib.l2r.4x4")
    calib = StereoCalibration.from_arrays(
        (360, 288), load("calib.left.intrinsic.txt"), load("calib.left.distortion.txt"), load("calib.right.intrinsic.txt"), load("calib.right.distortion.txt"),
        T[:3, :3], T[:3, 3],
    )
    calib.save(tmp_path / "calib.yaml")
    res = run_spm(
        "disparity", folder / "f7_dynamic_deint_L_0100.png", folder / "f7_dynamic_deint_R_0100.png", "-o", tmp_path / "h.npy", "--calib",
        tmp_path / "calib.yaml", "--num-disparities", "32", "--json",
    )
    assert res.code == 0, res.err
    assert res.json()["rectified"] is True and np.load(tmp_path / "h.npy").shape == (288, 360)


@pytest.mark.parametrize(
    "args, words",
    [
        (["missing.png", "{R}"], "no such file"),
        (["{TXT}", "{R}"], "not an image"),
        (["{L}", "{SMALL}"], "not a stereo pair"),
        (["{L}", "{R}", "--num-disparities", "50"], "multiple of 16"),
        (["{L}", "{R}", "--calib", "{TXT}"], "calibration file is a mapping"),
    ],
)
def test_cli_disparity_bad_input(tmp_path, args, words):
    (tmp_path / "t.txt").write_text("not an image\n")
    left, right, _ = cones()
    cv2.imwrite(str(tmp_path / "small.png"), right[:100, :100])
    subst = {"{R}": str(CONES / "cones_right_gray.tif"), "{L}": str(CONES / "cones_left_gray.tif"), "{TXT}": str(tmp_path / "t.txt"), "{SMALL}": str(tmp_path / "small.png")}
    res = run_spm("disparity", *[subst.get(a, a) for a in args], "-o", tmp_path / "o.npy")
    assert res.code == 2, res.err
    assert words in res.err and "Traceback" not in res.err
