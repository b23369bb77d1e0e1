"""Rectification: maps computed once per calibration and cached; raw pixels to rectified ones."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from spm.perception.calibration import StereoCalibration


@dataclass
class Rectification:
    """The rectifying transforms of a calibrated rig (OpenCV ``stereoRectify``, alpha = 0)."""

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    size: tuple[int, int]

    @property
    def focal_px(self) -> float:
        return float(self.P1[0, 0])

    @property
    def baseline_mm(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])


class Rectifier:
    """Rectifies stereo pairs of one calibrated rig; the remap tables are built on first use."""

    def __init__(self, calib: StereoCalibration, alpha: float = 0.0):
        self.calib = calib
        a = calib.arrays()
        self._a = a
        size = (int(calib.image_size[0]), int(calib.image_size[1]))
        if calib.R1 is not None and calib.P1 is not None and calib.R2 is not None and calib.P2 is not None and calib.Q is not None:
            r1, r2, p1, p2, q = (np.array(m, float) for m in (calib.R1, calib.R2, calib.P1, calib.P2, calib.Q))
        else:
            r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(a["K1"], a["d1"], a["K2"], a["d2"], size, a["R"], a["T"], flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
        self.rect = Rectification(r1, r2, p1, p2, q, size)
        self._maps: tuple | None = None

    def _build(self) -> tuple:
        a, r, size = self._a, self.rect, self.rect.size
        m1 = cv2.initUndistortRectifyMap(a["K1"], a["d1"], r.R1, r.P1, size, cv2.CV_16SC2)
        m2 = cv2.initUndistortRectifyMap(a["K2"], a["d2"], r.R2, r.P2, size, cv2.CV_16SC2)
        return m1, m2

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, h = self.rect.size
        for name, img in (("left", left), ("right", right)):
            if img.shape[1] != w or img.shape[0] != h:
                raise ValueError(f"{name} image is {img.shape[1]}x{img.shape[0]}, the calibration is for {w}x{h}")
        if self._maps is None:
            self._maps = self._build()
        (l1, l2), (r1, r2) = self._maps
        return cv2.remap(left, l1, l2, cv2.INTER_LINEAR), cv2.remap(right, r1, r2, cv2.INTER_LINEAR)

    def rectify_region(self, image: np.ndarray, camera: str, rows: slice, cols: slice) -> np.ndarray:
        """The rectified image of one camera, only over ``rows`` x ``cols`` of the rectified frame."""
        if self._maps is None:
            self._maps = self._build()
        m1, m2 = self._maps[0] if camera == "left" else self._maps[1]
        return cv2.remap(image, m1[rows, cols], m2[rows, cols], cv2.INTER_LINEAR)

    def rectify_points(self, points_px: np.ndarray, camera: str = "left") -> np.ndarray:
        """Raw pixel coordinates (N, 2) of one camera to rectified pixel coordinates."""
        a, r = self._a, self.rect
        K, d, R, P = (a["K1"], a["d1"], r.R1, r.P1) if camera == "left" else (a["K2"], a["d2"], r.R2, r.P2)
        pts = np.asarray(points_px, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, K, d, R=R, P=P).reshape(-1, 2)
