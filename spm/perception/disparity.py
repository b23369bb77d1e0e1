"""Disparity from a rectified pair with OpenCV's semi-global matching (Hirschmüller 2005).

Output: float32 disparity in pixels aligned with the LEFT image, same size as the input, NaN where
invalid; x_right = x_left - d. Depth Z = f B / d; 3-D points through Q (mm, left camera frame,
x right, y down, z forward).

Two things beyond bare ``cv2.StereoSGBM``:

- the pair is padded on the left by ``num_disparities`` before matching and cropped after, so the
  left strip that bare SGBM leaves unmatched is matched wherever the right image sees it;
- a left-right consistency check: ``warp`` (default) forward-warps the left disparity into the
  right view (a z-buffer) and invalidates pixels that a nearer pixel hides there (occlusions and
  mismatches that break visibility), at a fraction of the matching time; ``full`` also runs the matcher on the
  mirrored pair and keeps pixels whose two disparities agree within ``lr_max_diff_px`` (about 2x
  the time). OpenCV's own ``disp12MaxDiff`` had no measurable effect with OpenCV 5.1 here.

The search range (``min_disparity`` .. ``min_disparity + num_disparities - 1`` px) must cover the
scene, or SGBM returns a wrong map without complaint: the disparities it finds pile up at the ends
of the range. :func:`disparity_range` turns a depth range into a search range (d = f B / Z),
:func:`coarse_search_range` finds one from the pair itself (SGBM on a downscaled pair with a wide
search), and :func:`check_search_range` tells a map that does not fit its range.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from spm.perception.params import DisparityParams
from spm.plugins.lazy import lazy_import

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it

_MODES = {"sgbm": "STEREO_SGBM_MODE_SGBM", "sgbm_3way": "STEREO_SGBM_MODE_SGBM_3WAY", "hh": "STEREO_SGBM_MODE_HH", "hh4": "STEREO_SGBM_MODE_HH4"}
"""OpenCV's name of each SGBM mode (looked up when used: OpenCV loads lazily)."""


@dataclass
class DisparityResult:
    disparity: np.ndarray
    """float32 H x W, pixels, NaN where invalid."""
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.disparity)


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"images must be 8-bit, got {img.dtype}")
    return img


def matcher(params: DisparityParams) -> cv2.StereoSGBM:
    b = params.block_size
    return cv2.StereoSGBM.create(
        minDisparity=params.min_disparity,
        numDisparities=params.num_disparities,
        blockSize=b,
        P1=params.p1 * b * b,
        P2=params.p2 * b * b,
        disp12MaxDiff=-1,
        preFilterCap=params.pre_filter_cap,
        uniquenessRatio=params.uniqueness_ratio,
        speckleWindowSize=params.speckle_window,
        speckleRange=params.speckle_range,
        mode=getattr(cv2, _MODES[params.mode]),
    )


def _match(m: cv2.StereoSGBM, left: np.ndarray, right: np.ndarray, pad: int) -> np.ndarray:
    if pad:
        left = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        right = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    raw = m.compute(left, right)[:, pad:]
    disp = raw.astype(np.float32) * (1.0 / 16.0)
    disp[raw < m.getMinDisparity() * 16] = np.nan
    return disp


def warp_consistency(disp: np.ndarray, tolerance_px: float = 1.0) -> np.ndarray:
    """Mask of pixels still visible from the right camera (a z-buffer in the right view).

    Each valid left pixel x is splatted to x - d in the right image; where several land on one
    right pixel the largest disparity (the nearest surface) wins, and a pixel whose disparity is
    more than ``tolerance_px`` below the winner is hidden there: occluded, or a mismatch that breaks
    visibility. Pixels that land outside the right image are not matchable and are dropped too.
    """
    h, w = disp.shape
    ys, xs = np.nonzero(np.isfinite(disp))
    d = disp[ys, xs]
    xr = np.rint(xs - d).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    ys, xs, d, xr = ys[inside], xs[inside], d[inside], xr[inside]
    flat = ys * w + xr
    zbuf = np.full(h * w, -np.inf, dtype=np.float32)
    np.maximum.at(zbuf, flat, d)
    ok = d >= zbuf[flat] - tolerance_px
    keep = np.zeros(disp.shape, bool)
    keep[ys[ok], xs[ok]] = True
    return keep


def full_consistency(disp_left: np.ndarray, disp_right_in_right: np.ndarray, tolerance_px: float) -> np.ndarray:
    """Mask of left pixels whose right-view disparity at x - d agrees within ``tolerance_px``."""
    h, w = disp_left.shape
    ys, xs = np.nonzero(np.isfinite(disp_left))
    d = disp_left[ys, xs]
    xr = np.rint(xs - d).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    keep = np.zeros(disp_left.shape, bool)
    dr = np.full(len(d), np.nan, np.float32)
    dr[inside] = disp_right_in_right[ys[inside], xr[inside]]
    ok = np.abs(dr - d) <= tolerance_px
    keep[ys[ok], xs[ok]] = True
    return keep


def compute_disparity(left: np.ndarray, right: np.ndarray, params: DisparityParams | None = None) -> DisparityResult:
    """Disparity of a rectified pair (8-bit grey or BGR, equal sizes); see the module docstring."""
    params = params or DisparityParams()
    if left.shape[:2] != right.shape[:2]:
        raise ValueError(f"left is {left.shape[1]}x{left.shape[0]}, right is {right.shape[1]}x{right.shape[0]}: a stereo pair must match")
    t0 = time.perf_counter()
    gl, gr = _grey(left), _grey(right)
    m = matcher(params)
    # with the pair padded by num_disparities, every x >= min_disparity gets a cost volume; pixels
    # left of min_disparity have no correspondence in the right image anyway
    pad = params.num_disparities if params.pad_left else 0
    disp = _match(m, gl, gr, pad)
    t1 = time.perf_counter()
    timings = {"sgbm_ms": (t1 - t0) * 1000.0}
    if params.lr_check == "warp":
        disp[~warp_consistency(disp, params.lr_max_diff_px)] = np.nan
    elif params.lr_check == "full":
        # right-view disparity: match the mirrored pair, mirror back
        flipped = _match(m, cv2.flip(gr, 1), cv2.flip(gl, 1), pad)
        disp[~full_consistency(disp, cv2.flip(flipped, 1), params.lr_max_diff_px)] = np.nan
    timings["lr_check_ms"] = (time.perf_counter() - t1) * 1000.0
    return DisparityResult(disp, timings)


def depth_mm(disparity: np.ndarray, focal_px: float, baseline_mm: float) -> np.ndarray:
    """Z = f B / d in mm; NaN where the disparity is invalid or not positive."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (focal_px * baseline_mm) / disparity
    z[~(disparity > 0)] = np.nan
    return z.astype(np.float32)


def points_mm(disparity: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """H x W x 3 points in mm (left camera frame) through Q; NaN where the disparity is invalid."""
    d = np.where(np.isfinite(disparity), disparity, 0).astype(np.float32)
    pts = cv2.reprojectImageTo3D(d, np.asarray(Q, np.float64))
    pts[~(disparity > 0)] = np.nan
    return pts


# ---------------------------------------------------------------------------------- search range
SearchRangeSource = Literal["explicit", "depth_range", "coarse_pass", "default"]
"""How a search range was chosen: given by the user (flags or parameters), from a depth range
through d = f B / Z, found by :func:`coarse_search_range`, or the parameters' defaults."""


@dataclass(frozen=True)
class SearchRange:
    """SGBM's disparity search range in px: candidates ``min_disparity`` up to ``stop - 1``."""

    min_disparity: int
    num_disparities: int
    """A multiple of 16 (SGBM's requirement)."""
    source: SearchRangeSource

    @property
    def stop(self) -> int:
        """One past the largest disparity searched, px."""
        return self.min_disparity + self.num_disparities

    def label(self) -> str:
        """``[min, stop) px``, the half-open interval of disparities searched."""
        return f"[{self.min_disparity}, {self.stop}) px"

    def to_json(self) -> list[int]:
        """``[min_disparity, num_disparities]`` in px."""
        return [self.min_disparity, self.num_disparities]

    def applied_to(self, params: DisparityParams) -> DisparityParams:
        """A copy of ``params`` searching this range."""
        return params.model_copy(update={"min_disparity": self.min_disparity, "num_disparities": self.num_disparities})


def round_up_to_16(n_px: float) -> int:
    """The smallest multiple of 16 (at least 16) not below ``n_px``: a valid ``num_disparities``."""
    return max(16, int(math.ceil(n_px / 16.0 - 1e-9)) * 16)


def disparity_range(focal_px: float, baseline_mm: float, z_min_mm: float, z_max_mm: float) -> tuple[int, int]:
    """``(min_disparity, num_disparities)`` in px covering depths ``z_min_mm`` .. ``z_max_mm`` (mm,
    along the rectified left camera's z) of a rectified rig with focal length ``focal_px`` and
    baseline ``baseline_mm``: d = f B / Z, widened by 2 px on each side and the search range
    rounded up to a multiple of 16 as SGBM requires."""
    if not 0 < z_min_mm < z_max_mm:
        raise ValueError(f"need 0 < z_min_mm < z_max_mm, got {z_min_mm}, {z_max_mm}")
    if not (focal_px > 0 and baseline_mm > 0):
        raise ValueError(f"need a positive focal length and baseline, got {focal_px} px, {baseline_mm} mm")
    d_hi = focal_px * baseline_mm / z_min_mm
    d_lo = focal_px * baseline_mm / z_max_mm
    lo = max(0, int(np.floor(d_lo)) - 2)
    return lo, round_up_to_16(d_hi + 2 - lo)


@dataclass(frozen=True)
class CoarseRange:
    """What :func:`coarse_search_range` found; disparities in full-resolution px."""

    search_range: SearchRange | None
    """None when too few textured pixels got a valid coarse disparity to trust a range."""
    percentiles_px: tuple[float, float] | None
    """The robust low and high ends (1st and 99th percentiles) of the coarse disparities, scaled up."""
    coarse_stop_px: float
    """One past the largest disparity the coarse pass searched, scaled up."""
    scale: float
    """Full-resolution px per coarse px (2 ** pyramid levels)."""
    samples: int
    """Coarse pixels the percentiles were taken over."""
    elapsed_ms: float

    @property
    def at_coarse_limit(self) -> bool:
        """The high end reaches the top of the coarse search: the scene may be nearer still."""
        return self.percentiles_px is not None and self.percentiles_px[1] >= self.coarse_stop_px - 2 * self.scale


COARSE_MIN_WIDTH_PX = 160
"""The coarse pass downscales by 2 while the image stays at least this wide (at most 3 times)."""
COARSE_SEARCH_FRACTION = 0.5
"""The coarse pass searches disparities up to this share of the image width."""
COARSE_MIN_TEXTURE = 2.0
"""Grey-level standard deviation (5 x 5 window, coarse image) below which a pixel is too flat for
its coarse disparity to count: flat backgrounds matched at random there (measured on the phantom
renders: dark background at d = 0 or far beyond the tissue)."""
COARSE_MIN_SAMPLES = 50


def pyramid_levels(width_px: int, min_width_px: int = COARSE_MIN_WIDTH_PX, max_levels: int = 3) -> int:
    """How many times to halve an image ``width_px`` wide for the coarse pass (0 when it is already small)."""
    levels = 0
    while levels < max_levels and width_px / 2 ** (levels + 1) >= min_width_px:
        levels += 1
    return levels


def _local_std(grey: np.ndarray, window: int = 5) -> np.ndarray:
    g = grey.astype(np.float32)
    mean = cv2.blur(g, (window, window))
    return np.sqrt(np.maximum(cv2.blur(g * g, (window, window)) - mean * mean, 0.0))


def _roi_mask(shape: tuple[int, int], roi: tuple[int, int, int, int], scale: float) -> np.ndarray:
    """Bool mask of ``roi`` (``(x0, y0, x1, y1)``, full-resolution px, end exclusive) on an image
    ``scale`` times smaller."""
    x0, y0, x1, y1 = (max(0, int(round(v / scale))) for v in roi)
    mask = np.zeros(shape, bool)
    mask[y0:y1, x0:x1] = True
    return mask


def coarse_search_range(
    left: np.ndarray,
    right: np.ndarray,
    params: DisparityParams | None = None,
    roi: tuple[int, int, int, int] | None = None,
    margin_px: float = 8.0,
    margin_fraction: float = 0.1,
) -> CoarseRange:
    """A search range for a rectified pair (8-bit grey or BGR) found from the pair itself.

    Both images are halved :func:`pyramid_levels` times (640 px wide: 4x down), matched with a
    search from 0 to half the image width, and the 1st to 99th percentile of the valid disparities
    of textured pixels is scaled back to full-resolution px, widened by ``margin_px`` plus
    ``margin_fraction`` of its span on each side, and rounded to a range SGBM accepts
    (``num_disparities`` a multiple of 16). With ``roi`` (``(x0, y0, x1, y1)``, full-resolution
    left px) only its pixels count, unless it has too few (then the whole image does).
    ``params`` gives the matcher's other settings.
    """
    t0 = time.perf_counter()
    params = params or DisparityParams()
    gl, gr = _grey(left), _grey(right)
    levels = pyramid_levels(gl.shape[1])
    for _ in range(levels):
        gl, gr = cv2.pyrDown(gl), cv2.pyrDown(gr)
    scale = left.shape[1] / gl.shape[1]
    coarse_num = round_up_to_16(gl.shape[1] * COARSE_SEARCH_FRACTION)
    coarse = params.model_copy(update={"min_disparity": 0, "num_disparities": coarse_num, "pad_left": True})
    disp = compute_disparity(gl, gr, coarse).disparity
    usable = np.isfinite(disp) & (_local_std(gl) >= COARSE_MIN_TEXTURE)
    values = disp[usable & _roi_mask(disp.shape, roi, scale)] if roi is not None else disp[usable]
    if values.size < COARSE_MIN_SAMPLES:
        values = disp[usable]
    found, percentiles = None, None
    if values.size >= COARSE_MIN_SAMPLES:
        lo, hi = (float(v) * scale for v in np.percentile(values, [1, 99]))
        percentiles = (lo, hi)
        margin = margin_px + margin_fraction * (hi - lo)
        first = max(0, int(math.floor(lo - margin)))
        found = SearchRange(first, round_up_to_16(hi + margin - first), "coarse_pass")
    elapsed = (time.perf_counter() - t0) * 1e3
    return CoarseRange(found, percentiles, coarse_num * scale, scale, int(values.size), elapsed)


PILE_UP_TOLERANCE_PX = 1.0
PILE_UP_FRACTION = 0.05
"""More than this share of the valid disparities within PILE_UP_TOLERANCE_PX of either end of
the search range: the scene is outside it. Measured on the README pair (true d about 171 px):
35 % with the range [0, 64), 32 % with [100, 164), 51 % with [176, 240); 0-0.3 % with ranges
that contain it."""
COLLAPSED_VALID_FRACTION = 0.05
"""Fewer valid pixels than this share: the map says nothing (out of range, or no texture)."""
DEFAULT_RANGE_FIX = "set min_disparity and num_disparities for the rig (d = f B / Z over the depth range)"


@dataclass(frozen=True)
class RangeCheck:
    """How a disparity map sits in its search range (over a region: the whole map by default)."""

    search_range: SearchRange
    valid_fraction: float
    """Share of the region's pixels with a valid disparity."""
    at_ends_fraction: float
    """Share of the valid disparities within PILE_UP_TOLERANCE_PX of the first or last searched value."""

    @property
    def piled_up(self) -> bool:
        return self.at_ends_fraction > PILE_UP_FRACTION

    @property
    def collapsed(self) -> bool:
        return self.valid_fraction < COLLAPSED_VALID_FRACTION

    @property
    def suspicious(self) -> bool:
        """The search range is the likely reason the map is wrong."""
        return self.piled_up or self.collapsed

    def evidence(self, name_range: bool = True) -> str:
        """What points at the range, in a few words (empty when nothing does); ``name_range``:
        name it (else "its ends" / "in it", for a sentence that has named it already)."""
        where = f"the search range {self.search_range.label()}" if name_range else ""
        if self.piled_up:
            return f"{self.at_ends_fraction:.0%} of valid disparities lie at " + (f"the ends of {where}" if name_range else "its ends")
        if self.collapsed:
            return f"only {self.valid_fraction:.1%} of the pixels have a valid disparity in " + (where if name_range else "it")
        return ""

    def warning(self, fix: str = DEFAULT_RANGE_FIX) -> str | None:
        """A one-line warning naming the range and ``fix``; None when the map fits its range."""
        if not self.suspicious:
            return None
        cause = "the scene is probably outside it" if self.piled_up else "the scene may be outside it (or lack texture)"
        return f"{self.evidence()}: {cause}; {fix}"

    def to_json(self) -> dict:
        return {"valid_fraction": round(self.valid_fraction, 4), "at_ends_fraction": round(self.at_ends_fraction, 4)}


def check_search_range(disparity: np.ndarray, search_range: SearchRange, region: tuple[slice, slice] | np.ndarray | None = None) -> RangeCheck:
    """Whether ``disparity`` (px, NaN invalid) piles up at the ends of ``search_range`` or is
    mostly invalid, over ``region`` (rows and columns, or a bool mask; default the whole map)."""
    d = disparity if region is None else disparity[region]
    valid = d[np.isfinite(d)]
    valid_fraction = valid.size / d.size if d.size else 0.0
    lo, last = search_range.min_disparity, search_range.stop - 1
    at_ends = ((valid <= lo + PILE_UP_TOLERANCE_PX) | (valid >= last - PILE_UP_TOLERANCE_PX)).mean() if valid.size else 0.0
    return RangeCheck(search_range, float(valid_fraction), float(at_ends))
