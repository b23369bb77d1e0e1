"""1-D filters of the dissection profile: moving average, Hampel filter, local-minimum search.

All are NaN-aware and vectorised: ``moving_average`` and ``local_minimum`` work row by row on an
N x M array (one cross-line window per row) without a Python loop over rows or samples.
Positions are sample indices (floats where sub-sample); values keep the input's unit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from spm.plugins.lazy import lazy_import

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it

MAD_TO_SIGMA = 1.4826
"""Scales the median absolute deviation to the standard deviation of a normal distribution."""


def moving_average(x: np.ndarray, span: int = 5) -> np.ndarray:
    """Centred moving average over the last axis, ignoring NaN (MATLAB ``smooth(x, span, 'moving')``).

    ``span`` is odd; near the ends the window shrinks symmetrically (1, 3, ... samples) so a linear
    ramp passes unchanged. Each output is the mean of the valid samples in its window, NaN if none.
    """
    if span < 1 or span % 2 == 0:
        raise ValueError(f"span must be a positive odd number of samples, got {span}")
    x = np.asarray(x, dtype=np.float64)
    shape, n = x.shape, x.shape[-1] if x.ndim else 0
    if x.size == 0 or span == 1:
        return x.copy()
    x2 = x.reshape(-1, n)
    valid = np.isfinite(x2)
    values, counts = np.where(valid, x2, 0.0), valid.astype(np.float64)
    # interior: a box sum along each row (zero border); the first and last span // 2 samples: the
    # symmetric shrinking window, summed directly (span // 2 columns each side)
    box = (span, 1)
    total = cv2.boxFilter(values, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
    count = cv2.boxFilter(counts, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
    for i in range(min(span // 2, (n + 1) // 2)):
        for col in {i, n - 1 - i}:
            lo, hi = col - i, col + i + 1
            total[:, col] = values[:, lo:hi].sum(axis=1)
            count[:, col] = counts[:, lo:hi].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(count > 0.5, total / np.maximum(count, 1.0), np.nan)
    return out.reshape(shape)


def nanmedian_rows(a: np.ndarray) -> np.ndarray:
    """Median over the last axis ignoring NaN, NaN for an all-NaN row (no warning; sort-based)."""
    a = np.sort(np.asarray(a, dtype=np.float64), axis=-1)  # NaN sort last
    shape, m = a.shape[:-1], a.shape[-1]
    flat = a.reshape(-1, m)
    k = np.isfinite(flat).sum(axis=1)
    rows = np.arange(flat.shape[0])
    lo, hi = np.clip((k - 1) // 2, 0, None), np.clip(k // 2, 0, m - 1)
    med = 0.5 * (flat[rows, lo] + flat[rows, hi])
    return np.where(k > 0, med, np.nan).reshape(shape)


def rolling_median_sigma(x: np.ndarray, window: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Median and robust sigma (1.4826 x MAD) of the ``window`` samples centred on each sample.

    ``x``: one signal (1-D) or several of equal length (rows of a 2-D array). The window is
    truncated at the ends and NaN samples are ignored; both are NaN where a window holds no valid
    sample.
    """
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd number of samples, got {window}")
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2):
        raise ValueError(f"expected a 1-D signal or rows of signals, got shape {x.shape}")
    half = window // 2
    pad = [(0, 0)] * (x.ndim - 1) + [(half, half)]
    view = sliding_window_view(np.pad(x, pad, constant_values=np.nan), window, axis=-1)
    med = nanmedian_rows(view)
    mad = nanmedian_rows(np.abs(view - med[..., None]))
    return med, MAD_TO_SIGMA * mad


def hampel(x: np.ndarray, window: int = 7, n_sigmas: float = 3.0, floor: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Hampel filter (MATLAB ``hampel`` with ``window = 2k + 1``): replace outliers by the window median.

    A sample is an outlier when it differs from the median of its ``window`` neighbourhood by more
    than ``n_sigmas`` robust sigmas (1.4826 x MAD) and by more than ``floor`` (same unit as ``x``;
    0 is MATLAB's behaviour, where any deviation in a neighbourhood of identical values is an
    outlier). NaN samples are neither outliers nor replaced, and are ignored in the statistics.
    Returns ``(filtered, outlier_mask)``.
    """
    x = np.asarray(x, dtype=np.float64)
    med, sigma = rolling_median_sigma(x, window)
    with np.errstate(invalid="ignore"):
        outlier = np.isfinite(x) & (np.abs(x - med) > np.maximum(n_sigmas * sigma, floor))
    return np.where(outlier, med, x), outlier


def local_minimum(rows: np.ndarray) -> tuple[Any, Any, Any]:  # arrays for N x M rows, (float, float, bool) for 1-D
    """The deepest interior local minimum of each row, with sub-sample position.

    A local minimum is a sample (or a plateau of equal samples) with a strictly higher valid
    neighbour on both sides; a minimum at the window edge, or next to NaN, is not one (the signal
    beyond is unknown). Of several, the lowest wins (the first on a tie). The position is refined by
    a parabola through the minimum and its two neighbours (a plateau gives its centre).

    ``rows``: N x M (or 1-D M, giving scalars). Returns ``(position, value, found)``: position in
    samples from the row start (NaN where none), value at the vertex, found (bool).
    """
    rows = np.asarray(rows, dtype=np.float64)
    one_d = rows.ndim == 1
    r = np.atleast_2d(rows)
    n, m = r.shape
    if m < 3:
        pos, val, found = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, bool)
        return (pos[0], val[0], bool(found[0])) if one_d else (pos, val, found)
    rt = np.ascontiguousarray(r.T)  # samples x rows
    step = np.sign(np.diff(rt, axis=0))  # (m-1) x n; NaN where either sample is NaN
    interior = rt[1:-1]
    # sample i (1..m-2) is a minimum when the signal falls into it and rises after it
    candidate = (step[:-1] == -1) & (step[1:] == 1)
    flat = np.flatnonzero((step == 0).any(axis=0))  # rows with equal neighbours: look past plateaus
    if flat.size:
        plateau_candidate, next_change = _plateau_candidates(step[:, flat])
        candidate[:, flat] = plateau_candidate
    scores = np.where(candidate, interior, np.inf)
    cols = np.arange(n)
    j = np.argmin(scores, axis=0) + 1  # sample index; first of its plateau
    found = np.isfinite(scores[j - 1, cols])
    end = j.copy()  # last sample of the plateau
    if flat.size:
        end[flat] = next_change[np.minimum(j[flat], m - 2), np.arange(flat.size)]
    a, b, c = rt[j - 1, cols], rt[j, cols], rt[np.minimum(j + 1, m - 1), cols]
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = a - 2.0 * b + c
        delta = np.where((end == j) & (denom > 0), np.clip(0.5 * (a - c) / denom, -0.5, 0.5), 0.0)
    pos = np.where(end == j, j + delta, 0.5 * (j + end))
    val = np.where(end == j, b - 0.25 * (a - c) * delta, b)
    pos, val = np.where(found, pos, np.nan), np.where(found, val, np.nan)
    if one_d:
        return float(pos[0]), float(val[0]), bool(found[0])
    return pos, val, found


def _plateau_candidates(step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum candidates of the interior samples given the signs of the steps ((m-1) x n, 0 where
    equal, NaN where unknown): the last change before the sample is a fall and the next change at or
    after it a rise. Also returns, per step index, the index of the next change (m-1: none)."""
    m1, n = step.shape
    changed = step != 0  # NaN counts as a change: it stops the search for a rise or a fall
    k = np.arange(m1)[:, None]
    last_change = np.maximum.accumulate(np.where(changed, k, -1), axis=0)
    next_change = np.minimum.accumulate(np.where(changed, k, m1)[::-1], axis=0)[::-1]
    nan_row = np.full((1, n), np.nan)
    padded = np.concatenate([nan_row, step, nan_row], axis=0).ravel()  # index -1 and m-1: unknown
    cols = np.arange(n)
    left = padded[(last_change[:-1] + 1) * n + cols]
    right = padded[(next_change[1:] + 1) * n + cols]
    return (left == -1) & (right == 1), next_change
