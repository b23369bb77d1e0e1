"""Motion plans and their checks against an arm's limits, before anything moves.

A primitive turns its params and the arm's state into a :class:`MotionPlan`: a list of steps
(:class:`Move`, :class:`JawMove`, :class:`Dwell`) and the state the arm ends in. :class:`ArmLimits`
checks every step (each waypoint, the straight path between waypoints, speeds and jaw angles) and
returns readable violations. The same checks guard every command at run time
(:mod:`spm.run.guarded_arm`).

Two ways check the same limits. One step, as the run-time guard asks before each command
(:meth:`ArmLimits.step_violations`), is checked the plain way: every sample of the straight path
converted to joints and compared with the limits. Validation checks the plans of a whole workflow
in batches (:class:`PlanBatch`), which first clears with cheaper bounds the paths and points that
are surely inside; ``tests/test_planning.py`` holds the two equal, result for result.

Everything here is SI: metres, radians, seconds; positions in the arm's base frame (origin at the
RCM, instrument along -z at zero joints).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

from spm.geometry import Pose, move_duration, rcm_joints_many
from spm.model.workflow import ArmConfig, deg, mm


@dataclass(frozen=True, slots=True)
class ArmState:
    """What an arm is doing between steps: pose, jaw angle (rad), and which subtask it holds tissue for."""

    pose: Pose
    jaw_rad: float
    holding: str | None = None


@dataclass(frozen=True, slots=True)
class Move:
    """Straight-line Cartesian move of the tool tip to ``target`` at ``speed_m_s``."""

    target: Pose
    speed_m_s: float
    label: str = "move"


@dataclass(frozen=True, slots=True)
class JawMove:
    """Jaw to ``angle_rad`` at ``speed_rad_s``; ``grasp`` closes on tissue, ``release`` lets it go."""

    angle_rad: float
    speed_rad_s: float
    grasp: bool = False
    release: bool = False
    label: str = "jaw"


@dataclass(frozen=True, slots=True)
class Dwell:
    """Keep still for ``duration_s`` (holding the current pose and jaw)."""

    duration_s: float
    label: str = "hold"


Step = Move | JawMove | Dwell


class Violation(str):
    """A limit a step breaks: the message, and :attr:`kind`, which quantity breaks it (one of
    :data:`VIOLATION_KINDS`), so that ``spm validate`` can point at the param that set it. It is
    a ``str``, equal to its message."""

    kind: str

    def __new__(cls, message: str, kind: str) -> Violation:
        self = super().__new__(cls, message)
        self.kind = kind
        return self

    def __reduce__(self) -> tuple:
        return Violation, (str(self), self.kind)


VIOLATION_KINDS = ("workspace", "wrist", "speed", "timeout", "jaw_angle", "jaw_speed", "no_jaw", "hold")
"""``workspace``: a position or the path leaves the workspace; ``wrist``: the tool axis bends too
far; ``speed``: a linear speed; ``timeout``: a move lasts longer than ``move_timeout_s``;
``jaw_angle``, ``jaw_speed``, ``no_jaw``: a jaw move; ``hold``: a hold's duration."""

RATE_KINDS = frozenset(("speed", "timeout", "jaw_speed"))
"""The kinds a speed param sets (a move too slow to finish in time included)."""


@dataclass(slots=True)
class MotionPlan:
    """Steps of one primitive and the state the arm is in afterwards."""

    steps: list[Step] = field(default_factory=list)
    end: ArmState | None = None

    def duration_s(self, start: ArmState, angular_speed_rad_s: float = math.inf) -> float:
        """Nominal duration: for moves the longer of distance over speed and rotation over
        ``angular_speed_rad_s``; angle over speed for the jaw."""
        total, pose, jaw = 0.0, start.pose, start.jaw_rad
        for step in self.steps:
            if isinstance(step, Move):
                total += move_duration(pose, step.target, step.speed_m_s, angular_speed_rad_s)
                pose = step.target
            elif isinstance(step, JawMove):
                total += abs(step.angle_rad - jaw) / step.speed_rad_s
                jaw = step.angle_rad
            else:
                total += step.duration_s
        return total


def _mm(value_m: float) -> str:
    """A length in m as a message shows it in mm: one decimal, or three digits if it is huge."""
    value = value_m * 1000.0
    return f"{value:.1f}" if abs(value) < 1e7 else f"{value:.3g}"


class ArmLimits:
    """The workspace, speed and jaw limits of one arm, in SI, derived from its :class:`ArmConfig`."""

    PATH_SAMPLE_M = 0.001
    """Spacing of the points checked along a straight path (1 mm)."""

    MAX_PATH_M = 10.0
    """A straight path longer than this (10 m, far beyond any arm's reach) is refused without
    being sampled (at its end outside the workspace): sampling it would take without bound."""

    def __init__(self, name: str, config: ArmConfig):
        ws = config.workspace
        self.name = name
        self.config = config
        self.yaw = (deg(ws.yaw_deg[0]), deg(ws.yaw_deg[1]))
        self.pitch = (deg(ws.pitch_deg[0]), deg(ws.pitch_deg[1]))
        self.insertion = (mm(ws.insertion_mm[0]), mm(ws.insertion_mm[1]))
        self.box = (
            (np.array(ws.box_min_mm) / 1000.0, np.array(ws.box_max_mm) / 1000.0)
            if ws.box_min_mm is not None and ws.box_max_mm is not None
            else None
        )
        self.wrist = deg(ws.wrist_deg)
        self.max_speed = mm(config.speed_limits.linear_mm_s)
        self.max_jaw_speed = deg(config.speed_limits.jaw_deg_s)
        self.max_angular_speed = deg(config.speed_limits.angular_deg_s)
        self.jaw = (deg(config.jaw.min_deg), deg(config.jaw.max_deg)) if config.jaw else None
        self.grasp_jaw = deg(config.jaw.grasp_deg) if config.jaw else 0.0
        self.move_timeout_s = config.move_timeout_s
        self._safe: ArmState | None = None

    # -- states ---------------------------------------------------------------------------
    def safe_state(self) -> ArmState:
        if self._safe is None:
            sp = self.config.safe_pose
            self._safe = ArmState(Pose.from_position(np.array(sp.position_mm) / 1000.0), deg(sp.jaw_deg))
        return self._safe

    # -- checks ---------------------------------------------------------------------------
    def _bad(self, pts: np.ndarray) -> np.ndarray:
        """Boolean mask of the points of (N, 3) ``pts`` outside the workspace, the plain way:
        every point's joints (:func:`~spm.geometry.rcm_joints_many`), then the limits (1e-9 of
        rounding allowed); a point that is not finite is outside."""
        eps = 1e-9
        with np.errstate(over="ignore", invalid="ignore"):
            yaw, pitch, ins = rcm_joints_many(pts).T
        bad = ~np.isfinite(pts).all(axis=1)
        bad |= ~((yaw >= self.yaw[0] - eps) & (yaw <= self.yaw[1] + eps) & (pitch >= self.pitch[0] - eps) & (pitch <= self.pitch[1] + eps))
        bad |= ~((ins >= self.insertion[0] - eps) & (ins <= self.insertion[1] + eps))
        if self.box is not None:
            lo, hi = self.box
            bad |= (pts < lo - eps).any(axis=1) | (pts > hi + eps).any(axis=1)
        return bad

    def _bad_xyz_batch(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`_bad` of the points with coordinates ``x``, ``y``, ``z``, for validation's batches.

        The joints are those of :func:`~spm.geometry.rcm_joints_many`, computed the same way, but
        the two angles (their arcsin and arctan2 cost most) only for the points that
        :meth:`_angles_surely_inside` cannot clear: the mask is the same, point for point.
        """
        eps = 1e-9
        with np.errstate(over="ignore", invalid="ignore"):
            ins = np.sqrt(x * x + y * y + z * z)  # np.linalg.norm of the rows, bit for bit
        bad = ~((ins >= self.insertion[0] - eps) & (ins <= self.insertion[1] + eps))  # NaN is outside too
        safe = np.where(ins < 1e-12, 1.0, ins)
        with np.errstate(invalid="ignore"):  # inf / inf: such a point is already bad
            dx, dy, dz = x / safe, y / safe, z / safe
        unsure = np.flatnonzero(~self._angles_surely_inside(dx, dy, dz))
        if unsure.size:
            pitch = np.arcsin(np.clip(-dy[unsure], -1.0, 1.0))
            yaw = np.arctan2(dx[unsure], -dz[unsure])
            bad[unsure] |= (yaw < self.yaw[0] - eps) | (yaw > self.yaw[1] + eps) | (pitch < self.pitch[0] - eps) | (pitch > self.pitch[1] + eps)
        if self.box is not None:
            lo, hi = self.box
            bad |= (x < lo[0] - eps) | (y < lo[1] - eps) | (z < lo[2] - eps) | (x > hi[0] + eps) | (y > hi[1] + eps) | (z > hi[2] + eps)
        return bad

    def _angles_surely_inside(self, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """For unit directions, True where yaw and pitch are inside their limits by a margin far
        above rounding, decided without arcsin and arctan2: pitch = asin(-dy) and, in front of the
        RCM (-dz > 0), yaw = atan(dx / -dz) are monotonic, so the limits' sines and tangents
        bound them. False means "not sure" (the angles are then computed), never "outside"."""
        half = math.pi / 2
        lo, hi = self.pitch
        s_lo = -math.inf if lo <= -half else (math.sin(lo) + 1e-12 if lo < half - 1e-6 else math.inf)
        s_hi = math.inf if hi >= half else (math.sin(hi) - 1e-12 if hi > -half + 1e-6 else -math.inf)
        lo, hi = self.yaw
        t_lo = -math.inf if lo <= -half else (math.tan(lo) + 1e-12 * (1 + abs(math.tan(lo))) if lo < half - 1e-6 else math.inf)
        t_hi = math.inf if hi >= half else (math.tan(hi) - 1e-12 * (1 + abs(math.tan(hi))) if hi > -half + 1e-6 else -math.inf)
        front = -dz
        sure = (front > 1e-9) & (-dy > s_lo) & (-dy < s_hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = dx / front
        return sure & (ratio > t_lo) & (ratio < t_hi)

    def _explain(self, point: np.ndarray) -> Violation:
        p_mm = ", ".join(_mm(v) for v in point)
        if not np.isfinite(point).all():
            return Violation(f"position [{p_mm}] mm is not a finite position", "workspace")
        with np.errstate(over="ignore", invalid="ignore"):
            yaw, pitch, ins = rcm_joints_many(point[None, :])[0]
        eps = 1e-9
        out = []
        if not self.yaw[0] - eps <= yaw <= self.yaw[1] + eps:
            out.append(f"yaw {math.degrees(yaw):.1f} deg outside [{math.degrees(self.yaw[0]):.1f}, {math.degrees(self.yaw[1]):.1f}] deg")
        if not self.pitch[0] - eps <= pitch <= self.pitch[1] + eps:
            out.append(
                f"pitch {math.degrees(pitch):.1f} deg outside [{math.degrees(self.pitch[0]):.1f}, {math.degrees(self.pitch[1]):.1f}] deg"
            )
        if not self.insertion[0] - eps <= ins <= self.insertion[1] + eps:
            out.append(f"insertion {_mm(ins)} mm outside [{_mm(self.insertion[0])}, {_mm(self.insertion[1])}] mm")
        if self.box is not None:
            lo, hi = self.box
            if np.any(point < lo - eps) or np.any(point > hi + eps):
                out.append("outside the workspace box")
        return Violation(f"position [{p_mm}] mm is outside the workspace of {self.name}: " + "; ".join(out), "workspace")

    def point_violations(self, points_m: np.ndarray) -> list[Violation]:
        """The violation of the first point in ``points_m`` (N, 3) that leaves the workspace, if any."""
        pts = np.atleast_2d(np.asarray(points_m, dtype=float))
        bad = self._bad(pts)
        return [self._explain(pts[int(np.argmax(bad))])] if bad.any() else []

    def _unsampled(self, start: np.ndarray, end: np.ndarray) -> Violation:
        """The violation of a segment that is not sampled: one with an end that is not finite
        (NaN, inf), or longer than :attr:`MAX_PATH_M`; explained at its first end outside."""
        for point in (start, end):
            if self._bad(point[None, :])[0]:
                return self._explain(point)
        return Violation(f"the straight path is {float(np.linalg.norm(end - start)):.3g} m long: at most {self.MAX_PATH_M:g} m are checked", "workspace")

    def _sampled(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Which of the (N, 3) segments are sampled: finite ends, at most :attr:`MAX_PATH_M` long."""
        with np.errstate(over="ignore", invalid="ignore"):
            lengths = np.linalg.norm(ends - starts, axis=1)
        return np.isfinite(starts).all(axis=1) & np.isfinite(ends).all(axis=1) & (lengths <= self.MAX_PATH_M)

    def path_violations(self, start_m: np.ndarray, end_m: np.ndarray) -> list[Violation]:
        """Violations along the straight segment from ``start_m`` to ``end_m``, the plain way:
        every :attr:`PATH_SAMPLE_M` (ends included) checked by :meth:`_bad`, the first bad sample
        explained (the run-time guard's check of every move)."""
        start, end = np.asarray(start_m, dtype=float).reshape(1, 3), np.asarray(end_m, dtype=float).reshape(1, 3)
        if not self._sampled(start, end)[0]:
            return [self._unsampled(start[0], end[0])]
        _seg, x, y, z = self._samples(start, end)
        samples = np.column_stack([x, y, z])
        bad = self._bad(samples)
        return [self._explain(samples[int(np.argmax(bad))])] if bad.any() else []

    def segments_violations(self, starts: np.ndarray, ends: np.ndarray) -> dict[int, Violation]:
        """For (N, 3) segment ends, ``{segment index: violation}`` of the segments leaving the
        workspace: :meth:`path_violations` of each, for validation's batches.

        Each straight segment is sampled every :attr:`PATH_SAMPLE_M` (ends included), all segments
        in one vectorised pass; the first bad sample of a segment is the one explained. Segments
        that :meth:`_segments_surely_inside` clears are not sampled, nor those that are not
        (:meth:`_unsampled`).
        """
        starts = np.asarray(starts, dtype=float).reshape(-1, 3)
        ends = np.asarray(ends, dtype=float).reshape(-1, 3)
        sampled = self._sampled(starts, ends)
        out = {int(k): self._unsampled(starts[k], ends[k]) for k in np.flatnonzero(~sampled)}
        finite = np.flatnonzero(sampled)
        with np.errstate(over="ignore", invalid="ignore"):  # huge but finite ends: cleared by nothing
            todo = finite[~self._segments_surely_inside(starts[finite], ends[finite])]
        if todo.size:  # sample only these; report them by their own index
            out.update({int(todo[k]): msg for k, msg in self.segments_violations_sampled(starts[todo], ends[todo]).items()})
        return dict(sorted(out.items()))

    def _samples(self, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The points checked along (N, 3) segments (finite, at most :attr:`MAX_PATH_M` long):
        ``(segment, x, y, z)``, each segment every :attr:`PATH_SAMPLE_M`, both ends included."""
        lengths = np.linalg.norm(ends - starts, axis=1)
        counts = np.maximum(2, np.ceil(lengths / self.PATH_SAMPLE_M).astype(np.int64) + 1)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        seg = np.repeat(np.arange(len(starts)), counts)
        t = (np.arange(int(counts.sum())) - offsets[seg]) / (counts[seg] - 1)
        delta = ends - starts
        # sample i of segment k is starts[k] + delta[k] * t[i], one coordinate at a time
        x, y, z = (np.repeat(starts[:, k], counts) + np.repeat(delta[:, k], counts) * t for k in range(3))
        return seg, x, y, z

    def segments_violations_sampled(self, starts: np.ndarray, ends: np.ndarray) -> dict[int, Violation]:
        """:meth:`segments_violations` by sampling every segment, ``starts`` and ``ends`` (N, 3),
        all finite and at most :attr:`MAX_PATH_M` long."""
        seg, x, y, z = self._samples(starts, ends)
        bad_idx = np.flatnonzero(self._bad_xyz_batch(x, y, z))
        out: dict[int, Violation] = {}
        for i in bad_idx:
            s_i = int(seg[i])
            if s_i not in out:
                out[s_i] = self._explain(np.array([x[i], y[i], z[i]]))
        return out

    def _segments_surely_inside(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """For (N, 3) finite segment ends, True where every point of the segment is inside the workspace,
        decided from the ends alone; False means "not sure" (the segment is then sampled), never
        "outside". So a segment is skipped only if no sample of it could be outside.

        The bounds: insertion, the distance from the RCM, is at most the larger end's along a
        segment (a norm is convex) and at least the segment's closest approach to the RCM. Seen
        from the RCM, a segment that misses it sweeps the great-circle arc between its ends'
        directions, of angle ``theta``; pitch changes at most as fast as that angle, so along the
        arc it stays within ``(pitch_a + pitch_b +- theta) / 2``. Yaw depends on x and z only: in
        that plane the segment sweeps the angle between its ends' yaws the short way, which stays
        inside the yaw limits when both ends are inside and less than half a turn apart. The box
        is convex. Each bound is required with a margin of 1e-12 (rad or m) against rounding; the
        samples themselves are allowed 1e-9 beyond the limits (see :meth:`_bad`)."""
        margin = 1e-12
        ra, rb = np.sqrt((a * a).sum(axis=1)), np.sqrt((b * b).sum(axis=1))
        d = b - a
        length2 = (d * d).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip(-(a * d).sum(axis=1) / length2, 0.0, 1.0)
        t = np.where(length2 > 0, t, 0.0)
        closest = np.sqrt(((a + t[:, None] * d) ** 2).sum(axis=1))
        sure = (np.maximum(ra, rb) < self.insertion[1] - margin) & (closest > max(self.insertion[0], 0.0) + 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            pitch_a = np.arcsin(np.clip(-a[:, 1] / ra, -1.0, 1.0))
            pitch_b = np.arcsin(np.clip(-b[:, 1] / rb, -1.0, 1.0))
        theta = np.arctan2(np.sqrt((np.cross(a, b) ** 2).sum(axis=1)), (a * b).sum(axis=1))
        sure &= ((pitch_a + pitch_b + theta) / 2 < self.pitch[1] - margin) & ((pitch_a + pitch_b - theta) / 2 > self.pitch[0] + margin)
        yaw_a, yaw_b = np.arctan2(a[:, 0], -a[:, 2]), np.arctan2(b[:, 0], -b[:, 2])
        sure &= (np.hypot(a[:, 0], a[:, 2]) > 1e-9) & (np.hypot(b[:, 0], b[:, 2]) > 1e-9)
        sure &= (np.minimum(yaw_a, yaw_b) > self.yaw[0] + margin) & (np.maximum(yaw_a, yaw_b) < self.yaw[1] - margin)
        sure &= np.abs(yaw_a - yaw_b) < math.pi - 1e-6
        if self.box is not None:
            lo, hi = self.box
            sure &= (np.minimum(a, b) > lo).all(axis=1) & (np.maximum(a, b) < hi).all(axis=1)
        return sure

    def orientation_violations(self, pose: Pose) -> list[Violation]:
        """The wrist can bend the tool axis at most ``wrist`` rad away from the shaft."""
        px, py, pz = pose.position.tolist()  # Python floats: the same maths, without numpy scalars
        ax, ay, az = pose.rotation[:, 2].tolist()
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
            return [Violation("the tool axis is not a finite direction", "wrist")]
        norm = math.hypot(px, py, pz)  # no overflow, even 1e300 m away
        if norm < 1e-9:
            return []
        cos = px / norm * ax + py / norm * ay + pz / norm * az
        angle = math.acos(max(-1.0, min(1.0, cos)))
        if angle > self.wrist + 1e-9:
            return [Violation(f"tool axis {math.degrees(angle):.1f} deg off the shaft exceeds the wrist limit {math.degrees(self.wrist):.1f} deg", "wrist")]
        return []

    def speed_violations(self, speed_m_s: float) -> list[Violation]:
        if not speed_m_s > 0:
            return [Violation(f"speed {speed_m_s * 1000:.1f} mm/s must be positive", "speed")]
        if speed_m_s > self.max_speed + 1e-12:
            return [Violation(f"speed {speed_m_s * 1000:.1f} mm/s exceeds the limit {self.max_speed * 1000:.1f} mm/s of {self.name}", "speed")]
        return []

    def jaw_violations(self, angle_rad: float, speed_rad_s: float) -> list[Violation]:
        if self.jaw is None:
            return [Violation(f"arm {self.name} has no jaw", "no_jaw")]
        out = []
        if not self.jaw[0] - 1e-9 <= angle_rad <= self.jaw[1] + 1e-9:
            out.append(
                Violation(
                    f"jaw angle {math.degrees(angle_rad):.1f} deg outside [{math.degrees(self.jaw[0]):.1f}, {math.degrees(self.jaw[1]):.1f}] deg",
                    "jaw_angle",
                )
            )
        if not speed_rad_s > 0:
            out.append(Violation("jaw speed must be positive", "jaw_speed"))
        elif speed_rad_s > self.max_jaw_speed + 1e-12:
            out.append(
                Violation(f"jaw speed {math.degrees(speed_rad_s):.1f} deg/s exceeds the limit {math.degrees(self.max_jaw_speed):.1f} deg/s", "jaw_speed")
            )
        return out

    def _scalar_violations(self, step: Step, state: ArmState) -> list[Violation]:
        """Every limit ``step`` breaks from ``state``, except the path (checked in batches).

        :class:`PlanBatch` calls this only for the steps that :meth:`move_candidates` and
        :meth:`scalar_candidates` select: a limit added here needs its condition there too
        (``tests/test_planning.py`` compares a batch with this, step by step)."""
        if isinstance(step, Move):
            out = self.speed_violations(step.speed_m_s)
            out += self.orientation_violations(step.target)
            if step.speed_m_s > 0:
                nominal = move_duration(state.pose, step.target, step.speed_m_s, self.max_angular_speed)
                if nominal > self.move_timeout_s:
                    takes = f"{nominal:.1f}" if nominal < 1e7 else f"{nominal:.3g}"
                    out.append(
                        Violation(
                            f"the move takes {takes} s at {step.speed_m_s * 1000:.1f} mm/s and "
                            f"{math.degrees(self.max_angular_speed):.0f} deg/s, longer than move_timeout_s {self.move_timeout_s:.1f} s",
                            "timeout",
                        )
                    )
            return out
        if isinstance(step, JawMove):
            return self.jaw_violations(step.angle_rad, step.speed_rad_s)
        if step.duration_s < 0:
            return [Violation("a hold cannot last a negative time", "hold")]
        return []

    def move_candidates(self, starts: np.ndarray, ends: np.ndarray, axes: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Indices of the moves (from (N, 3) ``starts`` to ``ends``, tool axes ``axes`` at the
        ends, ``speeds``) that may break a speed, wrist or time limit: every move for which
        :meth:`_scalar_violations` reports something is among them (NaNs included), with a margin
        far above rounding, so that a caller checks only these exactly."""
        suspect = ~(np.isfinite(starts).all(axis=1) & np.isfinite(ends).all(axis=1) & np.isfinite(axes).all(axis=1))
        suspect |= ~((speeds > 0) & (speeds <= self.max_speed + 1e-12))
        x, y, z = ends[:, 0], ends[:, 1], ends[:, 2]
        norm = np.sqrt(x * x + y * y + z * z)
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = (x * axes[:, 0] + y * axes[:, 1] + z * axes[:, 2]) / norm
            nominal = np.sqrt(((ends - starts) ** 2).sum(axis=1)) / speeds
        wrist_cos = math.cos(min(self.wrist + 1e-9, math.pi))  # the angle is above the limit iff its cosine is below this
        suspect |= (norm >= 1e-9) & ~(cos > wrist_cos + 1e-6) | ~np.isfinite(norm)  # overflowed: checked exactly
        # the rotation's share, at most half a turn at the angular speed, bounds the duration too
        nominal = np.maximum(nominal, math.pi / self.max_angular_speed)
        suspect |= (speeds > 0) & ~(nominal <= self.move_timeout_s * (1.0 - 1e-9))
        return np.flatnonzero(suspect)

    def scalar_candidates(self, steps: Sequence[Step]) -> list[int]:
        """Indices of the steps other than moves that may break a jaw or hold limit, as
        :meth:`move_candidates` does for moves (here with the exact comparisons). A step of
        any other kind is always a candidate."""
        if not steps:
            return []
        is_jaw = np.array([isinstance(step, JawMove) for step in steps], dtype=bool)
        is_hold = np.array([isinstance(step, Dwell) for step in steps], dtype=bool)
        angles = np.array([getattr(step, "angle_rad", 0.0) for step in steps], dtype=float)
        speeds = np.array([getattr(step, "speed_rad_s", 1.0) for step in steps], dtype=float)
        durations = np.array([getattr(step, "duration_s", 0.0) for step in steps], dtype=float)
        if self.jaw is None:
            suspect = is_jaw.copy()
        else:
            lo, hi = self.jaw[0] - 1e-9, self.jaw[1] + 1e-9
            suspect = is_jaw & ~((angles >= lo) & (angles <= hi) & (speeds > 0) & (speeds <= self.max_jaw_speed + 1e-12))
        suspect |= is_hold & ~(durations >= 0)
        suspect |= ~is_jaw & ~is_hold
        return np.flatnonzero(suspect).tolist()

    def step_violations(self, step: Step, state: ArmState) -> list[Violation]:
        """Every limit ``step`` would break when started from ``state``."""
        out = self._scalar_violations(step, state)
        if isinstance(step, Move):
            out[1:1] = self.path_violations(state.pose.position, step.target.position)
        return out

    def check_plan(self, plan: MotionPlan, start: ArmState) -> tuple[list[tuple[int, Violation]], ArmState]:
        """Check every step from ``start``, one by one, the plain way (as :meth:`step_violations`,
        a move's path first). Returns ``[(step index, violation)]`` and the end state."""
        problems: list[tuple[int, Violation]] = []
        state = start
        for i, step in enumerate(plan.steps):
            if isinstance(step, Move):
                problems += [(i, msg) for msg in self.path_violations(state.pose.position, step.target.position)]
            problems += [(i, msg) for msg in self._scalar_violations(step, state)]
            state = apply_step(step, state)
        return problems, plan.end or state


QueuedStep = TypeVar("QueuedStep", bound="Move | JawMove | Dwell")


class _Queued(Generic[QueuedStep]):
    """Queued steps, ``(plan order, tag, step index, step, state before it)`` each, kept in five
    lists rather than one tuple per step: a workflow queues tens of thousands of steps, and every
    full garbage collection would walk each tuple."""

    __slots__ = ("orders", "tags", "indices", "steps", "states")

    def __init__(self) -> None:
        self.orders: list[int] = []
        self.tags: list[object] = []
        self.indices: list[int] = []
        self.steps: list[QueuedStep] = []
        self.states: list[ArmState] = []

    def append(self, order: int, tag: object, index: int, step: QueuedStep, state: ArmState) -> None:
        self.orders.append(order)
        self.tags.append(tag)
        self.indices.append(index)
        self.steps.append(step)
        self.states.append(state)

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, k: int) -> tuple[int, object, int, Step, ArmState]:
        return self.orders[k], self.tags[k], self.indices[k], self.steps[k], self.states[k]


class PlanBatch:
    """Checks many plans of one arm at once, with vectorised passes over all their steps.

    ``add`` only queues the steps of a plan (with the state each starts from) and returns the
    plan's end state; ``problems`` samples every queued straight path in one pass, finds in one
    pass the steps that may break a speed, jaw, wrist, time or hold limit (a superset: see
    :meth:`ArmLimits.scalar_candidates`) and checks those exactly, one by one, with the same code
    as a single step (:meth:`ArmLimits.step_violations`). It returns ``[(tag, step index,
    violation)]`` in the order the plans were added; within a step, its path first.

    ``problems(from_outside=False)`` leaves out the workspace problems of the moves that start
    outside the workspace: each is the consequence of an earlier step that ended there, which is
    reported itself (``spm validate`` says so once, at that step; a run checks everything, from
    the measured pose).
    """

    def __init__(self, limits: ArmLimits):
        self.limits = limits
        self._moves: _Queued[Move] = _Queued()
        """Every straight move queued."""
        self._others: _Queued[JawMove | Dwell] = _Queued()
        """The jaw moves and holds queued."""
        self._order = 0

    def add(self, plan: MotionPlan, start: ArmState, tag: object) -> ArmState:
        state = start
        order = self._order
        self._order += 1
        steps = plan.steps
        if len(steps) == 1 and plan.end is not None:  # most primitives: one step
            self._queue(order, tag, 0, steps[0], state)
            return plan.end
        last = len(steps) - 1
        for i, step in enumerate(steps):
            self._queue(order, tag, i, step, state)
            if i < last or plan.end is None:  # the state after the last step is the plan's end
                state = apply_step(step, state)
        return plan.end or state

    def queued(self) -> int:
        """How many steps are queued."""
        return len(self._moves) + len(self._others)

    def _queue(self, order: int, tag: object, index: int, step: Step, state: ArmState) -> None:
        if isinstance(step, Move):
            self._moves.append(order, tag, index, step, state)
        else:
            self._others.append(order, tag, index, step, state)

    def problems(self, from_outside: bool = True) -> list[tuple[Any, int, Violation]]:
        """``(tag, step index, violation)`` of every problem, the tag as :meth:`add` was given it."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # huge or NaN values are violations, not warnings
            return self._problems(from_outside)

    def _problems(self, from_outside: bool) -> list[tuple[Any, int, Violation]]:
        limits = self.limits
        found: list[tuple[int, object, int, Violation]] = []
        moves = self._moves
        if moves:
            steps = moves.steps
            starts = np.array([state.pose.position for state in moves.states], dtype=float)
            ends = np.array([step.target.position for step in steps], dtype=float)
            bad = limits.segments_violations(starts, ends)
            if bad and not from_outside:
                outside = limits._bad(starts)
                bad = {k: msg for k, msg in bad.items() if not outside[k]}
            found = [(*moves[k][:3], msg) for k, msg in bad.items()]
            axes = np.array([step.target.rotation for step in steps], dtype=float)[:, :, 2]
            speeds = np.array([step.speed_m_s for step in steps], dtype=float)
            candidates = [moves[k] for k in limits.move_candidates(starts, ends, axes, speeds)]
        else:
            candidates = []
        candidates += [self._others[k] for k in limits.scalar_candidates(self._others.steps)]
        for order, tag, i, step, state in candidates:
            found.extend((order, tag, i, msg) for msg in limits._scalar_violations(step, state))
        found.sort(key=lambda r: (r[0], r[2]))  # stable: a step's path problem stays first
        return [(tag, step, msg) for _order, tag, step, msg in found]


def apply_step(step: Step, state: ArmState) -> ArmState:
    """The arm state after ``step``, assuming it is executed exactly."""
    if isinstance(step, Move):
        return ArmState(step.target, state.jaw_rad, state.holding)
    if isinstance(step, JawMove):
        return ArmState(state.pose, step.angle_rad, None if step.release else state.holding)
    return state


def safe_stop_plan(limits: ArmLimits, state: ArmState) -> MotionPlan:
    """The steps the arm's safe stop commands from ``state`` (``setup.arms.<arm>.safe_stop``), as
    :meth:`spm.run.guarded_arm.GuardedArm.safe_stop` sends them: the jaw to ``jaw_open_deg``
    (``jaw: open``, letting go) or to the jaw's ``grasp_deg`` (``close``) at half the jaw's speed
    limit; ``withdraw_mm`` back along the tool axis; then, with ``retreat``, to the safe pose. Both
    moves at ``speed_mm_s`` capped by the arm's linear speed limit (m/s inside). Labels
    ``safe_stop_jaw``, ``withdraw`` and ``retreat``, as in the run record."""
    return safe_stop_plans(limits, [state])[0]


def safe_stop_plans(limits: ArmLimits, states: list[ArmState]) -> list[MotionPlan]:
    """:func:`safe_stop_plan` from each of ``states``; the steps that do not depend on the state
    (the jaw move, the retreat) are made once and shared."""
    cfg = limits.config.safe_stop
    jaw = None
    if limits.jaw is not None and cfg.jaw != "keep":
        angle = deg(cfg.jaw_open_deg) if cfg.jaw == "open" else limits.grasp_jaw
        jaw = JawMove(angle, limits.max_jaw_speed / 2, release=cfg.jaw == "open", label="safe_stop_jaw")
    speed = min(limits.max_speed, mm(cfg.speed_mm_s))
    retreat = Move(limits.safe_state().pose, speed, "retreat") if cfg.retreat else None
    withdraw_m = mm(cfg.withdraw_mm)
    plans = []
    for state in states:
        steps: list[Step] = [jaw] if jaw is not None else []
        pose = state.pose
        if withdraw_m > 0:
            pose = pose.translated(pose.rotation[:, 2] * -withdraw_m)  # back along the tool axis
            steps.append(Move(pose, speed, "withdraw"))
        if retreat is not None:
            pose = retreat.target
            steps.append(retreat)
        holding = None if jaw is not None and jaw.release else state.holding
        plans.append(MotionPlan(steps, ArmState(pose, jaw.angle_rad if jaw is not None else state.jaw_rad, holding)))
    return plans
