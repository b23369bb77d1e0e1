"""The dissection profile as the paper describes it, read directly (Elek, Nagy et al. 2017), as the
baseline every textured case of ``bench/accuracy.py`` is compared against on the same images.

Steps: bare OpenCV SGBM (:func:`_common.plain_sgbm`, the search range given); along the clicked line,
one sample per pixel; at each sample a window of +-20 px across the line; a moving average of 5 over
the window; the deepest local minimum of disparity in it is the profile point (none: the point on the
line, with the disparity interpolated between the two ends); a Hampel filter (7 samples, 3 sigma) on
the across-line offset and on the disparity. Returns pixels and left-camera mm through Q.

Nothing of the project's finder is used here, so the comparison measures the finder, not shared code.
"""

from __future__ import annotations

import numpy as np
from _common import plain_sgbm

HALF_WINDOW_PX = 20
SMOOTHING = 5
HAMPEL_WINDOW = 7
HAMPEL_SIGMAS = 3.0


def paper_profile(left: np.ndarray, right: np.ndarray, Q: np.ndarray, start_px, end_px, min_disparity: int, num_disparities: int,
                  half_window_px: int = HALF_WINDOW_PX) -> dict:
    """``{"profile_px": N x 2, "profile_mm": N x 3}`` of the paper's method on a rectified pair;
    ``half_window_px``: the cross window (the paper's 20 px; a rig with many more pixels per mm
    gets the same window in mm as the finder it is compared with)."""
    disp = plain_sgbm(left, right, num_disparities, min_disparity)
    start, end = np.asarray(start_px, float), np.asarray(end_px, float)
    length = float(np.hypot(*(end - start)))
    along = (end - start) / length
    normal = np.array([-along[1], along[0]])
    n = int(np.ceil(length)) + 1
    line = start + np.linspace(0.0, length, n)[:, None] * along
    offsets = np.arange(-half_window_px, half_window_px + 1, dtype=float)
    h, w = disp.shape
    cols = np.clip(np.round(line[:, 0:1] + offsets * normal[0]).astype(int), 0, w - 1)
    rows = np.clip(np.round(line[:, 1:2] + offsets * normal[1]).astype(int), 0, h - 1)
    window = disp[rows, cols]
    d_start, d_end = (_end_disparity(disp, p) for p in (start, end))
    fallback_d = d_start + (d_end - d_start) * np.linspace(0.0, 1.0, n)
    offset, d_prof = np.zeros(n), fallback_d.copy()
    for i in range(n):
        found = _deepest_local_minimum(window[i])
        if found is not None:
            offset[i], d_prof[i] = offsets[found[0]], found[1]
    offset = _hampel(offset)
    d_prof = _hampel(d_prof)
    px = line + offset[:, None] * normal
    hom = np.column_stack([px, d_prof, np.ones(n)]) @ np.asarray(Q, float).T
    with np.errstate(invalid="ignore", divide="ignore"):
        mm = hom[:, :3] / hom[:, 3:]
    return {"profile_px": px, "profile_mm": mm}


def _end_disparity(disp: np.ndarray, pt: np.ndarray) -> float:
    u, v = int(round(pt[0])), int(round(pt[1]))
    patch = disp[max(0, v - 3): v + 4, max(0, u - 3): u + 4]
    good = patch[np.isfinite(patch)]
    return float(np.median(good)) if good.size else float("nan")


def _deepest_local_minimum(values: np.ndarray) -> tuple[int, float] | None:
    """(index, value) of the smallest interior local minimum of the moving average; None if none."""
    ok = np.isfinite(values)
    if ok.sum() < SMOOTHING:
        return None
    filled = np.interp(np.arange(len(values)), np.flatnonzero(ok), values[ok])
    smooth = np.convolve(filled, np.ones(SMOOTHING) / SMOOTHING, mode="same")
    inner = np.arange(SMOOTHING // 2 + 1, len(smooth) - SMOOTHING // 2 - 1)
    minima = inner[(smooth[inner] < smooth[inner - 1]) & (smooth[inner] <= smooth[inner + 1])]
    if minima.size == 0:
        return None
    i = int(minima[np.argmin(smooth[minima])])
    return i, float(smooth[i])


def _hampel(x: np.ndarray) -> np.ndarray:
    out = x.copy()
    k = HAMPEL_WINDOW // 2
    for i in range(len(x)):
        win = x[max(0, i - k): i + k + 1]
        win = win[np.isfinite(win)]
        if win.size == 0:
            continue
        med = np.median(win)
        sigma = 1.4826 * np.median(np.abs(win - med))
        if np.isfinite(x[i]) and abs(x[i] - med) > HAMPEL_SIGMAS * sigma:
            out[i] = med
    return out
