"""The rectified pinhole stereo pair: intrinsics, the right camera's offset, projection, Q.

Camera frame = the LEFT camera (OpenCV: x right, y down, z forward), mm. The right camera has the
same K and sits at ``(baseline, 0, 0)``, axes parallel, so a point at depth Z appears at
``x_right = x_left - disparity`` with ``disparity = f * B / Z`` (pixels) on the same row.
"""

from __future__ import annotations

import numpy as np

from backends.phantom.params import StereoRigParams


def principal_point(rig: StereoRigParams) -> tuple[float, float]:
    """(cx, cy) in pixels; default the image centre ((w - 1) / 2, (h - 1) / 2)."""
    if rig.principal_point_px is not None:
        return float(rig.principal_point_px[0]), float(rig.principal_point_px[1])
    w, h = rig.image_size_px
    return (w - 1) / 2.0, (h - 1) / 2.0


def camera_matrix(rig: StereoRigParams) -> np.ndarray:
    """K (3 x 3), shared by both cameras."""
    cx, cy = principal_point(rig)
    f = rig.focal_px
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def q_matrix(rig: StereoRigParams) -> np.ndarray:
    """Q (4 x 4) as ``cv2.stereoRectify`` returns it for this pair: ``cv2.reprojectImageTo3D(disparity, Q)``
    gives (x, y, z) in mm in the left camera frame for disparity = x_left - x_right > 0.

    ``[X Y Z W] = Q [x y d 1]``: X = x - cx, Y = y - cy, Z = f, W = d / B, so Z / W = f B / d.
    """
    cx, cy = principal_point(rig)
    f, b = rig.focal_px, rig.baseline_mm
    return np.array([[1.0, 0.0, 0.0, -cx], [0.0, 1.0, 0.0, -cy], [0.0, 0.0, 0.0, f], [0.0, 0.0, 1.0 / b, 0.0]])


def camera_centres(rig: StereoRigParams) -> dict[str, np.ndarray]:
    """Optical centres in the left camera frame (mm)."""
    return {"left": np.zeros(3), "right": np.array([rig.baseline_mm, 0.0, 0.0])}


def light_position(rig: StereoRigParams) -> np.ndarray:
    """The point light (mm, left camera frame): default the middle of the baseline."""
    if rig.light_offset_mm is not None:
        return np.asarray(rig.light_offset_mm, float)
    return np.array([rig.baseline_mm / 2.0, 0.0, 0.0])


def project(points_mm: np.ndarray, rig: StereoRigParams, view: str = "left") -> np.ndarray:
    """(N, 3) left-camera-frame points (mm) -> (N, 2) pixels (x, y) in the ``view`` image."""
    p = np.asarray(points_mm, float) - camera_centres(rig)[view]
    k = camera_matrix(rig)
    return np.column_stack([k[0, 0] * p[:, 0] / p[:, 2] + k[0, 2], k[1, 1] * p[:, 1] / p[:, 2] + k[1, 2]])
