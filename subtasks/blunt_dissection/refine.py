"""Sub-pixel disparity at the groove bottom, matched with patches elongated along the line.

SGBM's square blocks straddle a narrow groove: at its bottom they see the walls too, and the
disparity comes out biased towards the surface (measured on the project's phantom: +0.1 to +0.3 px,
0.5 to 1 mm too shallow at 350 mm with f = 650 px). The groove bottom changes depth slowly ALONG the
line and fast ACROSS it, so a patch long along the line and thin across it sees one depth. Each
profile point is re-matched on a rectified pair by zero-mean normalised cross-correlation (ZNCC)
over disparities within ``search_px`` of its SGBM value, with a parabola through the peak for the
sub-sample position.

Frames: pixels of the LEFT rectified image; the right image is the rectified right view of the same
size (x_right = x_left - d). Grey levels on any scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm.plugins.lazy import lazy_import

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it


@dataclass(frozen=True)
class Refined:
    disparity_px: np.ndarray
    """Refined disparity at each point (px); NaN where the match was not accepted."""
    score: np.ndarray
    """Peak ZNCC in [-1, 1]; NaN where the patch left an image or had no texture."""
    sigma_px: np.ndarray
    """Standard deviation of each refined disparity (px) from the peak's height and sharpness:
    ``sqrt(2 (1 - peak) / (P |curvature|))`` for P patch samples and the ZNCC curvature per px^2
    (image noise lowers the peak, a blurred or faint texture flattens it); NaN where not accepted."""


def refine_along_line(left_grey: np.ndarray, right_grey: np.ndarray, points_px: np.ndarray, tangent: np.ndarray,
                      disparity_px: np.ndarray, *, half_length_px: int = 7, half_width_px: int = 1,
                      search_px: float = 2.0, step_px: float = 0.125, min_score: float = 0.8) -> Refined:
    """Re-match each of ``points_px`` (N x 2) with a (2 half_width + 1) x (2 half_length + 1) patch
    turned along ``tangent`` (N x 2 unit vectors), around ``disparity_px`` (N, NaN: skipped).

    A match is accepted where its peak ZNCC is at least ``min_score`` and not at the edge of the
    search (a peak at the edge means the true disparity lies outside it)."""
    pts = np.asarray(points_px, np.float64)
    n = len(pts)
    out = np.full(n, np.nan)
    score = np.full(n, np.nan)
    d0 = np.asarray(disparity_px, np.float64)
    todo = np.flatnonzero(np.isfinite(d0) & np.isfinite(pts).all(axis=1))
    sigma = np.full(n, np.nan)
    if todo.size == 0:
        return Refined(out, score, sigma)
    u, v = _patch_grid(pts[todo], np.asarray(tangent, np.float64)[todo], half_length_px, half_width_px)
    left = _sample(left_grey, u, v)
    steps = np.arange(-search_px, search_px + 1e-9, step_px)
    shift = (d0[todo][:, None, None] + steps[None, :, None]).astype(np.float32)
    right = _sample(right_grey, u[:, None, :] - shift, np.broadcast_to(v[:, None, :], shift.shape[:2] + v.shape[1:]))
    strips = 2 * half_width_px + 1
    zncc = _zncc(_strip_centred(left, strips), _strip_centred(right, strips)).astype(np.float64)
    best = np.nanargmax(np.where(np.isfinite(zncc), zncc, -np.inf), axis=1)
    rows = np.arange(len(todo))
    peak = zncc[rows, best]
    interior = (best > 0) & (best < len(steps) - 1)
    b = np.clip(best, 1, len(steps) - 2)
    c0, c1, c2 = zncc[rows, b - 1], zncc[rows, b], zncc[rows, b + 1]
    curvature = c0 - 2.0 * c1 + c2
    with np.errstate(invalid="ignore", divide="ignore"):
        sub = np.where(curvature < -1e-9, 0.5 * (c0 - c2) / curvature, 0.0)
    refined = d0[todo] + steps[b] + np.clip(sub, -0.5, 0.5) * step_px
    accept = interior & np.isfinite(peak) & (peak >= min_score)
    out[todo] = np.where(accept, refined, np.nan)
    score[todo] = peak
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.sqrt(2.0 * np.clip(1.0 - peak, 1e-4, None) / (u.shape[1] * np.abs(curvature) / step_px**2))
    sigma[todo] = np.where(accept & (curvature < -1e-9), spread, np.nan)
    return Refined(out, score, sigma)


def _patch_grid(pts: np.ndarray, tangent: np.ndarray, half_length: int, half_width: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, P) pixel coordinates of each point's patch: along the tangent and across it."""
    a, b = np.meshgrid(np.arange(-half_length, half_length + 1.0), np.arange(-half_width, half_width + 1.0))
    a, b = a.ravel(), b.ravel()
    t = tangent / np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    u = pts[:, 0:1] + a * t[:, 0:1] + b * nrm[:, 0:1]
    v = pts[:, 1:2] + a * t[:, 1:2] + b * nrm[:, 1:2]
    return u, v


def _sample(grey: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float grey image at (u, v) of any shape; NaN outside the image."""
    shape, n = u.shape, u.size
    rows = -(-n // _REMAP_COLUMNS)
    pad = rows * _REMAP_COLUMNS - n  # cv2.remap maps must stay below 32767 columns: fold them into rows
    mu = np.pad(np.asarray(u, np.float32).reshape(-1), (0, pad)).reshape(rows, _REMAP_COLUMNS)
    mv = np.pad(np.asarray(v, np.float32).reshape(-1), (0, pad)).reshape(rows, _REMAP_COLUMNS)
    values = cv2.remap(np.asarray(grey, np.float32), mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return values.reshape(-1)[:n].reshape(shape)  # float32: the correlation needs no more


_REMAP_COLUMNS = 1024


def _strip_centred(patches: np.ndarray, strips: int) -> np.ndarray:
    """Each patch (last axis: ``strips`` strips along the line, one after the other) with every
    strip's own mean removed: the shading ACROSS the groove (its walls) then adds nothing to the
    correlation, which measures the texture ALONG the line only; a groove bottom without texture
    along the line correlates with noise and is refused instead of matched."""
    shaped = patches.reshape(patches.shape[:-1] + (strips, -1))
    return (shaped - shaped.mean(axis=-1, keepdims=True)).reshape(patches.shape)


def _zncc(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """ZNCC of each left patch (N, P) with each of its shifted right patches (N, D, P): (N, D)."""
    lc = left - left.mean(axis=-1, keepdims=True)
    rc = right - right.mean(axis=-1, keepdims=True)
    num = np.einsum("np,ndp->nd", lc, rc)
    den = np.sqrt((lc**2).sum(axis=-1))[:, None] * np.sqrt((rc**2).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-6, num / den, np.nan)
