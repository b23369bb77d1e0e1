"""The stereo pipeline: rectify (if calibrated), match, check, score, optionally over a region only.

Restricting the work to a region of interest (``roi``, in rectified left pixels) is what keeps the
blunt-dissection perception fast: the matcher only runs over the band around the dissection line,
widened to the left by the disparity search range so that every pixel of the band has its full
range of candidates in the right image. Outside the region, the disparity is NaN.
"""

from __future__ import annotations

import time

import numpy as np

from spm.perception import PerceptionResult
from spm.perception.calibration import StereoCalibration
from spm.perception.confidence import confidence_map, confidence_parts, region_confidence
from spm.perception.disparity import compute_disparity
from spm.perception.params import StereoParams
from spm.perception.rectify import Rectifier


class StereoPipeline:
    """Rectification maps are built once per calibration and reused for every frame."""

    def __init__(self, calib: StereoCalibration | None, params: StereoParams | None = None):
        self.calib = calib
        self.params = params or StereoParams()
        self.rectifier = Rectifier(calib) if calib is not None else None

    @property
    def Q(self) -> np.ndarray | None:
        if self.rectifier is not None:
            return self.rectifier.rect.Q
        return np.array(self.calib.Q, float) if self.calib is not None and self.calib.Q is not None else None

    def _box(self, shape: tuple[int, int], roi: tuple[int, int, int, int] | None) -> tuple[slice, slice, int]:
        """Rows and columns to match, and the first column of the ROI itself within them."""
        h, w = shape
        if roi is None:
            return slice(0, h), slice(0, w), 0
        x0, y0, x1, y1 = (int(round(v)) for v in roi)
        x0, x1 = max(0, min(x0, w - 1)), max(1, min(x1, w))
        y0, y1 = max(0, min(y0, h - 1)), max(1, min(y1, h))
        d = self.params.disparity
        cx0 = max(0, x0 - (d.min_disparity + d.num_disparities))
        return slice(y0, y1), slice(cx0, x1), x0 - cx0

    def process(self, left: np.ndarray, right: np.ndarray, region: np.ndarray | None = None, roi: tuple[int, int, int, int] | None = None) -> PerceptionResult:
        """Disparity (NaN invalid or outside ``roi``), confidence map and region confidence.

        ``roi``: ``(x0, y0, x1, y1)`` in rectified left pixels (end exclusive); ``region``: a bool
        mask whose confidence is scored (default: the ROI, or the whole image).
        """
        t0 = time.perf_counter()
        if left.shape[:2] != right.shape[:2]:
            raise ValueError(f"left is {left.shape[1]}x{left.shape[0]}, right is {right.shape[1]}x{right.shape[0]}: a stereo pair must match")
        rows, cols, _ = self._box(left.shape[:2], roi)
        if self.rectifier is not None:
            left_full = self.rectifier.rectify_region(left, "left", slice(None), slice(None))
            right_crop = self.rectifier.rectify_region(right, "right", rows, cols)
        else:
            left_full, right_crop = left, right[rows, cols]
        left_crop = left_full[rows, cols]
        t1 = time.perf_counter()
        dparams = self.params.disparity
        if cols.start > 0:  # real image columns to the left of the crop: no padding needed
            dparams = dparams.model_copy(update={"pad_left": False})
        result = compute_disparity(np.ascontiguousarray(left_crop), np.ascontiguousarray(right_crop), dparams)
        disparity = np.full(left_full.shape[:2], np.nan, np.float32)
        disparity[rows, cols] = result.disparity
        t2 = time.perf_counter()
        tex, spec = confidence_parts(left_crop, self.params.confidence, right_crop, result.disparity)
        conf = np.zeros(left_full.shape[:2], np.float32)
        conf[rows, cols] = confidence_map(left_crop, result.disparity, self.params.confidence, (tex, spec))
        texture_full = np.zeros(left_full.shape[:2], np.float32)
        texture_full[rows, cols] = tex
        specular_full = np.zeros(left_full.shape[:2], bool)
        specular_full[rows, cols] = spec
        if region is None and roi is not None:
            region = np.zeros(left_full.shape[:2], bool)
            region[rows, cols] = True
        sub_region = None if region is None else region[rows, cols]
        region_conf = region_confidence(left_crop, result.disparity, sub_region, self.params.confidence, (tex, spec))
        t3 = time.perf_counter()
        reason = region_conf.reason
        if reason is None and region_conf.confidence < self.params.min_confidence:
            reason = f"confidence {region_conf.confidence:.2f} below {self.params.min_confidence:.2f}"
        timings = {"rectify_ms": (t1 - t0) * 1e3, "disparity_ms": (t2 - t1) * 1e3, "confidence_ms": (t3 - t2) * 1e3}
        return PerceptionResult(
            "stereo_disparity",
            region_conf.confidence,
            reason,
            {
                "disparity": disparity,
                "confidence_map": conf,
                "texture_map": texture_full,
                "specular_mask": specular_full,
                "left_rectified": left_full,
                "right_rectified": _paste(right_crop, left_full.shape, rows, cols),
                "Q": self.Q,
                "roi": None if roi is None else [cols.start, rows.start, cols.stop, rows.stop],
                "region": region_conf.to_json(),
                "timings_ms": timings,
            },
        )


def _paste(crop: np.ndarray, shape: tuple[int, ...], rows: slice, cols: slice) -> np.ndarray:
    """A zero image of ``shape`` (H x W [x C] of the left view) holding ``crop`` at (rows, cols):
    the right view rectified only where it was matched."""
    full = np.zeros(shape[:2] + crop.shape[2:], crop.dtype)
    full[rows, cols] = crop
    return full
