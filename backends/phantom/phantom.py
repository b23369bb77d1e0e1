"""The ground-truth phantom: plane pose, texture, and the groove state, with the fields the renderer
samples (depth field, albedo), cached until the next dissection.

Frames and units: see :mod:`spm_builtins.backends.phantom.geometry` (camera frame = left camera, OpenCV axes, mm;
phantom plane ``(u, v)`` in mm from its centre, ``w`` into the phantom).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from spm_builtins.backends.phantom.geometry import ArcSegment, PlaneGrid, PlanePose, Segment, cross_section, line_curve
from spm_builtins.backends.phantom.params import PhantomParams
from spm_builtins.backends.phantom.photos import surface_texture
from spm_builtins.backends.phantom.progress import DissectionStep, GrooveProfile, GrooveState
from spm_builtins.backends.phantom.textures import Texture

CONNECTIVE_BGR = (0.62, 0.66, 0.86)
"""The softer connective layer seen on the groove walls of the tissue texture (pale pink)."""


class Phantom:
    """Two silicone layers joined along a dissection line, the top one retracted: an open groove.

    Mutable: :meth:`dissect` deepens and widens the groove; everything else reads the true state.
    """

    def __init__(self, params: PhantomParams | None = None):
        self.params = params or PhantomParams()
        p = self.params
        self.pose = PlanePose.from_params(p.rotation_deg, p.tilt_deg, p.distance_mm)
        self.segment: Segment | ArcSegment = line_curve(p.line.start_mm, p.line.end_mm, p.line.bend_mm)
        """The dissection line (straight, or an arc if ``line.bend_mm``): ``coordinates(u, v) -> (s, r)``, ``point(s)``."""
        width_mm, height_mm = p.size_mm
        self.grid = PlaneGrid((width_mm, height_mm), p.texel_mm)
        self.texture: Texture = surface_texture(p.texture, self.grid, p.seed)
        self.groove = GrooveState(self.segment.length_mm, p.groove_depth_mm, p.groove_width_mm, p.dissection, p.groove_asymmetry)
        uu, vv = np.meshgrid(self.grid.u_mm, self.grid.v_mm)
        self._s_texel, self._r_texel = (a.astype(np.float32) for a in self.segment.coordinates(uu, vv))
        self._cache: dict[str, tuple[int, object]] = {}
        self.captures = 0
        """Captures counted by :meth:`before_capture` (the scene motion's clock)."""
        self.moves = 0
        """How many times the phantom has moved (:meth:`move`)."""

    # -- the true state -------------------------------------------------------------------------

    @property
    def line_length_mm(self) -> float:
        return self.segment.length_mm

    @property
    def version(self) -> int:
        """Changes whenever the groove changes."""
        return self.groove.version

    def groove_depth_at(self, s_mm):
        """True groove depth (mm, >= 0) at arc position(s) ``s_mm`` along the line."""
        return self.groove.depth_at(s_mm)

    def groove_width_at(self, s_mm):
        """True groove width at the surface (mm) at arc position(s) ``s_mm``."""
        return self.groove.width_at(s_mm)

    def profile(self, spacing_mm: float = 0.5) -> GrooveProfile:
        """Depth and width along the line, s in [0, length]."""
        return self.groove.profile(spacing_mm)

    def exposure_fraction(self, target_depth_mm: float) -> float:
        """Fraction of the line where the true groove depth >= ``target_depth_mm``."""
        return self.groove.exposure_fraction(target_depth_mm)

    def line_position(self, at: Sequence[float] | np.ndarray) -> tuple[float, float]:
        """Nearest line position of a point: ``(s_mm, offset_mm)``; ``at`` is ``(u, v)`` in the phantom
        plane or ``(x, y, z)`` in the left camera frame (projected along the plane normal). ``s`` is
        not clipped (< 0 or > length beyond the ends)."""
        a = np.asarray(at, float)
        if a.shape == (3,):
            a = self.pose.to_plane(a)[:2]
        elif a.shape != (2,):
            raise ValueError(f"a point is (u, v) in the phantom plane or (x, y, z) in the camera frame, got shape {a.shape}")
        s, r = self.segment.coordinates(a[0], a[1])
        return float(s), float(r)

    def dissect(self, at: Sequence[float] | np.ndarray, jaw_open_deg: float = 40.0, *, jaw_length_mm: float | None = None) -> DissectionStep:
        """One blunt dissection at ``at`` ((u, v) plane mm, or (x, y, z) left-camera mm) with the jaw
        opened to ``jaw_open_deg``: deepens and widens the groove around the nearest line position
        (see :meth:`GrooveState.dissect`)."""
        s, r = self.line_position(at)
        return self.groove.dissect(s, r, jaw_open_deg, jaw_length_mm)

    def move(self, shift_mm: Sequence[float], turn_deg: float = 0.0) -> None:
        """Move the phantom in the camera frame: turn it by ``turn_deg`` about the viewing axis
        (camera z) through its centre (positive: clockwise in the image, as ``rotation_deg``), then
        shift it by ``shift_mm`` (x, y, z). The groove and the texture move with it; the fields the
        renderer caches in the camera's view are made again."""
        a = math.radians(turn_deg)
        turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        self.pose = PlanePose(turn @ self.pose.rotation, self.pose.origin_mm + np.asarray(shift_mm, float))
        self._cache = {key: hit for key, hit in self._cache.items() if hit[0] == -1}  # the static ones are in the plane's own frame
        self.moves += 1

    def before_capture(self) -> None:
        """Count a capture of the phantom; apply ``params.motion`` if it is due before this one."""
        self.captures += 1
        motion = self.params.motion
        if motion is not None and motion.moves_before(self.captures):
            self.move(motion.shift_mm, motion.turn_deg)

    def nearest_depth_mm(self) -> float:
        """Depth (camera z, mm) of the phantom's nearest corner: where a calibration target may go."""
        w, h = self.params.size_mm
        corners = np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        return float(self.pose.to_camera(corners)[:, 2].min())

    def dissect_if_touching(self, tip_camera_mm: Sequence[float], jaw_open_deg: float, reach_mm: float) -> tuple[DissectionStep, float] | None:
        """A jaw opened to ``jaw_open_deg`` with the tool tip at ``tip_camera_mm`` (left camera frame):
        a dissection there if the tip is at most ``reach_mm`` above the groove surface (touching it or
        inside the tissue). Returns (the step, how far below the surface the tip was, mm), or None
        for an opening in the air. The rule every kinematic simulator of this phantom uses."""
        tip = np.asarray(tip_camera_mm, float)
        u, v, w = self.pose.to_plane(tip)
        surface_w = -self.height_at(u, v)
        if w < surface_w - reach_mm:
            return None
        return self.dissect(tip, jaw_open_deg), float(w - surface_w)

    def height_at(self, u_mm, v_mm):
        """The height field h(u, v) = -D(u, v) <= 0 (mm; negative = away from the camera) at plane
        points, evaluated from the profile itself rather than the texel grid."""
        s, r = self.segment.coordinates(np.asarray(u_mm, float), np.asarray(v_mm, float))
        d = -self.groove.depth_at(s) * cross_section(r, np.asarray(self.groove.width_at(s)), self.params.groove_asymmetry)
        return float(d) if np.ndim(d) == 0 else d

    def line_points(self, spacing_mm: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """The true dissection line (the groove bottom, on the curve if the line is bent): arc
        positions (N,) and camera-frame points (N, 3), mm."""
        prof = self.profile(spacing_mm)
        uv = self.segment.point(prof.s_mm)
        uvw = np.column_stack([uv, prof.depth_mm])
        return prof.s_mm, self.pose.to_camera(uvw)

    # -- fields for the renderer ----------------------------------------------------------------

    def cached(self, key: str, make, *, static: bool = False):
        """``make()``, memoised under ``key`` until the groove changes (for ever if ``static``)."""
        version = -1 if static else self.version
        hit = self._cache.get(key)
        if hit is None or hit[0] != version:
            hit = (version, make())
            self._cache[key] = hit
        return hit[1]

    def _groove_roi(self) -> tuple[slice, slice]:
        """Texel rows and columns outside which the groove can never reach (at its maximum width)."""
        half = self.params.dissection.max_width_mm / 2 * (1 + abs(self.params.groove_asymmetry)) + 2 * self.grid.texel_mm
        s = self.groove.s_mm
        band = (np.abs(self._r_texel) <= half) & (self._s_texel >= s[0]) & (self._s_texel <= s[-1])
        rows, cols = np.flatnonzero(band.any(axis=1)), np.flatnonzero(band.any(axis=0))
        if rows.size == 0:
            return slice(0, 0), slice(0, 0)
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    @property
    def groove_roi(self) -> tuple[slice, slice]:
        """(rows, cols) slices of :attr:`grid` containing every texel the groove can ever change."""
        return self.cached("roi", self._groove_roi, static=True)

    def depth_field(self) -> np.ndarray:
        """(rows, cols) float32: the surface depth D(u, v) >= 0 (mm) on :attr:`grid`; height = -D."""

        def make():
            rs, cs = self.groove_roi
            out = np.zeros(self.grid.shape, np.float32)
            s, r = self._s_texel[rs, cs], self._r_texel[rs, cs]
            d = np.interp(s, self.groove.s_mm, self.groove.depth_mm, left=0.0, right=0.0)
            w = np.interp(s, self.groove.s_mm, self.groove.width_mm)
            out[rs, cs] = d * cross_section(r, w, self.params.groove_asymmetry)
            return out

        return self.cached("depth", make)

    def albedo(self, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """(rows, cols, 3) float32 BGR in [0, 1] on a block of :attr:`grid`: the texture, with the
        connective layer on the groove walls (tissue texture) and the duct where the groove reaches it."""
        a = self.texture.albedo[rows, cols]
        d = self.depth_field()[rows, cols]
        if self.params.texture == "tissue":
            k = (np.clip(d / 1.5, 0, 1) * 0.5)[..., None]
            a = a * (1 - k) + np.asarray(CONNECTIVE_BGR, np.float32) * k
        duct = self.params.duct
        if duct is not None:
            radius = duct.diameter_mm / 2
            r_abs = np.abs(self._r_texel[rows, cols])
            top = duct.depth_mm + radius - np.sqrt(radius**2 - np.minimum(r_abs, radius) ** 2)
            alpha = np.clip((d - top) / 0.3, 0, 1) * (r_abs < radius)
            if alpha.any():
                alpha = alpha[..., None]
                a = a * (1 - alpha) + (np.asarray(duct.color_bgr, np.float32) / 255.0) * alpha
        return np.ascontiguousarray(a, dtype=np.float32)
