"""Camera-to-robot registration from corresponding points (rigid, no scale: Arun 1987 / Umeyama 1991).

p_robot = R p_camera + t, in mm. Outlier rule: a point whose residual exceeds both 3 x the median
residual and the median + 3 robust sigmas (1.4826 x MAD), and at least 1 mm, is rejected and the
fit repeated once without it (at least 3 points must remain).
"""

from __future__ import annotations

import csv
import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from spm.calibration.stereo import CalibrationError

COLUMNS = ("camera_x", "camera_y", "camera_z", "robot_x", "robot_y", "robot_z")
UNITS = {"mm": 1.0, "m": 1000.0}


def read_pairs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Camera and robot points (N x 3, mm) from a CSV whose columns carry their unit (_mm or _m)."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc}") from None
    if not rows:
        raise CalibrationError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    index, scale = [], []
    for col in COLUMNS:
        found = [(i, UNITS[h.rsplit("_", 1)[1]]) for i, h in enumerate(header) if h.rsplit("_", 1)[0] == col and h.rsplit("_", 1)[-1] in UNITS]
        if not found:
            raise CalibrationError(f"{path}:1: missing column {col}_mm (or {col}_m); the header is {','.join(header)}")
        index.append(found[0][0])
        scale.append(found[0][1])
    data = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            data.append([float(row[i]) * s for i, s in zip(index, scale)])
        except (ValueError, IndexError):
            raise CalibrationError(f"{path}:{line_no}: expected six numbers, got {','.join(row)}") from None
    pts = np.array(data, float).reshape(-1, 6)
    return pts[:, :3], pts[:, 3:]


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |R src + t - dst|^2 (SVD; a reflection is corrected)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


@dataclass
class HandEyeResult:
    R: np.ndarray
    t_mm: np.ndarray
    residuals_mm: np.ndarray
    used: np.ndarray
    """Bool mask of the points kept."""

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt((self.residuals_mm[self.used] ** 2).mean()))

    def to_yaml_dict(self) -> dict:
        return {
            "convention": "p_robot = R p_camera + t",
            "R": self.R.tolist(),
            "t_mm": self.t_mm.tolist(),
            "rms_mm": round(self.rms_mm, 4),
            "n_points": int(self.used.sum()),
            "residuals_mm": [round(float(r), 4) for r in self.residuals_mm],
            "outliers": [int(i) for i in np.flatnonzero(~self.used)],
            "outlier_rule": "residual > max(3 x median, median + 3 x 1.4826 x MAD, 1 mm); refit once",
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }


def register(camera_mm: np.ndarray, robot_mm: np.ndarray) -> HandEyeResult:
    n = len(camera_mm)
    if n < 3:
        raise CalibrationError(f"{n} point pair(s): at least 3 non-collinear points are needed")
    s = np.linalg.svd(camera_mm - camera_mm.mean(axis=0), compute_uv=False)
    if s[0] == 0 or s[1] / s[0] < 1e-3:
        raise CalibrationError("the camera points are collinear (or all equal): the rotation about that line is undetermined")
    used = np.ones(n, bool)
    for attempt in range(2):
        R, t = rigid_fit(camera_mm[used], robot_mm[used])
        res = np.linalg.norm(camera_mm @ R.T + t - robot_mm, axis=1)
        med = float(np.median(res[used]))
        mad = float(np.median(np.abs(res[used] - med))) * 1.4826
        bad = used & (res > max(3 * med, med + 3 * mad, 1.0))
        if attempt == 1 or not bad.any() or used.sum() - bad.sum() < 3:
            break
        used &= ~bad
    return HandEyeResult(R, t, res, used)


def load_hand_eye(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(R, t_mm) from a ``handeye.yaml``; raises ValueError naming the file."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        R = np.array(data["R"], float)
        t = np.array(data["t_mm"], float)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a hand-eye file (R, t_mm): {exc}") from None
    if R.shape != (3, 3) or t.shape != (3,) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ValueError(f"{path}: R must be a 3x3 rotation and t_mm 3 numbers")
    return R, t
