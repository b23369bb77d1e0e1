"""The dissection line as one continuous curve: a robust polynomial fit of the profile's across-line
offset against the position along the clicked line.

The local minimum of one cross window is least reliable exactly where the groove is shallowest,
which is where the next target is taken. Fitting one smooth curve through the reliable minima of
the whole profile lets the strong parts of the groove carry the weak ones. Units: pixels of the
left rectified image, ``s`` along the clicked line from its start, offsets along its unit normal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TUKEY_C = 4.685
"""Tukey biweight constant (95 % efficiency under Gaussian noise), in robust sigmas."""
_IRLS_ITERATIONS = 12


@dataclass(frozen=True)
class CurveFit:
    offset_px: np.ndarray
    """The fitted across-line offset at every profile sample (px)."""
    residual_sigma_px: float
    """Robust spread (1.4826 x MAD) of the reliable minima about the curve (px); NaN without a fit."""
    inlier: np.ndarray
    """Samples that took part in the fit with a non-zero final weight."""
    fitted: bool
    """False when too few reliable minima: ``offset_px`` is then the clicked line (zeros)."""


def fit_line_curve(s_px: np.ndarray, offset_px: np.ndarray, reliable: np.ndarray, degree: int) -> CurveFit:
    """Robust polynomial fit (Tukey biweight, iteratively reweighted least squares) of ``offset_px``
    against ``s_px`` over the ``reliable`` samples; the degree is lowered when they are few."""
    s = np.asarray(s_px, float)
    y = np.asarray(offset_px, float)
    use = np.asarray(reliable, bool) & np.isfinite(y)
    n = int(use.sum())
    degree = min(degree, max(n // 8 - 1, 0))
    if n < 4:
        return CurveFit(np.zeros_like(s), float("nan"), use, False)
    x = _normalised(s)
    design = np.vander(x, degree + 1)
    weights = np.ones(n)
    coef = np.zeros(degree + 1)
    for _ in range(_IRLS_ITERATIONS):
        sw = np.sqrt(weights)
        coef, *_ = np.linalg.lstsq(design[use] * sw[:, None], y[use] * sw, rcond=None)
        resid = y[use] - design[use] @ coef
        sigma = _robust_sigma(resid)
        scaled = resid / max(TUKEY_C * sigma, 1e-3)
        new_weights = np.where(np.abs(scaled) < 1.0, (1.0 - scaled**2) ** 2, 0.0)
        if new_weights.sum() < degree + 2:
            break  # keep the last fit and its weights together
        converged = np.max(np.abs(new_weights - weights)) < 1e-3
        weights = new_weights
        if converged:
            break
    inlier = np.zeros_like(use)
    inlier[np.flatnonzero(use)] = weights > 0
    return CurveFit(design @ coef, _robust_sigma(resid), inlier, True)


def _normalised(s: np.ndarray) -> np.ndarray:
    """``s`` mapped to [-1, 1] (conditioning of the Vandermonde matrix)."""
    lo, hi = float(s.min()), float(s.max())
    return (2.0 * s - (lo + hi)) / max(hi - lo, 1e-9)


def _robust_sigma(x: np.ndarray) -> float:
    if x.size == 0:
        return float("nan")
    return float(1.4826 * np.median(np.abs(x - np.median(x))))
