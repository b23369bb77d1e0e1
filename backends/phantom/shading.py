"""Shading of the phantom surface, baked in phantom-plane texels: Lambert (view-independent) and
Blinn-Phong highlights (one map per camera centre).

``I = albedo * 255 * (ambient + diffuse * max(n.l, 0)) + 255 * specular * max(n.h, 0)^shininess``
with ``n`` the outward normal (the texture's bump map included), ``l`` the unit vector to the point
light and ``h`` the unit half vector between ``l`` and the unit vector to the camera. With an
inverse-square falloff of reference ``d0`` the whole of ``I`` is scaled by ``(d0 / d)^2``, ``d`` the
distance from the light to the surface point. Positions in the left camera frame, mm. The maps
are Gaussian pre-filtered to the pixel footprint.

The maps are computed once on the whole grid; after a dissection only the block around the groove
(:attr:`Phantom.groove_roi`, grown by the reach of the normals' differences and of the blur) is
recomputed and pasted, so a frame after a dissection costs little more than a static one.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from spm_builtins.backends.phantom.geometry import outward_normals, unit
from spm_builtins.backends.phantom.phantom import Phantom

_ONES = np.ones((1, 3), np.float32)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return cv2.transform(cv2.multiply(a, b), _ONES)


def _towards(point_mm: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.asarray(point_mm, float)
    return unit(cv2.subtract(points, (float(p[0]), float(p[1]), float(p[2]), 0.0)) * np.float32(-1.0))  # type: ignore[call-overload]  # a scalar operand: OpenCV takes one, its stubs list arrays only


def inverse_square(light_mm: np.ndarray, points: np.ndarray, reference_mm: float) -> np.ndarray:
    """(r, c) float32 ``(reference / d)^2``, ``d`` the distance (mm) from ``light_mm`` to each point of ``points`` (r, c, 3)."""
    p = np.asarray(light_mm, float)
    d = cv2.subtract(points, (float(p[0]), float(p[1]), float(p[2]), 0.0))  # type: ignore[call-overload]  # a scalar operand, as above
    return np.float32(reference_mm**2) / np.maximum(_dot(d, d), np.float32(1e-6))


def shade_block(phantom: Phantom, rows: slice, cols: slice, light_mm: np.ndarray, eyes_mm: list[np.ndarray], blur_texels: float,
                falloff_reference_mm: float | None = None) -> list[np.ndarray]:
    """[diffuse (r, c, 3), specular for each eye (r, c)...] float32 grey levels on a block of the grid;
    ``falloff_reference_mm``: inverse-square falloff of the light, 1 at that distance (None: none).

    Values within ``reach(blur_texels)`` texels of the block's edges (except at the grid's own edges)
    are approximate: compute a larger block and keep its interior.
    """
    grid, pose, mat = phantom.grid, phantom.pose, phantom.texture.material
    depth = phantom.depth_field()[rows, cols]
    relief = depth if phantom.texture.bump_mm is None else depth + phantom.texture.bump_mm[rows, cols]
    normals = cv2.transform(outward_normals(relief, grid.texel_mm), pose.rotation.astype(np.float32))
    uu, vv = np.meshgrid(grid.u_mm[cols], grid.v_mm[rows])
    points = cv2.transform(cv2.merge([uu, vv, depth]), pose.rotation.astype(np.float32))
    points = cv2.add(points, tuple(float(x) for x in pose.origin_mm) + (0.0,))
    to_light = _towards(light_mm, points)
    shade = (255.0 * mat.ambient) + (255.0 * mat.diffuse) * np.maximum(_dot(normals, to_light), 0.0)
    gain = None if falloff_reference_mm is None else inverse_square(light_mm, points, falloff_reference_mm)
    if gain is not None:
        shade = shade * gain
    out = [cv2.multiply(phantom.albedo(rows, cols), cv2.merge([shade, shade, shade]))]
    if mat.specular > 0:
        for eye in eyes_mm:
            cos = np.clip(_dot(normals, unit(to_light + _towards(eye, points))), 1e-6, 1.0)
            highlight = (255.0 * mat.specular) * np.exp(mat.shininess * np.log(cos))
            out.append(highlight if gain is None else highlight * gain)
    if blur_texels > 0:
        out = [cv2.GaussianBlur(m, (0, 0), blur_texels) for m in out]
    return out


def reach(blur_texels: float) -> int:
    """Texels over which a change of the depth field affects the maps: the normals' central
    differences (1) plus the blur kernel's radius (OpenCV: about 4 sigma)."""
    return 2 + int(math.ceil(4 * blur_texels))


def _grow(sl: slice, by: int, size: int) -> slice:
    return slice(max(sl.start - by, 0), min(sl.stop + by, size))


def shaded_maps(phantom: Phantom, light_mm: np.ndarray, eyes_mm: list[np.ndarray], blur_texels: float,
                falloff_reference_mm: float | None = None) -> list[np.ndarray]:
    """[diffuse (rows, cols, 3), specular per eye (rows, cols)...] on the whole grid, for the current
    groove (see :func:`shade_block`); cached per groove version, updated around the groove only."""
    key = ":".join(np.asarray(v, float).round(6).tobytes().hex() for v in [light_mm, *eyes_mm, [blur_texels]])
    if falloff_reference_mm is not None:
        key += f":falloff{falloff_reference_mm!r}"
    base = phantom.cached("shaded-base:" + key, lambda: [phantom.version, None], static=True)

    def make():
        full = (slice(None), slice(None))
        if base[1] is None:
            base[1] = shade_block(phantom, *full, light_mm, eyes_mm, blur_texels, falloff_reference_mm)
        elif base[0] != phantom.version:
            rows_n, cols_n = phantom.grid.shape
            by = reach(blur_texels)
            rs, cs = phantom.groove_roi
            paste = (_grow(rs, by, rows_n), _grow(cs, by, cols_n))
            block = (_grow(paste[0], by, rows_n), _grow(paste[1], by, cols_n))
            inner = (slice(paste[0].start - block[0].start, paste[0].stop - block[0].start), slice(paste[1].start - block[1].start, paste[1].stop - block[1].start))
            maps = []
            for old, new in zip(base[1], shade_block(phantom, *block, light_mm, eyes_mm, blur_texels, falloff_reference_mm)):
                m = old.copy()
                m[paste] = new[inner]
                maps.append(m)
            base[1] = maps
        base[0] = phantom.version
        return base[1]

    return phantom.cached("shaded:" + key, make)
