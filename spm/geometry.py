"""Poses and rotations, SI units (metres, radians).

A :class:`Pose` is the tool-tip frame expressed in an arm's base frame. For a PSM-like arm the base
frame's origin is the remote centre of motion (RCM) and, with all joints at zero, the instrument
points along the base frame's -z axis (the dVRK convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) @ Ry(pitch) @ Rx(roll); angles in rad."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_aligning_z(direction: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """A rotation whose z axis is ``direction`` (normalised) and whose x axis is ``x_hint`` made
    perpendicular to it; without a hint (or a hint along z), x as close to base x as possible.

    Lengths are taken with :func:`math.hypot`, which does not overflow (a direction of 1e305 m is
    still a direction). A direction that is zero or not finite has no rotation: the matrix is then
    all NaN, which the limit checks refuse (:meth:`spm.plan.motion.ArmLimits.orientation_violations`)."""
    zx, zy, zz = _floats(direction)  # scalar maths: this runs for every planned move
    n = math.hypot(zx, zy, zz)
    if not 0.0 < n < math.inf:
        return np.full((3, 3), math.nan)
    zx, zy, zz = zx / n, zy / n, zz / n
    if x_hint is not None:
        hx, hy, hz = _floats(x_hint)
        yx, yy, yz = zy * hz - zz * hy, zz * hx - zx * hz, zx * hy - zy * hx  # y = z x hint
        m = math.hypot(yx, yy, yz)
        if m > 1e-6 * math.hypot(hx, hy, hz) and 1e-12 < m < math.inf:
            yx, yy, yz = yx / m, yy / m, yz / m
            xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
            return _matrix(xx, yx, zx, xy, yy, zy, xz, yz, zz)
    if abs(zx) < 0.9:  # y = z x (1, 0, 0)
        yx, yy, yz = 0.0, zz, -zy
    else:  # y = z x (0, 1, 0)
        yx, yy, yz = -zz, 0.0, zx
    m = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / m, yy / m, yz / m
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y x z
    return _matrix(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def _floats(vector) -> list[float] | map:
    """The components of ``vector`` (an array or a sequence) as Python floats."""
    if type(vector) is np.ndarray and vector.dtype == np.float64:
        return vector.tolist()  # floats already
    return map(float, vector.tolist() if isinstance(vector, np.ndarray) else vector)


def _matrix(*rows: float) -> np.ndarray:
    """The 3x3 matrix of nine numbers given row by row (faster than from nested lists)."""
    return np.array(rows).reshape(3, 3)


@dataclass(frozen=True, slots=True)
class Pose:
    """Position (m) and rotation (3x3) of a frame; the tool axis is the rotation's z column."""

    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    @classmethod
    def from_position(cls, position_m, tool_axis=None, jaw_direction=None) -> Pose:
        """A pose at ``position_m`` whose tool axis is ``tool_axis`` (default: along the shaft from
        the RCM) and whose jaws open along ``jaw_direction`` (the tool x axis; made perpendicular to
        the tool axis; default: as close to base x as possible)."""
        p = position_m if type(position_m) is np.ndarray and position_m.dtype == np.float64 else np.asarray(position_m, dtype=float)
        if tool_axis is None:
            x, y, z = xyz = p.tolist()
            tool_axis = xyz if abs(x) + abs(y) + abs(z) > 1e-9 else (0.0, 0.0, -1.0)
        return cls(p, rotation_aligning_z(tool_axis, jaw_direction))

    @property
    def tool_axis(self) -> np.ndarray:
        """Unit vector along which the instrument points (rotation's z column)."""
        return self.rotation[:, 2]

    def translated(self, offset_m: np.ndarray) -> Pose:
        return Pose(self.position + np.asarray(offset_m, dtype=float), self.rotation)

    def distance_to(self, other: Pose) -> float:
        """Distance (m) between the two positions (:func:`math.hypot`: no overflow, even at 1e300 m)."""
        ax, ay, az = self.position.tolist()
        bx, by, bz = other.position.tolist()
        return math.hypot(ax - bx, ay - by, az - bz)

    def angle_to(self, other: Pose) -> float:
        """Rotation angle (rad) between the two frames."""
        r = self.rotation.T @ other.rotation
        return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))

    def to_json(self) -> dict:
        return {
            "position_mm": [round(float(v) * 1000.0, 4) for v in self.position],
            "tool_axis": [round(float(v), 6) for v in self.tool_axis],
        }


def rcm_joints(position_m: np.ndarray) -> tuple[float, float, float]:
    """Outer yaw, outer pitch (rad) and insertion (m) that put the tip at ``position_m``.

    The shaft passes through the RCM at the base origin; zero joints point along -z:
    direction = (sin(yaw) cos(pitch), -sin(pitch), -cos(yaw) cos(pitch)).
    """
    p = np.asarray(position_m, dtype=float)
    insertion = float(np.linalg.norm(p))
    if insertion < 1e-12:
        return 0.0, 0.0, 0.0
    d = p / insertion
    pitch = float(np.arcsin(np.clip(-d[1], -1.0, 1.0)))
    yaw = float(np.arctan2(d[0], -d[2]))
    return yaw, pitch, insertion


def rcm_position(yaw: float, pitch: float, insertion: float) -> np.ndarray:
    """Forward kinematics of :func:`rcm_joints`: tip position (m) in the base frame."""
    return insertion * np.array([np.sin(yaw) * np.cos(pitch), -np.sin(pitch), -np.cos(yaw) * np.cos(pitch)])


def rcm_joints_many(points_m: np.ndarray) -> np.ndarray:
    """Vectorised :func:`rcm_joints` for an (N, 3) array; returns (N, 3) of yaw, pitch, insertion."""
    p = np.asarray(points_m, dtype=float)
    ins = np.linalg.norm(p, axis=1)
    safe = np.where(ins < 1e-12, 1.0, ins)
    d = p / safe[:, None]
    pitch = np.arcsin(np.clip(-d[:, 1], -1.0, 1.0))
    yaw = np.arctan2(d[:, 0], -d[:, 2])
    return np.column_stack([yaw, pitch, ins])


def move_duration(start: Pose, goal: Pose, speed_m_s: float, angular_speed_rad_s: float) -> float:
    """Seconds a straight move from ``start`` to ``goal`` takes: the longer of its distance at
    ``speed_m_s`` and its rotation at ``angular_speed_rad_s`` (every backend interpolates so, and
    the guarded arm and the static checks time moves so)."""
    return max(start.distance_to(goal) / speed_m_s, start.angle_to(goal) / angular_speed_rad_s)
