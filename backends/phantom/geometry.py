"""Where the phantom is, and its shape: the plane's pose in the left camera frame and the height field.

Frames (mm). Camera frame = the LEFT camera, OpenCV convention: x right, y down, z forward.
Phantom frame: origin at the phantom centre, ``(u, v)`` in its plane, ``w`` into the phantom (away
from the camera). A camera-frame point is ``X = origin + R @ [u, v, w]`` with
``R = R_x(tilt) @ R_z(rotation)``; the columns of ``R`` are the u, v, w axes in the camera frame.
The surface is ``w = D(u, v) >= 0`` (``D`` is the groove depth field; the brief's height field is
``h = -D <= 0``): flat (``D = 0``) except along the dissection line.

Groove cross-section at arc position ``s`` and lateral offset ``r`` from the line:
``D = d(s) * (1 - (2 r / w(s))**2)**2`` for ``|r| < w(s) / 2``, else 0: a smooth U of depth ``d(s)``
and surface width ``w(s)`` whose slope is continuous at the rim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


def rotation_matrix(rotation_deg: float, tilt_deg: float) -> np.ndarray:
    """``R_x(tilt) @ R_z(rotation)``: columns are the phantom's u, v, w axes in the camera frame."""
    a, b = math.radians(rotation_deg), math.radians(tilt_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(b), -math.sin(b)], [0.0, math.sin(b), math.cos(b)]])
    return rx @ rz


@dataclass(frozen=True)
class PlanePose:
    """The phantom plane in the left camera frame (mm)."""

    rotation: np.ndarray
    """3 x 3, columns u, v, w (w into the phantom)."""
    origin_mm: np.ndarray
    """(3,), the phantom centre; on the optical axis at the phantom distance."""

    @classmethod
    def from_params(cls, rotation_deg: float, tilt_deg: float, distance_mm: float) -> "PlanePose":
        return cls(rotation_matrix(rotation_deg, tilt_deg), np.array([0.0, 0.0, distance_mm]))

    def to_camera(self, uvw_mm: np.ndarray) -> np.ndarray:
        """(..., 3) phantom (u, v, w) -> (..., 3) camera (x, y, z), mm."""
        return np.asarray(uvw_mm, float) @ self.rotation.T + self.origin_mm

    def to_plane(self, xyz_mm: np.ndarray) -> np.ndarray:
        """(..., 3) camera (x, y, z) -> (..., 3) phantom (u, v, w), mm."""
        return (np.asarray(xyz_mm, float) - self.origin_mm) @ self.rotation

    @property
    def normal_towards_camera(self) -> np.ndarray:
        return -self.rotation[:, 2]


@dataclass(frozen=True)
class Segment:
    """The dissection line in the phantom plane (mm): ``p(s) = start + s * direction``, s in [0, length]."""

    start_mm: np.ndarray
    direction: np.ndarray
    length_mm: float

    @classmethod
    def from_points(cls, start_mm, end_mm) -> "Segment":
        a, b = np.asarray(start_mm, float), np.asarray(end_mm, float)
        length = float(np.linalg.norm(b - a))
        return cls(a, (b - a) / length, length)

    @property
    def normal(self) -> np.ndarray:
        """Unit vector in the plane, 90 deg from ``direction`` (towards +v for a line along +u)."""
        return np.array([-self.direction[1], self.direction[0]])

    def coordinates(self, u_mm: np.ndarray, v_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc position ``s`` (unclipped: < 0 before the start, > length past the end) and signed
        lateral offset ``r`` (along :attr:`normal`) of plane points, mm."""
        du, dv = u_mm - self.start_mm[0], v_mm - self.start_mm[1]
        s = du * self.direction[0] + dv * self.direction[1]
        r = du * self.normal[0] + dv * self.normal[1]
        return s, r

    def point(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) plane points (u, v), mm."""
        return self.start_mm + np.asarray(s_mm, float)[..., None] * self.direction


def cross_section(r_mm: np.ndarray, width_mm: np.ndarray) -> np.ndarray:
    """Fraction of the groove depth at lateral offset ``r``: ``(1 - (2r/w)^2)^2`` inside, 0 outside."""
    x2 = np.square(2.0 * r_mm / np.maximum(width_mm, 1e-6))
    return np.square(np.clip(1.0 - x2, 0.0, None))


class PlaneGrid:
    """Texel centres of the phantom plane: column j at ``u = -W/2 + (j + 0.5) * texel``, row i likewise in v."""

    def __init__(self, size_mm: tuple[float, float], texel_mm: float):
        self.size_mm = (float(size_mm[0]), float(size_mm[1]))
        self.texel_mm = float(texel_mm)
        self.shape = (int(round(self.size_mm[1] / texel_mm)), int(round(self.size_mm[0] / texel_mm)))
        rows, cols = self.shape
        self.u_mm = (-self.size_mm[0] / 2 + (np.arange(cols) + 0.5) * texel_mm).astype(np.float32)
        self.v_mm = (-self.size_mm[1] / 2 + (np.arange(rows) + 0.5) * texel_mm).astype(np.float32)

    def to_texel(self, u_mm: np.ndarray, v_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plane mm -> fractional (column, row) for ``cv2.remap`` (float32)."""
        k = 1.0 / self.texel_mm
        col = (u_mm + self.size_mm[0] / 2) * k - 0.5
        row = (v_mm + self.size_mm[1] / 2) * k - 0.5
        return col.astype(np.float32, copy=False), row.astype(np.float32, copy=False)

    def inside(self, u_mm: np.ndarray, v_mm: np.ndarray) -> np.ndarray:
        return (np.abs(u_mm) <= self.size_mm[0] / 2) & (np.abs(v_mm) <= self.size_mm[1] / 2)


def outward_normals(depth_mm: np.ndarray, texel_mm: float) -> np.ndarray:
    """Unit surface normals (rows, cols, 3) in the phantom frame, pointing out (towards -w) of the
    surface ``w = D(u, v)``: ``(D_u, D_v, -1) / norm``."""
    d_v, d_u = np.gradient(depth_mm.astype(np.float32), texel_mm)
    return unit(cv2.merge([d_u, d_v, -np.ones_like(d_u)]))


def unit(vectors: np.ndarray) -> np.ndarray:
    """(..., 3) float32 vectors scaled to unit length (OpenCV ops: ~10x faster than numpy's norm on the last axis)."""
    v = np.ascontiguousarray(vectors, dtype=np.float32)
    flat = v.reshape(-1, 1, 3)
    length = cv2.sqrt(cv2.transform(cv2.multiply(flat, flat), np.ones((1, 3), np.float32)))
    return cv2.divide(flat, cv2.merge([length, length, length])).reshape(v.shape)
