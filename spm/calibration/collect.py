"""Collect camera-to-robot point pairs: move the tool through poses, triangulate its tip marker.

The paper's procedure (Elek, Nagy et al. 2017): a small checkerboard on the tool tip is moved
through poses inside the arm's workspace; at each, the stereo camera gives the marker's centre in
the camera frame and the arm its measured tip position; the pairs feed ``spm calibrate hand-eye``.

1. **Through the guarded path.** The workflow is validated first; the backend is created from it
   (a backend plugin that can draw the marker, a :class:`~spm.backend.DrawsToolMarker`, is told
   to: on the dry run, ``setup.scene.tool_marker``); the arms are
   enabled and homed; every motion is a :class:`~spm.plan.motion.Move` sent by
   :meth:`GuardedArm.run_step`, so each command is checked against the arm's limits from the
   measured pose and recorded, as in any run.
2. **Poses.** Candidates are drawn (seeded) in the rectified left camera frame: a left pixel and a
   depth in ``[near, far]`` (default ``far`` = the scene's nearest surface depth, which a simulator
   reports as a :class:`~spm.backend.SimulatorTruth`, minus ``CLEARANCE_MM``; ``near`` = ``far`` - ``DEPTH_SPAN_MM``), kept where the whole
   marker (its border and a margin) is inside both rectified images. Each is carried into the arm's
   base frame with a *prior* camera-to-arm transform (``setup.hand_eye.<arm>`` if set, else the
   backend's own, from a :class:`~spm.backend.CalibrationSource`: a simulator knows it) and kept if it is inside the workspace. The poses are a
   farthest-point spread of ``N`` of them (the first one at random), visited nearest first; a leg
   whose straight path leaves the workspace goes through the safe pose. The prior only decides where
   the arm goes: the pairs come from triangulation and the arm's measurement alone.
3. **Each pose.** Move, settle (a hold of ``settle_s``), capture a stereo frame, rectify it, find the
   board in both views (``cv2.findChessboardCorners``, then ``cv2.cornerSubPix`` with a window of
   0.4 x the corner spacing, and a grid check: :func:`find_board`), match the corners (the grid symmetry that best satisfies the
   rectified epipolar constraint), triangulate every corner with P1, P2 (``cv2.triangulatePoints``),
   and take their mean: the board centre, in the rectified left camera frame (mm). The robot point is
   ``measured_cp`` (mm, base frame). A pose without the board in both views, with a row mismatch
   above ``MAX_ROW_MISMATCH_PX`` or without a frame is skipped, with the reason.
4. **The end.** The arm returns to its safe pose; on any error or interruption every arm is
   safe-stopped (:meth:`GuardedArm.safe_stop`) before the error propagates. Fewer than 3 good poses
   is a :class:`CollectError`.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spm.backend import CalibrationSource, DrawsToolMarker, NoFrame, SimulatorTruth, capability_names
from spm.calibration import POSES
from spm.calibration.stereo import CRITERIA, Board, CalibrationError
from spm.geometry import Pose
from spm.plan.motion import ArmLimits, Dwell, Move
from spm.run.guarded_arm import GuardedArm, safe_stop_every_arm

CLEARANCE_MM = 15.0
"""Default: the farthest poses stay this far in front of the scene's nearest surface (camera z)."""
DEPTH_SPAN_MM = 50.0
"""Default depth span of the poses (camera z)."""
MARGIN_PX = 10.0
"""Margin between the marker's outline and the image border."""
MAX_ROW_MISMATCH_PX = 1.0
"""A pose whose matched corners differ by more than this in rectified rows (mean) is skipped."""
CANDIDATES_PER_POSE = 200
PRIMITIVE = "collect_hand_eye"
CSV_COLUMNS = ("camera_x_mm", "camera_y_mm", "camera_z_mm", "robot_x_mm", "robot_y_mm", "robot_z_mm", "pose", "corners", "row_mismatch_px")


class CollectError(CalibrationError):
    """Input (or a collection) that cannot give hand-eye pairs; nothing moved, or the arms are safe."""


@dataclass
class CollectSettings:
    arm: str
    poses: int
    camera: str | None = None
    board: Board = field(default_factory=lambda: Board(3, 3, 2.5))
    seed: int | None = None
    speed_mm_s: float | None = None
    """Default: 20 mm/s or the arm's limit if lower."""
    depth_mm: tuple[float, float] | None = None
    """Camera-z range of the poses (default from the scene, see the module doc)."""
    settle_s: float = 0.2


@dataclass
class PoseRecord:
    index: int
    """1-based, in visiting order."""
    target_mm: list[float]
    """Commanded tip position, base frame."""
    status: str = "used"
    """``used`` or ``skipped``."""
    reason: str | None = None
    camera_mm: list[float] | None = None
    robot_mm: list[float] | None = None
    corners: int = 0
    row_mismatch_px: float | None = None

    def measured(self) -> tuple[list[float], list[float], float]:
        """``(camera_mm, robot_mm, row_mismatch_px)`` of a used pose."""
        if self.camera_mm is None or self.robot_mm is None or self.row_mismatch_px is None:
            raise ValueError(f"pose {self.index} was not measured")
        return self.camera_mm, self.robot_mm, self.row_mismatch_px

    def to_json(self) -> dict:
        out = {"pose": self.index, "status": self.status, "target_mm": [round(v, 3) for v in self.target_mm]}
        if self.status == "used":
            camera_mm, robot_mm, row_mismatch_px = self.measured()
            out.update(camera_mm=[round(v, 4) for v in camera_mm], robot_mm=[round(v, 4) for v in robot_mm], corners=self.corners, row_mismatch_px=round(row_mismatch_px, 4))
        else:
            out["reason"] = self.reason
        return out


@dataclass
class CollectResult:
    arm: str
    camera: str
    poses: list[PoseRecord]
    events: list[dict]
    depth_mm: tuple[float, float]
    prior: str
    calibration: str
    timings_s: dict[str, float]
    seed: int | None = None
    candidates: int = 0
    reachable: int = 0
    safe: bool = False
    """The arm ended at its safe pose."""

    @property
    def used(self) -> list[PoseRecord]:
        return [p for p in self.poses if p.status == "used"]

    @property
    def skipped(self) -> list[PoseRecord]:
        return [p for p in self.poses if p.status == "skipped"]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera and robot points (N x 3, mm) of the used poses."""
        used = self.used
        return np.array([p.camera_mm for p in used], float).reshape(-1, 3), np.array([p.robot_mm for p in used], float).reshape(-1, 3)

    def write_csv(self, path: Path) -> None:
        with Path(path).open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(CSV_COLUMNS)
            for p in self.used:
                camera_mm, robot_mm, row_mismatch_px = p.measured()
                w.writerow([f"{v:.4f}" for v in camera_mm] + [f"{v:.4f}" for v in robot_mm] + [p.index, p.corners, f"{row_mismatch_px:.4f}"])

    def to_json(self) -> dict:
        return {
            "arm": self.arm,
            "camera": self.camera,
            "seed": self.seed,
            "poses_requested": len(self.poses),
            "candidates": self.candidates,
            "reachable_visible": self.reachable,
            "poses_used": len(self.used),
            "skipped": [p.to_json() for p in self.skipped],
            "poses": [p.to_json() for p in self.poses],
            "depth_mm": [round(v, 3) for v in self.depth_mm],
            "prior": self.prior,
            "calibration": self.calibration,
            "safe_pose_reached": self.safe,
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
        }


# ---------------------------------------------------------------------- marker detection


def _grid_orders(cols: int, rows: int) -> list[np.ndarray]:
    """Index permutations of a cols x rows corner grid under its symmetries (4, or 8 if square)."""
    grid = np.arange(cols * rows).reshape(rows, cols)
    shapes = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if cols == rows:
        shapes += [g.T for g in shapes]
    return [g.ravel() for g in shapes]


DETECT_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
MAX_GRID_RESIDUAL = 0.15
"""Grid check: the corners must fit a homography of the ideal grid within this fraction of their spacing."""


def grid_residual(corners: np.ndarray, board: Board) -> float:
    """Largest distance (px) of ``corners`` from the homography fit of the ideal cols x rows grid."""
    ideal = board.object_points()[:, :2].astype(np.float64)
    H, _ = cv2.findHomography(ideal, corners, 0)
    if H is None:
        return math.inf
    fit = cv2.perspectiveTransform(ideal.reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.linalg.norm(fit - corners, axis=1).max())


def _spacing(corners: np.ndarray, board: Board) -> float:
    pts = corners.reshape(board.rows, board.cols, 2)
    return float(np.median(np.concatenate([np.linalg.norm(np.diff(pts, axis=0), axis=2).ravel(), np.linalg.norm(np.diff(pts, axis=1), axis=2).ravel()])))


def _subpix(grey: np.ndarray, corners: np.ndarray, spacing: float) -> np.ndarray:
    half = int(max(2, min(11, math.floor(0.4 * spacing))))
    pts = np.ascontiguousarray(corners, np.float32).reshape(-1, 1, 2)
    return cv2.cornerSubPix(grey, pts, (half, half), (-1, -1), CRITERIA).reshape(-1, 2).astype(np.float64)


def find_board(grey: np.ndarray, board: Board) -> np.ndarray | None:
    """(cols * rows, 2) sub-pixel corners of ``board`` in ``grey``, or None.

    ``findChessboardCorners``, then ``cornerSubPix`` with a window of 0.4 x the median corner
    spacing (a small target: the usual 11 x 11 window would span several corners). The corners must
    be a regular grid: a homography of the ideal grid fits them within :data:`MAX_GRID_RESIDUAL` x
    the spacing. On a tiny board OpenCV sometimes returns one spurious corner (a square off) with the
    rest out of order; then ``findChessboardCornersSB`` is tried on a crop around that detection
    (three squares of margin; on the whole image it is 30 x slower), refined and checked the same way.
    """
    found, corners = cv2.findChessboardCorners(grey, (board.cols, board.rows), flags=DETECT_FLAGS)
    if not found:
        return None
    corners = corners.reshape(-1, 2).astype(np.float64)
    spacing = _spacing(corners, board)
    refined = _subpix(grey, corners, spacing)
    if grid_residual(refined, board) <= MAX_GRID_RESIDUAL * spacing:
        return refined
    h, w = grey.shape[:2]
    x0, y0 = np.maximum(np.floor(corners.min(axis=0) - 3 * spacing), 0).astype(int)
    x1, y1 = np.minimum(np.ceil(corners.max(axis=0) + 3 * spacing) + 1, (w, h)).astype(int)
    crop = np.ascontiguousarray(grey[y0:y1, x0:x1])
    found, corners = cv2.findChessboardCornersSB(crop, (board.cols, board.rows), flags=SB_FLAGS)
    if not found:
        return None
    corners = corners.reshape(-1, 2).astype(np.float64) + (x0, y0)
    spacing = _spacing(corners, board)
    refined = _subpix(grey, corners, spacing)
    return refined if grid_residual(refined, board) <= MAX_GRID_RESIDUAL * spacing else None


def match_corners(left: np.ndarray, right: np.ndarray, board: Board) -> tuple[np.ndarray, float]:
    """``right`` reordered to correspond to ``left`` (a rectified pair: the same rows, one disparity
    per board), and the mean row mismatch (px) of the chosen order."""
    best, best_cost, best_rows = right, math.inf, math.inf
    for order in _grid_orders(board.cols, board.rows):
        r = right[order]
        rows = np.abs(left[:, 1] - r[:, 1])
        cost = float((rows**2).mean() + np.var(left[:, 0] - r[:, 0]))
        if cost < best_cost:
            best, best_cost, best_rows = r, cost, float(rows.mean())
    return best, best_rows


def triangulate(P1: np.ndarray, P2: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(N, 3) points (mm, rectified left camera frame) from matched rectified pixels."""
    X = cv2.triangulatePoints(P1, P2, left.T.astype(np.float64), right.T.astype(np.float64))
    return (X[:3] / X[3]).T


# ---------------------------------------------------------------------- poses


@dataclass
class PosePlan:
    targets_mm: list[np.ndarray]
    """Base-frame tip positions, in visiting order."""
    via_safe: list[bool]
    """Whether the leg to each target goes through the safe pose."""
    candidates: int
    """Positions sampled."""
    reachable: int
    """Of those, inside the workspace with the whole marker in both views."""
    unreachable_mm: list[np.ndarray] = field(default_factory=list)
    """Chosen positions no straight leg inside the workspace leads to (not visited)."""


def plan_poses(
    n: int,
    limits: ArmLimits,
    prior: tuple[np.ndarray, np.ndarray],
    P1: np.ndarray,
    P2: np.ndarray,
    image_size: tuple[int, int],
    board: Board,
    depth_mm: tuple[float, float],
    rng: np.random.Generator,
) -> PosePlan:
    """``n`` tip positions (base frame, mm) where the camera sees the whole marker, inside the workspace."""
    m = CANDIDATES_PER_POSE * n
    cam = _visible_positions(m, P1, P2, image_size, board, depth_mm, rng)
    R, t = prior
    base = cam @ R.T + t
    pool = base[~limits._bad(base / 1000.0)]
    if len(pool) < n:
        raise CollectError(
            f"only {len(pool)} of {m} sampled positions are both inside the workspace of {limits.name} and where the camera sees the whole marker "
            f"(camera depth {depth_mm[0]:.0f}-{depth_mm[1]:.0f} mm); check the prior camera-to-arm transform, the workspace, or --depth-mm"
        )
    targets, via, unreachable = _visiting_order(_farthest_spread(pool, n, rng), limits)
    if len(targets) < 3:
        raise CollectError(f"only {len(targets)} of the chosen positions can be reached by straight moves inside the workspace of {limits.name}")
    return PosePlan(targets, via, m, len(pool), unreachable)


def _visible_positions(m: int, P1: np.ndarray, P2: np.ndarray, image_size: tuple[int, int], board: Board, depth_mm: tuple[float, float],
                       rng: np.random.Generator) -> np.ndarray:
    """Of ``m`` random left pixels at random depths in ``depth_mm``, the camera-frame points (K x 3,
    mm) where the whole marker (its border and :data:`MARGIN_PX`) is inside both rectified images."""
    w, h = image_size
    near, far = depth_mm
    f = float(P1[0, 0])
    z = rng.uniform(near, far, m)
    # the marker: (cols + 1) x (rows + 1) squares and a border of about a square
    half_diag = math.hypot((board.cols + 3) * board.square_mm / 2.0, (board.rows + 3) * board.square_mm / 2.0)
    margin = half_diag * f / z + MARGIN_PX
    u = rng.uniform(0.0, w - 1.0, m)
    v = rng.uniform(0.0, h - 1.0, m)
    # back-project the left pixel through P1 (rectified: P1 = [K1' | 0])
    K = P1[:, :3]
    cam = (np.linalg.inv(K) @ np.vstack([u, v, np.ones(m)])).T * z[:, None]
    pr = np.column_stack([cam, np.ones(m)]) @ P2.T
    ur, vr = pr[:, 0] / pr[:, 2], pr[:, 1] / pr[:, 2]
    inside = np.ones(m, bool)
    for x, y in ((u, v), (ur, vr)):
        inside &= (x >= margin) & (x <= w - 1 - margin) & (y >= margin) & (y <= h - 1 - margin)
    return cam[inside]


def _farthest_spread(pool: np.ndarray, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``n`` of the ``pool`` positions spread by farthest-point sampling, the first one at random."""
    chosen = [int(rng.integers(len(pool)))]
    dist = np.linalg.norm(pool - pool[chosen[0]], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(pool - pool[k], axis=1))
    return [pool[k] for k in chosen]


def _visiting_order(remaining: list[np.ndarray], limits: ArmLimits) -> tuple[list[np.ndarray], list[bool], list[np.ndarray]]:
    """The positions nearest first from the safe pose on, each by a straight leg inside the
    workspace or else through the safe pose: (targets, via the safe pose, unreachable)."""
    safe = limits.safe_state().pose.position * 1000.0
    here = safe
    targets, via, unreachable = [], [], []

    def clear(a, b) -> bool:
        return not limits.path_violations(a / 1000.0, b / 1000.0)

    while remaining:
        order = sorted(range(len(remaining)), key=lambda i: float(np.linalg.norm(remaining[i] - here)))
        pick = next((i for i in order if clear(here, remaining[i])), None)
        through_safe = False
        if pick is None:
            pick = next((i for i in order if clear(here, safe) and clear(safe, remaining[i])), None)
            through_safe = True
        if pick is None:  # no straight leg inside the workspace leads there (rare: the workspace is nearly convex)
            unreachable.append(remaining.pop(order[0]))
            continue
        here = remaining.pop(pick)
        targets.append(here)
        via.append(through_safe)
    return targets, via, unreachable


# ---------------------------------------------------------------------- the session


def _with_marker(plugin, scene, arm: str, board: Board):
    """The scene with the tool-tip marker on ``arm``, for a plugin that draws one
    (:class:`~spm.backend.DrawsToolMarker`); ``scene`` unchanged for any other."""
    if not isinstance(plugin, DrawsToolMarker):
        return scene
    return plugin.with_tool_marker(scene, arm, (board.cols, board.rows), float(board.square_mm))


class _Events:
    """Events kept in memory, and forwarded to a :class:`~spm.run.record.RunRecorder` if one is given."""

    def __init__(self, recorder=None, listener: Callable[[dict], None] | None = None):
        self.recorder = recorder
        self.listener = listener
        self.events: list[dict] = []
        self.clock = None

    def __call__(self, type_: str, **fields) -> None:
        if self.recorder is not None:
            event = self.recorder.event(type_, **fields)
        else:
            now = self.clock.now() if self.clock is not None else None
            event = {"seq": len(self.events) + 1, "type": type_, "t_sim_s": None if now is None else round(now, 6), **fields}
        self.events.append(event)
        if self.listener is not None:
            self.listener(event)


def collect_hand_eye(wf, settings: CollectSettings, recorder=None, listener: Callable[[dict], None] | None = None) -> CollectResult:
    """Run the collection on the workflow's backend (see the module doc); ``wf`` is a validated
    :class:`~spm.plan.validate.Workflow`. Raises :class:`CollectError` for bad input or too few good poses
    (the arms are safe by then), :class:`~spm.backend.BackendError` for a fault (after a safe stop),
    ``KeyboardInterrupt`` (after a safe stop)."""
    t_start = time.perf_counter()
    checked = _checked_settings(wf, settings)
    session = _Session(wf, settings, checked, recorder, listener)
    try:
        session.backend.start()
        optics = _optics(wf, session.backend, checked.camera, settings)
        plan = session.plan(optics)
        session.record_start(optics, plan)
        session.enable_arms()
        session.visit_all(plan, optics)
        safe, reason = session.finish()
    except BaseException as exc:
        session.safe_stop(exc)
        raise
    finally:
        try:
            session.backend.stop()
        finally:
            session.timings["total_s"] = time.perf_counter() - t_start
    result = CollectResult(
        settings.arm, checked.camera, session.poses, session.record.events, optics.depth_mm, optics.prior_src, optics.calib_src, session.timings,
        seed=settings.seed, candidates=plan.candidates, reachable=plan.reachable, safe=safe,
    )
    if reason is not None:
        raise CollectError(reason + _skip_summary(result))
    return result


@dataclass(frozen=True)
class _Checked:
    """What the checks of the settings decided, before anything is created or moves."""

    camera: str
    limits: ArmLimits
    speed_mm_s: float


def _checked_settings(wf, settings: CollectSettings) -> _Checked:
    """The arm, the pose count, the camera, the safe pose, the speed and the depth range checked
    against the workflow; a :class:`CollectError` naming the option otherwise."""
    from spm.diagnostics import did_you_mean

    if settings.arm not in wf.limits:
        raise CollectError(f"unknown arm '{settings.arm}'{did_you_mean(settings.arm, wf.limits)}")
    if not POSES[0] <= settings.poses <= POSES[1]:
        raise CollectError(f"--poses {settings.poses}: {POSES[0]} to {POSES[1]} poses (10 or more recommended)")
    cameras = wf.setup.cameras
    if not cameras:
        raise CollectError("the setup has no camera (setup.cameras)")
    camera = settings.camera or next(iter(cameras))
    if camera not in cameras:
        raise CollectError(f"unknown camera '{camera}'{did_you_mean(camera, cameras)}")
    limits = wf.limits[settings.arm]
    outside = limits.point_violations(limits.safe_state().pose.position)
    if outside:
        raise CollectError(f"the safe pose of {settings.arm} is outside its workspace ({outside[0]}): every move starts and ends there")
    speed = settings.speed_mm_s if settings.speed_mm_s is not None else min(20.0, limits.max_speed * 1000.0)
    if not 0 < speed <= limits.max_speed * 1000.0 + 1e-9:
        raise CollectError(f"--speed-mm-s {speed:g}: must be positive and at most the limit {limits.max_speed * 1000:g} mm/s of {settings.arm}")
    if settings.depth_mm is not None and not 0 < settings.depth_mm[0] < settings.depth_mm[1]:
        raise CollectError(f"--depth-mm {settings.depth_mm[0]:g},{settings.depth_mm[1]:g}: expected 0 < NEAR < FAR")
    return _Checked(camera, limits, speed)


@dataclass(frozen=True)
class _Optics:
    """What the poses are planned and the marker measured with."""

    calib_src: str
    prior: tuple[np.ndarray, np.ndarray]
    """The prior camera-to-arm transform: R, t (mm)."""
    prior_src: str
    depth_mm: tuple[float, float]
    """Camera-z range of the poses."""
    image_size: tuple[int, int]
    """Width, height (px) of the calibrated images."""
    rectifier: Any
    P1: np.ndarray
    P2: np.ndarray
    """The rectified projection matrices (3 x 4, mm)."""


def _optics(wf, backend, camera: str, settings: CollectSettings) -> _Optics:
    """The camera's calibration and the prior transform (from the setup's files, else the backend's
    own), the depth range (given, else from the scene) and the rectification."""
    calib, calib_src = _calibration(wf, backend, camera)
    prior, prior_src = _prior(wf, backend, settings.arm, camera)
    depth = settings.depth_mm or _depth_range(backend, camera)
    from spm.perception.rectify import Rectifier

    size = list(wf.setup.cameras[camera].image_size_px)
    if wf.setup.cameras[camera].calibration and list(calib.image_size) != size:
        raise CollectError(f"setup.cameras.{camera}: image_size_px {size} but its calibration is for {calib.image_size}")
    rectifier = Rectifier(calib)
    width, height = calib.image_size
    return _Optics(calib_src, prior, prior_src, (depth[0], depth[1]), (width, height), rectifier, rectifier.rect.P1, rectifier.rect.P2)


class _Session:
    """One collection on the workflow's backend: its guarded arms, the poses visited, the events
    (kept, and forwarded to the recorder) and the wall-clock timings (s)."""

    def __init__(self, wf, settings: CollectSettings, checked: _Checked, recorder, listener: Callable[[dict], None] | None):
        self.wf, self.settings, self.checked = wf, settings, checked
        self.plugin = wf.registry.backend(wf.backend)
        self.backend = self.plugin.create(wf.setup, wf.backend_options, settings.seed, _with_marker(self.plugin, wf.scene, settings.arm, settings.board))
        self.record = _Events(recorder, listener)
        self.record.clock = self.backend.clock
        if recorder is not None and recorder.sim_clock is None:
            recorder.sim_clock = self.backend.clock.now
        self.arms: dict[str, GuardedArm] = {}
        self.poses: list[PoseRecord] = []
        self.timings = {"detect_s": 0.0, "capture_s": 0.0}
        self.safe_mm = checked.limits.safe_state().pose.position * 1000.0

    @property
    def arm(self) -> GuardedArm:
        return self.arms[self.settings.arm]

    def plan(self, optics: _Optics) -> PosePlan:
        s = self.settings
        rng = np.random.default_rng(s.seed)
        t0 = time.perf_counter()
        plan = plan_poses(s.poses, self.checked.limits, optics.prior, optics.P1, optics.P2, optics.image_size, s.board, optics.depth_mm, rng)
        self.timings["plan_s"] = time.perf_counter() - t0
        return plan

    def record_start(self, optics: _Optics, plan: PosePlan) -> None:
        s, wf = self.settings, self.wf
        self.record(
            "collect_start", arm=s.arm, camera=self.checked.camera, poses=s.poses, board={"cols": s.board.cols, "rows": s.board.rows, "square_mm": s.board.square_mm},
            seed=s.seed, depth_mm=list(optics.depth_mm), prior=optics.prior_src, calibration=optics.calib_src, speed_mm_s=self.checked.speed_mm_s,
            candidates=plan.candidates, reachable=plan.reachable, targets_mm=[np.round(p, 3).tolist() for p in plan.targets_mm], workflow=str(wf.path), backend=wf.backend,
        )
        self.record("backend", name=wf.backend, capabilities=capability_names(self.backend.capabilities), drives_hardware=self.plugin.drives_hardware)

    def enable_arms(self) -> None:
        """Every arm of the setup guarded, enabled and homed (each one recorded)."""
        for name, lim in self.wf.limits.items():
            raw = self.backend.arms[name]
            self.arms[name] = GuardedArm(raw, lim, self.record, self.backend.clock)
            self.arms[name].subtask = PRIMITIVE
            raw.enable(lim.move_timeout_s)
            raw.home(lim.move_timeout_s)
            op = raw.operating_state()
            self.record("state", arm=name, state=op.state.value, is_homed=op.is_homed)

    def visit_all(self, plan: PosePlan, optics: _Optics) -> None:
        """Every planned pose in order; the positions no straight move leads to are recorded as skipped."""
        cam = self.backend.cameras[self.checked.camera]
        t_poses = time.perf_counter()
        for i, (target, via) in enumerate(zip(plan.targets_mm, plan.via_safe), start=1):
            self._visit(i, target, via, cam, optics)
        for target in plan.unreachable_mm:
            pose = PoseRecord(len(self.poses) + 1, target.tolist())
            self.poses.append(pose)
            self._skip(pose, "no straight move inside the workspace leads there")
        self.timings["poses_s"] = time.perf_counter() - t_poses

    def _visit(self, i: int, target: np.ndarray, via_safe: bool, cam, optics: _Optics) -> None:
        """Move to pose ``i`` (through the safe pose if ``via_safe``), settle, capture, measure the marker."""
        arm, speed = self.arm, self.checked.speed_mm_s
        pose = PoseRecord(i, target.tolist())
        self.poses.append(pose)
        if via_safe:
            _move(arm, self.safe_mm, speed, f"pose_{i}_via_safe_pose")
        _move(arm, target, speed, f"pose_{i}")
        if self.settings.settle_s > 0:
            arm.run_step(Dwell(self.settings.settle_s, f"pose_{i}_settle"), PRIMITIVE)
        frame = self._capture(pose, cam)
        if frame is None:
            return
        robot_mm = arm.pose().position * 1000.0
        t0 = time.perf_counter()
        found = _measure(frame, optics.rectifier, optics.P1, optics.P2, self.settings.board)
        self.timings["detect_s"] += time.perf_counter() - t0
        if isinstance(found, str):
            self._skip(pose, found)
            return
        centre, n_corners, mismatch = found
        pose.camera_mm, pose.robot_mm, pose.corners, pose.row_mismatch_px = centre.tolist(), robot_mm.tolist(), n_corners, mismatch
        self.record("marker", arm=arm.name, pose=i, camera_mm=np.round(centre, 4).tolist(), robot_mm=np.round(robot_mm, 4).tolist(),
                    corners=n_corners, row_mismatch_px=round(mismatch, 4))

    def _capture(self, pose: PoseRecord, cam):
        """A stereo frame at ``pose`` (recorded), or None with the pose skipped."""
        camera = self.checked.camera
        t0 = time.perf_counter()
        try:
            frame = cam.get_stereo(self.wf.setup.cameras[camera].frame_timeout_s)
        except NoFrame as exc:
            self._skip(pose, f"no frame: {exc}")
            return None
        self.timings["capture_s"] += time.perf_counter() - t0
        self.record("capture", arm=self.arm.name, pose=pose.index, camera=camera, stamp_s=round(frame.stamp_s, 6), shape=list(frame.left.shape))
        return frame

    def _skip(self, pose: PoseRecord, reason: str) -> None:
        pose.status, pose.reason = "skipped", reason
        self.record("pose_skipped", arm=self.arm.name, pose=pose.index, reason=reason)

    def finish(self) -> tuple[bool, str | None]:
        """Back to the safe pose; whether it was reached, and why the collection failed (None: it did not)."""
        limits = self.checked.limits
        _move(self.arm, self.safe_mm, self.checked.speed_mm_s, "return_to_safe_pose")
        safe = self.arm.pose().distance_to(limits.safe_state().pose) < 1e-3
        good = sum(p.status == "used" for p in self.poses)
        status = "succeeded" if good >= 3 else "failed"
        reason = None if good >= 3 else f"the marker was found in both views at only {good} of {len(self.poses)} poses; at least 3 are needed"
        self.record("collect_end", status=status, reason=reason, used=good, skipped=len(self.poses) - good, safe_pose_reached=safe)
        return safe, reason

    def safe_stop(self, exc: BaseException) -> None:
        """After an error or an interruption: a fault event and a safe stop of every arm enabled so far."""
        if not self.arms:
            return
        reason = "interrupted by the operator" if isinstance(exc, KeyboardInterrupt) else f"{type(exc).__name__}: {exc}"
        self.record("fault", reason=reason)
        safe_stop_every_arm(self.arms.values(), lambda _arm: reason, self.record)
        self.record("collect_end", status="aborted" if isinstance(exc, KeyboardInterrupt) else "failed", reason=reason)


def _skip_summary(result: CollectResult) -> str:
    reasons: dict[str, int] = {}
    for p in result.skipped:
        reasons[p.reason or "?"] = reasons.get(p.reason or "?", 0) + 1
    return "" if not reasons else " (skipped: " + "; ".join(f"{k} x{v}" for k, v in reasons.items()) + ")"


def _move(arm: GuardedArm, target_mm: np.ndarray, speed_mm_s: float, label: str) -> None:
    """A straight move, split so that each part fits well within the arm's move timeout."""
    start = arm.pose().position * 1000.0
    target_mm = np.asarray(target_mm, float)
    dist = float(np.linalg.norm(target_mm - start))
    max_len = 0.5 * arm.limits.move_timeout_s * speed_mm_s
    parts = max(1, math.ceil(dist / max_len))
    for k in range(1, parts + 1):
        p = start + (target_mm - start) * (k / parts) if k < parts else target_mm
        arm.run_step(Move(Pose.from_position(p / 1000.0), speed_mm_s / 1000.0, label if parts == 1 else f"{label}_{k}of{parts}"), PRIMITIVE)


def _measure(frame, rectifier, P1, P2, board: Board):
    """(centre mm, corners, row mismatch px) of the marker in ``frame``, or the reason it is not usable."""
    left, right = rectifier.rectify(frame.left, frame.right)
    grey = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img for img in (left, right)]
    cl, cr = find_board(grey[0], board), find_board(grey[1], board)
    if cl is None or cr is None:
        views = [v for v, c in (("left", cl), ("right", cr)) if c is None]
        return f"marker not found in the {' and '.join(views)} view{'s' if len(views) > 1 else ''}"
    cr, mismatch = match_corners(cl, cr, board)
    if mismatch > MAX_ROW_MISMATCH_PX:
        return f"the two views' corners differ by {mismatch:.2f} px in rectified rows (more than {MAX_ROW_MISMATCH_PX} px)"
    pts = triangulate(P1, P2, cl, cr)
    if not np.all(np.isfinite(pts)) or np.any(pts[:, 2] <= 0):
        return "triangulated corners behind the camera"
    return pts.mean(axis=0), len(pts), mismatch


def _calibration(wf, backend, camera: str):
    from spm.perception.calibration import StereoCalibration

    cfg = wf.setup.cameras[camera]
    if cfg.calibration:
        path = wf.path.parent / cfg.calibration
        try:
            return StereoCalibration.load(path), str(cfg.calibration)
        except ValueError as exc:
            raise CollectError(str(exc)) from None
    calib = backend.camera_calibration(camera) if isinstance(backend, CalibrationSource) else None
    if calib is None:
        raise CollectError(f"no calibration for camera {camera}: run spm calibrate stereo and set setup.cameras.{camera}.calibration")
    return calib, f"backend {wf.backend}"


def _prior(wf, backend, arm: str, camera: str):
    if arm in wf.setup.hand_eye:
        from spm.calibration.hand_eye import load_hand_eye

        try:
            return load_hand_eye(wf.path.parent / wf.setup.hand_eye[arm]), str(wf.setup.hand_eye[arm])
        except ValueError as exc:
            raise CollectError(str(exc)) from None
    prior = backend.hand_eye(arm, camera) if isinstance(backend, CalibrationSource) else None
    if prior is None:
        raise CollectError(
            f"no prior camera-to-arm transform for {arm}: the poses are chosen where the camera sees the marker; "
            f"set setup.hand_eye.{arm} to a rough estimate (a handeye.yaml)"
        )
    return (np.asarray(prior[0], float), np.asarray(prior[1], float)), f"backend {wf.backend}"


def _depth_range(backend, camera: str) -> tuple[float, float]:
    depth = backend.scene_depth_mm(camera) if isinstance(backend, SimulatorTruth) else None
    if depth is None:
        raise CollectError("the backend does not know how far the scene is: give --depth-mm NEAR,FAR (camera z of the poses, mm)")
    far = float(depth) - CLEARANCE_MM
    return far - DEPTH_SPAN_MM, far
