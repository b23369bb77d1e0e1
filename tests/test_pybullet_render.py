"""The phantom through PyBullet's TinyRenderer (spm_builtins.backends.pybullet.phantom_render) against the ray caster
(spm_builtins.backends.phantom.render): same rig, same ground-truth semantics, a different renderer.

Real PyBullet (DIRECT, headless); skipped when PyBullet is not installed.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet", reason="PyBullet is not installed: pip install 'spm-automation[pybullet]'")

from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, q_matrix, render
from spm_builtins.backends.pybullet.phantom_render import TinyPhantomRenderer, render_pybullet

OCCLUDING = dict(line={"start_mm": [-40.0, -30.0], "end_mm": [-40.0, 30.0]}, groove_depth_mm=10.0, groove_width_mm=6.0, dissection={"max_depth_mm": 12.0})
"""A deep, narrow groove perpendicular to the baseline, 40 mm left of the centre: the right camera's
rays meet it 14 deg off the plane's normal, more than its steepest walls (11 deg off the normal), so
the wall nearer the right camera hides part of the other one."""


def groove_depth_at(phantom: Phantom, uv_mm: np.ndarray) -> np.ndarray:
    """The depth field (mm) at plane points ``uv_mm`` (H x W x 2, NaN off the phantom; 0 there)."""
    u, v = (np.nan_to_num(uv_mm[..., k], nan=1e6) for k in (0, 1))
    col, row = phantom.grid.to_texel(u, v)
    return cv2.remap(phantom.depth_field(), col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def flat_pixels(phantom: Phantom, frame) -> np.ndarray:
    """Pixels on the top plane, at least 2 px from the phantom's outline and from the groove."""
    valid = np.isfinite(frame.depth_mm).astype(np.uint8)
    grooved = (groove_depth_at(phantom, frame.uv_mm) > 0).astype(np.uint8)
    kernel = np.ones((5, 5), np.uint8)
    return (cv2.erode(valid, kernel) > 0) & ~(cv2.dilate(grooved, kernel) > 0)


def groove_interior(phantom: Phantom, frame) -> np.ndarray:
    """Pixels in the groove away from its rims and from depth edges (Z jumps over 0.5 mm in 3 x 3)."""
    depth = frame.depth_mm
    finite = np.isfinite(depth)
    high = cv2.dilate(np.where(finite, depth, -1e6).astype(np.float32), np.ones((3, 3), np.uint8))
    low = cv2.erode(np.where(finite, depth, 1e6).astype(np.float32), np.ones((3, 3), np.uint8))
    return finite & (groove_depth_at(phantom, frame.uv_mm) > 0.2) & (high - low < 0.5)


@pytest.fixture(scope="module")
def default_pair():
    """(phantom, ray caster's frame, TinyRenderer's frame) for the default phantom and rig."""
    phantom = Phantom(PhantomParams())
    rig = StereoRigParams()
    return phantom, render(phantom, rig), render_pybullet(phantom, rig)


@pytest.fixture(scope="module")
def occluding_pair():
    phantom = Phantom(PhantomParams(**OCCLUDING))
    rig = StereoRigParams()
    return phantom, render(phantom, rig), render_pybullet(phantom, rig)


def test_a_render_has_the_ray_casters_fields(default_pair):
    phantom, truth, frame = default_pair
    h, w = 480, 640
    assert frame.left.shape == frame.right.shape == (h, w, 3) and frame.left.dtype == np.uint8
    assert frame.depth_mm.shape == frame.disparity_px.shape == (h, w) and frame.depth_mm.dtype == np.float32
    assert frame.uv_mm.shape == (h, w, 2) and frame.uv_mm.dtype == np.float32
    assert not frame.highlight_left.any() and not frame.highlight_right.any()
    np.testing.assert_array_equal(frame.K, truth.K)
    np.testing.assert_array_equal(frame.Q, q_matrix(StereoRigParams()))
    np.testing.assert_array_equal(frame.line_px, truth.line_px)
    np.testing.assert_array_equal(frame.line_mm, truth.line_mm)
    assert frame.baseline_mm == truth.baseline_mm and frame.phantom_version == phantom.version


def test_depth_matches_the_ray_caster(default_pair):
    phantom, truth, frame = default_pair
    # the same pixels see the phantom (the mesh has no cracks; at most the outline differs)
    assert np.count_nonzero(np.isfinite(truth.depth_mm) != np.isfinite(frame.depth_mm)) <= 0.002 * truth.depth_mm.size
    flat = flat_pixels(phantom, truth) & np.isfinite(frame.depth_mm)
    assert flat.sum() > 80_000
    error = np.abs(frame.depth_mm - truth.depth_mm)
    assert np.max(error[flat]) < 0.01  # measured 0 (float32-identical)
    groove = groove_interior(phantom, truth) & np.isfinite(frame.depth_mm)
    assert groove.sum() > 2000
    # the mesh's chords across the curved groove (0.4 mm apart): measured median 0.012, p95 0.017 mm
    assert np.median(error[groove]) < 0.03 and np.percentile(error[groove], 95) < 0.05
    both = np.isfinite(truth.uv_mm[..., 0]) & np.isfinite(frame.uv_mm[..., 0])
    assert np.percentile(np.linalg.norm(frame.uv_mm - truth.uv_mm, axis=-1)[both & flat], 99) < 0.01


def test_disparity_is_f_b_over_z(default_pair):
    _, truth, frame = default_pair
    fb = 1200.0 * 50.0
    has = np.isfinite(frame.disparity_px)
    np.testing.assert_allclose(frame.disparity_px[has], fb / frame.depth_mm[has], rtol=1e-5)
    xs = np.arange(640)[None, :]
    outside_right = np.isfinite(frame.depth_mm) & (xs - fb / frame.depth_mm < 0)
    assert outside_right.any() and not has[outside_right].any()
    # no occlusion in the default phantom: every other pixel on the phantom has a disparity
    assert np.array_equal(has, np.isfinite(frame.depth_mm) & ~outside_right)
    both = has & np.isfinite(truth.disparity_px)
    assert np.percentile(np.abs(frame.disparity_px - truth.disparity_px)[both], 99.9) < 0.03  # measured 0.008 px


def _deepest_offset(depth_along: np.ndarray) -> float | None:
    """Sub-pixel index of the largest finite value of a 1-D profile (parabola through its neighbours)."""
    if not np.isfinite(depth_along).all():
        return None
    k = int(np.argmax(depth_along))
    if k == 0 or k == len(depth_along) - 1:
        return None
    a, b, c = depth_along[k - 1 : k + 2]
    return k + 0.5 * (a - c) / (a - 2 * b + c)


@pytest.mark.parametrize("rotation_deg", [0.0, 90.0])
def test_the_true_line_projects_onto_the_groove_bottom(rotation_deg):
    """Across the groove (columns of a horizontal line, rows of a vertical one), the deepest point
    of the rendered depth map is where line_px says: no half-pixel shift, no flipped axis. The line
    is 0.1 mm off the phantom's centre line, so that it falls between pixel centres unevenly
    (0.34 px off the image centre)."""
    phantom = Phantom(PhantomParams(rotation_deg=rotation_deg, line={"start_mm": [-30.0, 0.1], "end_mm": [30.0, 0.1]}))
    frame = render_pybullet(phantom, StereoRigParams())
    along, across = (0, 1) if rotation_deg == 0.0 else (1, 0)
    inner = (frame.line_s_mm > 8.0) & (frame.line_s_mm < phantom.line_length_mm - 8.0)
    errors = []
    for point in frame.line_px[inner]:
        at = int(round(point[along]))
        lo = int(round(point[across])) - 8
        profile = frame.depth_mm[lo : lo + 17, at] if across == 1 else frame.depth_mm[at, lo : lo + 17]
        found = _deepest_offset(profile)
        if found is not None:
            # line_px at exactly pixel `at` along the line (straight in the image, increasing along it)
            errors.append(lo + found - np.interp(at, frame.line_px[:, along], frame.line_px[:, across]))
    errors = np.array(errors)
    assert len(errors) > 80
    # measured 0.052 px (the ray caster: 0.002): the mesh's deepest vertices lie on its lattice,
    # 0.1 mm from the line; a half-pixel error in the projection would show 0.5
    assert abs(np.median(errors)) < 0.1 and np.max(np.abs(errors)) < 0.2


def test_right_view_occlusion_hides_groove_wall_pixels(occluding_pair):
    phantom, truth, frame = occluding_pair
    fb = 1200.0 * 50.0
    xs = np.arange(640)[None, :]
    with np.errstate(invalid="ignore"):
        in_right = np.isfinite(frame.depth_mm) & (xs - fb / frame.depth_mm >= 0)
        truth_in_right = np.isfinite(truth.depth_mm) & (xs - fb / truth.depth_mm >= 0)
    hidden = in_right & np.isnan(frame.disparity_px)
    hidden_truth = truth_in_right & np.isnan(truth.disparity_px)
    assert hidden.sum() > 300  # measured 618 (the ray caster: 622)
    assert (groove_depth_at(phantom, frame.uv_mm)[hidden] > 0.5).all()  # on the groove's walls
    assert np.count_nonzero(hidden & hidden_truth) / np.count_nonzero(hidden | hidden_truth) > 0.9  # measured 0.98


def test_images_differ_from_the_ray_caster_yet_are_textured_and_registered():
    phantom = Phantom(PhantomParams(rotation_deg=20.0, tilt_deg=10.0))
    rig = StereoRigParams(noise_sigma=0.0)
    truth, frame = render(phantom, rig), render_pybullet(phantom, rig)
    on = np.isfinite(truth.depth_mm) & np.isfinite(frame.depth_mm)
    for view in ("left", "right"):
        ours = cv2.cvtColor(getattr(frame, view), cv2.COLOR_BGR2GRAY).astype(np.float32)
        theirs = cv2.cvtColor(getattr(truth, view), cv2.COLOR_BGR2GRAY).astype(np.float32)
        assert ours[on].std() > 10.0  # textured
        assert np.abs(ours - theirs)[on].mean() > 0.5  # another renderer (measured about 1 grey level)
        (dx, dy), _ = cv2.phaseCorrelate(theirs, ours, cv2.createHanningWindow(ours.shape[::-1], cv2.CV_32F))
        assert abs(dx) < 0.1 and abs(dy) < 0.1  # the same pixels see the same texture (measured < 0.03 px)


def test_a_650_px_rig_works():
    phantom = Phantom(PhantomParams(rotation_deg=20.0, tilt_deg=10.0))
    rig = StereoRigParams(focal_px=650.0, principal_point_px=[322.0, 236.5])
    truth, frame = render(phantom, rig), render_pybullet(phantom, rig)
    np.testing.assert_array_equal(frame.K, truth.K)
    np.testing.assert_array_equal(frame.line_px, truth.line_px)
    flat = flat_pixels(phantom, truth) & np.isfinite(frame.depth_mm)
    assert flat.sum() > 20_000
    assert np.max(np.abs(frame.depth_mm - truth.depth_mm)[flat]) < 0.01
    has = np.isfinite(frame.disparity_px)
    np.testing.assert_allclose(frame.disparity_px[has], 650.0 * 50.0 / frame.depth_mm[has], rtol=1e-5)
    both = has & np.isfinite(truth.disparity_px)
    assert both.sum() > 0.99 * np.isfinite(truth.disparity_px).sum()


def test_the_mesh_is_kept_for_the_same_phantom_and_rebuilt_after_a_dissection():
    phantom = Phantom(PhantomParams())
    rig = StereoRigParams(image_size_px=[320, 240], focal_px=600.0)
    with TinyPhantomRenderer() as renderer:
        first = renderer.load(phantom, rig)
        assert renderer.load(phantom, rig) is first
        before = renderer.render(phantom, rig)
        phantom.dissect((0.0, 0.0), jaw_open_deg=40.0)
        assert renderer.load(phantom, rig) is not first
        after = renderer.render(phantom, rig)
    assert after.phantom_version == phantom.version != before.phantom_version
    assert np.nanmax(after.depth_mm) > np.nanmax(before.depth_mm) + 0.5  # the deeper groove is rendered
    with pytest.raises(RuntimeError, match="closed"):
        renderer.load(phantom, rig)
