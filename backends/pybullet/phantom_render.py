"""The phantom through a second renderer: PyBullet's TinyRenderer, headless, with the ground truth
of :func:`spm_builtins.backends.phantom.render` (the project's ray caster), so a benchmark can render the same
cases through a renderer with other rasterisation, texture sampling and lighting.

    from spm_builtins.backends.pybullet.phantom_render import render_pybullet
    frame = render_pybullet(phantom, rig)       # a spm_builtins.backends.phantom.StereoRender, as render() returns

What differs from the ray caster (on purpose): the surface is a triangle mesh of the depth field
(fine cells over the groove, flat blocks elsewhere), the texture is the bare albedo sampled at the
nearest texel (no bump map), and the lighting is TinyRenderer's: a directional light with ambient,
diffuse and view-independent specular terms per pixel from interpolated vertex normals, instead of
the ray caster's point light baked into the texture with the bump map, and its per-view highlights;
no vignetting or light falloff either. What does not differ: the rig (K, baseline, the
pixel-centre convention: pixel (x, y) samples the ray through (x, y), as in OpenCV), the phantom's
pose and depth field, and the meaning of every ground-truth field.

Frames (mm). Camera frame = the LEFT camera, OpenCV axes (x right, y down, z forward); phantom plane
``(u, v, w)`` as in :mod:`spm_builtins.backends.phantom.geometry`. The PyBullet world is the left camera frame
moved to the phantom centre ``o`` with y and z flipped, ``X_world = diag(1, -1, -1) (X_cam - o)``:
OpenGL-like axes (z towards the cameras), as TinyRenderer's specular term assumes (it takes the
viewer along world +z).

Ground truth comes from the depth buffers: ``depth_mm`` is the left buffer linearised to camera Z;
``disparity_px = f B / Z`` where the left pixel's surface point, reprojected into the right view,
agrees with the right buffer there (NaN where the right camera sees something nearer: a groove
wall hides the point; or where it falls outside the right image); ``uv_mm`` is the back-projected
point in the phantom plane.
"""

from __future__ import annotations

import atexit
import math
import os
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spm_builtins.backends.phantom import Phantom, StereoRender, StereoRigParams
from spm_builtins.backends.phantom.rig import camera_centres, camera_matrix, light_position, principal_point, project, q_matrix
from spm_builtins.backends.pybullet.world import load_pybullet, quiet_c_output

MAX_SPACING_MM = 0.4
"""Largest vertex spacing over the groove (mm); see :func:`mesh_spacing_mm`. Triangles cost about
1 us each per view and vertices about 4 us each to load, so the spacing is no finer than needed."""
WALL_TOL_MM = 0.05
"""Target chordal error of the mesh over the groove: a piecewise-linear fit with spacing h of a
surface of curvature k errs by up to ``k h^2 / 8``."""
BLOCK_CELLS = 8
"""Fine cells per side of a block; a block with no groove in it is one flat quad (or a fan)."""
GROOVE_EPS_MM = 1e-4
"""A block is fine when the depth field exceeds this anywhere on its nodes."""
BACKGROUND = 28
"""Grey level off the phantom, as the ray caster's drape."""
PREFILTER = 0.45
"""Gaussian pre-filter of the texture: sigma = PREFILTER x texels per pixel (when > 1), as the ray caster."""
MAX_TEXTURE_UPSAMPLE = 4
"""TinyRenderer samples the nearest texel: where a texel covers more than a pixel, the texture is
upsampled (bilinear) by up to this factor so that nearest sampling approximates bilinear."""
OCCLUSION_TOL_PX = 0.1
"""A left point is hidden from the right camera where the right view, interpolated at its
reprojection, is nearer than it by more than this disparity (px; 0.2 mm at 350 mm with the default
rig). The linear interpolation of a steep curved wall (the groove's, seen obliquely) errs by up to
about 0.03 px."""
JUMP_PX = 1.0
"""Two neighbouring right pixels whose disparities differ by more than this straddle a silhouette."""
HIDDEN_MIN_W_MM = 0.01
"""Only points at least this far below the top plane can be hidden from the right camera."""

_WORLD_FLIP = np.diag([1.0, -1.0, -1.0])


# -- the mesh -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceMesh:
    """The phantom's top surface ``w = D(u, v)`` as triangles, in the LEFT camera frame (mm).

    Front faces (TinyRenderer culls the others) have ``(v1 - v0) x (v2 - v0)`` pointing out of the
    surface, towards -w (the cameras).
    """

    vertices_mm: np.ndarray
    """(N, 3) float64, camera frame."""
    normals: np.ndarray
    """(N, 3) unit outward normals, camera frame."""
    uv_mm: np.ndarray
    """(N, 2) phantom-plane (u, v) of each vertex."""
    indices: np.ndarray
    """(3 M,) int32 triangle vertex indices."""
    spacing_mm: float
    """Vertex spacing over the groove."""
    fine_blocks: int
    coarse_blocks: int

    @property
    def triangles(self) -> int:
        return len(self.indices) // 3


@dataclass(frozen=True)
class _Lattice:
    """Nodes ``(u_j, v_i)`` spanning the phantom exactly: ``u_j = -W/2 + j hu``, ``v_i = -H/2 + i hv``;
    the cell counts are multiples of :data:`BLOCK_CELLS`."""

    u_mm: np.ndarray
    v_mm: np.ndarray
    depth_mm: np.ndarray
    """(len(v), len(u)) the depth field at the nodes (bilinear in the texel grid, as the ray caster samples it)."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_mm.shape

    def node(self, i, j):
        """Flat node index of row i (along v), column j (along u)."""
        return np.asarray(i) * len(self.u_mm) + np.asarray(j)

    def slopes(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dD/du, dD/dv) at nodes (i, j): central differences (one-sided at the phantom's edges)."""
        rows, cols = self.shape
        jl, jr = np.maximum(j - 1, 0), np.minimum(j + 1, cols - 1)
        iu, id_ = np.maximum(i - 1, 0), np.minimum(i + 1, rows - 1)
        d = self.depth_mm
        return (d[i, jr] - d[i, jl]) / (self.u_mm[jr] - self.u_mm[jl]), (d[id_, j] - d[iu, j]) / (self.v_mm[id_] - self.v_mm[iu])


def mesh_spacing_mm(phantom: Phantom, max_mm: float = MAX_SPACING_MM, tol_mm: float = WALL_TOL_MM) -> float:
    """Vertex spacing over the groove (mm): ``sqrt(8 tol / k)`` for the depth field's largest
    curvature ``k = |D_uu| + |D_vv|`` (1/mm; exact for a straight groove at any angle, its rim
    included), between one texel and ``max_mm``. The default groove (2 mm deep, 6 mm wide, k = 1.8)
    gets 0.4 mm; a 10 mm deep, 6 mm wide one (k = 8.9) 0.21 mm."""
    depth, texel = phantom.depth_field(), phantom.grid.texel_mm
    rows, cols = finite_block(np.where(depth > 0, depth, np.float32(np.nan)))
    block = np.pad(depth[rows, cols], 1)
    d_uu = block[1:-1, 2:] - 2 * block[1:-1, 1:-1] + block[1:-1, :-2]
    d_vv = block[2:, 1:-1] - 2 * block[1:-1, 1:-1] + block[:-2, 1:-1]
    k = float(np.max(np.abs(d_uu) + np.abs(d_vv), initial=0.0)) / texel**2
    if k <= 0:
        return float(max_mm)
    return float(np.clip(math.sqrt(8.0 * tol_mm / k), min(texel, max_mm), max_mm))


def _lattice(phantom: Phantom, fine_mm: float) -> _Lattice:
    """The node lattice over the whole phantom, cells at most ``fine_mm`` (mm) on a side."""
    w_mm, h_mm = phantom.grid.size_mm
    cells_u = BLOCK_CELLS * math.ceil(w_mm / (BLOCK_CELLS * fine_mm) - 1e-9)
    cells_v = BLOCK_CELLS * math.ceil(h_mm / (BLOCK_CELLS * fine_mm) - 1e-9)
    u = np.linspace(-w_mm / 2, w_mm / 2, cells_u + 1)
    v = np.linspace(-h_mm / 2, h_mm / 2, cells_v + 1)
    uu, vv = np.meshgrid(u.astype(np.float32), v.astype(np.float32))
    col, row = phantom.grid.to_texel(uu, vv)
    depth = cv2.remap(phantom.depth_field(), col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return _Lattice(u, v, depth.astype(np.float64))


def _fine_blocks(lattice: _Lattice) -> np.ndarray:
    """(blocks_v, blocks_u) bool: blocks whose closed node set, grown by one node, touches the groove."""
    rows, cols = lattice.shape
    b = BLOCK_CELLS
    grooved = lattice.depth_mm > GROOVE_EPS_MM
    # a node on a block edge belongs to both blocks: dilate by one node before pooling
    grooved = cv2.dilate(grooved.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    inner = grooved[: rows - 1, : cols - 1]
    return np.asarray(inner.reshape((rows - 1) // b, b, (cols - 1) // b, b).any(axis=(1, 3)))


def _quads(lattice: _Lattice, i0: np.ndarray, j0: np.ndarray, size: int) -> np.ndarray:
    """(2 K, 3) node triangles of the squares with top-left nodes (i0, j0) and ``size`` cells a side,
    split along one diagonal; front faces towards -w ((u, v, w) is right-handed)."""
    a, b = lattice.node(i0, j0), lattice.node(i0, j0 + size)
    c, d = lattice.node(i0 + size, j0), lattice.node(i0 + size, j0 + size)
    return np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])])


def _fine_cell_triangles(lattice: _Lattice, fine: np.ndarray) -> np.ndarray:
    """(K, 3) node triangles of every cell of the fine blocks, two per cell."""
    b = BLOCK_CELLS
    bi, bj = np.nonzero(fine)
    ci, cj = np.meshgrid(np.arange(b), np.arange(b), indexing="ij")
    i = (bi[:, None] * b + ci.ravel()[None, :]).ravel()
    j = (bj[:, None] * b + cj.ravel()[None, :]).ravel()
    return _quads(lattice, i, j, 1)


def _fan_triangles(lattice: _Lattice, fine: np.ndarray, bi: np.ndarray, bj: np.ndarray) -> np.ndarray:
    """(K, 3) node triangles of flat blocks (bi, bj) that border fine blocks: a fan from the block's
    centre node to its outline, which holds every node of a side shared with a fine block (so no
    fine vertex lies inside a coarse edge: no T-junctions, no cracks) and only the corners of the
    other sides. The outline runs +u, +v, -u, -v (positively in (u, v)), so for consecutive outline
    nodes p, q the triangle (centre, q, p) is a front face."""
    b = BLOCK_CELLS
    padded = np.pad(fine, 1, constant_values=False)
    i0, j0, k = (bi * b)[:, None], (bj * b)[:, None], np.arange(b + 1)[None, :]
    sides = (  # (neighbour across the side is fine, the side's nodes from its first corner to its last)
        (padded[bi, bj + 1], lattice.node(i0 + 0 * k, j0 + k)),
        (padded[bi + 1, bj + 2], lattice.node(i0 + k, j0 + b + 0 * k)),
        (padded[bi + 2, bj + 1], lattice.node(i0 + b + 0 * k, j0 + b - k)),
        (padded[bi + 1, bj], lattice.node(i0 + b - k, j0 + 0 * k)),
    )
    centre = lattice.node(i0 + b // 2, j0 + b // 2)
    out = []
    for shared, nodes in sides:
        fan = np.stack([np.broadcast_to(centre, nodes[:, 1:].shape), nodes[:, 1:], nodes[:, :-1]], axis=-1)
        out.append(fan[shared].reshape(-1, 3))
        out.append(np.column_stack([centre[~shared, 0], nodes[~shared, -1], nodes[~shared, 0]]))
    return np.concatenate(out)


def _coarse_block_triangles(lattice: _Lattice, fine: np.ndarray) -> np.ndarray:
    """(K, 3) node triangles of the flat blocks: one quad each, or a fan (:func:`_fan_triangles`)
    where they border fine blocks."""
    padded = np.pad(fine, 1, constant_values=False)
    bordering = padded[:-2, 1:-1] | padded[2:, 1:-1] | padded[1:-1, :-2] | padded[1:-1, 2:]
    plain_i, plain_j = np.nonzero(~fine & ~bordering)
    fan_i, fan_j = np.nonzero(~fine & bordering)
    quads = _quads(lattice, plain_i * BLOCK_CELLS, plain_j * BLOCK_CELLS, BLOCK_CELLS)
    return np.concatenate([quads, _fan_triangles(lattice, fine, fan_i, fan_j)])


def build_surface_mesh(phantom: Phantom, fine_mm: float | None = None) -> SurfaceMesh:
    """The phantom's top surface as a crack-free triangle mesh: over the groove, cells at most
    ``fine_mm`` (mm; default :func:`mesh_spacing_mm`) on a side, two triangles each; elsewhere flat
    blocks of :data:`BLOCK_CELLS` cells, one quad each (or a fan where they border the groove, so
    that no vertex of the fine part lies on an edge of a coarse triangle). Vertex depths are the
    depth field sampled at the nodes."""
    spacing = mesh_spacing_mm(phantom) if fine_mm is None else float(fine_mm)
    lattice = _lattice(phantom, spacing)
    fine = _fine_blocks(lattice)
    tris = np.concatenate([_fine_cell_triangles(lattice, fine), _coarse_block_triangles(lattice, fine)])
    used, inverse = np.unique(tris.ravel(), return_inverse=True)
    rows, cols = lattice.shape
    i, j = np.divmod(used, cols)
    u, v, w = lattice.u_mm[j], lattice.v_mm[i], lattice.depth_mm[i, j]
    d_u, d_v = lattice.slopes(i, j)
    n_plane = np.column_stack([d_u, d_v, -np.ones_like(u)])
    n_plane /= np.linalg.norm(n_plane, axis=1, keepdims=True)
    pose = phantom.pose
    return SurfaceMesh(
        vertices_mm=pose.to_camera(np.column_stack([u, v, w])),
        normals=n_plane @ pose.rotation.T,
        uv_mm=np.column_stack([u, v]),
        indices=inverse.astype(np.int32).ravel(),
        spacing_mm=spacing,
        fine_blocks=int(fine.sum()),
        coarse_blocks=int((~fine).sum()),
    )


# -- the texture ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TextureSampling:
    """How the albedo is prepared for TinyRenderer's nearest-texel sampling with one rig."""

    blur_texels: float
    """Gaussian pre-filter sigma in texels (0: none), against aliasing where texels are smaller than pixels."""
    upsample: int
    """Integer upsampling factor (bilinear), where texels are larger than pixels."""

    @classmethod
    def for_rig(cls, phantom: Phantom, rig: StereoRigParams) -> TextureSampling:
        """From the pixel footprint at the phantom centre (mm per pixel = distance / f)."""
        texels_per_px = float(phantom.pose.origin_mm[2]) / rig.focal_px / phantom.grid.texel_mm
        if texels_per_px > 1.0:
            return cls(round(PREFILTER * texels_per_px, 2), 1)
        return cls(0.0, int(min(MAX_TEXTURE_UPSAMPLE, math.ceil(1.0 / texels_per_px - 1e-6))))


def texture_image(phantom: Phantom, sampling: TextureSampling) -> np.ndarray:
    """The albedo as an 8-bit BGR image, which TinyRenderer maps with texture v = 0 at its LAST row:
    rows flipped, so that image row ``rows - 1 - i`` holds texel row i (v from -H/2 upwards)."""
    albedo = np.clip(phantom.albedo(), 0.0, 1.0)
    if sampling.blur_texels > 0:
        albedo = cv2.GaussianBlur(albedo, (0, 0), sampling.blur_texels)
    if sampling.upsample > 1:
        albedo = cv2.resize(albedo, None, fx=sampling.upsample, fy=sampling.upsample, interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray((albedo * 255.0 + 0.5).astype(np.uint8)[::-1])


def texture_coordinates(phantom: Phantom, uv_mm: np.ndarray) -> np.ndarray:
    """(N, 2) plane (u, v) mm -> TinyRenderer texture coordinates in [0, 1): texel (i, j) of the grid
    spans ``[j, j + 1) / cols`` and ``[i, i + 1) / rows`` (nearest sampling truncates)."""
    grid = phantom.grid
    rows, cols = grid.shape
    s = (uv_mm[:, 0] + grid.size_mm[0] / 2) / (cols * grid.texel_mm)
    t = (uv_mm[:, 1] + grid.size_mm[1] / 2) / (rows * grid.texel_mm)
    return np.clip(np.column_stack([s, t]), 0.0, 1.0 - 1e-6)


# -- camera and light -----------------------------------------------------------------------------


def world_from_camera(phantom: Phantom, xyz_mm: np.ndarray) -> np.ndarray:
    """(..., 3) left-camera points (mm) -> the PyBullet world (phantom centre, y and z flipped)."""
    return (np.asarray(xyz_mm, float) - phantom.pose.origin_mm) @ _WORLD_FLIP


def projection_matrix(width: int, height: int, focal_px: float, cx: float, cy: float, near_mm: float, far_mm: float) -> list[float]:
    """OpenGL projection (column-major) for TinyRenderer matching K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]
    (px) exactly, pixel centres as in OpenCV. TinyRenderer maps NDC to the screen by ``(ndc + 1) W / 2``,
    samples pixel centres at integer screen coordinates and flips the rows at the end, so column
    x = f X / Z + cx needs ``ndc_x = 2 x / W - 1`` and row y = f Y / Z + cy needs
    ``ndc_y = 1 - 2 (y + 1) / H`` (eye coordinates: X right, Y up, looking along -Z). Depth range
    [near_mm, far_mm] (PyBullet reads them back from this matrix to fill its depth buffer)."""
    n, far = near_mm, far_mm
    m = np.zeros((4, 4))
    m[0, 0], m[0, 2] = 2.0 * focal_px / width, 1.0 - 2.0 * cx / width
    m[1, 1], m[1, 2] = 2.0 * focal_px / height, 2.0 * (cy + 1.0) / height - 1.0
    m[2, 2], m[2, 3] = -(far + n) / (far - n), -2.0 * far * n / (far - n)
    m[3, 2] = -1.0
    return m.T.ravel().tolist()


def phantom_box(phantom: Phantom) -> np.ndarray:
    """(8, 3) corners (left camera frame, mm) of a box holding the phantom's surface: the top
    plane's rectangle down to the deepest point of the groove."""
    w_mm, h_mm = phantom.grid.size_mm
    deepest = float(phantom.depth_field().max())
    corners = [[su * w_mm / 2, sv * h_mm / 2, w] for su in (-1, 1) for sv in (-1, 1) for w in (0.0, deepest)]
    return phantom.pose.to_camera(np.array(corners))


@dataclass(frozen=True)
class Window:
    """What one view renders: the pixels that can see the phantom, columns [x0, x0 + width) and rows
    [y0, y0 + height), and the depth range [near_mm, far_mm] (camera Z) around it.

    TinyRenderer's fixed cost grows with the image (clearing and copying its buffers), so only this
    window is rendered, with the principal point moved by (-x0, -y0), which keeps every pixel's ray.
    The tight depth range (half the nearest corner's Z to twice the farthest's) keeps the depth
    buffer precise (about 1e-4 mm) at any working distance."""

    x0: int
    y0: int
    width: int
    height: int
    near_mm: float
    far_mm: float

    @classmethod
    def of_phantom(cls, phantom: Phantom, rig: StereoRigParams, view: str) -> Window | None:
        """From the projection of :func:`phantom_box`, one pixel of margin, clipped to the image;
        None if the phantom is out of view."""
        box = phantom_box(phantom)
        px = project(box, rig, view)
        w, h = rig.image_size_px
        x0, y0 = max(int(np.floor(px[:, 0].min())) - 1, 0), max(int(np.floor(px[:, 1].min())) - 1, 0)
        x1, y1 = min(int(np.ceil(px[:, 0].max())) + 1, w - 1), min(int(np.ceil(px[:, 1].max())) + 1, h - 1)
        if x1 < x0 or y1 < y0:
            return None
        z = box[:, 2]
        return cls(x0, y0, x1 - x0 + 1, y1 - y0 + 1, 0.5 * float(z.min()), 2.0 * float(z.max()))

    @property
    def rows(self) -> slice:
        return slice(self.y0, self.y0 + self.height)

    @property
    def cols(self) -> slice:
        return slice(self.x0, self.x0 + self.width)

    def projection(self, rig: StereoRigParams) -> list[float]:
        cx, cy = principal_point(rig)
        return projection_matrix(self.width, self.height, rig.focal_px, cx - self.x0, cy - self.y0, self.near_mm, self.far_mm)

    def linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        """PyBullet's depth buffer ([0, 1], OpenGL's non-linear mapping of this window's range) ->
        camera Z (mm), float32; NaN where nothing was hit (the far plane)."""
        n, f = self.near_mm, self.far_mm
        d = np.asarray(buffer, np.float32)
        z = np.float32(f * n) / (np.float32(f) - np.float32(f - n) * d)
        return np.where(d >= np.float32(1.0 - 1e-7), np.float32(np.nan), z)


def view_matrix(phantom: Phantom, centre_mm: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major) of a camera at ``centre_mm`` (left camera frame) with the
    rig's axes: eye = diag(1, -1, -1) (X_cam - centre) = X_world + diag(1, -1, -1) (o - centre)."""
    m = np.eye(4)
    m[:3, 3] = _WORLD_FLIP @ (phantom.pose.origin_mm - np.asarray(centre_mm, float))
    return m.T.ravel().tolist()


@dataclass(frozen=True)
class TinyLighting:
    """TinyRenderer's lighting, per pixel and channel: ``albedo (ambient + (diffuse max(n.l, 0) +
    specular max(r_z, 0)^2) light colour)``, truncated to an integer and saturated at 255, with ``n``
    the interpolated vertex normal, ``l`` a direction (a light at infinity), ``r`` the reflected
    light direction and ``r_z`` its world z (towards the cameras). On a plane facing the cameras the
    defaults give the albedo itself (0.35 + 0.45 + 0.2), as the ray caster's materials do; they
    differ on slopes (the groove's walls, a tilted phantom).

    No shadows: TinyRenderer's shadow pass compares its two depth buffers in different units and
    darkened 99 % of the phantom here (by its factor 0.8), with no shadow in the groove.

    The light is towards :func:`spm_builtins.backends.phantom.rig.light_position` from the phantom centre (by
    default the middle of the baseline: near the cameras, as the ray caster's point light)."""

    ambient: float = 0.35
    diffuse: float = 0.45
    specular: float = 0.2
    """TinyRenderer's specular term is view-independent (it takes the viewer along world z): the
    same in both views, unlike the ray caster's per-view Blinn-Phong highlights."""
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def camera_image_args(self, phantom: Phantom, rig: StereoRigParams) -> dict:
        """Keyword arguments of ``getCameraImage`` for this light, in the PyBullet world."""
        to_light = light_position(rig) - phantom.pose.origin_mm
        distance = float(np.linalg.norm(to_light))
        direction = _WORLD_FLIP @ (to_light / distance)
        return {
            "lightDirection": direction.tolist(),
            "lightColor": list(self.colour),
            "lightDistance": distance,
            "lightAmbientCoeff": self.ambient,
            "lightDiffuseCoeff": self.diffuse,
            "lightSpecularCoeff": self.specular,
            "shadow": 0,
        }


# -- the PyBullet scene ---------------------------------------------------------------------------


@dataclass
class _LoadedPhantom:
    """What the client holds: the mesh body of one phantom state, and its textures (one per texture
    sampling asked for so far: rigs of other focal lengths or distances need another pre-filter)."""

    phantom: weakref.ref[Phantom]
    version: int
    body: int
    mesh: SurfaceMesh
    textures: dict[TextureSampling, int]
    sampling: TextureSampling | None = None
    """The texture on the body now."""

    def holds(self, phantom: Phantom) -> bool:
        return self.phantom() is phantom and self.version == phantom.version


@dataclass
class RenderTimings:
    """Wall times (ms) of the last :meth:`TinyPhantomRenderer.render`."""

    load_ms: float = 0.0
    """Building the mesh and the texture and loading them into PyBullet (0 when reused)."""
    views_ms: float = 0.0
    """Both ``getCameraImage`` calls, with the depth buffers linearised."""
    truth_ms: float = 0.0
    """Disparity, occlusion, uv and sensor noise."""
    triangles: int = 0


class TinyPhantomRenderer:
    """Renders phantoms with PyBullet's TinyRenderer in a DIRECT client of its own (no window).

    The last phantom's mesh stays loaded: rendering the same phantom again (the same object at the
    same :attr:`Phantom.version`) costs two ``getCameraImage`` calls; another phantom or a dissection
    rebuilds it (``resetSimulation`` first, so neither bodies nor textures pile up). Use as a context
    manager, or call :meth:`close`. One thread at a time.
    """

    def __init__(self, lighting: TinyLighting | None = None, fine_mm: float | None = None):
        self.lighting = lighting or TinyLighting()
        self.fine_mm = fine_mm
        """Vertex spacing over the groove (mm); None: :func:`mesh_spacing_mm` per phantom."""
        self.timings = RenderTimings()
        self._pb, _ = load_pybullet()
        with quiet_c_output():
            self._client: int | None = self._pb.connect(self._pb.DIRECT)
        self._loaded: _LoadedPhantom | None = None

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self._client is not None:
            try:
                self._pb.disconnect(physicsClientId=self._client)
            finally:
                self._client = None
                self._loaded = None

    def __enter__(self) -> TinyPhantomRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- loading --------------------------------------------------------------------------------

    def load(self, phantom: Phantom, rig: StereoRigParams) -> SurfaceMesh:
        """Make the client hold ``phantom``'s surface, textured for ``rig``; returns its mesh."""
        if self._client is None:
            raise RuntimeError("this TinyPhantomRenderer is closed")
        t0 = time.perf_counter()
        held = self._loaded
        if held is None or not held.holds(phantom):
            self._loaded = None
            held = self._load_mesh(phantom)
            self._loaded = held
        sampling = TextureSampling.for_rig(phantom, rig)
        if held.sampling != sampling:
            if sampling not in held.textures:
                held.textures[sampling] = self._load_texture(texture_image(phantom, sampling))
            self._pb.changeVisualShape(held.body, -1, textureUniqueId=held.textures[sampling], rgbaColor=[1, 1, 1, 1], physicsClientId=self._client)
            held.sampling = sampling
        self.timings.load_ms = (time.perf_counter() - t0) * 1e3
        return held.mesh

    def _load_mesh(self, phantom: Phantom) -> _LoadedPhantom:
        """Empty the client and load ``phantom``'s surface as one static body (not yet textured)."""
        pb, cid = self._pb, self._client
        pb.resetSimulation(physicsClientId=cid)
        mesh = build_surface_mesh(phantom, self.fine_mm)
        shape = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=world_from_camera(phantom, mesh.vertices_mm).tolist(),
            indices=mesh.indices.tolist(),
            uvs=texture_coordinates(phantom, mesh.uv_mm).tolist(),
            normals=(mesh.normals @ _WORLD_FLIP).tolist(),
            physicsClientId=cid,
        )
        if shape < 0:
            raise RuntimeError(f"PyBullet refused the phantom mesh ({len(mesh.vertices_mm)} vertices, {mesh.triangles} triangles)")
        body = pb.createMultiBody(0, -1, shape, physicsClientId=cid)
        return _LoadedPhantom(weakref.ref(phantom), phantom.version, body, mesh, {})

    def _load_texture(self, image_bgr: np.ndarray) -> int:
        """Load an 8-bit BGR image as a PyBullet texture (through a temporary file, read at once)."""
        with tempfile.TemporaryDirectory(prefix="spm-tiny-") as folder:
            path = Path(folder) / "albedo.bmp"  # BMP: no compression to pay for, either way
            if not cv2.imwrite(str(path), image_bgr):
                raise RuntimeError(f"could not write the texture {path}")
            texture = self._pb.loadTexture(str(path), physicsClientId=self._client)
        if texture < 0:
            raise RuntimeError("PyBullet could not load the phantom texture")
        return texture

    # -- rendering ------------------------------------------------------------------------------

    def render_view(self, phantom: Phantom, rig: StereoRigParams, view: str) -> tuple[np.ndarray, np.ndarray]:
        """One view of the loaded phantom: (H x W x 3 uint8 BGR without noise, the background
        painted; H x W float32 camera Z in mm, NaN where nothing is hit). Call :meth:`load` first."""
        w, h = rig.image_size_px
        bgr = np.full((h, w, 3), BACKGROUND, np.uint8)
        z = np.full((h, w), np.nan, np.float32)
        window = Window.of_phantom(phantom, rig, view)
        if window is None:
            return bgr, z
        pb = self._pb
        _, _, rgba, buffer, _ = pb.getCameraImage(
            window.width,
            window.height,
            view_matrix(phantom, camera_centres(rig)[view]),
            window.projection(rig),
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._client,
            **self.lighting.camera_image_args(phantom, rig),
        )
        zw = window.linear_depth(np.reshape(buffer, (window.height, window.width)))
        z[window.rows, window.cols] = zw
        rgb = np.reshape(np.asarray(rgba, np.uint8), (window.height, window.width, 4))
        bgr[window.rows, window.cols] = np.where(np.isnan(zw)[..., None], np.uint8(BACKGROUND), rgb[:, :, 2::-1])
        return bgr, z

    def render(self, phantom: Phantom, rig: StereoRigParams | None = None, rng: np.random.Generator | None = None) -> StereoRender:
        """Both views and the left view's ground truth, as :func:`spm_builtins.backends.phantom.render` returns
        them. ``rng`` drives the sensor noise (default seeded with the rig's ``seed``)."""
        rig = rig or StereoRigParams()
        rng = rng if rng is not None else np.random.default_rng(rig.seed)
        mesh = self.load(phantom, rig)
        t0 = time.perf_counter()
        left, depth = self.render_view(phantom, rig, "left")
        right, depth_right = self.render_view(phantom, rig, "right")
        t1 = time.perf_counter()
        frame = ground_truth(phantom, rig, depth, depth_right)
        frame.left, frame.right = add_sensor_noise(left, right, rig.noise_sigma, rng)
        t2 = time.perf_counter()
        self.timings.views_ms, self.timings.truth_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3
        self.timings.triangles = mesh.triangles
        return frame


# -- ground truth ---------------------------------------------------------------------------------


def plane_coordinates(depth_mm: np.ndarray, phantom: Phantom, rig: StereoRigParams, x0: int = 0, y0: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float32 phantom-plane (u, v, w) (mm) of the surface points of a block of left pixels (its
    top-left pixel at (x0, y0)): each pixel centre's ray back-projected to camera Z = ``depth_mm``,
    then ``pose.to_plane``; NaN where the depth is. Per component,
    ``u = Z (R^T (x~, y~, 1))_u - (R^T o)_u`` with ``x~ = (x - cx) / f``, to stay in float32."""
    h, w = depth_mm.shape
    cx, cy = principal_point(rig)
    f = rig.focal_px
    xt = ((np.arange(x0, x0 + w, dtype=np.float64) - cx) / f).astype(np.float32)[None, :]
    yt = ((np.arange(y0, y0 + h, dtype=np.float64) - cy) / f).astype(np.float32)[:, None]
    r, o = phantom.pose.rotation.astype(np.float32), phantom.pose.origin_mm
    offset = phantom.pose.rotation.T @ o
    out = []
    for k in range(3):
        gain = r[0, k] * xt + r[1, k] * yt + r[2, k]
        out.append(cv2.subtract(cv2.multiply(depth_mm, gain), float(offset[k])))  # type: ignore[call-overload]  # a scalar operand: OpenCV takes one, its stubs list arrays only
    return out[0], out[1], out[2]


def finite_block(image: np.ndarray) -> tuple[slice, slice]:
    """(rows, cols) of the smallest block holding every finite value of ``image`` (empty if none)."""
    finite = np.isfinite(image)
    rows, cols = np.flatnonzero(finite.any(axis=1)), np.flatnonzero(finite.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def hidden_from_right(depth_mm: np.ndarray, depth_right_mm: np.ndarray, disparity_px: np.ndarray, candidates: np.ndarray, rig: StereoRigParams) -> np.ndarray:
    """Flat indices of the left pixels, among ``candidates`` (flat indices), whose surface point is not what
    the right camera sees at its reprojection ``x_r = x - d`` on the same row, judged in disparity
    (``f B / Z``) from the right depth buffer's two pixels around ``x_r``:

    - where they agree within :data:`JUMP_PX`, the surface there is smooth: the right disparity is
      interpolated linearly (exact across a triangle's image) and the point is hidden if that is
      larger (nearer) than its own by more than :data:`OCCLUSION_TOL_PX`;
    - across a jump (a silhouette between the two pixels), the nearer of the two pixels to ``x_r``
      decides, with half the jump threshold as tolerance: the silhouette is placed midway, so a
      point within half a pixel of it may go either way.

    A NaN neighbour falls back to the other one; both NaN counts as hidden. Points outside the
    right image are left to the caller."""
    w = depth_mm.shape[1]
    y, x = np.divmod(candidates, w)
    xr = x - disparity_px.reshape(-1)[candidates]
    keep = np.isfinite(xr) & (xr >= 0) & (xr <= w - 1)
    y, xr, idx = y[keep], xr[keep], candidates[keep]
    x0 = np.minimum(np.floor(xr).astype(np.int64), w - 2)
    frac = xr - x0
    fb = np.float32(rig.focal_px * rig.baseline_mm)
    own = fb / depth_mm.reshape(-1)[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        d0, d1 = fb / depth_right_mm[y, x0], fb / depth_right_mm[y, x0 + 1]
    d0, d1 = np.where(np.isnan(d0), d1, d0), np.where(np.isnan(d1), d0, d1)
    smooth = np.abs(d1 - d0) <= JUMP_PX
    interpolated = d0 + frac * (d1 - d0)
    nearest = np.where(frac < 0.5, d0, d1)
    with np.errstate(invalid="ignore"):
        hidden = np.where(smooth, ~(interpolated - own <= OCCLUSION_TOL_PX), ~(nearest - own <= JUMP_PX / 2))
    return idx[hidden]


def ground_truth(phantom: Phantom, rig: StereoRigParams, depth_mm: np.ndarray, depth_right_mm: np.ndarray) -> StereoRender:
    """The left view's ground truth from both depth buffers (camera Z, mm; NaN off the phantom),
    with the ray caster's semantics; the images are left blank for the caller.

    Only points below the top plane (w > :data:`HIDDEN_MIN_W_MM`) are tested against the right
    buffer: the top plane is the phantom's front-most surface, so nothing can hide a point on it."""
    f, b = rig.focal_px, rig.baseline_mm
    shape = depth_mm.shape
    rows, cols = finite_block(depth_mm)
    block = np.ascontiguousarray(depth_mm[rows, cols])
    disparity = np.full(shape, np.nan, np.float32)
    uv = np.full(shape + (2,), np.nan, np.float32)
    if block.size:
        with np.errstate(divide="ignore", invalid="ignore"):
            d = cv2.divide(np.float32(f * b), block)  # type: ignore[call-overload]  # a float32 scalar over the block, as OpenCV takes it (its stubs: arrays)
            xs = np.arange(cols.start, cols.stop, dtype=np.float32)[None, :]
            d[~(xs - d >= 0)] = np.nan
        disparity[rows, cols] = d
        u, v, w = plane_coordinates(block, phantom, rig, cols.start, rows.start)
        uv[rows, cols] = cv2.merge([u, v])
        by, bx = np.nonzero(w > HIDDEN_MIN_W_MM)
        candidates = (by + rows.start) * shape[1] + (bx + cols.start)
        disparity.reshape(-1)[hidden_from_right(depth_mm, depth_right_mm, disparity, candidates, rig)] = np.nan
    s, line = phantom.line_points()
    zero = np.zeros(depth_mm.shape, np.float32)
    blank = np.zeros(depth_mm.shape + (3,), np.uint8)
    return StereoRender(
        left=blank,
        right=blank.copy(),
        depth_mm=depth_mm,
        disparity_px=disparity,
        uv_mm=uv,
        line_s_mm=s,
        line_mm=line,
        line_px=project(line, rig),
        K=camera_matrix(rig),
        baseline_mm=b,
        Q=q_matrix(rig),
        highlight_left=zero,
        highlight_right=zero.copy(),
        phantom_version=phantom.version,
    )


def add_sensor_noise(left: np.ndarray, right: np.ndarray, sigma: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian noise of ``sigma`` grey levels, independent per pixel and channel, rounded and
    saturated to uint8, as the ray caster adds it (OpenCV's RNG reseeded from ``rng``: this reseeds
    OpenCV's per-thread default RNG as a side effect)."""
    if sigma <= 0:
        return left, right
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    noise = np.empty(left.shape, np.float32)
    flat = noise.reshape(len(noise), -1)
    out = []
    for image in (left, right):
        cv2.randn(flat, 0.0, sigma)  # type: ignore[call-overload]  # scalar mean and sigma: OpenCV takes them, its stubs list arrays only
        out.append(cv2.add(image, noise, dtype=cv2.CV_8U))
    return out[0], out[1]


# -- one renderer per process ---------------------------------------------------------------------

@dataclass
class _ProcessRenderer:
    """The renderer :func:`render_pybullet` keeps, with the process and the settings it was made for."""

    pid: int
    settings: tuple[TinyLighting, float | None]
    renderer: TinyPhantomRenderer


_process_renderer: _ProcessRenderer | None = None
_process_lock = threading.Lock()


def _renderer_for(lighting: TinyLighting, fine_mm: float | None) -> TinyPhantomRenderer:
    """This process's renderer for these settings; a new one for other settings (the old one
    closed) or in a forked child (whose copy of the parent's client is left alone)."""
    global _process_renderer
    held = _process_renderer
    if held is not None and held.pid == os.getpid() and held.settings == (lighting, fine_mm):
        return held.renderer
    _close_process_renderer()
    _process_renderer = _ProcessRenderer(os.getpid(), (lighting, fine_mm), TinyPhantomRenderer(lighting, fine_mm))
    return _process_renderer.renderer


def _close_process_renderer() -> None:
    global _process_renderer
    held, _process_renderer = _process_renderer, None
    if held is not None and held.pid == os.getpid():
        held.renderer.close()


atexit.register(_close_process_renderer)


def render_pybullet(
    phantom: Phantom,
    rig: StereoRigParams | None = None,
    rng: np.random.Generator | None = None,
    *,
    lighting: TinyLighting | None = None,
    fine_mm: float | None = None,
) -> StereoRender:
    """Render ``phantom`` with ``rig`` (default :class:`StereoRigParams`) through PyBullet's
    TinyRenderer: a :class:`spm_builtins.backends.phantom.StereoRender` with the ray caster's ground-truth
    semantics (see the module docstring); ``rng`` drives the sensor noise (default seeded with the
    rig's ``seed``, as :func:`spm_builtins.backends.phantom.render`). One DIRECT client is kept per process, with
    the last phantom's mesh loaded (rendering it again costs the two views only); it is
    disconnected at exit, and at once if a render fails. Thread-safe (renders one at a time)."""
    with _process_lock:
        renderer = _renderer_for(lighting or TinyLighting(), fine_mm)
        try:
            return renderer.render(phantom, rig, rng)
        except BaseException:
            _close_process_renderer()
            raise
