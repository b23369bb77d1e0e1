"""Stereo pair -> dissection profile and target: the perception the blunt-dissection subtask runs
on every capture, and ``spm locate`` on recorded frames.

Frames: the profile and target are in the RECTIFIED left image (px) and the left camera frame (mm,
x right, y down, z forward). With a calibration, the surgeon's raw-image points are mapped to the
rectified image first.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from spm.perception.calibration import StereoCalibration
from spm.perception.disparity import disparity_range  # noqa: F401 - moved to spm.perception; imported from here by the subtask, tests and benches
from spm_builtins.subtasks.blunt_dissection.perception import DissectionResult, locate_dissection
from spm_builtins.subtasks.blunt_dissection.perception_params import BluntDissectionPerceptionParams


@dataclass
class Located:
    result: DissectionResult
    disparity: np.ndarray
    left_rectified: np.ndarray
    start_px: np.ndarray
    end_px: np.ndarray
    """The line's end points in the rectified left image."""
    timings_ms: dict[str, float] = field(default_factory=dict)


class DissectionPipeline:
    """Rectification maps and matcher settings are prepared once and reused for every frame."""

    def __init__(self, calib: StereoCalibration, params: BluntDissectionPerceptionParams | None = None, rectify: bool = True):
        from spm.perception.stereo import StereoPipeline

        self.params = params or BluntDissectionPerceptionParams()
        self.calib = calib
        self.stereo = StereoPipeline(calib if rectify else None, self.params.stereo)
        q = self.stereo.Q if rectify else None
        self._q = q if q is not None else np.array(calib.Q, float)

    def map_points(self, points_px: Sequence[Sequence[float]]) -> np.ndarray:
        """Raw left-image points to the rectified left image (identity for a rectified pair)."""
        pts = np.asarray(points_px, float).reshape(-1, 2)
        if self.stereo.rectifier is None:
            return pts
        return self.stereo.rectifier.rectify_points(pts, "left")

    def _check_surroundings(self, result: DissectionResult, stereo: dict, start: np.ndarray, end: np.ndarray) -> DissectionResult:
        """Refuse when the surface on both sides of the groove cannot be trusted (feature-poor,
        specular, or unmatched): the groove depth is measured against it. The strip along the line
        itself is left out, since the groove's own shading is texture a plain surface does not have."""
        from spm.perception.confidence import region_confidence

        if result.status != "ok":
            return result
        p = self.params.profile
        left, disparity = stereo["left_rectified"], stereo["disparity"]
        h, w = disparity.shape
        half = p.cross_half_width_px + 1
        x0, y0 = np.maximum(np.floor(np.minimum(start, end) - half).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(np.maximum(start, end) + half).astype(int) + 1, [w, h])
        box = (slice(y0, y1), slice(x0, x1))  # only the band's bounding box
        ys, xs = np.mgrid[y0:y1, x0:x1]
        d = end - start
        length = float(np.hypot(*d))
        along = ((xs - start[0]) * d[0] + (ys - start[1]) * d[1]) / length
        across = np.abs((xs - start[0]) * d[1] - (ys - start[1]) * d[0]) / length
        region = (along >= 0) & (along <= length) & (across <= p.cross_half_width_px) & (across > p.cross_half_width_px * self.params.core_fraction)
        rc = region_confidence(left[box], disparity[box], region, self.params.stereo.confidence, (stereo["texture_map"][box], stereo["specular_mask"][box]))
        if rc.reason is None:
            return result
        return replace(result, status="refused", reason=f"the surface around the line cannot be trusted: {rc.reason}", target=None, exposed=False, confidence=min(result.confidence, rc.confidence))

    def roi(self, start: np.ndarray, end: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        """The band the profile finder reads: the line's bounding box grown by the cross window
        (and a margin for smoothing and interpolation); None (the whole image) if ``roi`` is off."""
        if not self.params.roi_only:
            return None
        p = self.params.profile
        grow = p.cross_half_width_px + max(p.endpoint_patch_px, p.surface_end_px) + 8
        x0, y0 = np.minimum(start, end) - grow
        x1, y1 = np.maximum(start, end) + grow + 1
        return int(x0), int(y0), int(x1), int(y1)

    def locate(self, left: np.ndarray, right: np.ndarray, start_px, end_px, recent_targets: Sequence[int] = (), map_points: bool = True,
               earlier_depths_mm: Sequence[np.ndarray] = ()) -> Located:
        """The profile and target on one pair; ``earlier_depths_mm``: the groove depth profiles of the
        earlier status-ok perceptions of the same line, oldest first (the exposure reads them too:
        ``profile.exposure_history``)."""
        t0 = time.perf_counter()
        start, end = self.map_points([start_px, end_px]) if map_points else np.asarray([start_px, end_px], float)
        stereo = self.stereo.process(left, right, roi=self.roi(start, end, left.shape[:2]))
        t1 = time.perf_counter()
        result = locate_dissection(
            stereo.data["disparity"],
            self._q,
            start,
            end,
            left_image=stereo.data["left_rectified"],
            right_image=stereo.data["right_rectified"],
            confidence_map=stereo.data["confidence_map"],
            recent_targets=recent_targets,
            params=self.params.profile,
            earlier_depths_mm=earlier_depths_mm,
        )
        result = self._check_surroundings(result, stereo.data, start, end)
        t2 = time.perf_counter()
        timings = {**stereo.data["timings_ms"], "profile_ms": (t2 - t1) * 1e3, "total_ms": (t2 - t0) * 1e3}
        return Located(result, stereo.data["disparity"], stereo.data["left_rectified"], start, end, timings)
