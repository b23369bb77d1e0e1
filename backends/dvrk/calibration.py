"""A stereo camera's calibration from its two sensor_msgs/CameraInfo (as dicts, see
:func:`spm_builtins.backends.dvrk.ros1.convert.info_to_dict`).

ROS conventions: ``R`` rotates a camera's frame into the common rectified frame; the right
camera's ``P`` has ``P[0][3] = -f' B`` with the baseline B in metres. So the left-to-right
transform (OpenCV's, p_right = R p_left + T) is ``R = R2^T R1``, ``T = R2^T (P2[0][3] / P2[0][0], 0, 0)``.
For rectified images (``image_rect``) the calibration is the ideal pinhole pair of the P matrices.
Units of the result: pixels and mm.
"""

from __future__ import annotations

import numpy as np


def _check(left: dict, right: dict) -> None:
    if (left["width"], left["height"]) != (right["width"], right["height"]):
        raise ValueError(f"left CameraInfo is {left['width']}x{left['height']}, right {right['width']}x{right['height']}")
    p2 = np.asarray(right["P"], float)
    if p2[0, 0] <= 0 or p2[0, 3] >= 0:
        raise ValueError(f"right CameraInfo P[0][3] = {p2[0, 3]:g}: expected -f*B < 0 (the right camera of a horizontal pair)")


def baseline_mm(right: dict) -> float:
    p2 = np.asarray(right["P"], float)
    return float(-p2[0, 3] / p2[0, 0] * 1000.0)


def from_camera_info(left: dict, right: dict, rectified: bool):
    """``StereoCalibration`` of the pair; ValueError when the infos do not describe one."""
    from spm.perception.calibration import StereoCalibration, pinhole_q

    _check(left, right)
    size = (int(left["width"]), int(left["height"]))
    p1, p2 = np.asarray(left["P"], float), np.asarray(right["P"], float)
    b_mm = baseline_mm(right)
    f, cx, cy = float(p1[0, 0]), float(p1[0, 2]), float(p1[1, 2])
    if rectified:
        return StereoCalibration.rectified_pinhole(size, f, b_mm, cx, cy)
    r1, r2 = np.asarray(left["R"], float), np.asarray(right["R"], float)
    R = r2.T @ r1
    T_mm = r2.T @ np.array([p2[0, 3] / p2[0, 0] * 1000.0, 0.0, 0.0])
    p1_mm, p2_mm = p1.copy(), p2.copy()
    p2_mm[:, 3] *= 1000.0
    Q = pinhole_q(f, b_mm, cx, cy, float(p2[0, 2]))
    return StereoCalibration.from_arrays(size, left["K"], left["D"] or [0.0] * 5, right["K"], right["D"] or [0.0] * 5, R, T_mm, R1=r1, R2=r2, P1=p1_mm, P2=p2_mm, Q=Q)


def rectified_info(width: int, height: int, focal_px: float, baseline_mm_: float, side: str) -> dict:
    """The CameraInfo of one view of an ideal rectified pair (what ``spm dvrk-sim`` publishes)."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    K = [[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]]
    tx = -focal_px * baseline_mm_ / 1000.0 if side == "right" else 0.0
    P = [[focal_px, 0.0, cx, tx], [0.0, focal_px, cy, 0.0], [0.0, 0.0, 1.0, 0.0]]
    return {"width": width, "height": height, "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": K, "R": np.eye(3).tolist(), "P": P}
