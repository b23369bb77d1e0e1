"""The dissection finder on worlds it was not tuned on (issue 13): held-out photo textures, a second
renderer, the paper's other rig; its parts (the line curve, the re-match along the line, the
expected error) on real images; and the calibrated refusal.

Real OpenCV on real renders (the project's ray caster and PyBullet's TinyRenderer) of the
held-out photographs of ``tests/data/photo_textures``; no mocks.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spm.perception.calibration import StereoCalibration
from spm.perception.params import DisparityParams, StereoParams
from spm_builtins.backends.phantom import Phantom, render
from spm_builtins.backends.phantom.photos import HELD_OUT_TEXTURES, TUNE_TEXTURES
from spm_builtins.backends.phantom.rig import PAPER_RIG_650, PAPER_RIG_1200
from spm_builtins.backends.phantom.worlds import phantom_for_rig
from spm_builtins.subtasks.blunt_dissection.curve import fit_line_curve
from spm_builtins.subtasks.blunt_dissection.perception import DissectionPerceptionParams
from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range
from spm_builtins.subtasks.blunt_dissection.refine import refine_along_line
from spm_builtins.subtasks.blunt_dissection.uncertainty import hit_probability


def pipeline(rig, distance_mm: float, **profile) -> DissectionPipeline:
    lo, num = disparity_range(rig.focal_px, rig.baseline_mm, distance_mm - 25, distance_mm + 25)
    params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=DisparityParams(min_disparity=lo, num_disparities=num)),
                                             profile=DissectionPerceptionParams(**profile))
    calib = StereoCalibration.rectified_pinhole(tuple(rig.image_size_px), rig.focal_px, rig.baseline_mm)
    return DissectionPipeline(calib, params, rectify=False)


def distance_to_line_mm(frame, point_mm) -> float:
    return float(np.min(np.linalg.norm(frame.line_mm - np.asarray(point_mm), axis=1)))


def grooved(texture: str, rig, distance_mm: float = 350.0, rotation_deg: float = 20.0, seed: int = 4, bites: int = 3) -> Phantom:
    ph = Phantom(phantom_for_rig(rig, distance_mm, texture=texture, rotation_deg=rotation_deg, seed=seed))
    for s in np.random.default_rng(seed).uniform(0.15, 0.85, bites) * ph.line_length_mm:
        ph.dissect(ph.segment.point(s), jaw_open_deg=40.0)
    return ph


def test_the_tune_and_held_out_textures_are_apart():
    assert not set(TUNE_TEXTURES) & set(HELD_OUT_TEXTURES)
    assert "photo:porcine_opencas" in HELD_OUT_TEXTURES


def locate_held_out(texture: str):
    ph = grooved(texture, PAPER_RIG_650)
    fr = render(ph, PAPER_RIG_650, np.random.default_rng(2))
    clicked = fr.line_px[[0, -1]] + np.array([[3.0, -4.0], [-4.0, 3.0]])  # up to 5 px off
    return fr, pipeline(PAPER_RIG_650, 350.0).locate(fr.left, fr.right, clicked[0], clicked[1], map_points=False).result


def test_a_held_out_photo_at_the_paper_rig_gives_a_target_on_the_line():
    fr, result = locate_held_out("photo:grass")
    assert result.status == "ok", result.reason
    assert distance_to_line_mm(fr, result.target["mm"]) < 2.0
    assert 0 < result.target["expected_error_mm"] < 2.0
    assert result.to_json()["target"]["expected_error_mm"] == result.target["expected_error_mm"]


def test_the_blurred_porcine_photo_is_answered_on_the_line_or_refused_with_the_cause():
    """The laparoscope frame is soft: on the paper's 650 px rig the groove barely stands out of it."""
    fr, result = locate_held_out("photo:porcine_opencas")
    if result.status == "ok":
        assert distance_to_line_mm(fr, result.target["mm"]) < 2.0
    else:
        assert result.target is None and result.reason


def test_pybullet_render_of_a_held_out_photo_gives_a_target_on_the_line():
    pytest.importorskip("pybullet")
    from spm_builtins.backends.pybullet.phantom_render import render_pybullet

    ph = grooved("photo:retina", PAPER_RIG_1200, rotation_deg=40.0)
    fr = render_pybullet(ph, PAPER_RIG_1200, np.random.default_rng(3))
    result = pipeline(PAPER_RIG_1200, 350.0).locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result
    assert result.status == "ok", result.reason
    assert distance_to_line_mm(fr, result.target["mm"]) < 2.0


def test_a_feature_poor_surface_is_refused_and_a_textured_one_is_not():
    """The calibrated refusal: the same groove, the same rig, only the texture differs."""
    outcomes = {}
    for texture in ("plain", "photo:ihc"):
        ph = grooved(texture, PAPER_RIG_650, rotation_deg=60.0, seed=7)
        fr = render(ph, PAPER_RIG_650, np.random.default_rng(7))
        outcomes[texture] = (fr, pipeline(PAPER_RIG_650, 350.0).locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result)
    assert outcomes["plain"][1].status == "refused" and outcomes["plain"][1].target is None
    fr, ok = outcomes["photo:ihc"]
    assert ok.status == "ok", ok.reason
    assert distance_to_line_mm(fr, ok.target["mm"]) < 2.0


def test_a_target_whose_expected_error_is_too_large_is_refused_with_the_reason():
    ph = grooved("tissue", PAPER_RIG_650, seed=5)
    fr = render(ph, PAPER_RIG_650, np.random.default_rng(5))
    strict = pipeline(PAPER_RIG_650, 350.0, max_expected_error_mm=0.05).locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result
    assert strict.status == "refused" and strict.target is None
    assert "too uncertain" in strict.reason and "expected error" in strict.reason


def test_a_too_uncertain_group_gives_way_to_the_next_group_within_the_threshold():
    """try_other_groups: with the threshold just below the first group's expected error, the next
    group in the ranking whose target meets it is taken; without, the same frame is refused."""
    ph = grooved("tissue", PAPER_RIG_650, seed=5)
    fr = render(ph, PAPER_RIG_650, np.random.default_rng(5))
    ends = fr.line_px[0], fr.line_px[-1]
    first = pipeline(PAPER_RIG_650, 350.0).locate(fr.left, fr.right, *ends, map_points=False).result
    assert first.status == "ok" and "uncertain_groups_skipped" not in first.target
    threshold = first.target["expected_error_mm"] - 1e-3
    refused = pipeline(PAPER_RIG_650, 350.0, max_expected_error_mm=threshold, try_other_groups=False).locate(fr.left, fr.right, *ends, map_points=False).result
    assert refused.status == "refused" and "too uncertain" in refused.reason and "other groups" not in refused.reason
    other = pipeline(PAPER_RIG_650, 350.0, max_expected_error_mm=threshold).locate(fr.left, fr.right, *ends, map_points=False).result
    assert other.status == "ok", other.reason
    assert other.target["group"] != first.target["group"] and first.target["group"] in other.target["uncertain_groups_skipped"]
    assert other.target["expected_error_mm"] <= threshold and other.confidence == pytest.approx(hit_probability(other.target["expected_error_mm"], 2.0), abs=1e-3)
    assert distance_to_line_mm(fr, other.target["mm"]) < 2.0
    none = pipeline(PAPER_RIG_650, 350.0, max_expected_error_mm=0.05).locate(fr.left, fr.right, *ends, map_points=False).result
    assert none.status == "refused" and "other groups were too uncertain as well" in none.reason


def test_the_re_match_recovers_a_sub_pixel_shift_of_a_real_photo():
    photo = cv2.imread("tests/data/photo_textures/grass.jpg", cv2.IMREAD_GRAYSCALE).astype(np.float32)
    shift = 3.37
    right = cv2.warpAffine(photo, np.float32([[1, 0, -shift], [0, 1, 0]]), photo.shape[::-1], flags=cv2.INTER_CUBIC)
    pts = np.column_stack([np.linspace(60, 200, 30), np.full(30, 120.0)])
    tangent = np.tile([np.cos(0.5), np.sin(0.5)], (30, 1))
    r = refine_along_line(photo, right, pts, tangent, np.full(30, 3.0))
    ok = np.isfinite(r.disparity_px)
    assert ok.mean() > 0.8
    assert np.median(np.abs(r.disparity_px[ok] - shift)) < 0.05
    assert np.all(r.sigma_px[ok] > 0)


def test_the_re_match_refuses_a_patch_with_no_texture_along_the_line():
    """Stripes along the line, shading across it only: nothing to match along the epipolar line."""
    across = np.tile(np.linspace(0, 200, 200, dtype=np.float32)[:, None], (1, 300))
    noise = np.random.default_rng(0).normal(0, 1.0, across.shape).astype(np.float32)
    pts = np.column_stack([np.linspace(60, 240, 20), np.full(20, 100.0)])
    r = refine_along_line(across + noise, across + noise[:, ::-1], pts, np.tile([1.0, 0.0], (20, 1)), np.full(20, 2.0))
    assert np.isfinite(r.disparity_px).mean() < 0.2


def test_the_line_curve_ignores_outlying_minima():
    s = np.linspace(0, 200, 201)
    truth = 4.0 * ((s - 100) / 100) ** 2 - 2.0
    noisy = truth + np.random.default_rng(1).normal(0, 0.3, s.size)
    noisy[::9] += 12.0  # minima found on the surface beside the groove
    fit = fit_line_curve(s, noisy, np.ones(s.size, bool), degree=3)
    assert fit.fitted and np.max(np.abs(fit.offset_px - truth)) < 0.5
    assert not fit.inlier[::9].any()


def test_hit_probability_is_a_probability_that_falls_with_the_expected_error():
    values = [hit_probability(e, 2.0) for e in (0.1, 0.5, 1.0, 2.0, 4.0)]
    assert all(0.0 <= v <= 1.0 for v in values) and values == sorted(values, reverse=True)
    assert values[0] > 0.999 and values[-1] < 0.3
    assert hit_probability(float("nan"), 2.0) == 0.0
