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
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from spm.perception.params import DisparityParams

_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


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
    return cv2.StereoSGBM_create(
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
        mode=_MODES[params.mode],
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
