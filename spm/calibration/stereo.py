"""Stereo calibration from checkerboard pairs, with a stated outlier rule.

1. Corners: ``findChessboardCorners`` on each image, refined by ``cornerSubPix`` (11 x 11 window);
   a pair where either view shows no board is listed and skipped.
2. Each camera alone: ``calibrateCamera`` (k1, k2, p1, p2, k3).
3. The rig: ``stereoCalibrate`` with the intrinsics fixed (measured here: the joint solve gives a
   larger RMS on the OpenCV samples), giving R, T (mm), E, F and a per-pair RMS.
4. Outlier rule: a pair whose RMS exceeds both 2 x the median pair RMS and the median + 3 robust
   sigmas (1.4826 x MAD) is rejected, and steps 2-3 are repeated once without it.
5. Degenerate results are refused with the reason: a baseline that gives less than
   ``MIN_BOARD_DISPARITY_PX`` of disparity at the boards' median distance (the left images given
   as the right ones give 0.00 mm), and any rig :class:`StereoCalibration` refuses (a singular
   camera matrix, R not a rotation, an implausible baseline or field of view).
6. Rectification: ``stereoRectify`` (alpha 0) gives R1, R2, P1, P2, Q; the check is the mean row
   mismatch of the rectified corners of every used pair.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pydantic import ValidationError

from spm.calibration import BOARD_CORNERS, SQUARE_MM
from spm.perception.calibration import CalibrationPair, StereoCalibration, baseline_problem, first_problem

CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
MIN_BOARD_DISPARITY_PX = 1.0
"""A rig whose baseline gives less disparity than this at the boards' median distance cannot
measure depth there: refused as degenerate."""


class CalibrationError(ValueError):
    """Input that cannot be calibrated; the message names the files."""


@dataclass
class Board:
    """A checkerboard: ``cols`` x ``rows`` inner corners, squares of ``square_mm``."""

    cols: int
    rows: int
    square_mm: float

    def __post_init__(self) -> None:
        lo, hi = BOARD_CORNERS
        if not (lo <= self.cols <= hi and lo <= self.rows <= hi):
            raise CalibrationError(f"a {self.cols}x{self.rows} board: each side needs {lo} to {hi} inner corners")
        if not (math.isfinite(self.square_mm) and SQUARE_MM[0] <= self.square_mm <= SQUARE_MM[1]):
            raise CalibrationError(f"a board square of {self.square_mm:g} mm: it must be in [{SQUARE_MM[0]:g}, {SQUARE_MM[1]:g}] mm")

    def object_points(self) -> np.ndarray:
        grid = np.zeros((self.rows * self.cols, 3), np.float32)
        grid[:, :2] = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2) * self.square_mm
        return grid


@dataclass
class StereoCalibrationReport:
    calibration: StereoCalibration
    used: list[tuple[str, str]]
    rejected: list[tuple[str, str, float]]
    no_board: list[tuple[str, str]]
    rms_px: float
    left_rms_px: float
    right_rms_px: float
    row_mismatch_px: float
    pair_rms: dict[tuple[str, str], float] = field(default_factory=dict)
    corners: dict[str, np.ndarray] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "rms_px": round(self.rms_px, 4),
            "left_rms_px": round(self.left_rms_px, 4),
            "right_rms_px": round(self.right_rms_px, 4),
            "row_mismatch_px": round(self.row_mismatch_px, 4),
            "baseline_mm": round(self.calibration.baseline_mm, 4),
            "pairs_used": len(self.used),
            "rejected": [{"left": a, "right": b, "rms_px": round(e, 4)} for a, b, e in self.rejected],
            "no_board": [{"left": a, "right": b} for a, b in self.no_board],
        }


def read_grey(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"{path}: not an image OpenCV can read")
    return img


def find_corners(img: np.ndarray, board: Board) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(img, (board.cols, board.rows), flags=flags)
    if not found:
        return None
    return cv2.cornerSubPix(img, corners, (11, 11), (-1, -1), CRITERIA)


def _pair_rms(obj, ip_l, ip_r, K1, d1, K2, d2, R, T) -> float:
    """RMS (px) over both views of one pair: the board pose from the left view, carried to the right by R, T."""
    ok, rvec, tvec = cv2.solvePnP(obj, ip_l, K1, d1)
    proj_l, _ = cv2.projectPoints(obj, rvec, tvec, K1, d1)
    R_l, _ = cv2.Rodrigues(rvec)
    rvec_r, _ = cv2.Rodrigues(R @ R_l)
    proj_r, _ = cv2.projectPoints(obj, rvec_r, R @ tvec + T, K2, d2)
    err = np.concatenate([(proj_l - ip_l).reshape(-1, 2), (proj_r - ip_r).reshape(-1, 2)])
    return float(np.sqrt((err**2).sum(axis=1).mean()))


def _solve(obj, pts_l, pts_r, size):
    try:
        rms_l, K1, d1, _, _ = cv2.calibrateCamera(obj, pts_l, size, None, None, criteria=CRITERIA)
        rms_r, K2, d2, _, _ = cv2.calibrateCamera(obj, pts_r, size, None, None, criteria=CRITERIA)
        rms, K1, d1, K2, d2, R, T, E, F = cv2.stereoCalibrate(obj, pts_l, pts_r, K1, d1, K2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC, criteria=CRITERIA)
    except cv2.error as exc:  # OpenCV asserts on degenerate views (all alike, a board seen edge-on)
        raise CalibrationError(f"OpenCV cannot calibrate from these {len(obj)} views (degenerate: {_cv_reason(exc)}); take views of the board at several angles and distances") from None
    return rms, rms_l, rms_r, K1, d1, K2, d2, R, T, E, F


def _cv_reason(exc: cv2.error) -> str:
    """The condition OpenCV reports, without its source path."""
    return getattr(exc, "err", None) or str(exc).strip().splitlines()[-1]


def board_depths_mm(obj: np.ndarray, views: list[np.ndarray], K: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Camera-z (mm) of the board's centre in each of ``views`` (its corners in one camera of
    matrix ``K``, distortion ``d``)."""
    centre = obj.mean(axis=0).reshape(3, 1).astype(np.float64)
    depths = []
    for corners in views:
        _, rvec, tvec = cv2.solvePnP(obj, corners, K, d)
        R, _ = cv2.Rodrigues(rvec)
        depths.append(float((R @ centre + tvec)[2, 0]))
    return np.array(depths)


def degenerate_rig_problem(K1: np.ndarray, T: np.ndarray, depths_mm: np.ndarray) -> str | None:
    """Why the solved rig cannot measure depth at the boards (None: it can): a baseline |T| (mm)
    that gives less than :data:`MIN_BOARD_DISPARITY_PX` at the boards' median camera-z
    ``depths_mm``, with focal length ``K1[0, 0]`` (px)."""
    baseline_mm = float(np.linalg.norm(T))
    z_mm = float(np.median(depths_mm))
    if not (math.isfinite(baseline_mm) and math.isfinite(z_mm) and z_mm > 0):
        return f"the solve gave a baseline of {baseline_mm:g} mm and boards at {z_mm:g} mm"
    disparity_px = float(K1[0, 0]) * baseline_mm / z_mm
    if disparity_px < MIN_BOARD_DISPARITY_PX:
        return (f"the baseline came out at {baseline_mm:.2f} mm: at the boards' median distance of {z_mm:.0f} mm that is a disparity of "
                f"{disparity_px:.2f} px (less than {MIN_BOARD_DISPARITY_PX:g} px), so the two cameras see the boards from the same place: "
                "are the left images given as the right ones?")
    return None


def calibrate_stereo(lefts: list[Path], rights: list[Path], board: Board) -> StereoCalibrationReport:
    if not lefts:
        raise CalibrationError("no left images match")
    if len(lefts) != len(rights):
        raise CalibrationError(f"{len(lefts)} left images but {len(rights)} right images: pairs must match one to one")
    same = [lp for lp, rp in zip(lefts, rights) if Path(lp).resolve() == Path(rp).resolve()]
    if same:
        raise CalibrationError(f"{same[0]} is given as both a left and a right image ({len(same)} of the {len(lefts)} pairs): a pair is two cameras' views")
    size = None
    detected, no_board, corners = [], [], {}
    for lp, rp in zip(lefts, rights):
        li, ri = read_grey(lp), read_grey(rp)
        if li.shape != ri.shape:
            raise CalibrationError(f"{lp} and {rp} differ in size")
        if size is None:
            size = (li.shape[1], li.shape[0])
        elif (li.shape[1], li.shape[0]) != size:
            raise CalibrationError(f"{lp} is {li.shape[1]}x{li.shape[0]}, the first pair is {size[0]}x{size[1]}")
        cl, cr = find_corners(li, board), find_corners(ri, board)
        if cl is None or cr is None:
            no_board.append((str(lp), str(rp)))
            continue
        corners[str(lp)], corners[str(rp)] = cl, cr
        detected.append((lp, rp, cl, cr))
    if not detected:
        raise CalibrationError(f"no {board.cols}x{board.rows} board found in any of the {len(lefts)} pairs")
    if len(detected) < 3:
        raise CalibrationError(f"a board was found in only {len(detected)} pairs; at least 3 are needed")
    obj = board.object_points()
    assert size is not None  # the first pair's, set before any board was detected
    used = list(detected)
    rejected: list[tuple[str, str, float]] = []
    for attempt in range(2):
        rms, rms_l, rms_r, K1, d1, K2, d2, R, T, E, F = _solve([obj] * len(used), [u[2] for u in used], [u[3] for u in used], size)
        pair_rms = {(str(u[0]), str(u[1])): _pair_rms(obj, u[2], u[3], K1, d1, K2, d2, R, T) for u in used}
        errs = np.array(list(pair_rms.values()))
        med = float(np.median(errs))
        mad = float(np.median(np.abs(errs - med))) * 1.4826
        limit = max(2.0 * med, med + 3.0 * mad)
        bad = [u for u in used if pair_rms[(str(u[0]), str(u[1]))] > limit]
        if attempt == 1 or not bad or len(used) - len(bad) < 3:
            break
        rejected += [(str(u[0]), str(u[1]), pair_rms[(str(u[0]), str(u[1]))]) for u in bad]
        used = [u for u in used if u not in bad]
    problem = degenerate_rig_problem(K1, T, board_depths_mm(obj, [u[2] for u in used], K1, d1))
    if problem is None and baseline_problem(float(np.linalg.norm(T))):
        problem = f"the baseline {baseline_problem(float(np.linalg.norm(T)))} (it scales with the square size: is {board.square_mm:g} mm the board's?)"
    if problem:
        raise CalibrationError(f"degenerate calibration, not written: {problem}")
    try:
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, d1, K2, d2, size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    except cv2.error as exc:
        raise CalibrationError(f"degenerate calibration, not written: OpenCV cannot rectify the rig ({_cv_reason(exc)})") from None
    if not all(np.isfinite(m).all() for m in (R1, R2, P1, P2, Q)):
        raise CalibrationError("degenerate calibration, not written: the rectification is not finite (a singular rig)")
    mismatch = []
    for _left_path, _right_path, cl, cr in used:
        ul = cv2.undistortPoints(cl, K1, d1, R=R1, P=P1).reshape(-1, 2)
        ur = cv2.undistortPoints(cr, K2, d2, R=R2, P=P2).reshape(-1, 2)
        mismatch.append(np.abs(ul[:, 1] - ur[:, 1]))
    row_mismatch = float(np.concatenate(mismatch).mean())
    pairs = [CalibrationPair(left=str(u[0]), right=str(u[1]), rms_px=round(pair_rms[(str(u[0]), str(u[1]))], 4), used=True) for u in used]
    pairs += [CalibrationPair(left=a, right=b, rms_px=round(e, 4), used=False) for a, b, e in rejected]
    pairs += [CalibrationPair(left=a, right=b, rms_px=None, used=False) for a, b in no_board]
    try:
        calib = StereoCalibration.from_arrays(
            size, K1, d1, K2, d2, R, T.ravel(), E=E, F=F, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
            rms_px=float(rms), pairs=pairs, board={"cols": board.cols, "rows": board.rows, "square_mm": board.square_mm},
            date=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        )
    except ValidationError as exc:
        raise CalibrationError(f"degenerate calibration, not written: {first_problem(exc)}") from None
    return StereoCalibrationReport(
        calib, [(str(u[0]), str(u[1])) for u in used], rejected, no_board, float(rms), float(rms_l), float(rms_r), row_mismatch,
        {k: v for k, v in pair_rms.items()}, corners,
    )


def write_previews(report: StereoCalibrationReport, board: Board, folder: Path) -> list[Path]:
    """Detected corners on each image, and each used pair rectified with horizontal lines."""
    from spm.perception.rectify import Rectifier

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for path, corners in report.corners.items():
        img = cv2.cvtColor(read_grey(Path(path)), cv2.COLOR_GRAY2BGR)
        cv2.drawChessboardCorners(img, (board.cols, board.rows), corners, True)
        out = folder / f"corners_{Path(path).stem}.png"
        cv2.imwrite(str(out), img)
        written.append(out)
    rect = Rectifier(report.calibration)
    for lp, rp in report.used:
        a, b = rect.rectify(cv2.cvtColor(read_grey(Path(lp)), cv2.COLOR_GRAY2BGR), cv2.cvtColor(read_grey(Path(rp)), cv2.COLOR_GRAY2BGR))
        both = np.hstack([a, b])
        for y in range(0, both.shape[0], 24):
            cv2.line(both, (0, y), (both.shape[1] - 1, y), (0, 255, 0), 1)
        out = folder / f"rectified_{Path(lp).stem}_{Path(rp).stem}.png"
        cv2.imwrite(str(out), both)
        written.append(out)
    return written
