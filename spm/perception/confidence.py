"""How far a region of a stereo pair can be trusted: valid disparity, texture, specular highlights.

Per pixel, in [0, 1]: ``valid`` (the matcher kept it) x ``texture`` (local contrast of the left
image over ``texture_ref``, clipped at 1) x ``not specular`` (bright, desaturated highlights and
their surroundings are 0). A region's confidence is the mean over it; below the caller's threshold
the result is a refusal, and :func:`region_confidence` says which factor failed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from spm.perception.params import ConfidenceParams


@dataclass
class RegionConfidence:
    confidence: float
    valid_fraction: float
    texture: float
    specular_fraction: float
    reason: str | None
    """Why the region cannot be trusted, or None."""

    def to_json(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def texture_map(left: np.ndarray, window_px: int = 9, ref: float = 6.0) -> np.ndarray:
    """Local standard deviation of the grey image over ``ref``, clipped to [0, 1] (float32)."""
    g = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
    g = g.astype(np.float32)
    k = (window_px, window_px)
    mean = cv2.boxFilter(g, -1, k)
    sq = cv2.boxFilter(g * g, -1, k)
    std = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    return np.clip(std / ref, 0.0, 1.0)


def specular_mask(
    left: np.ndarray, value: int = 235, saturation: int = 60, dilate_px: int = 5,
    right: np.ndarray | None = None, disparity: np.ndarray | None = None, view_change: int = 25,
) -> np.ndarray:
    """Bright, desaturated pixels (and ``dilate_px`` around them): highlights a matcher cannot trust.

    With the right image and the disparity, only view-dependent bright pixels count: a highlight
    moves with the viewpoint, so the right image at x - d differs from the left by more than
    ``view_change`` grey levels there; a bright but diffuse surface (white fat, paper) looks the
    same from both cameras and is kept. Bright pixels without a valid disparity still count.
    """
    if left.ndim == 2:
        mask = left >= value
    else:
        hsv = cv2.cvtColor(left, cv2.COLOR_BGR2HSV)
        mask = (hsv[..., 2] >= value) & (hsv[..., 1] <= saturation)
    if right is not None and disparity is not None and mask.any():
        gl = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
        gr = right if right.ndim == 2 else cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
        h, w = gl.shape
        xs = np.arange(w, dtype=np.float32)[None, :] - np.nan_to_num(disparity, nan=0.0).astype(np.float32)
        ys = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
        seen = cv2.remap(gr, xs, ys, cv2.INTER_LINEAR)
        consistent = np.isfinite(disparity) & (np.abs(gl.astype(np.int16) - seen.astype(np.int16)) <= view_change)
        mask &= ~consistent
    if dilate_px and mask.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        mask = cv2.dilate(mask.astype(np.uint8), kernel) > 0
    return mask


def confidence_parts(left: np.ndarray, params: ConfidenceParams | None = None, right: np.ndarray | None = None, disparity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The texture map and the specular mask of the left image (see :func:`confidence_map`);
    with ``right`` and ``disparity``, only view-dependent highlights are specular."""
    p = params or ConfidenceParams()
    spec = specular_mask(left, p.specular_value, p.specular_saturation, p.specular_dilate_px, right, disparity)
    return texture_map(left, p.texture_window_px, p.texture_ref), spec


def confidence_map(left: np.ndarray, disparity: np.ndarray, params: ConfidenceParams | None = None, parts=None) -> np.ndarray:
    """Per-pixel confidence in [0, 1] (float32), aligned with the left image."""
    tex, spec = parts or confidence_parts(left, params)
    conf = tex * np.isfinite(disparity)
    conf[spec] = 0.0
    return conf.astype(np.float32)


def region_confidence(
    left: np.ndarray, disparity: np.ndarray, region: np.ndarray | None = None, params: ConfidenceParams | None = None, parts=None
) -> RegionConfidence:
    """The confidence of ``region`` (bool mask; default: the whole image) with the failing factor named.

    ``parts``: the ``(texture, specular)`` pair of :func:`confidence_parts`, if already computed.
    """
    p = params or ConfidenceParams()
    region = np.ones(disparity.shape, bool) if region is None else region.astype(bool)
    n = int(region.sum())
    if n == 0:
        return RegionConfidence(0.0, 0.0, 0.0, 0.0, "the region is empty")
    tex, spec = parts or confidence_parts(left, p)
    valid = np.isfinite(disparity)
    valid_fraction = float(valid[region].mean())
    texture = float(tex[region].mean())
    specular_fraction = float(spec[region].mean())
    conf = tex * valid
    conf[spec] = 0.0
    confidence = float(conf[region].mean())
    reasons = []
    if valid_fraction < p.min_valid_fraction:
        reasons.append(f"only {valid_fraction:.0%} of the region has a valid disparity (need {p.min_valid_fraction:.0%})")
    if texture < p.min_texture:
        reasons.append(f"the surface is feature-poor: texture {texture:.2f} < {p.min_texture:.2f}")
    if specular_fraction > p.max_specular_fraction:
        reasons.append(f"specular highlights cover {specular_fraction:.0%} of the region (at most {p.max_specular_fraction:.0%})")
    return RegionConfidence(confidence, valid_fraction, texture, specular_fraction, "; ".join(reasons) or None)
