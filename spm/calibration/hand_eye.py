"""Camera-to-robot registration from corresponding points (rigid, no scale: Arun 1987 / Umeyama 1991).

p_robot = R p_camera + t, in mm. Outlier rule: a point whose residual exceeds both 3 x the median
residual and the median + 3 robust sigmas (1.4826 x MAD), and at least 1 mm, is rejected and the
fit repeated once without it (at least 3 points must remain).

The pairs CSV is read as spreadsheets write it: UTF-8 with or without a byte-order mark, UTF-16
or UTF-32 with one, else Windows-1252 (a superset of Latin-1's printable characters: the columns
read are ASCII, so any text in other columns cannot change a number); separated by commas,
semicolons or tabs (sniffed from the header). A file with control characters (binary data) is
refused, as is a value that is not a finite number.
"""

from __future__ import annotations

import codecs
import csv
import datetime as _dt
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from spm.calibration.stereo import CalibrationError

COLUMNS = ("camera_x", "camera_y", "camera_z", "robot_x", "robot_y", "robot_z")
UNITS = {"mm": 1.0, "m": 1000.0}
MAX_POINT_MM = 10_000.0
"""The largest coordinate of a point pair, mm (10 m): no point a camera sees or an arm reaches on
a patient is farther from either's origin."""
BYTE_ORDER_MARKS = (
    (codecs.BOM_UTF32_LE, "utf-32"),  # before UTF-16 LE: its mark starts with UTF-16 LE's
    (codecs.BOM_UTF32_BE, "utf-32"),
    (codecs.BOM_UTF8, "utf-8-sig"),
    (codecs.BOM_UTF16_LE, "utf-16"),
    (codecs.BOM_UTF16_BE, "utf-16"),
)
FALLBACK_ENCODING = "cp1252"
"""Text that is not UTF-8 and has no byte-order mark: what Excel writes as "CSV" on Windows in
western locales (its printable characters include Latin-1's)."""
CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
"""Characters no CSV text holds (tab, newline and carriage return excepted)."""


def decode_csv(path: Path, data: bytes) -> tuple[str, str]:
    """The text of a CSV file's ``data`` and the encoding it was read in (see the module doc); a
    :class:`CalibrationError` naming ``path`` for data that is not text."""
    encoding = next((enc for bom, enc in BYTE_ORDER_MARKS if data.startswith(bom)), None)
    try:
        if encoding is not None:
            text = data.decode(encoding)
        else:
            try:
                text, encoding = data.decode("utf-8"), "utf-8"
            except UnicodeDecodeError:
                text, encoding = data.decode(FALLBACK_ENCODING), FALLBACK_ENCODING
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"{path}: not a text CSV (not valid {encoding or f'UTF-8 or {FALLBACK_ENCODING}'}: byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None
    text = text.removeprefix("\ufeff")
    bad = CONTROL.search(text)
    if bad:
        line = text.count("\n", 0, bad.start()) + 1
        raise CalibrationError(f"{path}:{line}: not a text CSV (control character {ord(bad.group()):#04x}, read as {encoding}): binary data?")
    return text, encoding


def _delimiter(header_line: str) -> str:
    """``,``, ``;`` or a tab: the one the header is separated by (``,`` if it cannot tell)."""
    try:
        return csv.Sniffer().sniff(header_line, delimiters=",;\t").delimiter
    except csv.Error:
        return ","


def read_pairs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Camera and robot points (N x 3, mm) from a CSV whose columns carry their unit (_mm or _m)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    text, _ = decode_csv(path, data)
    lines = text.splitlines()
    if not lines:
        raise CalibrationError(f"{path}: empty file")
    rows = list(csv.reader(lines, delimiter=_delimiter(lines[0])))
    header = [h.strip() for h in rows[0]]
    index, scale = [], []
    for col in COLUMNS:
        found = [(i, UNITS[h.rsplit("_", 1)[1]]) for i, h in enumerate(header) if h.rsplit("_", 1)[0] == col and h.rsplit("_", 1)[-1] in UNITS]
        if not found:
            raise CalibrationError(f"{path}:1: missing column {col}_mm (or {col}_m); the header is {','.join(header)}")
        index.append(found[0][0])
        scale.append(found[0][1])
    points = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        points.append(_row_mm(path, line_no, row, index, scale, [header[i] for i in index]))
    pts = np.array(points, float).reshape(-1, 6)
    return pts[:, :3], pts[:, 3:]


def _row_mm(path: Path, line_no: int, row: list[str], index: list[int], scale: list[float], names: list[str]) -> list[float]:
    """The six coordinates (mm) of one CSV row; a :class:`CalibrationError` at ``path:line_no``
    naming the column for a value that is missing, not a number, not finite or beyond
    :data:`MAX_POINT_MM`."""
    out = []
    for i, s, name in zip(index, scale, names):
        if i >= len(row):
            raise CalibrationError(f"{path}:{line_no}: no value for {name} (the row has {len(row)} fields)")
        text = row[i].strip()
        try:
            value = float(text) * s
        except ValueError:
            comma = " (a decimal comma? write numbers with a point)" if re.fullmatch(r"[-+]?\d+,\d+", text) else ""
            raise CalibrationError(f"{path}:{line_no}: {name} {text!r} is not a number{comma}") from None
        if not math.isfinite(value):
            raise CalibrationError(f"{path}:{line_no}: {name} is {text}: every value must be a finite number")
        if abs(value) > MAX_POINT_MM:
            raise CalibrationError(f"{path}:{line_no}: {name} {text} is {abs(value):.3g} mm from the origin, beyond {MAX_POINT_MM:g} mm")
        out.append(value)
    return out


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
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }


def register(camera_mm: np.ndarray, robot_mm: np.ndarray) -> HandEyeResult:
    """The rigid transform p_robot = R p_camera + t from the point pairs (N x 3 each, mm), with the
    outlier rule of the module doc."""
    n = len(camera_mm)
    if not (np.isfinite(camera_mm).all() and np.isfinite(robot_mm).all()):
        raise CalibrationError("the points must be finite numbers (a NaN or an infinity was given)")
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


MAX_HAND_EYE_T_MM = 10_000.0
"""The camera-to-arm translation of a hand-eye file is at most this long (10 m): a camera and a
robot arm working on the same patient are a few hundred mm apart."""


def load_hand_eye(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(R, t_mm) from a ``handeye.yaml``; raises ValueError naming the file and the field: R a 3x3
    rotation of finite numbers, t_mm 3 finite numbers no farther than :data:`MAX_HAND_EYE_T_MM`."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        R = np.array(data["R"], float)
        t = np.array(data["t_mm"], float)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{path}: not a hand-eye file (R, t_mm): {exc}") from None
    if R.shape != (3, 3) or not np.isfinite(R).all() or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ValueError(f"{path}: R must be a 3x3 rotation (finite, orthonormal, determinant +1)")
    if t.shape != (3,) or not np.isfinite(t).all():
        raise ValueError(f"{path}: t_mm must be 3 finite numbers (mm), got {data['t_mm']!r}")
    if float(np.linalg.norm(t)) > MAX_HAND_EYE_T_MM:
        raise ValueError(f"{path}: t_mm {t.tolist()} puts the arm {np.linalg.norm(t):.3g} mm from the camera; at most {MAX_HAND_EYE_T_MM:g} mm is plausible")
    return R, t
