"""The dissection-profile perception (subtasks/blunt_dissection): the 1-D filters, analytic grooves at
several line orientations, exposure, refusals, the JSON and the overlay, bad input, timing."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from spm_builtins.subtasks.blunt_dissection.perception import (
    DissectionPerceptionParams,
    locate_dissection,
)
from spm_builtins.subtasks.blunt_dissection.signal import (
    hampel,
    local_minimum,
    moving_average,
    rolling_median_sigma,
)

H, W = 480, 640
F_PX, B_MM, CX, CY = 800.0, 5.0, 320.0, 240.0


def stereo_q(f: float = F_PX, b: float = B_MM, cx: float = CX, cy: float = CY) -> np.ndarray:
    """Q as cv2.stereoRectify gives it for a horizontal rig (Tx = -B, equal principal points)."""
    tx = -b
    return np.array([[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 0, f], [0, 0, -1 / tx, 0]], dtype=np.float64)


Q = stereo_q()
PLANE = (0.01, 3e-6, 2e-6)
"""1/Z = a + b (u - cx) + c (v - cy) (1/mm): a plane about 100 mm away, tilted."""


def plane_normal() -> np.ndarray:
    """Unit normal of PLANE pointing away from the camera: 1 = a Z + b f X + c f Y."""
    a, b, c = PLANE
    n = np.array([b * F_PX, c * F_PX, a])
    return n / np.linalg.norm(n)


@dataclass
class Scene:
    disparity: np.ndarray
    start: np.ndarray
    end: np.ndarray
    along: np.ndarray
    normal: np.ndarray
    origin: np.ndarray
    """Where the true groove line meets the perpendicular through the surgeon's start point."""
    depth: Callable[[np.ndarray], np.ndarray]

    def truth_at(self, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the true groove line in px, true groove depth in mm) at pixels px (N x 2)."""
        rel = px - self.origin
        return rel @ self.normal, self.depth(rel @ self.along)


def groove_scene(angle_deg: float, depth: Callable | None = None, shift_px: float = 4.0, sigma_px: float = 4.0,
                 half_length_px: float = 150.0) -> Scene:
    """A tilted plane with a Gaussian groove along a line through the image centre at ``angle_deg``;
    the groove's depth (mm, added to the plane's Z) varies with the arc length s from the start.
    The surgeon's line is the groove line shifted by ``shift_px`` across it."""
    depth = depth or (lambda s: 2.5 + 3.0 * (1 - np.cos(2 * np.pi * (s - 100.0) / 300.0)))
    a = math.radians(angle_deg)
    along = np.array([math.cos(a), math.sin(a)])
    normal = np.array([-along[1], along[0]])
    centre = np.array([CX, CY])
    origin = centre - half_length_px * along
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    z_plane = 1.0 / (PLANE[0] + PLANE[1] * (u - CX) + PLANE[2] * (v - CY))
    rel_u, rel_v = u - origin[0], v - origin[1]
    dist = rel_u * normal[0] + rel_v * normal[1]
    s = rel_u * along[0] + rel_v * along[1]
    z = z_plane + depth(s) * np.exp(-(dist**2) / (2 * sigma_px**2))
    disparity = (F_PX * B_MM / z).astype(np.float32)
    start = origin + shift_px * normal
    end = origin + 2 * half_length_px * along + shift_px * normal
    return Scene(disparity, start, end, along, normal, origin, depth)


# ------------------------------------------------------------------------------ moving average


def test_moving_average_span_and_edges():
    impulse = np.zeros(9)
    impulse[4] = 1.0
    np.testing.assert_allclose(moving_average(impulse, 5), [0, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0, 0])
    np.testing.assert_allclose(moving_average(impulse, 3), [0, 0, 0, 1 / 3, 1 / 3, 1 / 3, 0, 0, 0])
    np.testing.assert_allclose(moving_average(impulse, 1), impulse)
    ramp = np.linspace(-3.0, 7.0, 12)
    np.testing.assert_allclose(moving_average(ramp, 5), ramp, atol=1e-12)  # shrinking windows at the ends
    rows = np.stack([ramp, ramp[::-1] ** 2])
    out = moving_average(rows, 5)
    np.testing.assert_allclose(out[0], ramp, atol=1e-12)
    np.testing.assert_allclose(out[1], moving_average(ramp[::-1] ** 2, 5))  # rows are independent


def test_moving_average_ignores_nan():
    out = moving_average(np.array([1.0, np.nan, 3.0, 5.0, np.nan, np.nan, np.nan, np.nan, 2.0]), 3)
    assert out[1] == pytest.approx(2.0)  # the mean of its valid neighbours
    assert out[3] == pytest.approx(4.0)
    assert np.isnan(out[5]) and np.isnan(out[6])  # no valid sample in the window
    assert out[8] == pytest.approx(2.0)
    assert np.isnan(moving_average(np.full(6, np.nan), 5)).all()


@pytest.mark.parametrize("span", [0, 2, 4, -1])
def test_moving_average_rejects_even_spans(span):
    with pytest.raises(ValueError, match="odd"):
        moving_average(np.zeros(10), span)


# ------------------------------------------------------------------------------ Hampel


def test_hampel_replaces_a_spike_by_the_window_median():
    x = np.sin(np.linspace(0, 3, 40))
    spiky = x.copy()
    spiky[20] += 5.0
    y, out = hampel(spiky)
    assert np.flatnonzero(out).tolist() == [20]
    assert y[20] == pytest.approx(np.median(spiky[17:24]))
    np.testing.assert_array_equal(np.delete(y, 20), np.delete(spiky, 20))


def test_hampel_keeps_step_edges_and_ramps():
    for x in (np.r_[np.zeros(20), np.full(20, 5.0)], np.linspace(0, 10, 40), np.linspace(3, -2, 9) ** 1):
        y, out = hampel(x)
        assert not out.any()
        np.testing.assert_array_equal(y, x)


def test_hampel_window_is_honoured():
    x = np.zeros(40)
    x[20:24] = 10.0  # a pulse of 4 samples: a feature for a 7-sample window, an outlier for 11
    _, out7 = hampel(x, window=7)
    y11, out11 = hampel(x, window=11)
    assert not out7.any()
    assert np.flatnonzero(out11).tolist() == [20, 21, 22, 23]
    np.testing.assert_array_equal(y11, np.zeros(40))


def test_hampel_sigmas_and_mad_scale():
    x = np.tile([0.0, 1.0, 2.0], 10)  # every full window: median 1, MAD 1 -> sigma 1.4826
    med, sigma = rolling_median_sigma(x, 7)
    assert med[10] == 1.0 and sigma[10] == pytest.approx(1.4826)
    x[11] += 4.0  # deviation 5: above 3 sigma (4.45), below 4 sigma (5.93)
    _, out3 = hampel(x, n_sigmas=3.0)
    _, out4 = hampel(x, n_sigmas=4.0)
    assert np.flatnonzero(out3).tolist() == [11]
    assert not out4.any()


def test_hampel_floor_and_nan_handling():
    x = np.full(15, 2.0)
    x[7] = 2.1  # MAD = 0 around it: MATLAB's rule flags any deviation, a floor does not
    assert hampel(x)[1][7]
    assert not hampel(x, floor=0.25)[1].any()
    x = np.r_[np.zeros(10), np.nan, 9.0, np.zeros(10)]
    x[3] = np.nan
    y, out = hampel(x)
    assert np.isnan(y[3]) and np.isnan(y[10]) and not out[3] and not out[10]  # NaN: kept, never outliers
    assert out[11] and y[11] == 0.0  # the spike next to a NaN is still found
    y, out = hampel(np.full(8, np.nan))
    assert np.isnan(y).all() and not out.any()


# ------------------------------------------------------------------------------ local minimum


def test_local_minimum_finds_an_interior_minimum_with_subsample_position():
    i = np.arange(21, dtype=float)
    pos, val, found = local_minimum((i - 10.3) ** 2 + 1.0)
    assert found and pos == pytest.approx(10.3) and val == pytest.approx(1.0)
    pos, _, found = local_minimum(np.array([0.0, 5.0, 3.0, 4.0, 6.0]))  # the edge is lower, not a minimum
    assert found and pos == pytest.approx(2.0 + 0.5 * (5 - 4) / (5 - 6 + 4))
    pos, _, _ = local_minimum(np.array([5.0, 1.0, 5.0, 0.5, 5.0, 2.0, 7.0]))  # the deepest of three
    assert pos == pytest.approx(3.0)
    pos, val, found = local_minimum(np.array([5.0, 2.0, 2.0, 2.0, 6.0]))  # a plateau: its centre
    assert found and pos == 2.0 and val == 2.0


def test_local_minimum_rejects_edge_minima_and_falls_back_where_none():
    for row in (np.arange(10.0), np.arange(10.0)[::-1], np.full(10, 3.0), np.array([5.0, 4.0, 4.0, 3.0, 2.0]),
                np.array([np.nan, 1.0, 5.0, 6.0]), np.array([5.0, 1.0, np.nan, 4.0]), np.array([1.0, 0.0]),
                np.full(7, np.nan)):
        pos, val, found = local_minimum(row)
        assert not found and np.isnan(pos) and np.isnan(val), row
    rows = np.array([[3.0, 1.0, 2.0, 4.0], [1.0, 2.0, 3.0, 4.0], [4.0, 4.0, 4.0, 4.0], [9.0, 0.0, 0.0, 1.0]])
    pos, _, found = local_minimum(rows)
    assert found.tolist() == [True, False, False, True]
    assert pos[3] == 1.5 and 1.0 < pos[0] < 1.5


# ------------------------------------------------------------------------------ synthetic grooves


def test_q_convention_gives_positive_depth():
    z = cv2.reprojectImageTo3D(np.full((4, 4), 40.0, np.float32), Q)[2, 3]
    assert z[2] == pytest.approx(F_PX * B_MM / 40.0)
    assert z[0] == pytest.approx((3 - CX) * z[2] / F_PX) and z[1] == pytest.approx((2 - CY) * z[2] / F_PX)


@pytest.mark.parametrize("angle_deg", [0, 15, 30, 45, 60, 210, -75])
def test_profile_follows_the_groove(angle_deg):
    scene = groove_scene(angle_deg)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    assert r.status == "ok" and r.reason is None and r.confidence > 0.95, r.reason
    n = len(r.profile_px)
    assert n == 301 and r.profile_mm.shape == (n, 3) and r.groove_depth_mm.shape == (n,)
    assert not r.fallback_mask.any() and not r.outlier_mask.any()
    np.testing.assert_allclose(r.profile_px[0], scene.start - 4.0 * scene.normal, atol=1.0)
    dist, true_depth = scene.truth_at(r.profile_px)
    assert np.abs(dist).max() < 1.0
    assert np.abs(r.groove_depth_mm - true_depth).max() < 0.3
    # the 3-D profile is Q applied to (u, v, d), as OpenCV does it
    cv_mm = cv2.perspectiveTransform(np.c_[r.profile_px, r.profile_disparity_px][None], Q)[0]
    np.testing.assert_allclose(r.profile_mm, cv_mm, rtol=1e-5, atol=1e-4)
    assert r.roi_mask.shape == (H, W) and r.components["roi_valid"] > 0.95


@pytest.mark.parametrize("angle_deg", [0, 30, 60])
def test_target_is_the_shallowest_group_and_skips_recent_picks(angle_deg):
    scene = groove_scene(angle_deg)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    _, true_depth = scene.truth_at(r.profile_px)
    true_groups = np.array([true_depth[a:b].mean() for a, b in r.group_bounds])
    order = np.argsort(true_groups).tolist()
    assert len(r.group_bounds) == 10 and r.group_bounds[-1][1] == 301  # the 1-point tail joins the last group
    np.testing.assert_allclose(r.group_depth_mm, true_groups, atol=0.3)
    t = r.target
    assert t["group"] == order[0] == 3
    a, b = r.group_bounds[t["group"]]
    assert a <= t["index"] < b  # its shallowest point (smoothed over 5 samples)
    smooth = np.convolve(true_depth[a:b], np.ones(5) / 5, mode="same")[2:-2]
    assert true_depth[t["index"]] <= smooth.min() + 0.3
    centre = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=DissectionPerceptionParams(target_in_group="centre"))
    assert centre.target["group"] == t["group"] and centre.target["index"] == (a + b) // 2
    np.testing.assert_allclose(t["px"], r.profile_px[t["index"]], atol=1e-3)
    # on the viewing ray of its profile point, its depth read off a line through the neighbourhood
    i, mm, own = t["index"], np.asarray(t["mm"]), r.profile_mm[t["index"]]
    np.testing.assert_allclose(mm[:2] / mm[2], own[:2] / own[2], atol=1e-6)
    near = r.profile_mm[max(0, i - 30): i + 31, 2]
    assert near.min() - 0.05 <= mm[2] <= near.max() + 0.05
    approach = np.array(t["approach"])
    assert t["approach_from"] == "surface_plane" and np.linalg.norm(approach) == pytest.approx(1.0)
    assert math.degrees(math.acos(min(1.0, approach @ plane_normal()))) < 1.0  # into the tissue, along the normal

    skip1 = locate_dissection(scene.disparity, Q, scene.start, scene.end, recent_targets=[order[0]])
    assert skip1.target["group"] == order[1]
    skip3 = locate_dissection(scene.disparity, Q, scene.start, scene.end, recent_targets=[order[0], order[2], order[1]])
    assert skip3.target["group"] == order[3]
    older = locate_dissection(scene.disparity, Q, scene.start, scene.end, recent_targets=[order[0], 7, 8, 9])
    assert older.target["group"] == order[0]  # only the last 3 picks are skipped
    one = locate_dissection(scene.disparity, Q, scene.start, scene.end, recent_targets=[order[1], order[0]],
                            params=DissectionPerceptionParams(recent_excluded=1))
    assert one.target["group"] == order[1]


def test_sample_step_sets_the_profile_spacing():
    scene = groove_scene(30)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=DissectionPerceptionParams(sample_step_px=2.0))
    assert r.status == "ok" and len(r.profile_px) == 151
    np.testing.assert_allclose(np.linalg.norm(np.diff(r.profile_px, axis=0), axis=1), 2.0, atol=0.3)
    dist, true_depth = scene.truth_at(r.profile_px)
    assert np.abs(dist).max() < 1.0 and np.abs(r.groove_depth_mm - true_depth).max() < 0.3
    assert len(r.group_bounds) == 5  # 30 profile points per group, whatever their spacing


def test_target_when_every_group_was_picked_recently():
    scene = groove_scene(0, half_length_px=30.0)  # 61 points: two groups
    p = DissectionPerceptionParams()
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end, recent_targets=[1, 0], params=p)
    assert len(r.group_bounds) == 2 and r.target["group"] == 1  # the older of the two picks


def test_exposure_flips_when_the_groove_reaches_the_target_depth():
    p = DissectionPerceptionParams(target_depth_mm=5.0, exposed_fraction=0.9)
    fractions = []
    for depth_mm in (3.0, 4.5, 5.5, 7.0):
        scene = groove_scene(20, depth=lambda s, d=depth_mm: np.full_like(s, d))
        r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=p)
        assert r.status == "ok"
        fractions.append(r.exposure_fraction)
        assert r.exposed == (depth_mm > 5.0), (depth_mm, r.exposure_fraction)
    assert fractions[:2] == [0.0, 0.0] and fractions[2:] == [1.0, 1.0]
    # deep along 80 % of the line only: not enough at 0.9, enough at 0.75
    partly = groove_scene(20, depth=lambda s: 2.0 + 6.0 / (1 + np.exp((s - 240.0) / 3.0)))
    r = locate_dissection(partly.disparity, Q, partly.start, partly.end, params=p)
    assert 0.75 < r.exposure_fraction < 0.85 and not r.exposed
    r = locate_dissection(partly.disparity, Q, partly.start, partly.end, params=p.model_copy(update={"exposed_fraction": 0.75}))
    assert r.exposed


def test_exposure_reads_the_lower_median_of_the_last_perceptions():
    """exposure_history: a point counts as exposed only if the lower median of its depth over the
    last perceptions (earlier profiles resampled along the line, unmeasured as shallowest) passes."""
    p = DissectionPerceptionParams(target_depth_mm=5.0, exposed_fraction=0.9, exposure_history=3)
    scene = groove_scene(20, depth=lambda s: np.full_like(s, 7.0))
    alone = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=p)
    assert alone.status == "ok" and alone.exposed and alone.exposure_fraction == 1.0
    deep, shallow = np.full(151, 7.0), np.full(151, 3.0)  # other lengths than the 301-point profile: resampled
    half = np.where(np.arange(151) < 75, 7.0, 3.0)
    cases = [
        ([shallow], 0.0),  # two readings: the lower one
        ([shallow, deep], 1.0),  # three: the median, a single shallow one is outvoted
        ([shallow, shallow], 0.0),
        ([half, shallow], 0.5),
        ([shallow, shallow, deep, deep], 1.0),  # only the last two earlier ones are read
    ]
    for earlier, fraction in cases:
        r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=p, earlier_depths_mm=earlier)
        assert r.exposure_fraction == pytest.approx(fraction, abs=0.02), (earlier, r.exposure_fraction)
        assert r.exposed == (fraction >= 0.9)
        np.testing.assert_array_equal(r.groove_depth_mm, alone.groove_depth_mm)  # the profile itself is this perception's
    unmeasured = np.full(151, np.nan)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=p, earlier_depths_mm=[unmeasured, deep])
    assert r.exposure_fraction == 1.0  # one unmeasured of three: the median is the lower of the other two
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=p, earlier_depths_mm=[unmeasured, unmeasured])
    assert r.exposure_fraction == 0.0
    only = p.model_copy(update={"exposure_history": 1})
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end, params=only, earlier_depths_mm=[shallow, shallow])
    assert r.exposed and r.exposure_fraction == 1.0


def test_fallback_where_the_groove_is_absent():
    scene = groove_scene(10, depth=lambda s: np.where(s < 60.0, 0.0, 5.0))
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    s_along = (r.profile_px - scene.origin) @ scene.along
    intact = s_along < 45.0
    assert r.fallback_mask[intact].all() and not r.fallback_mask[s_along > 75.0].any()
    line = scene.start + np.linspace(0, 300, 301)[:, None] * scene.along
    np.testing.assert_allclose(r.profile_px[intact], line[intact], atol=1e-9)  # on the line itself
    d_line = r.start_disparity_px + (r.end_disparity_px - r.start_disparity_px) * np.linspace(0, 1, 301)
    np.testing.assert_allclose(r.profile_disparity_px[intact], d_line[intact], rtol=1e-6)
    assert r.components["minima"] == pytest.approx(1 - r.fallback_mask.mean() - (r.outlier_mask & ~r.fallback_mask).mean())


def test_a_line_off_the_groove_is_refused():
    scene = groove_scene(0, shift_px=40.0)  # the groove lies outside every cross window
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    assert r.status == "refused" and r.target is None and not r.exposed
    assert "groove minimum" in r.reason and r.fallback_mask.all()


# ------------------------------------------------------------------------------ refusals


def test_mostly_nan_disparity_is_refused_with_a_reason():
    rng = np.random.default_rng(1)
    scene = groove_scene(0)
    holes = scene.disparity.copy()
    holes[rng.random(holes.shape) < 0.85] = np.nan
    r = locate_dissection(holes, Q, scene.start, scene.end)
    assert r.status == "refused" and r.target is None and r.reason and r.confidence < 0.5
    # the endpoints measurable, the band between them mostly empty
    band_holes = scene.disparity.copy()
    band_holes[:, 180:460][rng.random((H, 280)) < 0.85] = np.nan
    r = locate_dissection(band_holes, Q, scene.start, scene.end)
    assert r.status == "refused" and r.target is None and not r.exposed
    assert "valid disparity" in r.reason and r.components["roi_valid"] < 0.5
    assert r.to_json()["target"] is None


def test_random_noise_disparity_is_refused():
    rng = np.random.default_rng(2)
    start, end = np.array([170.0, 240.0]), np.array([470.0, 250.0])
    for noise in (rng.uniform(1, 64, (H, W)), 40 + rng.normal(0, 3, (H, W)), 40 + rng.normal(0, 0.3, (H, W))):
        r = locate_dissection(noise.astype(np.float32), Q, start, end)
        assert r.status == "refused" and r.target is None and r.confidence < 0.5, r.components


def test_feature_poor_surface_gives_no_disparity_and_is_refused():
    white = np.full((H, W), 235, np.uint8)
    sgbm = cv2.StereoSGBM_create(0, 64, 5, P1=8 * 25, P2=32 * 25, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2)
    raw = sgbm.compute(white, white).astype(np.float32) / 16.0
    disparity = np.where(raw > 0, raw, np.nan).astype(np.float32)
    r = locate_dissection(disparity, Q, [170, 240], [470, 250], left_image=white)
    assert r.status == "refused" and r.target is None and "no valid disparity" in r.reason


def test_low_stereo_confidence_and_no_texture_are_refused():
    scene = groove_scene(30)
    good = locate_dissection(scene.disparity, Q, scene.start, scene.end, confidence_map=np.ones((H, W), np.float32))
    assert good.status == "ok" and good.components["confidence_map"] == pytest.approx(1.0)
    low = locate_dissection(scene.disparity, Q, scene.start, scene.end, confidence_map=np.full((H, W), 0.2, np.float32))
    assert low.status == "refused" and "stereo confidence" in low.reason and low.target is None
    p = DissectionPerceptionParams(texture_gradient_min=4.0)
    flat = locate_dissection(scene.disparity, Q, scene.start, scene.end, left_image=np.full((H, W, 3), 200, np.uint8), params=p)
    assert flat.status == "refused" and "textured" in flat.reason
    texture = np.random.default_rng(3).integers(0, 255, (H, W), dtype=np.uint8)
    textured = locate_dissection(scene.disparity, Q, scene.start, scene.end, left_image=texture, params=p)
    assert textured.status == "ok" and textured.components["texture"] > 0.9


def test_textured_stereo_pair_through_sgbm():
    """Render a textured grooved plane into a rectified pair, match it with SGBM, find the groove."""
    scene = groove_scene(15, depth=lambda s: np.full_like(s, 6.0), sigma_px=6.0)
    rng = np.random.default_rng(4)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (H, W)).astype(np.float32), (0, 0), 1.2)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    # the right view sees left pixel x at x - d: right(x_r) = left(x_r + d), d of the LEFT pixel
    # x_r + d, found by a fixed-point iteration (d varies slowly)
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    d_right = scene.disparity.copy()
    for _ in range(6):
        d_right = cv2.remap(scene.disparity, xs + d_right, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    right = cv2.remap(texture, xs + d_right, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    left8, right8 = texture.astype(np.uint8), right.astype(np.uint8)
    sgbm = cv2.StereoSGBM_create(0, 64, 5, P1=8 * 25, P2=32 * 25, uniquenessRatio=5, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    raw = sgbm.compute(left8, right8).astype(np.float32) / 16.0
    disparity = np.where(raw > 0, raw, np.nan).astype(np.float32)
    r = locate_dissection(disparity, Q, scene.start, scene.end, left_image=left8)
    assert r.status == "ok", r.reason
    dist, _ = scene.truth_at(r.profile_px)
    good = ~r.fallback_mask & ~r.outlier_mask
    assert good.mean() > 0.8
    assert np.median(np.abs(dist[good])) < 1.0 and np.abs(dist).max() < 3.0
    assert abs(np.nanmedian(r.groove_depth_mm) - 6.0) < 1.0
    overlay = r.draw(left8)
    assert overlay.shape == (H, W, 3)


# ------------------------------------------------------------------------------ JSON, overlay


def test_to_json_is_plain_json_with_the_documented_keys():
    scene = groove_scene(45)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    out = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert set(out) == {"status", "reason", "confidence", "profile_px", "profile_mm", "groove_depth_mm", "target", "exposed"}
    assert set(out["target"]) == {"px", "mm", "expected_error_mm"} and out["target"]["expected_error_mm"] > 0 and len(out["profile_px"]) == 301 and len(out["profile_mm"][0]) == 3
    full = json.loads(json.dumps(r.to_json(full=True), allow_nan=False))
    assert full["target"]["group"] == r.target["group"] and len(full["fallback"]) == 301 and "components" in full
    pr = r.to_perception_result()
    assert pr.component == "dissection_profile" and pr.accepted(0.5) and pr.to_json()["status"] == "ok"
    holes = scene.disparity.copy()
    holes[:, :] = np.nan
    refused = json.loads(json.dumps(locate_dissection(holes, Q, scene.start, scene.end).to_json(full=True), allow_nan=False))
    assert refused["status"] == "refused" and refused["target"] is None and refused["profile_px"] == []


def test_draw_overlays_line_profile_and_target():
    scene = groove_scene(30)
    r = locate_dissection(scene.disparity, Q, scene.start, scene.end)
    grey = np.full((H, W), 90, np.uint8)
    img = r.draw(grey)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    u, v = np.round(r.target["px"]).astype(int)
    assert (img[v - 8 : v + 9, u - 8 : u + 9] != 90).any()  # the target marker
    bgr = r.draw(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    np.testing.assert_array_equal(bgr, img)
    refused = locate_dissection(np.full((H, W), np.nan, np.float32), Q, scene.start, scene.end)
    assert refused.draw(grey).shape == (H, W, 3)
    with pytest.raises(ValueError, match="image is"):
        r.draw(np.zeros((10, 10), np.uint8))


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(start_px=[-1, 100]), "outside"),
        (dict(end_px=[640, 100]), "outside"),
        (dict(end_px=[100, 480.5]), "outside"),
        (dict(end_px=[100, 100]), "2 px apart"),
        (dict(end_px=[101, 100]), "2 px apart"),
        (dict(start_px=[1, 2, 3]), r"\[u, v\]"),
        (dict(start_px=[np.nan, 2]), r"\[u, v\]"),
        (dict(Q=np.eye(3)), "4 x 4"),
        (dict(Q=np.full((4, 4), np.nan)), "4 x 4"),
        (dict(disparity_px=np.zeros(10, np.float32)), "H x W"),
        (dict(left_image=np.zeros((10, 10), np.uint8)), "left_image"),
        (dict(confidence_map=np.ones((H, W - 1))), "confidence_map"),
        (dict(confidence_map=np.full((H, W), 2.0)), r"\[0, 1\]"),
        (dict(recent_targets=[1.5]), "recent_targets"),
    ],
)
def test_bad_input_raises_value_error(change, message):
    args = dict(disparity_px=np.full((H, W), 40.0, np.float32), Q=Q, start_px=[100, 100], end_px=[300, 120])
    args.update(change)
    with pytest.raises(ValueError, match=message):
        locate_dissection(**args)


def test_params_are_strict_and_checked():
    with pytest.raises(ValueError, match="odd"):
        DissectionPerceptionParams(smoothing_span=4)
    with pytest.raises(ValueError, match="odd"):
        DissectionPerceptionParams(hampel_window=8)
    with pytest.raises(ValueError):
        DissectionPerceptionParams(sample_step_px="1")
    with pytest.raises(ValueError):
        DissectionPerceptionParams(group_sise=30)
    with pytest.raises(ValueError, match="surface_end_px"):
        DissectionPerceptionParams(surface_end_px=10)
    p = DissectionPerceptionParams()
    assert (p.cross_half_width_px, p.smoothing_span, p.hampel_window, p.group_size, p.recent_excluded) == (20, 5, 7, 30, 3)
