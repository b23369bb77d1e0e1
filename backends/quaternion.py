"""Rotation matrices <-> unit quaternions (x, y, z, w), as geometry_msgs and PyBullet carry them, and
slerp between rotations and the straight-line move between poses: shared by the backends that talk
quaternions (dVRK, PyBullet)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from spm.geometry import Pose


def from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a proper rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(r, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


def to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation of a quaternion (normalised first; a zero quaternion is refused)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    """The rotation a fraction ``s`` (0..1) of the way from ``r0`` to ``r1`` along the shortest arc."""
    return _Slerp(r0, r1)(s)


class _Slerp:
    """:func:`slerp` from ``r0`` to ``r1`` with the ends' quaternions and their angle computed once."""

    def __init__(self, r0: np.ndarray, r1: np.ndarray):
        q0, q1 = np.array(from_matrix(r0)), np.array(from_matrix(r1))
        dot = float(q0 @ q1)
        if dot < 0:
            q1, dot = -q1, -dot
        self.q0, self.q1 = q0, q1
        self.theta = None if dot > 0.9995 else math.acos(dot)

    def __call__(self, s: float) -> np.ndarray:
        q0, q1, theta = self.q0, self.q1, self.theta
        if theta is None:
            q = q0 + s * (q1 - q0)
        else:
            q = (math.sin((1 - s) * theta) * q0 + math.sin(s * theta) * q1) / math.sin(theta)
        return to_matrix(*q)


def interpolator(a: Pose, b: Pose) -> Callable[[float], Pose]:
    """The pose a fraction ``s`` (0..1) of the way from ``a`` to ``b``: the straight line between the
    positions and :func:`slerp` between the rotations, as every backend moves (the ends' quaternions
    computed once per move, not at every control step)."""
    rotation = _Slerp(a.rotation, b.rotation)
    start, delta = a.position, b.position - a.position
    return lambda s: Pose(start + delta * s, rotation(s))
