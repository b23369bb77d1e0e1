"""Triangle meshes for PyBullet visual shapes, with texture coordinates: the bottom layer's surface
(a height field over the phantom plane) and boxes (connective elements), and the texture images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spm_builtins.backends.phantom import Phantom
from spm_builtins.backends.phantom.phantom import CONNECTIVE_BGR
from spm_builtins.backends.pybullet.groove import GrooveGeometry


@dataclass(frozen=True)
class Mesh:
    """Vertices (N, 3) in the body's frame, triangle indices (3M,), texture uv (N, 2), normals (N, 3)."""

    vertices: np.ndarray
    indices: np.ndarray
    uvs: np.ndarray
    normals: np.ndarray

    @staticmethod
    def merge(meshes: list[Mesh]) -> Mesh:
        """One mesh of several (in the same frame)."""
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.indices + o for m, o in zip(meshes, offsets)]),
            np.concatenate([m.uvs for m in meshes]),
            np.concatenate([m.normals for m in meshes]),
        )

    def visual_shape(self, client) -> int:
        return client.createVisualShape(
            client.GEOM_MESH,
            vertices=self.vertices.tolist(),
            indices=self.indices.astype(int).tolist(),
            uvs=self.uvs.tolist(),
            normals=self.normals.tolist(),
        )


def _axis(half_mm: float, fine_lo: float, fine_hi: float, fine_mm: float, coarse_mm: float) -> np.ndarray:
    """Grid coordinates on [-half, half]: every ``coarse_mm``, and every ``fine_mm`` within [fine_lo, fine_hi]."""
    coarse = np.linspace(-half_mm, half_mm, int(np.ceil(2 * half_mm / coarse_mm)) + 1)
    lo, hi = max(fine_lo, -half_mm), min(fine_hi, half_mm)
    fine = np.linspace(lo, hi, int(np.ceil((hi - lo) / fine_mm)) + 1) if hi > lo else np.array([])
    return np.unique(np.round(np.concatenate([coarse, fine]), 6))


def surface_mesh(geometry: GrooveGeometry, spacing_mm: float = 0.5, coarse_mm: float = 5.0) -> Mesh:
    """The bottom layer's top surface in the tissue frame (the world before any scene motion): the plane with the empty groove cut in it.

    A tensor grid: ``spacing_mm`` apart around the groove (its bounding box in the plane, plus a
    margin), ``coarse_mm`` elsewhere, where the surface is flat (TinyRenderer's time grows with the
    triangles, and texture coordinates interpolate exactly on a plane)."""
    phantom = geometry.phantom
    w, h = phantom.params.size_mm
    margin = geometry.tissue.groove_surface_width_mm + 2 * spacing_mm
    ends = phantom.segment.point(np.array([geometry.s_edges[0], geometry.s_edges[-1]]))
    lo, hi = ends.min(axis=0) - margin, ends.max(axis=0) + margin
    us = _axis(w / 2, lo[0], hi[0], spacing_mm, coarse_mm)
    vs = _axis(h / 2, lo[1], hi[1], spacing_mm, coarse_mm)
    uu, vv = np.meshgrid(us, vs)
    depth = geometry.base_depth(uu, vv)
    world = geometry.pose.to_camera(np.stack([uu, vv, depth], -1)).reshape(-1, 3)
    nu, nv = len(us), len(vs)
    a = (np.arange(nv - 1)[:, None] * nu + np.arange(nu - 1)[None, :]).ravel()
    b, c, d = a + 1, a + nu, a + nu + 1
    indices = np.column_stack([a, c, b, b, c, d]).ravel()
    d_v, d_u = np.gradient(depth, vs, us)
    n_plane = np.stack([d_u, d_v, -np.ones_like(d_u)], -1)
    n_plane /= np.linalg.norm(n_plane, axis=-1, keepdims=True)
    normals = (n_plane.reshape(-1, 3) @ geometry.pose.rotation.T)
    return Mesh(world, indices, geometry.texture_uv(world), normals)


_BOX_SIDES = ((0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0))
"""The side faces (normal axis, sign); the top (w = -half) is creased, the bottom is never seen."""


def _quad(corners: list[np.ndarray], normal: np.ndarray, verts: list, normals: list, idx: list) -> None:
    """Append a planar quad, wound so that (v1 - v0) x (v2 - v0) points along ``normal``
    (TinyRenderer culls back faces)."""
    base = len(verts)
    verts.extend(corners)
    normals.extend([normal] * 4)
    if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), normal) > 0:
        idx.extend([base, base + 1, base + 2, base, base + 2, base + 3])
    else:
        idx.extend([base, base + 2, base + 1, base, base + 3, base + 2])


def box_mesh(geometry: GrooveGeometry, centre_srw: np.ndarray, half_srw: np.ndarray, crease_mm: float = 0.0) -> tuple[Mesh, np.ndarray]:
    """A box in line coordinates as a mesh in its own frame (axes s, r, w; origin its centre), with
    texture coordinates from where each vertex lies in the world. Its top face is creased
    ``crease_mm`` deep along the line (a shallow V across it, as the bottom of a real groove), so
    that the groove's deepest point across the line is on the line. Returns (mesh, centre in world)."""
    hs, hr, hw = (float(v) for v in half_srw)
    verts: list = []
    normals: list = []
    idx: list = []
    for axis, sign in _BOX_SIDES:
        a, b = [x for x in range(3) if x != axis]
        corners = []
        for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            v = np.zeros(3)
            v[axis], v[a], v[b] = sign * half_srw[axis], ca * half_srw[a], cb * half_srw[b]
            corners.append(v)
        normal = np.zeros(3)
        normal[axis] = sign
        _quad(corners, normal, verts, normals, idx)
    for side in (-1.0, 1.0):  # the two halves of the creased top
        edge, middle = side * hr, -hw + crease_mm
        corners = [np.array([-hs, edge, -hw]), np.array([hs, edge, -hw]), np.array([hs, 0.0, middle]), np.array([-hs, 0.0, middle])]
        normal = np.array([0.0, side * crease_mm, -hr])
        _quad(corners, normal / np.linalg.norm(normal), verts, normals, idx)
    local = np.array(verts)
    world = geometry.to_world(centre_srw + local)
    return Mesh(local, np.array(idx), geometry.texture_uv(world), np.array(normals)), geometry.to_world(centre_srw)


def boxes_mesh(geometry: GrooveGeometry, boxes: list[tuple[np.ndarray, np.ndarray]], crease_mm: float = 0.0) -> Mesh:
    """Several :func:`box_mesh` boxes ``(centre, half extents)`` merged into one mesh in the world frame."""
    parts = []
    for centre, half in boxes:
        mesh, centre_world = box_mesh(geometry, centre, half, crease_mm)
        parts.append(Mesh(mesh.vertices @ geometry.rotation.T + centre_world, mesh.indices, mesh.uvs, mesh.normals @ geometry.rotation.T))
    return Mesh.merge(parts)


def write_textures(phantom: Phantom, folder: Path, texel_mm: float = 0.4) -> dict[str, Path]:
    """PNG textures in the phantom plane (row 0 at v = -H/2): ``surface`` (the phantom's texture),
    ``connective`` (the pale connective layer over it) and ``duct`` (the target structure's colour)."""
    albedo = np.clip(phantom.texture.albedo, 0.0, 1.0)
    scale = phantom.grid.texel_mm / texel_mm
    if scale < 1.0:  # TinyRenderer samples the nearest texel: pre-filter to about a pixel's footprint
        albedo = cv2.resize(albedo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    connective = 0.5 * albedo + 0.5 * np.asarray(CONNECTIVE_BGR, np.float32)
    duct_params = phantom.params.duct
    duct_bgr = np.asarray(duct_params.color_bgr if duct_params is not None else (70, 180, 170), np.float32) / 255.0
    duct = 0.3 * albedo + 0.7 * duct_bgr
    out = {}
    for name, image in (("surface", albedo), ("connective", connective), ("duct", duct)):
        path = folder / f"{name}.png"
        cv2.imwrite(str(path), (image * 255.0 + 0.5).astype(np.uint8))
        out[name] = path
    return out
