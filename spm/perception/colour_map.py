"""Disparity maps as colour images, for people: ``spm disparity --preview`` and the run report."""

from __future__ import annotations


def display_range(disparity) -> tuple[float, float]:
    """(lo, hi) px that :func:`colourise` stretches the colours over by default: the 1st to 99th
    percentile of the valid disparities (of every 4th pixel each way: full-image percentiles are slow)."""
    import numpy as np

    sample = disparity[::4, ::4]
    sample = sample[np.isfinite(sample)]
    if not sample.size:
        return 0.0, 1.0
    lo, hi = float(np.percentile(sample, 1)), float(np.percentile(sample, 99))
    return lo, max(hi, lo + 1e-3)


def colourise(disparity, range_px: tuple[float, float] | None = None):
    """A JET-coloured 8-bit image of ``disparity`` (black where invalid), stretched over
    ``range_px`` (default: the 1st to 99th percentile of the valid disparities)."""
    import cv2
    import numpy as np

    valid = np.isfinite(disparity)
    lo, hi = range_px if range_px is not None else display_range(disparity)
    hi = max(hi, lo + 1e-3)
    d = np.where(valid, disparity, lo).astype(np.float32)
    np.clip(d, lo, hi, out=d)
    scaled = cv2.convertScaleAbs(d, alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))
    colour = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    colour[~valid] = 0
    return colour
