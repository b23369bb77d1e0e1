"""The blunt-dissection phantom and its stereo renderer: ground truth consistent with the images,
with itself and with OpenCV's conventions; dissection progress; textures; parameter validation."""

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRenderer, StereoRigParams, camera_matrix, project, q_matrix, render
from spm_builtins.backends.phantom.shading import shade_block, shaded_maps

RIG = StereoRigParams()


@pytest.fixture(scope="module")
def dissected():
    """Tissue, rotated and tilted, with a deep stretch of groove (steep walls: occlusions)."""
    ph = Phantom(PhantomParams(texture="tissue", rotation_deg=25, tilt_deg=12, seed=3))
    for s in np.arange(5.0, 30.0, 3.0):
        for _ in range(3):
            ph.dissect(ph.segment.point(s), jaw_open_deg=45)
    return ph, render(ph, RIG)


@pytest.fixture(scope="module")
def narrow():
    """A narrow, deep groove across the baseline, left of centre: its +x wall (steeper than the
    right camera's rays) is hidden from the right camera."""
    ph = Phantom(PhantomParams(texture="tissue", line={"start_mm": [-30, -30], "end_mm": [-30, 30]}, groove_depth_mm=6, groove_width_mm=3, seed=1))
    return ph, render(ph, RIG)


def warp_right_to_left(frame):
    h, w = frame.disparity_px.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    valid = np.isfinite(frame.disparity_px)
    map_x = np.where(valid, xs - frame.disparity_px, -10).astype(np.float32)
    return cv2.remap(frame.right, map_x, ys, cv2.INTER_LINEAR), valid


def test_right_image_warped_by_true_disparity_reproduces_left(dissected):
    ph, fr = dissected
    warped, valid = warp_right_to_left(fr)
    core = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert core.mean() > 0.15
    diff = np.abs(warped.astype(np.float32) - fr.left.astype(np.float32)).mean(axis=2)
    assert diff[core].mean() < 4.0
    # inside the groove too (where the depth differs from the plane), not only on the flat part
    plane_z = ph.pose.to_camera(np.column_stack([fr.uv_mm[core], np.zeros(core.sum())]))[:, 2]
    in_groove = fr.depth_mm[core] - plane_z > 1.0
    assert in_groove.sum() > 500
    assert diff[core][in_groove].mean() < 5.0


@pytest.mark.parametrize("scene", ["dissected", "narrow"])
def test_disparity_is_f_b_over_depth_and_nan_where_no_correspondence(scene, request):
    ph, fr = request.getfixturevalue(scene)
    d, z = fr.disparity_px, fr.depth_mm
    ok = np.isfinite(d)
    np.testing.assert_allclose(d[ok], RIG.focal_px * RIG.baseline_mm / z[ok], rtol=1e-5)
    assert np.all(np.isnan(d[np.isnan(z)]))  # off the phantom
    xs = np.arange(d.shape[1])[None, :].repeat(d.shape[0], 0)
    assert np.all(xs[ok] - d[ok] >= 0)  # inside the right image
    occluded = np.isfinite(z) & np.isnan(d) & (xs - RIG.focal_px * RIG.baseline_mm / np.nan_to_num(z, nan=1.0) >= 0)
    if scene == "narrow":
        assert occluded.sum() > 200  # the steep wall hides some groove points from the right camera
    else:
        assert occluded.sum() == 0  # a groove wider than deep along the baseline hides nothing


def test_occluded_points_are_really_hidden_from_the_right_camera(narrow):
    ph, fr = narrow
    renderer = StereoRenderer(RIG)
    right = renderer.cast(ph, renderer.rays(ph)["right"])
    z = fr.depth_mm
    xs = np.arange(z.shape[1])[None, :].repeat(z.shape[0], 0)
    d_true = RIG.focal_px * RIG.baseline_mm / np.nan_to_num(z, nan=1.0)
    occluded = np.isfinite(z) & np.isnan(fr.disparity_px) & (xs - d_true >= 1)
    ys, xs_l = np.nonzero(occluded)
    xr = np.round(xs_l - d_true[ys, xs_l]).astype(int)
    # the right camera's ray through the projection meets the surface in front of the point
    point_z = z[ys, xs_l]
    assert np.mean(right.z[ys, xr] < point_z - 0.05) > 0.9
    visible = np.isfinite(fr.disparity_px)
    ys, xs_l = np.nonzero(visible & (np.nan_to_num(fr.depth_mm) > 0))
    xr = np.round(xs_l - fr.disparity_px[ys, xs_l]).astype(int)
    assert np.median(np.abs(right.z[ys, xr] - z[ys, xs_l])) < 0.05
    warped, valid = warp_right_to_left(fr)
    core = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.abs(warped.astype(np.float32) - fr.left)[core].mean() < 4.0


def test_reproject_image_to_3d_with_q_gives_the_true_points(dissected):
    ph, fr = dissected
    xyz = cv2.reprojectImageTo3D(fr.disparity_px, fr.Q)
    ok = np.isfinite(fr.disparity_px)
    np.testing.assert_allclose(xyz[..., 2][ok], fr.depth_mm[ok], rtol=1e-4)
    uvw_z = ph.pose.to_plane(xyz[ok])  # back to the phantom plane: the true (u, v) of each pixel
    np.testing.assert_allclose(uvw_z[:, :2], fr.uv_mm[ok], atol=0.02)
    np.testing.assert_allclose(fr.K, [[RIG.focal_px, 0, 319.5], [0, RIG.focal_px, 239.5], [0, 0, 1]])


def test_q_and_the_right_camera_are_what_stereo_rectify_gives():
    """OpenCV's own rectification of this pair (right camera at +B: X_right = X_left - (B, 0, 0))."""
    k = camera_matrix(RIG)
    _, _, _, p2, q, *_ = cv2.stereoRectify(
        k, np.zeros((1, 5)), k, np.zeros((1, 5)), tuple(RIG.image_size_px), np.eye(3), np.array([[-RIG.baseline_mm], [0.0], [0.0]]),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1,
    )
    np.testing.assert_allclose(q_matrix(RIG), q, atol=1e-9)
    pts = np.array([[10.0, -5.0, 300.0], [-20.0, 12.0, 420.0]])
    right = (p2 @ np.column_stack([pts, np.ones(2)]).T).T
    np.testing.assert_allclose(right[:, :2] / right[:, 2:], project(pts, RIG, "right"))
    np.testing.assert_allclose(project(pts, RIG)[:, 0] - project(pts, RIG, "right")[:, 0], RIG.focal_px * RIG.baseline_mm / pts[:, 2])


def test_3d_line_projects_to_pixel_line_and_is_the_groove_bottom_seen(dissected):
    ph, fr = dissected
    np.testing.assert_allclose(project(fr.line_mm, RIG), fr.line_px, atol=1e-9)
    assert fr.line_s_mm[0] == 0 and fr.line_s_mm[-1] == pytest.approx(ph.line_length_mm)
    # the depth the left camera sees at the line pixels is the line's own depth
    seen = cv2.remap(fr.depth_mm, fr.line_px[:, 0].astype(np.float32)[None], fr.line_px[:, 1].astype(np.float32)[None], cv2.INTER_LINEAR)[0]
    np.testing.assert_allclose(seen, fr.line_mm[:, 2], atol=0.05)
    # and lies deeper than the plane by the true groove depth
    uvw = ph.pose.to_plane(fr.line_mm)
    np.testing.assert_allclose(uvw[:, 2], ph.groove_depth_at(fr.line_s_mm), atol=1e-9)
    np.testing.assert_allclose(ph.height_at(uvw[:, 0], uvw[:, 1]), -uvw[:, 2], atol=1e-9)
    assert ph.height_at(0.0, 30.0) == 0.0  # flat away from the line


@pytest.mark.parametrize("rotation_deg", [0.0, 30.0, 60.0])
def test_rotation_rotates_the_line_in_the_image(rotation_deg):
    ph = Phantom(PhantomParams(rotation_deg=rotation_deg, texture="plain"))
    s, line = ph.line_points()
    px = project(line, RIG)
    dx, dy = px[-1] - px[0]
    assert math.degrees(math.atan2(dy, dx)) == pytest.approx(rotation_deg, abs=1e-6)  # clockwise in the image (y down)
    assert np.linalg.norm(px.mean(0) - [319.5, 239.5]) < 1.0  # the default line is through the centre


def test_dissect_deepens_the_groove_locally_and_saturates():
    ph = Phantom(PhantomParams(texture="plain", groove_depth_mm=2.0))
    p = ph.params.dissection
    before = ph.profile(0.5)
    step = ph.dissect((0.0, 0.3), jaw_open_deg=40)  # the line's middle, s = 30
    after = ph.profile(0.5)
    assert step.s_mm == pytest.approx(30.0) and step.offset_mm == pytest.approx(0.3) and step.gain == 1.0
    assert 5.0 <= step.span_mm <= 8.0
    assert step.depth_after_mm - step.depth_before_mm == pytest.approx(p.depth_step_mm * (1 - 2.0 / p.max_depth_mm), rel=1e-6)
    far = np.abs(after.s_mm - 30.0) > 10
    np.testing.assert_allclose(after.depth_mm[far], before.depth_mm[far], atol=1e-3)
    assert after.width_mm[np.argmin(np.abs(after.s_mm - 30))] > before.width_mm[0]
    # the rendered surface follows: deeper at the middle of the line, unchanged at its ends
    for _ in range(30):
        ph.dissect(ph.pose.to_camera([0.0, 0.0, 0.0]), jaw_open_deg=40)  # a camera-frame point works too
    assert p.max_depth_mm - 0.1 < ph.groove_depth_at(30.0) <= p.max_depth_mm
    assert ph.groove_depth_at(2.0) == pytest.approx(2.0, abs=1e-3)
    fr = render(ph, RIG)
    mid, end = np.argmin(np.abs(fr.line_s_mm - 30)), np.argmin(np.abs(fr.line_s_mm - 2))
    plane = ph.pose.origin_mm[2]
    assert fr.line_mm[mid, 2] - plane == pytest.approx(ph.groove_depth_at(30.0)) and fr.line_mm[end, 2] - plane == pytest.approx(2.0, abs=1e-3)


def test_missed_and_closed_jaw_dissections_do_little_or_nothing():
    ph = Phantom(PhantomParams(texture="plain"))
    assert ph.dissect((0.0, 20.0), 40).gain < 1e-6  # 20 mm off the line
    assert ph.dissect((0.0, 0.0), 0.0).depth_after_mm == ph.dissect((0.0, 0.0), 0.0).depth_before_mm
    assert ph.dissect((100.0, 0.0), 40).s_mm == ph.line_length_mm  # beyond the end: clipped to the end


def test_exposure_fraction_is_the_true_fraction_of_the_line():
    ph = Phantom(PhantomParams(texture="plain", groove_depth_mm=2.0))
    assert ph.exposure_fraction(2.0) == 1.0 and ph.exposure_fraction(3.0) == 0.0
    for s in np.arange(0.0, 31.0, 2.0):  # the first half, twice over
        for _ in range(2):
            ph.dissect(ph.segment.point(s), 40)
    assert 0.45 < ph.exposure_fraction(3.0) < 0.6
    prof = ph.profile(0.1)
    assert ph.exposure_fraction(3.0) == pytest.approx(np.mean(prof.depth_mm >= 3.0), abs=0.01)


@pytest.mark.parametrize(
    "params",
    [
        PhantomParams(texture="specular", rotation_deg=40, seed=5),
        PhantomParams(texture="tissue", line={"start_mm": [-49, 39], "end_mm": [0, 39]}, duct={"depth_mm": 3.0}),
    ],
)
def test_incremental_shading_after_dissection_equals_a_full_recompute(params):
    ph = Phantom(params)
    light, eyes, blur = np.array([25.0, 0, 0]), [np.zeros(3), np.array([50.0, 0, 0])], 0.8
    shaded_maps(ph, light, eyes, blur)
    for s in (10.0, 40.0, 59.0):
        ph.dissect(ph.segment.point(s), 50)
    incremental = shaded_maps(ph, light, eyes, blur)
    full = shade_block(ph, slice(None), slice(None), light, eyes, blur)
    for a, b in zip(incremental, full):
        np.testing.assert_allclose(a, b, atol=1e-3)


def laplacian_var(img):
    return cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32), cv2.CV_32F)


def test_plain_is_feature_poor_and_tissue_feature_rich():
    quiet = StereoRigParams(noise_sigma=0.0)
    var = {}
    for tex in ("plain", "tissue", "checkerboard", "kraft"):
        fr = render(Phantom(PhantomParams(texture=tex, groove_depth_mm=0.0)), quiet)
        inside = cv2.erode(np.isfinite(fr.depth_mm).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        var[tex] = float(laplacian_var(fr.left)[inside].var())
    assert var["plain"] < var["tissue"] / 1000
    assert var["plain"] < 0.5  # below the sensor noise's own (20 sigma^2 = 20 for sigma = 1)
    assert var["checkerboard"] > var["tissue"] > 20 and var["kraft"] > 20


def test_block_matching_works_on_tissue_and_refuses_plain():
    bm = cv2.StereoBM_create(numDisparities=48, blockSize=15)
    bm.setMinDisparity(144)  # 171 px expected at 350 mm
    bm.setTextureThreshold(10)
    bm.setUniquenessRatio(15)
    found = {}
    for tex in ("tissue", "plain"):
        fr = render(Phantom(PhantomParams(texture=tex)), RIG)
        d = bm.compute(*(cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) for x in (fr.left, fr.right))).astype(np.float32) / 16
        ok = np.isfinite(fr.disparity_px) & (np.arange(d.shape[1])[None, :] >= 144 + 48)
        est = ok & (d >= 144)
        found[tex] = (est.mean() / ok.mean(), (est & (np.abs(d - fr.disparity_px) < 1)).mean() / ok.mean())
    assert found["tissue"][1] > 0.9  # matched, and right to a pixel
    assert found["plain"][0] < 0.2  # too little texture: refused


def test_specular_highlights_differ_between_views():
    ph = Phantom(PhantomParams(texture="specular", groove_depth_mm=0.0))
    fr = render(ph, RIG)
    warped, valid = warp_right_to_left(fr)
    h, w = valid.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    right_hl = cv2.remap(fr.highlight_right, np.where(valid, xs - fr.disparity_px, -10).astype(np.float32), ys, cv2.INTER_LINEAR)
    bright = valid & ((fr.highlight_left > 40) | (right_hl > 40))
    assert bright.sum() > 1000
    assert np.abs(fr.highlight_left - right_hl)[bright].mean() > 30  # the same surface point, differently lit
    diff = np.abs(warped.astype(np.float32) - fr.left.astype(np.float32)).mean(axis=2)
    matte = valid & (fr.highlight_left < 1) & (right_hl < 1)
    assert diff[bright].mean() > 5 * diff[matte].mean()  # stereo matching is corrupted where it shines
    assert fr.highlight_left.max() > 150


def test_noise_is_seeded_and_of_the_given_sigma():
    ph = Phantom(PhantomParams(texture="kraft"))
    a, b = render(ph, RIG), render(ph, RIG)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    c = render(ph, RIG, rng=np.random.default_rng(7))
    assert not np.array_equal(a.left, c.left)
    clean = render(ph, StereoRigParams(noise_sigma=0.0))
    on = np.isfinite(a.depth_mm)
    assert (a.left.astype(float) - clean.left)[on].std() == pytest.approx(1.0, abs=0.1)
    assert np.array_equal(Phantom(PhantomParams(texture="tissue", seed=4)).texture.albedo, Phantom(PhantomParams(texture="tissue", seed=4)).texture.albedo)


def test_phantom_scale_and_checkerboard_squares_in_pixels():
    fr = render(Phantom(PhantomParams(texture="checkerboard", groove_depth_mm=0.0)), StereoRigParams(noise_sigma=0.0))
    cols = np.flatnonzero(np.isfinite(fr.depth_mm).any(axis=0))
    assert cols[-1] - cols[0] + 1 == pytest.approx(RIG.focal_px * 100 / 350, abs=2)
    row = cv2.cvtColor(fr.left, cv2.COLOR_BGR2GRAY)[240, cols[0] + 5 : cols[-1] - 5].astype(float)
    edges = np.flatnonzero(np.diff(np.sign(row - row.mean())) != 0)
    assert np.median(np.diff(edges)) == pytest.approx(RIG.focal_px * 5 / 350, abs=1.5)


@pytest.mark.parametrize(
    "bad, where",
    [
        ({"distance_mm": 1500}, "distance_mm"),
        ({"distance_mm": 20}, "distance_mm"),
        ({"tilt_deg": 45}, "tilt_deg"),
        ({"rotation_deg": 360}, "rotation_deg"),
        ({"texture": "wood"}, "texture"),
        ({"line": {"start_mm": [-60, 0], "end_mm": [30, 0]}}, "outside"),
        ({"line": {"start_mm": [0, 0], "end_mm": [1, 0]}}, "5 mm"),
        ({"groove_depth_mm": 9.0}, "max_depth_mm"),
        ({"distance_mm": "350"}, "distance_mm"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_params_validation_rejects_bad_values(bad, where):
    with pytest.raises(ValidationError, match=where):
        PhantomParams(**bad)


def test_rig_params_validation():
    with pytest.raises(ValidationError):
        StereoRigParams(baseline_mm=0)
    with pytest.raises(ValidationError):
        StereoRigParams(image_size_px=[640])
    assert StereoRigParams().focal_px == 1200.0
