"""The retraction's grasp point marked by the operator on the console (``grasp_point_mm: operator``).

The clicked pixel of the left image becomes a 3-D point through the stereo depth there (SGBM
disparity in a small window around it, rectified left camera frame, mm) and the hand-eye
transform (p_base = R p_camera + t); the retraction's whole plan to that point is then checked
against the arm's limits from its measured pose. A point without valid depth, or out of the arm's
reach, is refused on the page with the reason, and the operator marks it again.
"""

from __future__ import annotations

import cv2
import numpy as np

DEPTH_WINDOW_PX = 7
"""The disparity is the median of the valid ones in this square around the clicked pixel..."""
MIN_VALID_SHARE = 0.5
"""... of which at least this share must be valid, else the point has no depth."""
MATCH_MARGIN_PX = 40
"""Rows and columns matched around the point (SGBM needs context beyond the window)."""


class GraspMarkError(ValueError):
    """Why a marked pixel is no grasp point (shown to the operator)."""


def camera_point_mm(frame, calib, pixel: list[float], depth_range_mm: tuple[float, float]) -> np.ndarray:
    """The rectified left camera's 3-D point (mm) at raw left ``pixel`` of ``frame`` (a stereo
    pair) with its depth from the stereo disparity; :class:`GraspMarkError` if it has none."""
    from spm.perception.disparity import disparity_range
    from spm.perception.stereo import StereoParams, StereoPipeline

    focal = calib.P1[0][0] if calib.P1 else calib.left.K[0][0]
    lo, num = disparity_range(focal, calib.baseline_mm, *depth_range_mm)
    params = StereoParams()
    params = params.model_copy(update={"disparity": params.disparity.model_copy(update={"min_disparity": lo, "num_disparities": num})})
    stereo = StereoPipeline(calib, params)
    u, v = (stereo.rectifier.rectify_points(np.array([pixel], float), "left")[0] if stereo.rectifier is not None else np.asarray(pixel, float))
    if u < lo:  # at every depth in the range, the point is left of the right image
        raise GraspMarkError(f"no valid stereo depth at [{pixel[0]:.0f}, {pixel[1]:.0f}] px: the right camera sees no point that far left at {depth_range_mm[0]:g}-{depth_range_mm[1]:g} mm")
    roi = (u - MATCH_MARGIN_PX, v - MATCH_MARGIN_PX, u + MATCH_MARGIN_PX + 1, v + MATCH_MARGIN_PX + 1)
    try:
        disparity = stereo.process(frame.left, frame.right, roi=roi).data["disparity"]
    except cv2.error as exc:
        raise GraspMarkError(f"no valid stereo depth at [{pixel[0]:.0f}, {pixel[1]:.0f}] px: stereo matching failed there ({exc.err})") from None
    r = DEPTH_WINDOW_PX // 2
    iu, iv = int(round(u)), int(round(v))
    window = disparity[max(0, iv - r): iv + r + 1, max(0, iu - r): iu + r + 1]
    valid = window[np.isfinite(window) & (window > 0)]
    if window.size == 0 or valid.size < MIN_VALID_SHARE * window.size:
        raise GraspMarkError(f"no valid stereo depth at [{pixel[0]:.0f}, {pixel[1]:.0f}] px (between {depth_range_mm[0]:g} and {depth_range_mm[1]:g} mm): mark a textured point both cameras see")
    d = float(np.median(valid))
    Q = np.asarray(stereo.Q, float)
    point = Q @ np.array([u, v, d, 1.0])
    return point[:3] / point[3]


def base_point_mm(camera_mm: np.ndarray, hand_eye) -> np.ndarray:
    """``camera_mm`` in the arm's base frame: p_base = R p_camera + t."""
    R, t = hand_eye
    return np.asarray(R, float) @ camera_mm + np.asarray(t, float)
