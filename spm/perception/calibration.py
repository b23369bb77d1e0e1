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
from pydantic import ConfigDict

from spm.models import StrictModel

Matrix3 = Annotated[list[Annotated[list[float], Len(3, 3)]], Len(3, 3)]
Matrix34 = Annotated[list[Annotated[list[float], Len(4, 4)]], Len(3, 3)]
Matrix4 = Annotated[list[Annotated[list[float], Len(4, 4)]], Len(4, 4)]


class CameraModel(StrictModel):
    K: Matrix3
    dist: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]


class CalibrationPair(StrictModel):
    left: str
    right: str
    rms_px: float | None = None
    used: bool = True


class StereoCalibration(StrictModel):
    """Intrinsics of both cameras, the left-to-right transform, and optionally the rectification."""

    model_config = ConfigDict(strict=False, extra="forbid", use_attribute_docstrings=True)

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

    # ------------------------------------------------------------------ constructors
    @classmethod
    def rectified_pinhole(cls, image_size: tuple[int, int], focal_px: float, baseline_mm: float, cx: float | None = None, cy: float | None = None) -> "StereoCalibration":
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
    def from_arrays(cls, image_size, K1, d1, K2, d2, R, T_mm, **extra) -> "StereoCalibration":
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
    def load(cls, path: str | Path) -> "StereoCalibration":
        """Read a calibration YAML; raises ``ValueError`` naming the file on any problem."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: cannot read: {exc}") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not YAML: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a calibration file is a mapping (image_size, left, right, R, T_mm, ...)")
        from pydantic import ValidationError

        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            raise ValueError(f"{path}: {where}: {first['msg']} ({len(exc.errors())} problem(s))") from None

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
