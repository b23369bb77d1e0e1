"""The physical phantom's geometry (pure numpy): the groove cut in the bottom layer and the grid of
connective elements that fills it.

Coordinates (mm): the phantom plane ``(u, v, w)`` of :mod:`spm_builtins.backends.phantom.geometry` (``w`` into the
phantom) and, along the dissection line, ``(s, r, w)``: arc position ``s`` from the line's start,
lateral offset ``r`` along the segment's normal, depth ``w``. "World" here is the tissue frame: the
left camera frame as it was before any scene motion (see :mod:`spm_builtins.backends.pybullet.placement`;
without motion the two are the same).

The groove in the bottom layer has a trapezoidal cross-section, ``groove_surface_width_mm`` wide at
the surface and ``groove_bottom_width_mm`` at ``max_depth_mm`` (the phantom's
``dissection.max_depth_mm``), along ``s`` in ``[-element_length, length + element_length]``. The
connective layer fills it in bins of ``element_length_mm`` along the line and layers of
``layer_mm`` in depth; at the start the layers shallower than ``groove_depth_mm`` are already open.
"""

from __future__ import annotations

import math

import numpy as np

from spm_builtins.backends.phantom import Phantom
from spm_builtins.backends.pybullet.options import TissueOptions


class GrooveGeometry:
    def __init__(self, phantom: Phantom, tissue: TissueOptions):
        self.phantom = phantom
        self.tissue = tissue
        p = phantom.params
        self.max_depth_mm = float(p.dissection.max_depth_mm)
        ds = tissue.element_length_mm
        length = phantom.segment.length_mm
        n_bins = int(math.ceil((length + 2 * ds) / ds))
        self.s_edges = -ds + ds * np.arange(n_bins + 1)
        self.s_centres = 0.5 * (self.s_edges[:-1] + self.s_edges[1:])
        n_layers = int(math.ceil(self.max_depth_mm / tissue.layer_mm - 1e-9))
        self.w_edges = np.minimum(tissue.layer_mm * np.arange(n_layers + 1), self.max_depth_mm)
        self.shape = (n_bins, n_layers)
        seg, pose = phantom.segment, phantom.pose
        self.pose = pose
        """The phantom plane where the tissue was built (the tissue frame; scene motion moves the
        phantom's own pose, and the bodies by a :class:`~spm_builtins.backends.pybullet.placement.Placement`)."""
        plane = np.array([[seg.direction[0], seg.normal[0], 0.0], [seg.direction[1], seg.normal[1], 0.0], [0.0, 0.0, 1.0]])
        self.rotation = pose.rotation @ plane
        """Columns: the s, r and w axes in the tissue frame."""
        self.origin_mm = pose.to_camera(np.array([*seg.start_mm, 0.0]))
        """The line's start in the tissue frame (mm): the origin of the line coordinates."""

    # -- the groove ---------------------------------------------------------------------------
    def width_at(self, w_mm):
        """Groove width (mm) at depth ``w_mm`` (linear from the surface width to the bottom width)."""
        t = self.tissue
        frac = np.clip(np.asarray(w_mm, float) / self.max_depth_mm, 0.0, 1.0)
        return t.groove_surface_width_mm + (t.groove_bottom_width_mm - t.groove_surface_width_mm) * frac

    def base_depth(self, u_mm: np.ndarray, v_mm: np.ndarray) -> np.ndarray:
        """Depth (mm, >= 0) of the bottom layer's surface at plane points: the empty groove's shape."""
        s, r = self.phantom.segment.coordinates(np.asarray(u_mm, float), np.asarray(v_mm, float))
        t = self.tissue
        half_top, half_bottom = t.groove_surface_width_mm / 2, t.groove_bottom_width_mm / 2
        depth = np.clip((half_top - np.abs(r)) / (half_top - half_bottom), 0.0, 1.0) * self.max_depth_mm
        inside = (s >= self.s_edges[0]) & (s <= self.s_edges[-1])
        return np.where(inside, depth, 0.0)

    def initially_intact(self) -> np.ndarray:
        """(bins, layers) bool: connective elements present at the start (below the initial groove)."""
        depth = self.phantom.params.groove_depth_mm
        return np.broadcast_to(self.w_edges[:-1] >= depth - 1e-9, self.shape).copy()

    # -- frames -------------------------------------------------------------------------------
    def to_world(self, srw_mm: np.ndarray) -> np.ndarray:
        """(..., 3) line coordinates (s, r, w) -> (..., 3) tissue-frame mm."""
        return (np.asarray(srw_mm, float) @ self.rotation.T) + self.origin_mm

    def to_line(self, xyz_mm: np.ndarray) -> np.ndarray:
        """(..., 3) tissue-frame mm -> (..., 3) line coordinates (s, r, w)."""
        return (np.asarray(xyz_mm, float) - self.origin_mm) @ self.rotation

    def element_box(self, i: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(centre (s, r, w), half extents (s, r, w)) of element (bin i, layer k), mm."""
        return self._box(i, self.w_edges[k], self.w_edges[k + 1])

    def column_box(self, i: int, k_top: int) -> tuple[np.ndarray, np.ndarray]:
        """The intact stack of bin ``i`` from layer ``k_top`` down to the bottom, as one box."""
        return self._box(i, self.w_edges[k_top], self.w_edges[-1])

    def _box(self, i: int, w0: float, w1: float) -> tuple[np.ndarray, np.ndarray]:
        """The box of bin ``i`` between depths ``w0`` and ``w1`` (mm), as the groove is ``w0`` wide."""
        s0, s1 = self.s_edges[i], self.s_edges[i + 1]
        return np.array([(s0 + s1) / 2, 0.0, (w0 + w1) / 2]), np.array([(s1 - s0) / 2, float(self.width_at(w0)) / 2, (w1 - w0) / 2])

    def texture_uv(self, world_mm: np.ndarray) -> np.ndarray:
        """(N, 3) tissue-frame points -> (N, 2) texture coordinates of the phantom's texture image."""
        uvw = self.pose.to_plane(world_mm)
        w, h = self.phantom.params.size_mm
        return np.column_stack([(uvw[:, 0] + w / 2) / w, 1.0 - (uvw[:, 1] + h / 2) / h])
