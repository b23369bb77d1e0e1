"""The rectified pinhole stereo pair: intrinsics, the right camera's offset, projection, Q.

Camera frame = the LEFT camera (OpenCV: x right, y down, z forward), mm. The right camera has the
same K and sits at ``(baseline, 0, 0)``, axes parallel, so a point at depth Z appears at
``x_right = x_left - disparity`` with ``disparity = f * B / Z`` (pixels) on the same row.

Named rigs (copy one with ``rig.model_copy(update={...})`` to change a field, never modify it):

==================  ==========  =======  ========  ==============  =================================
preset              image (px)  f (px)   B (mm)    distances (mm)  light
==================  ==========  =======  ========  ==============  =================================
PAPER_RIG_1200      640 x 480   1200     50        250-500         baseline middle, no falloff (the default rig)
PAPER_RIG_650       640 x 480   650      50        250-500         baseline middle, no falloff
LAPAROSCOPE_RIG     1280 x 1024 1100     4.5       50-150          at the left lens, inverse square (auto exposure), 30 % vignetting
LAPAROSCOPE_HD_RIG  1920 x 1080 1400     4.0       50-150          likewise
==================  ==========  =======  ========  ==============  =================================

A phantom that fits a rig's view at a distance: :func:`spm_builtins.backends.phantom.worlds.phantom_for_rig`.
"""

from __future__ import annotations

import numpy as np

from spm_builtins.backends.phantom.params import StereoRigParams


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
    """The point light (mm, left camera frame): ``light_offset_mm`` if given, else the middle of the
    baseline (``light_at="baseline_middle"``, the default) or the left camera's centre (``"left_camera"``)."""
    if rig.light_offset_mm is not None:
        return np.asarray(rig.light_offset_mm, float)
    if rig.light_at == "left_camera":
        return np.zeros(3)
    return np.array([rig.baseline_mm / 2.0, 0.0, 0.0])


def falloff_reference_mm(rig: StereoRigParams, scene_centre_mm: np.ndarray) -> float | None:
    """Light-to-surface distance (mm) at which the inverse-square falloff is 1: ``light_reference_mm``,
    or (None there) the distance from the light to ``scene_centre_mm`` (left camera frame, mm: the
    phantom's centre); None without falloff."""
    if rig.light_falloff == "none":
        return None
    if rig.light_reference_mm is not None:
        return float(rig.light_reference_mm)
    return float(np.linalg.norm(np.asarray(scene_centre_mm, float) - light_position(rig)))


def vignetting_gain(rig: StereoRigParams) -> np.ndarray | None:
    """H x W float32 brightness gain ``1 - vignetting * (r / r_corner)**2`` (r in px from the
    principal point, r_corner that of the farthest corner), or None without vignetting."""
    if rig.vignetting <= 0:
        return None
    w, h = rig.image_size_px
    cx, cy = principal_point(rig)
    r2 = np.square(np.arange(w, dtype=np.float32) - cx)[None, :] + np.square(np.arange(h, dtype=np.float32) - cy)[:, None]
    corner2 = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, w - 1) for y in (0, h - 1))
    return (1.0 - rig.vignetting * r2 / np.float32(max(corner2, 1e-9))).astype(np.float32)


def project(points_mm: np.ndarray, rig: StereoRigParams, view: str = "left") -> np.ndarray:
    """(N, 3) left-camera-frame points (mm) -> (N, 2) pixels (x, y) in the ``view`` image."""
    p = np.asarray(points_mm, float) - camera_centres(rig)[view]
    k = camera_matrix(rig)
    return np.column_stack([k[0, 0] * p[:, 0] / p[:, 2] + k[0, 2], k[1, 1] * p[:, 1] / p[:, 2] + k[1, 2]])


PAPER_DISTANCE_MM = (250.0, 500.0)
"""Working distances (mm) of the paper's rig."""
LAPAROSCOPE_DISTANCE_MM = (50.0, 150.0)
"""Working distances (mm) of a stereo laparoscope."""

PAPER_RIG_1200 = StereoRigParams()
"""The paper's rig with the 1200 px focal: 640 x 480, 50 mm baseline (today's default rig)."""
PAPER_RIG_650 = StereoRigParams(focal_px=650.0)
"""The paper's rig with the 650 px focal (a wider view: the default phantom covers 29 % of the width at 350 mm)."""
LAPAROSCOPE_RIG = StereoRigParams(
    image_size_px=[1280, 1024],
    focal_px=1100.0,
    baseline_mm=4.5,
    light_at="left_camera",
    light_falloff="inverse_square",
    vignetting=0.3,
)
"""A stereo laparoscope (about 60 x 50 deg field of view, 4.5 mm baseline): the light at the tip,
inverse-square falloff exposed for the phantom's centre (``light_reference_mm`` None: an auto
exposure; set it, e.g. to 80 mm, for a fixed exposure that darkens the far scenes), 30 % darker
corners. At 80 mm it
sees 93 x 74 mm; the disparity is f B / Z = 99 px at 50 mm, 62 px at 80 mm, 33 px at 150 mm."""
LAPAROSCOPE_HD_RIG = StereoRigParams(
    image_size_px=[1920, 1080],
    focal_px=1400.0,
    baseline_mm=4.0,
    light_at="left_camera",
    light_falloff="inverse_square",
    vignetting=0.3,
)
"""A full-HD stereo laparoscope (about 69 x 42 deg, 4 mm baseline); lighting as :data:`LAPAROSCOPE_RIG`.
At 80 mm it sees 110 x 62 mm; the disparity is 112 px at 50 mm, 37 px at 150 mm."""
