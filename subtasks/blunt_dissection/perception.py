"""The dissection profile and the next target (Elek, Nagy et al. 2017, and the authors' MATLAB code).

Inputs: a disparity map aligned with the LEFT rectified image (H x W, pixels, NaN or <= 0 invalid;
x_right = x_left - d), the reprojection matrix Q (OpenCV convention: ``Q @ [u, v, d, 1]`` gives the
point in mm in the left camera frame, x right, y down, z forward, after division by w) and the
dissection line drawn by the surgeon, start and end in left-image pixels ``[u, v]``.

Steps (:func:`locate_dissection`):

1. ROI: start and end depth from the median disparity in a small patch at each point; keep the
   pixels of the band around the line (half-width: the cross window + ``surface_gap_px`` + 1.5 px
   of interpolation support) whose depth lies in [min(start, end) - ``roi_margin_mm``, max(start, end) +
   ``max_groove_depth_mm``].
2. Profile: the line is sampled every <= ``sample_step_px``; at each sample a window across the
   line (``cross_half_width_px`` each side, 1 px apart) samples the ROI disparity (bilinear,
   NaN-aware) in one vectorised gather; each window is smoothed by a moving average and its deepest
   interior local minimum of disparity (the deepest point: Z = f B / d) is the profile point.
   Where there is none, or the window is mostly invalid, the point falls back to the line sample
   with the disparity interpolated between the start and end disparities.
3. A Hampel filter on the across-line offset and the disparity replaces outliers (in either) by
   the window medians of both.
4. One curve: a robust polynomial (degree ``curve_degree``, Tukey biweight) through the reliable
   minima (:mod:`spm_builtins.subtasks.blunt_dissection.curve`); the profile lies on it between the first and
   the last reliable minimum (never extrapolated past the groove), the minima themselves beyond.
5. Sub-pixel disparity (with the right image): the profile's disparity, and the surface's beside
   the groove, re-matched with patches long along the line (:mod:`spm_builtins.subtasks.blunt_dissection.refine`);
   a re-match that jumps off its neighbours is dropped.
6. 3-D profile through Q; the surface under each profile point is interpolated (in disparity,
   exact for a plane) between the robust disparities read ``surface_gap_px`` beyond the two ends
   of its cross window; ``groove_depth_mm`` = profile Z - surface Z (positive: deeper than the surface).
7. Target: the profile is cut into groups of ``group_size`` points; candidates are the points
   whose groove was measured (re-matched), stands ``target_min_contrast_px`` out of the surface and
   lies ``end_margin_px`` or more from a clicked end; the group of least mean candidate depth that
   is not among the last ``recent_excluded`` picks (so the dissection advances evenly); its
   shallowest candidate (or its centre: ``target_in_group``), and the approach direction: the unit
   normal of a plane fitted to the surface points at the ends of the group's cross windows,
   pointing away from the camera (into the tissue). Its expected error
   (:mod:`spm_builtins.subtasks.blunt_dissection.uncertainty`) above ``max_expected_error_mm`` is a refusal.
8. Exposure: ``groove_depth_mm`` exceeds ``target_depth_mm`` by a margin (``exposure_margin_mm``,
   or ``exposure_sigmas`` x the depth's own noise) along ``exposed_fraction`` of the profile.
9. Confidence: the weakest of the components (each in [0, 1]) — the ROI band's valid fraction,
   the fraction of profile points that are real minima (not fallback, not outliers), the profile's
   continuity (steps across the line no steeper than ``max_offset_slope``), the mean stereo
   confidence along the profile (if a map is given) and the textured fraction of the band (if
   ``texture_gradient_min`` is set and the image given). Below ``min_confidence``: a refusal, whose
   reason names every failing component, and never a target. Continuity is what refuses noise: a
   random disparity map has minima everywhere, but they jump across the line from sample to sample.
   An intact surface (no groove yet) has no minima and is refused too: the first incision needs
   the surgeon's line itself, not this finder. With a target, the confidence is the probability
   that it lies within ``error_model.hit_radius_mm`` of the true line, from its expected error
   (the components only gate).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from spm.perception import PerceptionResult
from spm.plugins.lazy import lazy_import
from spm_builtins.subtasks.blunt_dissection.curve import CurveFit, fit_line_curve
from spm_builtins.subtasks.blunt_dissection.perception_params import BAND_SUPPORT_PX, DissectionPerceptionParams
from spm_builtins.subtasks.blunt_dissection.refine import refine_along_line
from spm_builtins.subtasks.blunt_dissection.signal import (
    local_minimum,
    moving_average,
    nanmedian_rows,
    rolling_median_sigma,
)
from spm_builtins.subtasks.blunt_dissection.uncertainty import ExpectedError, expected_target_error, hit_probability

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it

_ENDPOINT_MIN_VALID = 0.25
"""Share of an endpoint patch that must hold valid disparity for its depth to count."""


@dataclass
class DissectionResult:
    """Everything :func:`locate_dissection` computed, so a run can record and draw it.

    Pixels are ``[u, v]`` in the left rectified image; mm in the left camera frame. Profile arrays
    have one row per line sample, in order from start to end (empty when refused before profiling).
    """

    status: Literal["ok", "refused"]
    reason: str | None
    confidence: float
    components: dict[str, float]
    """The confidence components, each in [0, 1]; ``confidence`` is their minimum."""
    start_px: np.ndarray
    end_px: np.ndarray
    start_disparity_px: float
    end_disparity_px: float
    roi_depth_range_mm: tuple[float, float] | None
    roi_mask: np.ndarray
    """H x W bool: band pixels with valid disparity in the ROI depth range."""
    profile_px: np.ndarray
    """N x 2."""
    profile_offset_px: np.ndarray
    """N: signed distance across the line (along the unit normal ``(-t_v, t_u)``)."""
    profile_disparity_px: np.ndarray
    profile_mm: np.ndarray
    """N x 3."""
    surface_mm: np.ndarray
    """N x 3: the surface point on the same pixel ray."""
    groove_depth_mm: np.ndarray
    """N: profile Z - surface Z; NaN where the surface is unknown."""
    fallback_mask: np.ndarray
    outlier_mask: np.ndarray
    group_bounds: np.ndarray
    """G x 2: [first, stop) profile indices of each group."""
    group_depth_mm: np.ndarray
    """G: mean groove depth of each group (NaN where unknown)."""
    target: dict[str, Any] | None
    """{"px", "mm", "index", "group", "depth_mm", "approach", "approach_from"} or None."""
    exposed: bool
    exposure_fraction: float
    params: DissectionPerceptionParams
    elapsed_ms: float = 0.0
    groove_contrast_px: float = float("nan")
    """Median disparity by which the groove stands out of the surface along the profile."""
    surface_noise_px: float = float("nan")
    """Robust spread of the surface disparity about a straight line along the profile."""

    def to_json(self, full: bool = False) -> dict[str, Any]:
        """Plain JSON types (NaN becomes null). ``full`` adds every intermediate but the ROI mask."""
        out = {
            "status": self.status,
            "reason": self.reason,
            "confidence": round(self.confidence, 4),
            "profile_px": _plain(self.profile_px, 3),
            "profile_mm": _plain(self.profile_mm, 4),
            "groove_depth_mm": _plain(self.groove_depth_mm, 4),
            "target": None if self.target is None else {"px": self.target["px"], "mm": self.target["mm"],
                                                        "expected_error_mm": self.target.get("expected_error_mm")},
            "exposed": self.exposed,
        }
        if full:
            out.update(
                components={k: round(v, 4) for k, v in self.components.items()},
                start_px=_plain(self.start_px, 3),
                end_px=_plain(self.end_px, 3),
                start_disparity_px=_plain(self.start_disparity_px, 4),
                end_disparity_px=_plain(self.end_disparity_px, 4),
                roi_depth_range_mm=_plain(self.roi_depth_range_mm, 4),
                roi_pixels=int(self.roi_mask.sum()),
                profile_offset_px=_plain(self.profile_offset_px, 3),
                profile_disparity_px=_plain(self.profile_disparity_px, 4),
                fallback=self.fallback_mask.tolist(),
                outlier=self.outlier_mask.tolist(),
                group_bounds=self.group_bounds.tolist(),
                group_depth_mm=_plain(self.group_depth_mm, 4),
                target=self.target,
                exposure_fraction=round(self.exposure_fraction, 4),
                elapsed_ms=round(self.elapsed_ms, 3),
                params=self.params.model_dump(),
            )
        return out

    def to_perception_result(self) -> PerceptionResult:
        data = {k: v for k, v in self.to_json().items() if k not in ("confidence", "reason")}
        return PerceptionResult("dissection_profile", self.confidence, self.reason, data)

    def draw(self, left_image: np.ndarray) -> np.ndarray:
        """A BGR copy of ``left_image`` (grey or BGR, same size as the disparity) with the ROI tinted,
        the line (yellow), the profile (green; fallback orange, outliers red), group ticks, the target
        (magenta, with its approach direction) and the status."""
        img = _bgr8(left_image)
        if img.shape[:2] != self.roi_mask.shape:
            raise ValueError(f"image is {img.shape[1]}x{img.shape[0]}, the result {self.roi_mask.shape[1]}x{self.roi_mask.shape[0]}")
        if self.roi_mask.any():
            tint = np.array([255, 160, 0], np.float32)
            img[self.roi_mask] = (0.75 * img[self.roi_mask] + 0.25 * tint).astype(np.uint8)
        aa, s = cv2.LINE_AA, 16
        fix = lambda p: tuple(int(round(c * s)) for c in p)  # 4-bit sub-pixel coordinates
        cv2.line(img, fix(self.start_px), fix(self.end_px), (0, 255, 255), 1, aa, 4)
        if len(self.profile_px) > 1:
            pts = np.round(self.profile_px * s).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [pts], False, (0, 200, 0), 1, aa, 4)
        for mask, colour in ((self.fallback_mask, (0, 140, 255)), (self.outlier_mask, (0, 0, 255))):
            for p in self.profile_px[mask]:
                cv2.circle(img, fix(p), 2 * s, colour, 1, aa, 4)
        for first, _ in self.group_bounds[1:]:
            cv2.circle(img, fix(self.profile_px[first]), s, (255, 255, 255), -1, aa, 4)
        if self.target is not None:
            p = self.target["px"]
            cv2.circle(img, fix(p), 6 * s, (255, 0, 255), 2, aa, 4)
            cv2.putText(img, f"g{self.target['group']}", (int(p[0]) + 8, int(p[1]) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 0, 255), 1, aa)
        text = f"{self.status} conf {self.confidence:.2f}" + (f" exposed {self.exposure_fraction:.0%}" if self.status == "ok" else "")
        if self.target is not None and self.target.get("expected_error_mm") is not None:
            text += f" expected error {self.target['expected_error_mm']:.1f} mm"
        lines = [text] + ([self.reason[i : i + 70] for i in range(0, len(self.reason), 70)] if self.reason else [])
        for i, t in enumerate(lines):
            org = (6, 16 + 15 * i)
            cv2.putText(img, t, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, aa)
            cv2.putText(img, t, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255) if self.status == "ok" else (80, 80, 255), 1, aa)
        return img


def locate_dissection(
    disparity_px: np.ndarray,
    Q: np.ndarray,
    start_px: Sequence[float],
    end_px: Sequence[float],
    *,
    left_image: np.ndarray | None = None,
    right_image: np.ndarray | None = None,
    confidence_map: np.ndarray | None = None,
    recent_targets: Sequence[int] = (),
    params: DissectionPerceptionParams | None = None,
    earlier_depths_mm: Sequence[np.ndarray] = (),
) -> DissectionResult:
    """Find the dissection profile along the surgeon's line and the next target; see the module doc.

    ``recent_targets``: group indices of the earlier picks, oldest first (``result.target["group"]``).
    ``earlier_depths_mm``: the ``groove_depth_mm`` of the earlier status-ok perceptions of the same
    line, oldest first (mm, any length: resampled along the line); the exposure reads the last
    ``exposure_history - 1`` of them with this one (see the param).
    ``confidence_map``: H x W in [0, 1] from the stereo module (NaN counts as 0).
    ``right_image``: the rectified right view, same size (with ``left_image``: the profile's
    disparity is re-matched along the line, :mod:`spm_builtins.subtasks.blunt_dissection.refine`).
    Raises ValueError on malformed input; an unusable scene is a refusal, not an exception.
    """
    t0 = time.perf_counter()
    p = params or DissectionPerceptionParams()
    disp, Q, start, end = _check_inputs(disparity_px, Q, start_px, end_px, left_image, confidence_map, recent_targets)
    if right_image is not None and np.asarray(right_image).shape[:2] != disp.shape:
        raise ValueError(f"right_image has shape {np.asarray(right_image).shape}, the disparity {disp.shape}")
    d_start, d_end = (_patch_median(disp, pt, p.endpoint_patch_px) for pt in (start, end))
    z_start, z_end = (_depth(Q, pt[0], pt[1], d) for pt, d in ((start, d_start), (end, d_end)))
    reason = _endpoint_refusal(start, end, z_start, z_end)
    if reason is not None:
        return _early_refusal(reason, start=start, end=end, d_start=d_start, d_end=d_end, shape=disp.shape, params=p, t0=t0)

    m = _measure(disp, Q, start, end, (z_start, z_end), (d_start, d_end), left_image, right_image, p)
    components = _confidence_components(m.roi, m.line, m.profile, confidence_map, left_image, p)
    verdict = _Verdict(min(components.values()), [_REASONS[name](value, m.roi.z_range_mm) for name, value in components.items() if value < p.min_confidence])
    contrast = _groove_contrast(m.line, m.groove, m.profile, p)
    _gate_groove(verdict, contrast, m.groove, p)
    exposure = _exposure_fraction(m.groove.depth_mm, p, _fused_depth(m.groove.depth_mm, earlier_depths_mm, p.exposure_history))
    exposed = bool(not verdict.failing and exposure >= p.exposed_fraction)  # decided by the gates, not by the next target
    target = None if verdict.failing else _next_target(verdict, exposed, Q, m, contrast.needed_px, recent_targets, p)
    profile, groove = m.profile, m.groove
    return DissectionResult(
        status="refused" if verdict.failing else "ok", reason="; ".join(verdict.failing) if verdict.failing else None,
        confidence=float(verdict.confidence), components=components,
        groove_contrast_px=contrast.median_px, surface_noise_px=contrast.surface_noise_px,
        start_px=start, end_px=end, start_disparity_px=d_start, end_disparity_px=d_end,
        roi_depth_range_mm=m.roi.z_range_mm, roi_mask=m.roi.mask,
        profile_px=profile.px, profile_offset_px=profile.offset, profile_disparity_px=profile.disparity,
        profile_mm=groove.profile_mm, surface_mm=groove.surface_mm, groove_depth_mm=groove.depth_mm,
        fallback_mask=~profile.found, outlier_mask=profile.outlier,
        group_bounds=groove.bounds, group_depth_mm=groove.group_depth_mm,
        target=target, exposed=exposed, exposure_fraction=exposure, params=p,
        elapsed_ms=(time.perf_counter() - t0) * 1e3,
    )


# ------------------------------------------------------------------ the steps of locate_dissection


@dataclass(frozen=True)
class _Measurement:
    """Steps 1-6: what the finder measured along the line, before any judgement."""

    line: _Line
    roi: _Roi
    windows: _CrossWindows
    profile: _Profile
    groove: _Groove


def _measure(disp: np.ndarray, Q: np.ndarray, start: np.ndarray, end: np.ndarray, z_ends_mm: tuple[float, float], d_ends_px: tuple[float, float],
             left_image: np.ndarray | None, right_image: np.ndarray | None, p: DissectionPerceptionParams) -> _Measurement:
    """ROI, profile minima, outliers, curve, re-match and groove depth along a line whose ends have depth."""
    line = _sample_line(start, end, p)
    roi = _roi_band(disp, Q, line, z_ends_mm, p)
    windows = _cross_windows(roi.sampler, line, p)
    profile = _window_minima(windows, roi.sampler, line, d_ends_px, p)
    _replace_outliers(profile, p)
    _place_on_curve(profile, roi.sampler, line, p)
    if p.refine_disparity and left_image is not None and right_image is not None:
        _refine_profile(profile, left_image, right_image, line, p)
    groove = _measure_groove(Q, line, windows, profile, left_image, right_image, p)
    return _Measurement(line, roi, windows, profile, groove)


def _endpoint_refusal(start: np.ndarray, end: np.ndarray, z_start: float, z_end: float) -> str | None:
    """Why the line cannot be profiled (no depth at one of its ends, Z in mm), or None."""
    for name, pt, z in (("start", start, z_start), ("end", end, z_end)):
        if not (np.isfinite(z) and z > 0):
            return f"no valid disparity around the {name} point ({pt[0]:.0f}, {pt[1]:.0f})"
    return None


@dataclass(frozen=True)
class _Line:
    """The surgeon's line sampled for the profile; pixels ``[u, v]`` of the left rectified image."""

    start: np.ndarray
    end: np.ndarray
    length: float
    """px, start to end."""
    along: np.ndarray
    """Unit tangent, start to end."""
    normal: np.ndarray
    """Unit normal ``(-t_v, t_u)``: the direction of positive across-line offsets."""
    s: np.ndarray
    """N: distance of each sample from the start (px)."""
    points: np.ndarray
    """N x 2: the samples."""
    offsets: np.ndarray
    """M: the cross window's offsets (px), -``cross_half_width_px`` .. +``cross_half_width_px``."""

    @property
    def n(self) -> int:
        return len(self.s)

    def at(self, offset: np.ndarray) -> np.ndarray:
        """N x 2: the points ``offset`` (N, px) across the line from its samples."""
        return self.points + offset[:, None] * self.normal


def _sample_line(start: np.ndarray, end: np.ndarray, p: DissectionPerceptionParams) -> _Line:
    """Samples every <= ``sample_step_px`` from start to end (both included, at least two)."""
    length = float(np.hypot(*(end - start)))
    along = (end - start) / length
    n = max(2, math.ceil(length / p.sample_step_px - 1e-9) + 1)
    s = np.linspace(0.0, length, n)
    hw = p.cross_half_width_px
    return _Line(start, end, length, along, np.array([-along[1], along[0]]), s, start + s[:, None] * along, np.arange(-hw, hw + 1, dtype=np.float64))


@dataclass(frozen=True)
class _Roi:
    """Step 1: the band around the line, on its bounding box ``[x0, x1) x [y0, y1)`` of the image."""

    x0: int
    y0: int
    x1: int
    y1: int
    band: np.ndarray
    """Box-sized bool: inside the band."""
    valid: np.ndarray
    """Box-sized bool: in the band, valid disparity, depth in ``z_range_mm``."""
    mask: np.ndarray
    """H x W bool: ``valid`` placed in the image."""
    z_range_mm: tuple[float, float]
    sampler: _Sampler
    """Bilinear sampling of the disparity over ``valid``, in image pixels."""

    @property
    def band_count(self) -> int:
        return max(int(self.band.sum()), 1)


def _roi_band(disp: np.ndarray, Q: np.ndarray, line: _Line, z_ends_mm: tuple[float, float], p: DissectionPerceptionParams) -> _Roi:
    """The band (cross windows + ``surface_gap_px`` + the sampling support) whose disparity is valid
    and whose depth lies from ``roi_margin_mm`` nearer than the nearer end to ``max_groove_depth_mm``
    deeper than the deeper one."""
    h, w = disp.shape
    start, end, along, normal = line.start, line.end, line.along, line.normal
    reach = p.cross_half_width_px + p.surface_gap_px + BAND_SUPPORT_PX
    corners = np.array([start - BAND_SUPPORT_PX * along + reach * normal, end + BAND_SUPPORT_PX * along + reach * normal,
                        end + BAND_SUPPORT_PX * along - reach * normal, start - BAND_SUPPORT_PX * along - reach * normal])
    x0, y0 = (max(0, math.floor(corners[:, i].min())) for i in (0, 1))
    x1, y1 = min(w, math.ceil(corners[:, 0].max()) + 2), min(h, math.ceil(corners[:, 1].max()) + 2)
    band = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(band, np.round((corners - [x0, y0]) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    band = band.astype(bool)
    crop = disp[y0:y1, x0:x1]
    z_lo, z_hi = min(z_ends_mm) - p.roi_margin_mm, max(z_ends_mm) + p.max_groove_depth_mm
    valid = band & _in_depth_range(Q, crop, x0, y0, max(z_lo, 0.0), z_hi)
    mask = np.zeros((h, w), bool)
    mask[y0:y1, x0:x1] = valid
    sampler = _Sampler(np.where(valid, crop, 0.0).astype(np.float32), valid, x0, y0)
    return _Roi(x0, y0, x1, y1, band, valid, mask, (float(z_lo), float(z_hi)), sampler)


@dataclass(frozen=True)
class _CrossWindows:
    """The ROI disparity across the line at every sample (N x M), and beyond the windows' ends."""

    grid_u: np.ndarray
    grid_v: np.ndarray
    """N x M: image pixel of each window sample."""
    raw: np.ndarray
    """N x M: disparity (px), NaN where invalid."""
    beyond: np.ndarray
    """N x 2k: disparity of the window's ``k = surface_end_px`` end samples shifted ``surface_gap_px`` outwards."""


def _cross_windows(sampler: _Sampler, line: _Line, p: DissectionPerceptionParams) -> _CrossWindows:
    """One gather for all the cross windows and one for the surface beyond their ends."""
    offsets, normal, k, gap = line.offsets, line.normal, p.surface_end_px, p.surface_gap_px
    grid_u = line.points[:, 0:1] + offsets * normal[0]  # n x M
    grid_v = line.points[:, 1:2] + offsets * normal[1]
    outwards = np.concatenate([offsets[:k] - gap, offsets[-k:] + gap])
    beyond = sampler(*(line.points[:, i:i + 1] + outwards * normal[i] for i in (0, 1)))
    return _CrossWindows(grid_u, grid_v, sampler(grid_u, grid_v), beyond)


@dataclass
class _Profile:
    """The profile as the steps build it, one entry per line sample (px of the left rectified image)."""

    offset: np.ndarray
    """Across the line, along ``_Line.normal``."""
    disparity: np.ndarray
    found: np.ndarray
    """A real minimum (not a fallback to the line)."""
    outlier: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    minima_offset: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The minima's offsets after the Hampel filter, before the curve (what continuity judges)."""
    curve: CurveFit | None = None
    inside: np.ndarray | None = None
    """Between the first and the last reliable minimum (with a fitted curve)."""
    px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    refined: np.ndarray | None = None
    """The re-matched disparity (NaN where refused); None without the re-match."""
    match_sigma: np.ndarray | None = None

    @property
    def trusted(self) -> np.ndarray:
        return self.found & ~self.outlier

    @property
    def fitted(self) -> bool:
        return self.curve is not None and self.curve.fitted


def _window_minima(windows: _CrossWindows, sampler: _Sampler, line: _Line, d_ends: tuple[float, float], p: DissectionPerceptionParams) -> _Profile:
    """Step 2: the deepest interior local minimum of each smoothed window, or the line sample with
    the disparity interpolated between the ends (``d_ends``, px) where there is none or the window
    is mostly invalid."""
    raw = windows.raw
    pos, vertex, found = local_minimum(moving_average(raw, p.smoothing_span))
    found &= np.isfinite(raw).mean(axis=1) >= p.min_window_valid_fraction
    offset = np.where(found, pos - p.cross_half_width_px, 0.0)
    at = line.at(offset)
    d_prof = sampler(at[:, 0], at[:, 1])
    d_prof = np.where(np.isfinite(d_prof), d_prof, vertex)
    d_line = d_ends[0] + (d_ends[1] - d_ends[0]) * line.s / line.length
    return _Profile(offset=offset, disparity=np.where(found, d_prof, d_line), found=found)


def _replace_outliers(profile: _Profile, p: DissectionPerceptionParams) -> None:
    """Step 3: Hampel on offset and disparity; an outlier in either takes both window medians."""
    signals = np.stack([profile.offset, profile.disparity])
    med, sig = rolling_median_sigma(signals, p.hampel_window)
    with np.errstate(invalid="ignore"):
        outlier = (np.abs(signals - med) > np.maximum(p.hampel_sigmas * sig, p.hampel_floor_px)).any(axis=0)
    profile.offset, profile.disparity = np.where(outlier, med, signals)
    profile.outlier = outlier
    profile.minima_offset = profile.offset


def _place_on_curve(profile: _Profile, sampler: _Sampler, line: _Line, p: DissectionPerceptionParams) -> None:
    """Step 4: one continuous curve through the reliable minima; the profile lies on it between the
    first and the last of them (never extrapolated past the groove)."""
    if p.curve_degree is not None:
        profile.curve = fit_line_curve(line.s, profile.offset, profile.trusted, p.curve_degree)
    if profile.curve is not None and profile.curve.fitted:
        reliable, index = np.flatnonzero(profile.trusted), np.arange(line.n)
        inside = (index >= reliable[0]) & (index <= reliable[-1])
        offset = np.where(inside, profile.curve.offset_px, profile.offset)
        on_curve = sampler(line.points[:, 0] + offset * line.normal[0], line.points[:, 1] + offset * line.normal[1])
        profile.disparity = np.where(inside & np.isfinite(on_curve), on_curve, profile.disparity)
        profile.offset, profile.inside = offset, inside
    profile.px = line.at(profile.offset)


def _refine_profile(profile: _Profile, left_image: np.ndarray, right_image: np.ndarray, line: _Line, p: DissectionPerceptionParams) -> None:
    """Step 5: sub-pixel disparity at the groove bottom, patches long along the curve; a re-match
    that jumps off its neighbours is dropped."""
    slope = np.gradient(profile.offset, line.s) if line.n > 1 else np.zeros(line.n)
    tangent = line.along[None, :] + slope[:, None] * line.normal[None, :]
    if p.bottom_search_px > 0 and profile.fitted:
        tangent = _follow_bottom(profile, left_image, right_image, line, tangent, p)
    refined, match_sigma = _refine_on_crops(left_image, right_image, profile.px, tangent, profile.disparity, p)
    refined = _drop_jumps(refined, p)
    profile.refined = refined
    profile.match_sigma = np.where(np.isfinite(refined), match_sigma, np.nan)
    profile.disparity = np.where(np.isfinite(refined), refined, profile.disparity)


def _follow_bottom(profile: _Profile, left_image: np.ndarray, right_image: np.ndarray, line: _Line, tangent: np.ndarray,
                   p: DissectionPerceptionParams) -> np.ndarray:
    """Move the profile onto the deepest re-matched point across the curve (SGBM's minimum leans
    towards the gentler wall): only where bottoms were found, never further than the search
    reached. Returns the profile's tangents (N x 2, not unit) after the move."""
    assert profile.curve is not None and profile.inside is not None and p.curve_degree is not None
    shift = _deepest_across(left_image, right_image, profile.px, tangent, line.normal, profile.disparity, p)
    with_bottom = np.isfinite(shift) & profile.inside
    bottom = fit_line_curve(line.s, profile.offset + shift, with_bottom, p.curve_degree)
    if not bottom.fitted:
        return tangent
    found, index = np.flatnonzero(with_bottom), np.arange(line.n)
    span = (index >= found[0]) & (index <= found[-1])
    moved = np.clip(bottom.offset_px - profile.offset, -p.bottom_search_px, p.bottom_search_px)
    profile.offset = np.where(span, profile.offset + moved, profile.offset)
    profile.curve = replace(profile.curve, residual_sigma_px=bottom.residual_sigma_px)
    profile.px = line.at(profile.offset)
    return line.along[None, :] + np.gradient(profile.offset, line.s)[:, None] * line.normal[None, :]


@dataclass(frozen=True)
class _Groove:
    """Step 6: the profile in 3-D and the surface under it (mm, left camera frame), per line sample."""

    profile_mm: np.ndarray
    surface_disparity_px: np.ndarray
    surface_mm: np.ndarray
    depth_mm: np.ndarray
    """Profile Z - surface Z; NaN where the surface is unknown."""
    bounds: np.ndarray
    """G x 2: [first, stop) profile indices of each group."""
    group_depth_mm: np.ndarray


def _measure_groove(Q: np.ndarray, line: _Line, windows: _CrossWindows, profile: _Profile, left_image: np.ndarray | None,
                    right_image: np.ndarray | None, p: DissectionPerceptionParams) -> _Groove:
    """The surface disparity under each profile point, interpolated (in disparity, exact for a plane)
    between the robust disparities beyond the two ends of its cross window; re-matched like the
    profile when the profile was, or the groove depth mixes two matchers' biases."""
    hw, gap, k = p.cross_half_width_px, p.surface_gap_px, p.surface_end_px
    d_left, d_right = nanmedian_rows(np.stack([windows.beyond[:, :k], windows.beyond[:, -k:]]))
    o_left, o_right = -hw - gap + (k - 1) / 2, hw + gap - (k - 1) / 2
    if profile.refined is not None and left_image is not None and right_image is not None:
        d_left, d_right = _rematched_surface(left_image, right_image, line, (o_left, o_right), (d_left, d_right), p)
    d_surf = np.where(np.isfinite(d_left) & np.isfinite(d_right),
                      d_left + (d_right - d_left) * (profile.offset - o_left) / (o_right - o_left),
                      np.where(np.isfinite(d_left), d_left, d_right))
    profile_mm = _reproject(Q, profile.px[:, 0], profile.px[:, 1], profile.disparity)
    surface_mm = _reproject(Q, profile.px[:, 0], profile.px[:, 1], d_surf)
    depth = profile_mm[:, 2] - surface_mm[:, 2]
    bounds = _group_bounds(line.n, p.group_size)
    return _Groove(profile_mm, d_surf, surface_mm, depth, bounds, _group_means(depth, np.isfinite(depth), bounds))


def _rematched_surface(left_image: np.ndarray, right_image: np.ndarray, line: _Line, offsets_px: tuple[float, float],
                       sgbm_px: tuple[np.ndarray, np.ndarray], p: DissectionPerceptionParams) -> tuple[np.ndarray, np.ndarray]:
    """The surface disparity on both sides (``offsets_px`` across the line) re-matched along the line
    at every :data:`REMATCH_EVERY`-th sample (the surface is smooth), interpolated between; SGBM's
    (``sgbm_px``) where the re-match does not hold."""
    n = line.n
    tangent_line = np.broadcast_to(line.along, (n, 2))
    every = np.arange(0, n, REMATCH_EVERY)
    points = np.concatenate([line.points[every] + o * line.normal for o in offsets_px])
    both = _refine_on_crops(left_image, right_image, points, np.concatenate([tangent_line[every], tangent_line[every]]),
                            np.concatenate([d[every] for d in sgbm_px]), p)[0]
    m = len(every)
    d_left, d_right = (_keep_refined(_interpolated(every, _drop_jumps(part, p), n), d, p) for part, d in ((both[:m], sgbm_px[0]), (both[m:], sgbm_px[1])))
    return d_left, d_right


def _group_means(values: np.ndarray, use: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """G: mean of ``values`` over the ``use`` samples of each group (NaN where none)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.add.reduceat(np.where(use, values, 0.0), bounds[:, 0]) / np.add.reduceat(use, bounds[:, 0])


def _exposure_fraction(groove_mm: np.ndarray, p: DissectionPerceptionParams, fused_mm: np.ndarray | None = None) -> float:
    """Step 8: the share of the profile deeper than ``target_depth_mm`` by the margin its own noise
    calls for; with ``fused_mm`` (the depth over the last perceptions, :func:`_fused_depth`) that
    depth is judged, against the margin of this perception's ``groove_mm``."""
    margin = _exposure_margin_mm(groove_mm, p)
    depth = groove_mm if fused_mm is None else fused_mm
    with np.errstate(invalid="ignore"):
        return float(np.mean(depth - margin >= p.target_depth_mm))


def _fused_depth(current_mm: np.ndarray, earlier_mm: Sequence[np.ndarray], history: int) -> np.ndarray:
    """Per point of ``current_mm`` (N, mm): the lower median of it and the last ``history - 1``
    profiles of ``earlier_mm`` (each resampled onto the N points by its relative position along the
    line), NaN counting as the shallowest; NaN where that median is unmeasured."""
    current = np.asarray(current_mm, float)
    n = len(current)
    rows = [current]
    for earlier in list(earlier_mm)[-(history - 1):] if history > 1 else []:
        e = np.asarray(earlier, float)
        if e.ndim != 1 or len(e) < 2 or n < 2:
            continue
        rows.append(_resampled(e, n))
    if len(rows) == 1:
        return current
    stack = np.where(np.isfinite(np.stack(rows)), np.stack(rows), -np.inf)
    fused = np.sort(stack, axis=0)[(len(rows) - 1) // 2]
    return np.where(np.isfinite(fused), fused, np.nan)


def _resampled(values: np.ndarray, n: int) -> np.ndarray:
    """``values`` sampled evenly along a line, linearly resampled to ``n`` points of the same span;
    a point next to an unmeasured (NaN) one is NaN."""
    src = np.linspace(0.0, 1.0, len(values))
    dst = np.linspace(0.0, 1.0, n)
    j = np.clip(np.searchsorted(src, dst, side="right") - 1, 0, len(values) - 2)
    w = (dst - src[j]) / (src[j + 1] - src[j])
    return values[j] * (1 - w) + values[j + 1] * w


def _confidence_components(roi: _Roi, line: _Line, profile: _Profile, confidence_map: np.ndarray | None, left_image: np.ndarray | None,
                           p: DissectionPerceptionParams) -> dict[str, float]:
    """Step 9: the confidence components, each in [0, 1]."""
    spacing = line.length / (line.n - 1)
    steps = np.abs(np.diff(profile.minima_offset))  # the raw minima: noise has minima too, but they jump across the line
    components = {
        "roi_valid": float(roi.valid.sum()) / roi.band_count,
        "minima": float(np.mean(profile.trusted)),
        "continuity": float(np.mean(steps <= p.max_offset_slope * spacing + 1.0)),
    }
    if confidence_map is not None:
        cmap = np.asarray(confidence_map, np.float32)
        c = _Sampler(np.nan_to_num(cmap, nan=0.0), np.isfinite(cmap), 0, 0)(profile.px[:, 0], profile.px[:, 1])
        components["confidence_map"] = float(np.mean(np.nan_to_num(c, nan=0.0)))
    if p.texture_gradient_min is not None and left_image is not None:
        g = _grey32(np.asarray(left_image)[roi.y0:roi.y1, roi.x0:roi.x1])
        mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
        components["texture"] = float((roi.band & (mag >= p.texture_gradient_min)).sum()) / roi.band_count
    return components


@dataclass
class _Verdict:
    """The confidence so far and the reasons for a refusal (none: ok)."""

    confidence: float
    failing: list[str]

    def refuse(self, reason: str, confidence_at_most: float) -> None:
        self.failing.append(reason)
        self.confidence = min(self.confidence, confidence_at_most)


@dataclass(frozen=True)
class _Contrast:
    """How far the groove stands out of the surface (disparity, px)."""

    median_px: float
    surface_noise_px: float
    needed_px: float
    """At least ``min_groove_contrast_px`` and ``groove_contrast_sigmas`` x the surface noise."""


def _groove_contrast(line: _Line, groove: _Groove, profile: _Profile, p: DissectionPerceptionParams) -> _Contrast:
    d_surf = groove.surface_disparity_px
    with np.errstate(invalid="ignore"):
        contrast = float(np.nanmedian(d_surf - profile.disparity)) if np.isfinite(d_surf - profile.disparity).any() else float("nan")
    noise = _surface_noise(line.s, d_surf)
    needed = max(p.min_groove_contrast_px, p.groove_contrast_sigmas * noise) if np.isfinite(noise) else p.min_groove_contrast_px
    return _Contrast(contrast, noise, needed)


def _gate_groove(verdict: _Verdict, contrast: _Contrast, groove: _Groove, p: DissectionPerceptionParams) -> None:
    """If the components passed: refuse a groove the rig cannot resolve, or one measured nowhere."""
    if verdict.failing:
        return
    c, needed, noise = contrast.median_px, contrast.needed_px, contrast.surface_noise_px
    if not c >= needed:
        verdict.refuse(
            f"the groove is not resolved: its median disparity contrast {c:.2f} px is below {needed:.2f} px "
            f"(at least {p.min_groove_contrast_px:g} px and {p.groove_contrast_sigmas:g} x the surface noise {noise:.2f} px; too far, or no groove yet)",
            max(0.0, c / needed) * p.min_confidence if np.isfinite(c) else 0.0,
        )
    elif not np.isfinite(groove.group_depth_mm).any():
        verdict.refuse("the groove depth could not be measured anywhere (no surface at the window ends)", 0.0)


def _target_candidates(line: _Line, profile: _Profile, groove: _Groove, contrast_px: float, p: DissectionPerceptionParams) -> np.ndarray:
    """Where the groove is measured: re-matched (or a real, consistent minimum without the right
    image), resolved against the surface by ``contrast_px``, away from the uncertain clicked ends."""
    measured = np.isfinite(profile.refined) if profile.refined is not None else profile.trusted
    with np.errstate(invalid="ignore"):
        resolved = groove.surface_disparity_px - profile.disparity >= contrast_px
    return measured & resolved & (line.s >= p.end_margin_px) & (line.s <= line.length - p.end_margin_px)


def _next_target(verdict: _Verdict, exposed: bool, Q: np.ndarray, m: _Measurement, needed_px: float, recent_targets: Sequence[int],
                 p: DissectionPerceptionParams) -> dict[str, Any] | None:
    """Step 7: the next target and its approach, or None; a missing or too uncertain target of a
    groove not yet exposed is a refusal (in ``verdict``). With a target, the confidence becomes
    its hit probability."""
    line, windows, profile, groove = m.line, m.windows, m.profile, m.groove
    contrast_px = max(needed_px, p.target_min_contrast_px)
    candidate = _target_candidates(line, profile, groove, contrast_px, p)
    candidate_depth = _group_means(groove.depth_mm, candidate, groove.bounds)  # groups ranked by what was measured in them
    if not np.isfinite(candidate_depth).any():
        if not exposed:
            verdict.refuse(f"no part of the line shows the groove clearly enough for a target (a disparity contrast of "
                           f"{contrast_px:.2f} px, {p.end_margin_px:g} px or more from the clicked ends)", p.min_confidence * 0.5)
        return None
    line_sigma = profile.curve.residual_sigma_px if profile.curve is not None and profile.curve.fitted else float("nan")
    tried: list[tuple[dict[str, Any], ExpectedError]] = []
    while len(tried) < len(groove.bounds):
        target = _choose_target(candidate_depth, groove.bounds, list(recent_targets), p.recent_excluded, profile.px, groove.profile_mm,
                                np.where(candidate, groove.depth_mm, np.nan) if p.target_in_group == "shallowest" else None, p.target_smooth,
                                None if profile.fitted else profile.minima_offset, also_skip={t["group"] for t, _ in tried})
        if target is None:
            break
        target_mm = _target_point(Q, profile.px, np.where(candidate, profile.disparity, np.nan), target["index"], p.target_fit_half_px)
        target["mm"] = [round(float(c), 4) for c in target_mm]
        bound = groove.bounds[target["group"]]
        target["approach"], target["approach_from"] = _approach(Q, windows.raw, windows.grid_u, windows.grid_v, bound, p.surface_end_px, target_mm)
        error = expected_target_error(Q, target_mm, profile.disparity, bound, line_sigma, p.error_model, profile.match_sigma, refined=profile.refined is not None)
        target["expected_error_mm"] = round(error.total_mm, 4)
        target["expected_error"] = error.to_json()
        tried.append((target, error))
        if exposed or error.total_mm <= p.max_expected_error_mm or not p.try_other_groups:
            break
    target, error = tried[0] if not (exposed or tried[-1][1].total_mm <= p.max_expected_error_mm) else tried[-1]
    verdict.confidence = hit_probability(error.total_mm, p.error_model.hit_radius_mm)  # the components gate; this is the chance of a hit
    if not exposed and not (error.total_mm <= p.max_expected_error_mm):
        others = f"; the targets of {len(tried) - 1} other groups were too uncertain as well" if len(tried) > 1 else ""
        verdict.refuse(f"the target is too uncertain: expected error {error.total_mm:.2f} mm above {p.max_expected_error_mm:g} mm "
                       f"(disparity spread {error.disparity_sigma_px:.2f} px = {error.depth_mm:.2f} mm in depth at Z {error.z_mm:.0f} mm; "
                       f"line spread {error.lateral_mm:.2f} mm){others}", p.min_confidence * 0.5)
        return None
    if len(tried) > 1:
        target["uncertain_groups_skipped"] = [t["group"] for t, _ in tried[:-1]]
    return target


_REASONS = {
    "roi_valid": lambda v, r: f"only {v:.0%} of the ROI band has valid disparity within the depth range [{r[0]:.1f}, {r[1]:.1f}] mm",
    "minima": lambda v, r: f"only {v:.0%} of the profile has a groove minimum (the rest fell back to the line or were outliers)",
    "continuity": lambda v, r: f"the profile is continuous along only {v:.0%} of its steps",
    "confidence_map": lambda v, r: f"the stereo confidence along the profile is only {v:.2f}",
    "texture": lambda v, r: f"only {v:.0%} of the ROI band is textured",
}


# ----------------------------------------------------------------------------------------- helpers


def _target_point(Q: np.ndarray, profile_px: np.ndarray, d_candidates: np.ndarray, i: int, half: int) -> np.ndarray:
    """The target (mm, left camera frame) at profile point ``i``, its disparity read off a parabola
    fitted to the candidates' disparities (NaN elsewhere) within ``half`` samples of it: the point
    was chosen as the shallowest of noisy values, so its own value reads shallow (the winner's
    curse); a parabola keeps the shape of a ridge that a straight line would average away."""
    lo, hi = max(0, i - half), min(len(d_candidates), i + half + 1)
    idx = np.arange(lo, hi)
    ok = np.isfinite(d_candidates[lo:hi])
    d = d_candidates[i]
    if half > 0 and ok.sum() >= 7:
        coef = np.polyfit(idx[ok] - i, d_candidates[lo:hi][ok], 2)
        d = float(coef[-1])
    return _reproject(Q, profile_px[i:i + 1, 0], profile_px[i:i + 1, 1], np.array([d]))[0]


def _deepest_across(left_image: np.ndarray, right_image: np.ndarray, profile_px: np.ndarray, tangent: np.ndarray, normal: np.ndarray,
                    d_prof: np.ndarray, p: DissectionPerceptionParams) -> np.ndarray:
    """Per profile point, the shift along the line's ``normal`` (px, within +-``bottom_search_px``)
    of the deepest re-matched disparity across the curve, to sub-pixel by a parabola through the
    smallest disparity and its two neighbours; NaN where the deepest lies at the edge of the search
    or fewer than three shifts re-matched."""
    step = p.bottom_step_px
    shifts = step * np.arange(-(p.bottom_search_px // step), p.bottom_search_px // step + 1, dtype=np.float64)
    every = slice(None, None, REMATCH_EVERY)  # a cubic through every third point is as good, at a third of the cost
    pts, m = profile_px[every], len(profile_px[every])
    batch = np.concatenate([pts + o * normal for o in shifts])  # one re-match for every shift at once
    matched = _refine_on_crops(left_image, right_image, batch, np.tile(tangent[every], (len(shifts), 1)), np.tile(d_prof[every], len(shifts)), p)[0]
    across = _drop_jumps(matched.reshape(len(shifts), m), p).T  # m x shifts
    rows = np.arange(len(across))
    finite = np.isfinite(across)
    best = np.argmin(np.where(finite, across, np.inf), axis=1)
    interior = (best > 0) & (best < len(shifts) - 1) & (finite.sum(axis=1) >= 3)
    b = np.clip(best, 1, len(shifts) - 2)
    c0, c1, c2 = across[rows, b - 1], across[rows, b], across[rows, b + 1]
    curvature = c0 - 2.0 * c1 + c2
    with np.errstate(invalid="ignore", divide="ignore"):
        vertex = np.where(curvature > 1e-9, 0.5 * (c0 - c2) / curvature, np.nan)
    out = np.full(len(profile_px), np.nan)
    out[every] = np.where(interior & np.isfinite(vertex), shifts[b] + step * np.clip(vertex, -0.5, 0.5), np.nan)
    return out


REMATCH_EVERY = 3
"""The bottom search and the surface re-match take every third profile sample."""


def _drop_jumps(refined: np.ndarray, p: DissectionPerceptionParams) -> np.ndarray:
    """``refined`` (one signal along the line, or rows of them) with NaN where a re-match jumps off
    its neighbours along the line (Hampel test over ``hampel_window + 2`` samples): such a match
    locked onto a wall or a repeated pattern."""
    med, sigma = rolling_median_sigma(refined, p.hampel_window + 2)
    out = refined.copy()
    with np.errstate(invalid="ignore"):
        out[np.abs(refined - med) > np.maximum(p.hampel_sigmas * sigma, p.hampel_floor_px)] = np.nan
    return out


def _interpolated(at: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``values`` known at sample indices ``at`` (NaN: unknown), linearly interpolated to 0..n-1
    between known neighbours; NaN outside the known span or across a gap of more than 2 spacings."""
    ok = np.isfinite(values)
    out = np.full(n, np.nan)
    if ok.sum() < 2:
        out[at[ok]] = values[ok]
        return out
    xs, ys = at[ok], values[ok]
    grid = np.arange(n)
    out = np.interp(grid, xs, ys, left=np.nan, right=np.nan)
    gap = np.diff(xs) > 2 * REMATCH_EVERY
    if gap.any():  # no bridging over a run of refused re-matches
        seg = np.searchsorted(xs, grid, side="right") - 1
        inside = (seg >= 0) & (seg < len(gap))
        out[inside & gap[np.clip(seg, 0, len(gap) - 1)]] = np.nan
    return out


def _keep_refined(refined: np.ndarray, sgbm: np.ndarray, p: DissectionPerceptionParams) -> np.ndarray:
    """The re-matched disparity where it holds (:func:`_drop_jumps`), SGBM's elsewhere."""
    kept = _drop_jumps(refined, p)
    return np.where(np.isfinite(kept), kept, sgbm)


def _exposure_margin_mm(groove: np.ndarray, p: DissectionPerceptionParams) -> float:
    """The depth margin (mm) of the exposure decision: the robust spread of the groove depth about
    its running median along the profile, times ``exposure_sigmas``, at least ``exposure_margin_mm``."""
    med, _ = rolling_median_sigma(groove, 9)
    resid = (groove - med)[np.isfinite(groove - med)]
    noise = float(1.4826 * np.median(np.abs(resid - np.median(resid)))) if resid.size >= 10 else float("inf")
    return max(p.exposure_margin_mm, p.exposure_sigmas * noise)


def _refine_on_crops(left_image: np.ndarray, right_image: np.ndarray, profile_px: np.ndarray, tangent: np.ndarray,
                     d_prof: np.ndarray, p: DissectionPerceptionParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`refine_along_line` on grey float crops of the two views around the profile (the right
    crop shifted by the disparities); the refined disparity in full-image pixels (NaN where refused)
    and its standard deviation (px)."""
    h, w = np.asarray(left_image).shape[:2]
    reach = p.refine_half_length_px + p.refine_half_width_px + 2
    ok = np.isfinite(d_prof)
    if not ok.any():
        return np.full(len(d_prof), np.nan), np.full(len(d_prof), np.nan)
    x0 = max(0, math.floor(profile_px[:, 0].min()) - reach)
    x1 = min(w, math.ceil(profile_px[:, 0].max()) + reach + 1)
    y0 = max(0, math.floor(profile_px[:, 1].min()) - reach)
    y1 = min(h, math.ceil(profile_px[:, 1].max()) + reach + 1)
    xr0 = max(0, x0 - math.ceil(np.nanmax(d_prof) + p.refine_search_px) - 1)
    xr1 = max(xr0 + 1, x1 - max(0, math.floor(np.nanmin(d_prof) - p.refine_search_px)))
    left = _grey32(np.asarray(left_image)[y0:y1, x0:x1])
    right = _grey32(np.asarray(right_image)[y0:y1, xr0:xr1])
    shift = xr0 - x0  # a right-crop column is x_right - xr0 = (x - x0) - (d + xr0 - x0)
    r = refine_along_line(left, right, profile_px - [x0, y0], tangent, d_prof + shift,
                          half_length_px=p.refine_half_length_px, half_width_px=p.refine_half_width_px,
                          search_px=p.refine_search_px, step_px=p.refine_step_px, min_score=p.refine_min_score)
    return r.disparity_px - shift, r.sigma_px


def _surface_noise(s: np.ndarray, d_surf: np.ndarray) -> float:
    """Robust spread (px) of the surface disparity about a straight line along the profile: a plane's
    disparity is linear along a straight image line, so what is left is the matcher's noise."""
    ok = np.isfinite(d_surf)
    if ok.sum() < 10:
        return float("nan")
    coef = np.polyfit(s[ok], d_surf[ok], 1)
    res = d_surf[ok] - np.polyval(coef, s[ok])
    return float(1.4826 * np.median(np.abs(res - np.median(res))))


def _check_inputs(disparity, Q, start_px, end_px, left_image, confidence_map, recent_targets):
    disp = np.asarray(disparity)
    if disp.ndim != 2 or disp.size == 0 or not np.issubdtype(disp.dtype, np.number):
        raise ValueError(f"disparity must be a non-empty H x W numeric array, got shape {disp.shape} of {disp.dtype}")
    disp = disp.astype(np.float32, copy=False)
    h, w = disp.shape
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape != (4, 4) or not np.isfinite(Q).all():
        raise ValueError(f"Q must be a finite 4 x 4 reprojection matrix, got shape {Q.shape}")
    pts = []
    for name, pt in (("start", start_px), ("end", end_px)):
        a = np.asarray(pt, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.isfinite(a).all():
            raise ValueError(f"{name}_px must be [u, v], got {pt!r}")
        if not (0 <= a[0] <= w - 1 and 0 <= a[1] <= h - 1):
            raise ValueError(f"{name}_px {a.tolist()} is outside the {w}x{h} image")
        pts.append(a)
    if np.hypot(*(pts[1] - pts[0])) < 2.0:
        raise ValueError(f"start_px and end_px must be at least 2 px apart, got {pts[0].tolist()} and {pts[1].tolist()}")
    if left_image is not None:
        img = np.asarray(left_image)
        if img.shape[:2] != (h, w) or img.ndim not in (2, 3):
            raise ValueError(f"left_image has shape {img.shape}, the disparity {(h, w)}")
    if confidence_map is not None:
        c = np.asarray(confidence_map)
        if c.shape != (h, w):
            raise ValueError(f"confidence_map has shape {c.shape}, the disparity {(h, w)}")
        if np.nanmin(c, initial=0.0) < 0 or np.nanmax(c, initial=1.0) > 1:
            raise ValueError("confidence_map values must lie in [0, 1]")
    for r in recent_targets:
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)):
            raise ValueError(f"recent_targets must be group indices (int), got {r!r}")
    return disp, Q, pts[0], pts[1]


def _grey32(img: np.ndarray) -> np.ndarray:
    """Grey float32 on the 8-bit scale (uint16 and float in [0, 1] rescaled)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3] if img.dtype == np.uint8 else img[..., :3].astype(np.float32), cv2.COLOR_BGR2GRAY)
    g = img.astype(np.float32)
    if img.dtype == np.uint16:
        g /= 257.0
    elif np.issubdtype(img.dtype, np.floating) and np.nanmax(g, initial=0.0) <= 1.0:
        g *= 255.0
    return g


def _bgr8(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = cv2.normalize(np.nan_to_num(img.astype(np.float32)), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return np.ascontiguousarray(img[..., :3]).copy()
    raise ValueError(f"expected a grey or BGR image, got shape {img.shape}")


def _depth(Q: np.ndarray, u, v, d):
    """Z (mm) of pixel(s) (u, v) with disparity d through Q."""
    return (Q[2, 0] * u + Q[2, 1] * v + Q[2, 2] * d + Q[2, 3]) / (Q[3, 0] * u + Q[3, 1] * v + Q[3, 2] * d + Q[3, 3])


def _reproject(Q: np.ndarray, u: np.ndarray, v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """N x 3 points (mm, left camera frame) of pixels (u, v) with disparities d; NaN where d is."""
    hom = np.stack([u, v, d, np.ones_like(u)], axis=-1) @ Q.T
    with np.errstate(invalid="ignore", divide="ignore"):
        return hom[:, :3] / hom[:, 3:]


def _patch_median(disp: np.ndarray, pt: np.ndarray, half: int) -> float:
    u, v = int(round(pt[0])), int(round(pt[1]))
    patch = disp[max(0, v - half) : v + half + 1, max(0, u - half) : u + half + 1]
    good = patch[np.isfinite(patch) & (patch > 0)]
    if good.size < max(1, _ENDPOINT_MIN_VALID * patch.size):
        return float("nan")
    return float(np.median(good))


class _Sampler:
    """NaN-aware bilinear sampling of an image given as values (0 where invalid) and a validity
    mask, whose pixel (0, 0) is image pixel (x0, y0): invalid or outside corners drop out and the
    rest are renormalised; NaN where they carry less than half of the weight. Two ``cv2.remap``
    calls for any number of points (OpenCV's 1/32 px interpolation table)."""

    def __init__(self, values: np.ndarray, valid: np.ndarray, x0: int, y0: int):
        self.values, self.valid = values.astype(np.float32, copy=False), valid.astype(np.float32)
        self.x0, self.y0 = x0, y0

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        mu = (np.asarray(u, np.float64) - self.x0).astype(np.float32)
        mv = (np.asarray(v, np.float64) - self.y0).astype(np.float32)
        flat = (mu.reshape(1, -1), mv.reshape(1, -1)) if mu.ndim != 2 else (mu, mv)
        total = cv2.remap(self.values, *flat, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        weight = cv2.remap(self.valid, *flat, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(weight >= 0.5 - 1e-6, total.astype(np.float64) / weight, np.nan)
        return out.reshape(mu.shape)


def _in_depth_range(Q: np.ndarray, disp: np.ndarray, x0: int, y0: int, z_lo: float, z_hi: float) -> np.ndarray:
    """Mask of valid disparities (finite, > 0) whose depth lies in [z_lo, z_hi]; ``disp`` is the crop
    whose pixel (0, 0) is image pixel (x0, y0). For an OpenCV Q (depth a function of d alone) the
    depth range becomes a disparity range, else depth is computed per pixel."""
    if not Q[2, :2].any() and not Q[3, :2].any():
        zs = np.array([z_lo, z_hi], np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            ds = (Q[2, 3] - zs * Q[3, 3]) / (zs * Q[3, 2] - Q[2, 2])  # Z(d) = (Q22 d + Q23) / (Q32 d + Q33)
        lo, hi = np.nanmin(ds), np.nanmax(ds)
        z_mid = _depth(Q, 0, 0, 0.5 * (lo + hi)) if np.isfinite(lo + hi) else np.nan
        if np.isfinite(z_mid) and z_lo <= z_mid <= z_hi:  # monotonic and in front of the camera
            return (disp > 0) & (disp >= lo) & (disp <= hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = _depth(Q, np.arange(x0, x0 + disp.shape[1])[None, :], np.arange(y0, y0 + disp.shape[0])[:, None], disp)
        return (disp > 0) & (z >= z_lo) & (z <= z_hi)


def _group_bounds(n: int, size: int) -> np.ndarray:
    """[first, stop) of consecutive groups of ``size`` points; a tail shorter than half a group
    joins the last full group."""
    starts = list(range(0, n, size))
    if len(starts) > 1 and n - starts[-1] < size / 2:
        starts.pop()
    stops = starts[1:] + [n]
    return np.array(list(zip(starts, stops)), dtype=np.int64).reshape(-1, 2)


def _choose_target(group_depth, bounds, recent, excluded, profile_px, profile_mm, groove=None, smooth: int = 5, offset=None,
                   also_skip: set[int] | frozenset[int] = frozenset()) -> dict[str, Any] | None:
    """The group of least mean groove depth not among the last ``excluded`` picks (fewer if every
    measured group was picked that recently) nor in ``also_skip`` (None if no group is left); its shallowest point of ``groove`` (moving average of
    ``smooth`` samples, NaN-aware; NaN marks untrusted points), or its centre point without
    ``groove``. Points whose across-line ``offset`` strays more than :data:`TARGET_OFFSET_PX` from
    the group's median offset are not candidates (a minimum found on the surface beside the groove)."""
    order = [int(g) for g in np.argsort(np.where(np.isfinite(group_depth), group_depth, np.inf)) if np.isfinite(group_depth[g]) and int(g) not in also_skip]
    choice = None
    for k in range(min(excluded, len(recent)), -1, -1):
        skip = set(recent[len(recent) - k :]) if k else set()
        choice = next((g for g in order if g not in skip), None)
        if choice is not None:
            break
    if choice is None:
        return None
    a, b = bounds[choice]
    i = int(a + (b - a) // 2)
    if groove is not None:
        depth = np.asarray(groove[a:b], float)
        if offset is not None:
            off = np.asarray(offset[a:b], float)
            depth = np.where(np.abs(off - np.median(off)) <= TARGET_OFFSET_PX, depth, np.nan)
        shallowest = _shallowest(depth, smooth)
        i = i if shallowest is None else int(a + shallowest)
    return {"px": [round(float(c), 3) for c in profile_px[i]], "mm": [round(float(c), 4) for c in profile_mm[i]],
            "index": i, "group": int(choice), "depth_mm": round(float(group_depth[choice]), 4)}


TARGET_OFFSET_PX = 3.0


def _shallowest(depth: np.ndarray, smooth: int) -> int | None:
    """Index of the least (NaN-aware) moving average of ``depth`` over ``smooth`` samples; None if none is finite."""
    finite = np.isfinite(depth)
    if not finite.any():
        return None
    kernel = np.ones(max(1, min(smooth, len(depth))))
    total = np.convolve(np.where(finite, depth, 0.0), kernel, mode="same")
    count = np.convolve(finite.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where((count > 0) & finite, total / count, np.inf)  # only a trusted point itself can be the target
    return int(np.argmin(mean))


def _approach(Q, raw, grid_u, grid_v, bound, k, target_mm) -> tuple[list[float], str]:
    """Unit normal of the plane through the surface samples at the ends of the group's cross windows,
    pointing away from the camera (+z); the viewing ray through the target if too few or collinear."""
    a, b = bound
    ends = np.concatenate([np.arange(k), np.arange(raw.shape[1] - k, raw.shape[1])])
    pts = _reproject(Q, grid_u[a:b, ends].ravel(), grid_v[a:b, ends].ravel(), raw[a:b, ends].ravel())
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) >= 6:
        centred = pts - pts.mean(axis=0)
        _, sv, vt = np.linalg.svd(centred, full_matrices=False)
        if sv[1] > 1e-3 * sv[0] and sv[1] > 1e-6:
            nrm = vt[2] * (1.0 if vt[2][2] >= 0 else -1.0)
            return [round(float(c), 6) for c in nrm / np.linalg.norm(nrm)], "surface_plane"
    ray = np.asarray(target_mm, dtype=np.float64)
    return [round(float(c), 6) for c in ray / np.linalg.norm(ray)], "view_ray"


def _plain(a, digits: int):
    """Nested lists of rounded floats, None for NaN."""
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        return round(float(arr), digits) if np.isfinite(arr) else None
    out = np.round(arr, digits).astype(object)
    out[~np.isfinite(arr)] = None
    return out.tolist()


def _early_refusal(reason: str, *, start, end, d_start, d_end, shape, params, t0) -> DissectionResult:
    e2, e3 = np.zeros((0, 2)), np.zeros((0, 3))
    e1, eb = np.zeros(0), np.zeros(0, bool)
    return DissectionResult(
        status="refused", reason=reason, confidence=0.0, components={},
        start_px=start, end_px=end, start_disparity_px=d_start, end_disparity_px=d_end,
        roi_depth_range_mm=None, roi_mask=np.zeros(shape, bool),
        profile_px=e2, profile_offset_px=e1, profile_disparity_px=e1, profile_mm=e3, surface_mm=e3,
        groove_depth_mm=e1, fallback_mask=eb, outlier_mask=eb,
        group_bounds=np.zeros((0, 2), np.int64), group_depth_mm=e1,
        target=None, exposed=False, exposure_fraction=0.0, params=params,
        elapsed_ms=(time.perf_counter() - t0) * 1e3,
    )
