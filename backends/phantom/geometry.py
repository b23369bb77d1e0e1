"""Where the phantom is, and its shape: the plane's pose in the left camera frame and the height field.

Frames (mm). Camera frame = the LEFT camera, OpenCV convention: x right, y down, z forward.
Phantom frame: origin at the phantom centre, ``(u, v)`` in its plane, ``w`` into the phantom (away
from the camera). A camera-frame point is ``X = origin + R @ [u, v, w]`` with
``R = R_x(tilt) @ R_z(rotation)``; the columns of ``R`` are the u, v, w axes in the camera frame.
The surface is ``w = D(u, v) >= 0`` (``D`` is the groove depth field; the brief's height field is
``h = -D <= 0``): flat (``D = 0``) except along the dissection line.

Groove cross-section at arc position ``s`` and lateral offset ``r`` from the line:
``D = d(s) * (1 - (2 r / w(s))**2)**2`` for ``|r| < w(s) / 2``, else 0: a smooth U of depth ``d(s)``
and surface width ``w(s)`` whose slope is continuous at the rim. An asymmetric groove (asymmetry
``a``) has the half width ``(1 + a) w / 2`` on the side ``r > 0`` and ``(1 - a) w / 2`` on the other.

The line is a :class:`Segment` (straight) or an :class:`ArcSegment` (a circular arc through the
same ends); both give ``(s, r)`` = (arc length from the start, signed offset from the curve along
its normal) and the plane point at an arc length, so everything built on ``(s, r)`` (the depth
field, the true line, dissections) follows the curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spm.plugins.lazy import lazy_import

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it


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
    def from_params(cls, rotation_deg: float, tilt_deg: float, distance_mm: float) -> PlanePose:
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
    def from_points(cls, start_mm, end_mm) -> Segment:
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

    def tangent(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) unit tangents (the direction of increasing s)."""
        return np.broadcast_to(self.direction, np.shape(s_mm) + (2,)).copy()

    def normal_at(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) unit normals (the direction of increasing r)."""
        return np.broadcast_to(self.normal, np.shape(s_mm) + (2,)).copy()


def _rot90(vec: np.ndarray) -> np.ndarray:
    """(..., 2) in-plane vectors turned +90 deg: (a, b) -> (-b, a) (u towards v)."""
    return np.stack([-vec[..., 1], vec[..., 0]], axis=-1)


@dataclass(frozen=True)
class ArcSegment:
    """A gently curved dissection line in the phantom plane (mm): the circular arc from ``start_mm``
    to ``end_mm`` whose middle lies ``bend_mm`` off the chord (along the chord's normal), continued
    beyond its ends by its tangents (where a groove may taper off or a dissection extend it).

    Same interface as :class:`Segment`: ``s`` is the arc length from the start (< 0 before it,
    > :attr:`length_mm` past the end, along the tangent continuations), ``r`` the signed offset
    from the curve along :meth:`normal_at` (the chord's normal at the arc's middle).
    :attr:`direction` and :attr:`normal` are the chord's.
    """

    start_mm: np.ndarray
    end_mm: np.ndarray
    bend_mm: float
    centre_mm: np.ndarray
    radius_mm: float
    half_angle_rad: float
    direction: np.ndarray
    """Unit chord direction, start to end."""
    apex_direction: np.ndarray
    """Unit vector from the circle's centre to the arc's middle."""

    @property
    def normal(self) -> np.ndarray:
        """The chord's unit normal, 90 deg from :attr:`direction` (as :attr:`Segment.normal`)."""
        return np.array([-self.direction[1], self.direction[0]])

    @property
    def length_mm(self) -> float:
        """Arc length from start to end."""
        return 2.0 * self.radius_mm * self.half_angle_rad

    @property
    def side(self) -> float:
        """+1 if the arc bows towards :attr:`normal`, -1 if away from it."""
        return 1.0 if self.bend_mm > 0 else -1.0

    def _angle_of(self, s_mm: np.ndarray) -> np.ndarray:
        """Angle from the apex direction (rad, -half angle at the start) of arc positions in [0, length]."""
        return np.asarray(s_mm, float) / self.radius_mm - self.half_angle_rad

    def _on_circle(self, phi: np.ndarray) -> np.ndarray:
        e, a = self.direction, self.apex_direction
        return self.centre_mm + self.radius_mm * (np.sin(phi)[..., None] * e + np.cos(phi)[..., None] * a)

    def tangent(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) unit tangents (the direction of increasing s)."""
        phi = np.clip(self._angle_of(s_mm), -self.half_angle_rad, self.half_angle_rad)
        return np.cos(phi)[..., None] * self.direction - np.sin(phi)[..., None] * self.apex_direction

    def normal_at(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) unit normals (the direction of increasing r)."""
        return _rot90(self.tangent(s_mm))

    def point(self, s_mm: np.ndarray) -> np.ndarray:
        """(N,) arc positions -> (N, 2) plane points (u, v), mm: on the arc for s in [0, length],
        on its tangent continuations beyond."""
        s = np.asarray(s_mm, float)
        on_arc = self._on_circle(self._angle_of(np.clip(s, 0.0, self.length_mm)))
        before = np.minimum(s, 0.0)[..., None] * self.tangent(np.zeros_like(s))
        after = np.maximum(s - self.length_mm, 0.0)[..., None] * self.tangent(np.full_like(s, self.length_mm))
        return on_arc + before + after

    def coordinates(self, u_mm: np.ndarray, v_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc position ``s`` (unclipped) and signed lateral offset ``r`` (along :meth:`normal_at`)
        of plane points, mm: radial on the arc's sector, along the end tangents beyond it."""
        u, v = np.asarray(u_mm, float), np.asarray(v_mm, float)
        qu, qv = u - self.centre_mm[0], v - self.centre_mm[1]
        e, a = self.direction, self.apex_direction
        phi = np.arctan2(qu * e[0] + qv * e[1], qu * a[0] + qv * a[1])
        s = self.radius_mm * (phi + self.half_angle_rad)
        r = self.side * (np.hypot(qu, qv) - self.radius_mm)
        for end, s_end, beyond in ((self.start_mm, 0.0, phi < -self.half_angle_rad), (self.end_mm, self.length_mm, phi > self.half_angle_rad)):
            if np.any(beyond):
                t = self.tangent(np.float64(s_end))  # type: ignore[arg-type]  # a numpy scalar s: the arithmetic takes it as a 0-d array
                n = _rot90(t)
                du, dv = u - end[0], v - end[1]
                s = np.where(beyond, s_end + du * t[0] + dv * t[1], s)
                r = np.where(beyond, du * n[0] + dv * n[1], r)
        return s, r


def arc_through(start_mm, end_mm, bend_mm: float) -> ArcSegment:
    """The circular arc from ``start_mm`` to ``end_mm`` (plane mm) whose middle lies ``bend_mm``
    (the sagitta, != 0, |bend| < half the chord) off the chord, towards the chord's normal if > 0."""
    a, b = np.asarray(start_mm, float), np.asarray(end_mm, float)
    chord = float(np.linalg.norm(b - a))
    e = (b - a) / chord
    n = np.array([-e[1], e[0]])
    half, sag = chord / 2.0, abs(float(bend_mm))
    radius = (half**2 + sag**2) / (2.0 * sag)
    side = 1.0 if bend_mm > 0 else -1.0
    centre = (a + b) / 2.0 + (bend_mm - side * radius) * n
    return ArcSegment(a, b, float(bend_mm), centre, radius, math.atan2(half, radius - sag), e, side * n)


def line_curve(start_mm, end_mm, bend_mm: float = 0.0) -> Segment | ArcSegment:
    """The dissection line: a :class:`Segment` if ``bend_mm`` is 0, else an :class:`ArcSegment`."""
    if bend_mm == 0.0:
        return Segment.from_points(start_mm, end_mm)
    return arc_through(start_mm, end_mm, bend_mm)


def cross_section(r_mm: np.ndarray, width_mm: np.ndarray, asymmetry: float = 0.0) -> np.ndarray:
    """Fraction of the groove depth at lateral offset ``r``: ``(1 - (2r/w)^2)^2`` inside, 0 outside.

    With ``asymmetry`` a != 0 the half width is ``(1 + a) w / 2`` for ``r >= 0`` and ``(1 - a) w / 2``
    for ``r < 0``: ``(1 - (r / half)^2)^2``, still deepest (and flat) at ``r = 0``."""
    if asymmetry == 0.0:
        x2 = np.square(2.0 * r_mm / np.maximum(width_mm, 1e-6))
    else:
        half = 0.5 * np.asarray(width_mm) * np.where(np.asarray(r_mm) >= 0, 1.0 + asymmetry, 1.0 - asymmetry)
        x2 = np.square(r_mm / np.maximum(half, 1e-6))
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
