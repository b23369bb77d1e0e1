"""The whole perception (stereo + the paper's profile finder) on rendered phantoms with ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from spm.perception.calibration import StereoCalibration
from spm.perception.params import DisparityParams, StereoParams
from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render
from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range

RIG = StereoRigParams()


def pipeline(distance_mm: float = 350.0) -> DissectionPipeline:
    lo, num = disparity_range(RIG.focal_px, RIG.baseline_mm, distance_mm - 60, distance_mm + 70)
    params = BluntDissectionPerceptionParams(stereo=StereoParams(disparity=DisparityParams(min_disparity=lo, num_disparities=num)))
    calib = StereoCalibration.rectified_pinhole(tuple(RIG.image_size_px), RIG.focal_px, RIG.baseline_mm)
    return DissectionPipeline(calib, params, rectify=False)


def target_error_mm(frame, target_mm) -> float:
    return float(np.min(np.linalg.norm(frame.line_mm - np.asarray(target_mm), axis=1)))


@pytest.mark.parametrize("rotation_deg", [0, 30, 60])
def test_target_lies_on_the_true_groove_line(rotation_deg):
    ph = Phantom(PhantomParams(texture="tissue", rotation_deg=rotation_deg, seed=3))
    fr = render(ph, RIG)
    clicked = fr.line_px[[0, -1]] + np.array([[2.0, -2.0], [-2.0, 2.0]])  # the surgeon's clicks, a little off
    located = pipeline().locate(fr.left, fr.right, clicked[0], clicked[1], map_points=False)
    result = located.result
    assert result.status == "ok", result.reason
    assert target_error_mm(fr, result.target["mm"]) < 2.0
    # the profile follows the true line in the image
    profile = np.asarray(result.profile_px)
    d = np.min(np.linalg.norm(profile[:, None, :] - fr.line_px[None, :, :], axis=2), axis=1)
    assert np.median(d) < 1.5


@pytest.mark.parametrize("texture", ["plain"])
def test_feature_poor_surface_is_refused(texture):
    ph = Phantom(PhantomParams(texture=texture, seed=1))
    fr = render(ph, RIG)
    result = pipeline().locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result
    assert result.status == "refused" and result.reason and result.target is None


def test_exposure_is_detected_after_dissections():
    ph = Phantom(PhantomParams(texture="tissue", seed=2))
    pipe = pipeline()
    target_depth = 4.0
    pipe.params.profile.target_depth_mm = target_depth
    fr = render(ph, RIG)
    assert not pipe.locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result.exposed
    s, pts = ph.line_points(spacing_mm=2.0)
    for _ in range(4):
        for p in pts:
            ph.dissect(tuple(p), jaw_open_deg=45.0)
    assert ph.exposure_fraction(target_depth) > 0.95
    fr = render(ph, RIG)
    result = pipe.locate(fr.left, fr.right, fr.line_px[0], fr.line_px[-1], map_points=False).result
    assert result.status == "ok" and result.exposed, (result.reason, result.exposure_fraction)
