"""The stereo calibration model: what ``spm calibrate stereo`` writes and perception reads.

Frames and units: each camera's K in pixels; distortion in OpenCV's order (k1, k2, p1, p2[, k3,
...]); ``R``, ``T_mm`` map a point from the LEFT camera frame to the RIGHT one,
p_right = R p_left + T (OpenCV's ``stereoCalibrate`` convention; for a rig whose right camera sits
at +x, T_mm[0] is negative). Camera frames: x right, y down, z forward (mm).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import yaml
from annotated_types import Len
from pydantic import ConfigDict, ValidationError, model_validator

from spm.model.workflow import BASELINE_MM, IMAGE_SIDE_PX, StrictModel, field_of_view_problem

Matrix3 = Annotated[list[Annotated[list[float], Len(3, 3)]], Len(3, 3)]
Matrix34 = Annotated[list[Annotated[list[float], Len(4, 4)]], Len(3, 3)]
Matrix4 = Annotated[list[Annotated[list[float], Len(4, 4)]], Len(4, 4)]

# IMAGE_SIDE_PX, FIELD_OF_VIEW_DEG and BASELINE_MM are the workflow's (spm.model.workflow): a
# calibration file is held to the same plausible camera as a workflow's camera model.
ROTATION_TOLERANCE = 1e-3
"""Largest entry of R R^T - I for R to count as a rotation (a YAML of 6-digit decimals is within 1e-5)."""


def rotation_problem(R: np.ndarray) -> str | None:
    """Why the 3x3 ``R`` is not a rotation (None: it is one)."""
    off = float(np.abs(R @ R.T - np.eye(3)).max())
    if off > ROTATION_TOLERANCE:
        return f"not a rotation (R R^T differs from the identity by up to {off:.3g})"
    if np.linalg.det(R) < 0:
        return "a reflection, not a rotation (its determinant is -1)"
    return None


def pinhole_problems(width_px: float, height_px: float, focal_px: float, cx: float, cy: float) -> list[tuple[str, str]]:
    """``[(what, problem)]`` of a pinhole camera of an image ``width_px`` x ``height_px``: the focal
    length (px) a plausible field of view (:data:`FIELD_OF_VIEW_DEG`), the principal point ``cx``,
    ``cy`` (px) inside the image."""
    out = []
    if not focal_px > 0:
        out.append(("focal", f"{focal_px:g} px must be positive"))
    elif (problem := field_of_view_problem(width_px, focal_px)) is not None:
        out.append(("focal", problem))
    if not (0 <= cx <= width_px and 0 <= cy <= height_px):
        out.append(("principal point", f"({cx:g}, {cy:g}) px is outside the {width_px:g}x{height_px:g} image"))
    return out


def baseline_problem(baseline_mm: float) -> str | None:
    """Why ``baseline_mm`` is not a plausible stereo baseline (None: it is)."""
    lo, hi = BASELINE_MM
    if not lo <= baseline_mm <= hi:
        return f"{baseline_mm:.4g} mm is outside a stereo rig's plausible range, [{lo:g}, {hi:g}] mm"
    return None


class CameraModel(StrictModel):
    K: Matrix3
    """[[fx, s, cx], [0, fy, cy], [0, 0, 1]], px."""
    dist: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]

    @model_validator(mode="after")
    def _camera_matrix(self) -> CameraModel:
        K = np.array(self.K, float)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K: the focal lengths fx {K[0, 0]:g} and fy {K[1, 1]:g} px must be positive (a singular camera matrix)")
        if K[1, 0] != 0 or list(K[2]) != [0.0, 0.0, 1.0]:
            raise ValueError(f"K: not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: its lower rows are {K[1:].tolist()}")
        return self


class CalibrationPair(StrictModel):
    left: str
    right: str
    rms_px: float | None = None
    used: bool = True


class StereoCalibration(StrictModel):
    """Intrinsics of both cameras, the left-to-right transform, and optionally the rectification."""

    model_config = ConfigDict(strict=False, extra="forbid")

    image_size: Annotated[list[int], Len(2, 2)]
    """[width, height] in pixels."""
    left: CameraModel
    right: CameraModel
    R: Matrix3
    T_mm: Annotated[list[float], Len(3, 3)]
    E: Matrix3 | None = None
    F: Matrix3 | None = None
    R1: Matrix3 | None = None
    R2: Matrix3 | None = None
    P1: Matrix34 | None = None
    P2: Matrix34 | None = None
    Q: Matrix4 | None = None
    rms_px: float | None = None
    pairs: list[CalibrationPair] = []
    board: dict[str, Any] | None = None
    date: str | None = None

    @model_validator(mode="after")
    def _a_rig(self) -> StereoCalibration:
        """A rig the perception can use: plausible image size, cameras and baseline; R a rotation;
        the rectification (if given) with positive focal lengths."""
        w, h = self.image_size
        lo, hi = IMAGE_SIDE_PX
        if not (lo <= w <= hi and lo <= h <= hi):
            raise ValueError(f"image_size {w}x{h} px: each side must be in [{lo}, {hi}] px")
        for name, cam in (("left", self.left), ("right", self.right)):
            K = cam.K
            problems = pinhole_problems(w, h, K[0][0], K[0][2], K[1][2])
            if problems:
                raise ValueError("; ".join(f"{name}.K: {what} {problem}" for what, problem in problems))
        problem = rotation_problem(np.array(self.R, float))
        if problem:
            raise ValueError(f"R: {problem}")
        problem = baseline_problem(self.baseline_mm)
        if problem:
            raise ValueError(f"T_mm: the baseline (|T_mm|) {problem}")
        for name in ("P1", "P2"):
            P = getattr(self, name)
            if P is not None and not (P[0][0] > 0 and P[1][1] > 0):
                raise ValueError(f"{name}: the rectified focal lengths {P[0][0]:g} and {P[1][1]:g} px must be positive")
        return self

    # ------------------------------------------------------------------ constructors
    @classmethod
    def rectified_pinhole(cls, image_size: tuple[int, int], focal_px: float, baseline_mm: float, cx: float | None = None, cy: float | None = None) -> StereoCalibration:
        """An ideal, already rectified pair: same K, no distortion, right camera at +baseline on x."""
        w, h = image_size
        cx = (w - 1) / 2.0 if cx is None else cx
        cy = (h - 1) / 2.0 if cy is None else cy
        K = [[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]]
        eye = np.eye(3).tolist()
        return cls(
            image_size=[int(w), int(h)],
            left=CameraModel(K=K),
            right=CameraModel(K=K),
            R=eye,
            T_mm=[-float(baseline_mm), 0.0, 0.0],
            R1=eye,
            R2=eye,
            P1=[[focal_px, 0.0, cx, 0.0], [0.0, focal_px, cy, 0.0], [0.0, 0.0, 1.0, 0.0]],
            P2=[[focal_px, 0.0, cx, -focal_px * baseline_mm], [0.0, focal_px, cy, 0.0], [0.0, 0.0, 1.0, 0.0]],
            Q=pinhole_q(focal_px, baseline_mm, cx, cy).tolist(),
        )

    @classmethod
    def from_arrays(cls, image_size, K1, d1, K2, d2, R, T_mm, **extra) -> StereoCalibration:
        return cls(
            image_size=[int(v) for v in image_size],
            left=CameraModel(K=np.asarray(K1, float).tolist(), dist=np.asarray(d1, float).ravel().tolist()),
            right=CameraModel(K=np.asarray(K2, float).tolist(), dist=np.asarray(d2, float).ravel().tolist()),
            R=np.asarray(R, float).tolist(),
            T_mm=np.asarray(T_mm, float).ravel().tolist(),
            **{k: (np.asarray(v, float).tolist() if isinstance(v, np.ndarray) else v) for k, v in extra.items()},
        )

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, path: str | Path) -> StereoCalibration:
        """Read a calibration YAML; raises ``ValueError`` naming the file on any problem."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a YAML text file (not UTF-8: byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not YAML: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a calibration file is a mapping (image_size, left, right, R, T_mm, ...)")
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ValueError(f"{path}: {first_problem(exc)}") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.model_dump(exclude_none=True), sort_keys=False, default_flow_style=None), encoding="utf-8")

    # ------------------------------------------------------------------ arrays
    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "K1": np.array(self.left.K, float),
            "d1": np.array(self.left.dist, float),
            "K2": np.array(self.right.K, float),
            "d2": np.array(self.right.dist, float),
            "R": np.array(self.R, float),
            "T": np.array(self.T_mm, float).reshape(3, 1),
        }

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T_mm))


def first_problem(exc: ValidationError) -> str:
    """``where: what`` of the first error of a calibration's validation, and how many more."""
    errors = exc.errors()
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in errors[0]["loc"]).lstrip(".")
    more = f" (and {len(errors) - 1} more problem(s))" if len(errors) > 1 else ""
    return f"{where + ': ' if where else ''}{errors[0]['msg'].removeprefix('Value error, ')}{more}"


def pinhole_q(focal_px: float, baseline_mm: float, cx: float, cy: float, cx_right: float | None = None) -> np.ndarray:
    """OpenCV's Q for a horizontal rectified rig: ``reprojectImageTo3D(d, Q)`` gives mm, Z = f B / d."""
    cxr = cx if cx_right is None else cx_right
    return np.array(
        [
            [1.0, 0.0, 0.0, -cx],
            [0.0, 1.0, 0.0, -cy],
            [0.0, 0.0, 0.0, focal_px],
            [0.0, 0.0, 1.0 / baseline_mm, -(cx - cxr) / baseline_mm],
        ]
    )
