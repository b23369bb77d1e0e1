"""The ``stereo_disparity`` perception component: rectify (if calibrated), match, check, score."""

from __future__ import annotations

import time

import numpy as np
from spm.perception import PerceptionResult
from spm.perception.calibration import StereoCalibration
from spm.perception.confidence import confidence_map, region_confidence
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
        return self.rectifier.rect.Q if self.rectifier else (np.array(self.calib.Q) if self.calib and self.calib.Q else None)

    def process(self, left: np.ndarray, right: np.ndarray, region: np.ndarray | None = None) -> PerceptionResult:
        t0 = time.perf_counter()
        if self.rectifier is not None:
            left, right = self.rectifier.rectify(left, right)
        t1 = time.perf_counter()
        result = compute_disparity(left, right, self.params.disparity)
        t2 = time.perf_counter()
        region_conf = region_confidence(left, result.disparity, region, self.params.confidence)
        conf = confidence_map(left, result.disparity, self.params.confidence)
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
                "disparity": result.disparity,
                "confidence_map": conf,
                "left_rectified": left,
                "right_rectified": right,
                "Q": self.Q,
                "region": region_conf.to_json(),
                "timings_ms": timings,
            },
        )
