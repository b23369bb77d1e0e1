"""Triangle meshes for PyBullet visual shapes, with texture coordinates: the bottom layer's surface
(a height field over the phantom plane) and boxes (connective elements), and the texture images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from backends.phantom import Phantom
from backends.phantom.phantom import CONNECTIVE_BGR
from backends.pybullet.groove import GrooveGeometry


@dataclass(frozen=True)
class Mesh:
    """Vertices (N, 3) in the body's frame, triangle indices (3M,), texture uv (N, 2), normals (N, 3)."""

    vertices: np.ndarray
    indices: np.ndarray
    uvs: np.ndarray
    normals: np.ndarray

    def visual_shape(self, client) -> int:
        return client.createVisualShape(
            client.GEOM_MESH,
            vertices=self.vertices.tolist(),
            indices=self.indices.astype(int).tolist(),
            uvs=self.uvs.tolist(),
            normals=self.normals.tolist(),
        )


def surface_mesh(geometry: GrooveGeometry, spacing_mm: float = 0.5) -> Mesh:
    """The bottom layer's top surface in the world frame: the plane with the empty groove cut in it."""
    phantom = geometry.phantom
    w, h = phantom.params.size_mm
    us = np.linspace(-w / 2, w / 2, int(round(w / spacing_mm)) + 1)
    vs = np.linspace(-h / 2, h / 2, int(round(h / spacing_mm)) + 1)
    uu, vv = np.meshgrid(us, vs)
    depth = geometry.base_depth(uu, vv)
    world = phantom.pose.to_camera(np.stack([uu, vv, depth], -1)).reshape(-1, 3)
    nu, nv = len(us), len(vs)
    a = (np.arange(nv - 1)[:, None] * nu + np.arange(nu - 1)[None, :]).ravel()
    b, c, d = a + 1, a + nu, a + nu + 1
    indices = np.column_stack([a, c, b, b, c, d]).ravel()
    d_v, d_u = np.gradient(depth, spacing_mm)
    n_plane = np.stack([d_u, d_v, -np.ones_like(d_u)], -1)
    n_plane /= np.linalg.norm(n_plane, axis=-1, keepdims=True)
    normals = (n_plane.reshape(-1, 3) @ phantom.pose.rotation.T)
    return Mesh(world, indices, geometry.texture_uv(world), normals)


_BOX_FACES = (
    # (normal axis, sign, the two in-face axes); the w = +1 face (the bottom) is never seen
    (2, -1.0), (0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0),
)


def box_mesh(geometry: GrooveGeometry, centre_srw: np.ndarray, half_srw: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """A box in line coordinates as a mesh in its own frame (axes s, r, w; origin its centre), with
    texture coordinates from where each vertex lies in the world. Returns (mesh, centre in world)."""
    centre_world = geometry.to_world(centre_srw)
    verts, normals, idx = [], [], []
    for axis, sign in _BOX_FACES:
        a, b = [x for x in range(3) if x != axis]
        corners = []
        for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            v = np.zeros(3)
            v[axis], v[a], v[b] = sign * half_srw[axis], ca * half_srw[a], cb * half_srw[b]
            corners.append(v)
        n = np.zeros(3)
        n[axis] = sign
        base = len(verts)
        verts.extend(corners)
        normals.extend([n] * 4)
        # TinyRenderer culls back faces: wind each triangle so that (v1 - v0) x (v2 - v0) points out
        if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) > 0:
            idx.extend([base, base + 1, base + 2, base, base + 2, base + 3])
        else:
            idx.extend([base, base + 2, base + 1, base, base + 3, base + 2])
    local = np.array(verts)
    world = geometry.to_world(centre_srw + local)
    return Mesh(local, np.array(idx), geometry.texture_uv(world), np.array(normals)), centre_world


def write_textures(phantom: Phantom, folder: Path, texel_mm: float = 0.4) -> dict[str, Path]:
    """PNG textures in the phantom plane (row 0 at v = -H/2): ``surface`` (the phantom's texture),
    ``connective`` (the pale connective layer over it) and ``duct`` (the target structure's colour)."""
    albedo = np.clip(phantom.texture.albedo, 0.0, 1.0)
    scale = phantom.grid.texel_mm / texel_mm
    if scale < 1.0:  # TinyRenderer samples the nearest texel: pre-filter to about a pixel's footprint
        albedo = cv2.resize(albedo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    connective = 0.5 * albedo + 0.5 * np.float32(CONNECTIVE_BGR)
    duct_params = phantom.params.duct
    duct_bgr = np.float32(duct_params.color_bgr if duct_params is not None else (70, 180, 170)) / 255.0
    duct = 0.3 * albedo + 0.7 * duct_bgr
    out = {}
    for name, image in (("surface", albedo), ("connective", connective), ("duct", duct)):
        path = folder / f"{name}.png"
        cv2.imwrite(str(path), (image * 255.0 + 0.5).astype(np.uint8))
        out[name] = path
    return out
