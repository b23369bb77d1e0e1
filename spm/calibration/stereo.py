"""Stereo calibration from checkerboard pairs, with a stated outlier rule.

1. Corners: ``findChessboardCorners`` on each image, refined by ``cornerSubPix`` (11 x 11 window);
   a pair where either view shows no board is listed and skipped.
2. Each camera alone: ``calibrateCamera`` (k1, k2, p1, p2, k3).
3. The rig: ``stereoCalibrate`` with the intrinsics fixed (measured here: the joint solve gives a
   larger RMS on the OpenCV samples), giving R, T (mm), E, F and a per-pair RMS.
4. Outlier rule: a pair whose RMS exceeds both 2 x the median pair RMS and the median + 3 robust
   sigmas (1.4826 x MAD) is rejected, and steps 2-3 are repeated once without it.
5. Rectification: ``stereoRectify`` (alpha 0) gives R1, R2, P1, P2, Q; the check is the mean row
   mismatch of the rectified corners of every used pair.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spm.perception.calibration import CalibrationPair, StereoCalibration

CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)


class CalibrationError(ValueError):
    """Input that cannot be calibrated; the message names the files."""


@dataclass
class Board:
    cols: int
    rows: int
    square_mm: float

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
    rms_l, K1, d1, _, _ = cv2.calibrateCamera(obj, pts_l, size, None, None, criteria=CRITERIA)
    rms_r, K2, d2, _, _ = cv2.calibrateCamera(obj, pts_r, size, None, None, criteria=CRITERIA)
    rms, K1, d1, K2, d2, R, T, E, F = cv2.stereoCalibrate(obj, pts_l, pts_r, K1, d1, K2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC, criteria=CRITERIA)
    return rms, rms_l, rms_r, K1, d1, K2, d2, R, T, E, F


def calibrate_stereo(lefts: list[Path], rights: list[Path], board: Board) -> StereoCalibrationReport:
    if not lefts:
        raise CalibrationError("no left images match")
    if len(lefts) != len(rights):
        raise CalibrationError(f"{len(lefts)} left images but {len(rights)} right images: pairs must match one to one")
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
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, d1, K2, d2, size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    mismatch = []
    for lp, rp, cl, cr in used:
        ul = cv2.undistortPoints(cl, K1, d1, R=R1, P=P1).reshape(-1, 2)
        ur = cv2.undistortPoints(cr, K2, d2, R=R2, P=P2).reshape(-1, 2)
        mismatch.append(np.abs(ul[:, 1] - ur[:, 1]))
    row_mismatch = float(np.concatenate(mismatch).mean())
    pairs = [CalibrationPair(left=str(u[0]), right=str(u[1]), rms_px=round(pair_rms[(str(u[0]), str(u[1]))], 4), used=True) for u in used]
    pairs += [CalibrationPair(left=a, right=b, rms_px=round(e, 4), used=False) for a, b, e in rejected]
    pairs += [CalibrationPair(left=a, right=b, rms_px=None, used=False) for a, b in no_board]
    calib = StereoCalibration.from_arrays(
        size, K1, d1, K2, d2, R, T.ravel(), E=E, F=F, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
        rms_px=float(rms), pairs=pairs, board={"cols": board.cols, "rows": board.rows, "square_mm": board.square_mm},
        date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    )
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
