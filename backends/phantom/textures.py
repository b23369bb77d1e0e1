"""Procedural, seeded surface textures of the phantom, as images in phantom-plane coordinates.

Each texture is an albedo image (rows, cols, 3) float32 BGR in [0, 1] on a :class:`PlaneGrid`
(one texel = ``texel_mm`` mm; row i, column j is the texel centred at
``(u, v) = (-W/2 + (j + 0.5) t, -H/2 + (i + 0.5) t)``), plus a :class:`Material` for the shading.
Generated once per phantom; the same seed gives the same image.

==============  =====================================================================================
checkerboard    5 mm black/white squares aligned with u and v, a corner at the phantom centre
kraft           brown paper: low-frequency mottling and thousands of random fibres
tissue          pork-like: pink-red with darker blotches, pale fat marbling, branching vessels, grain
plain           white and nearly uniform (+-0.3 %): feature-poor, stereo matching must fail on it
specular        liver-like: smooth dark red, glossy (Blinn-Phong highlights per view) with a fine
                bump map that breaks the highlights into patches
==============  =====================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from spm.plugins.lazy import lazy_import
from spm_builtins.backends.phantom.geometry import PlaneGrid

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it

CHECKER_MM = 5.0


@dataclass(frozen=True)
class Material:
    """Shading constants: ``I = albedo * (ambient + diffuse * max(n.l, 0)) * 255 + specular * 255 * max(n.h, 0)^shininess``."""

    ambient: float = 0.35
    diffuse: float = 0.65
    specular: float = 0.0
    shininess: float = 1.0


@dataclass(frozen=True)
class Texture:
    albedo: np.ndarray
    """(rows, cols, 3) float32 BGR in [0, 1]."""
    material: Material
    bump_mm: np.ndarray | None = None
    """(rows, cols) float32 micro-relief added to the surface for shading only (not to the geometry)."""


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale_texels: float) -> np.ndarray:
    """Band-limited noise, zero mean and unit std, with features about ``scale_texels`` wide."""
    rows, cols = shape
    coarse = rng.standard_normal((max(int(rows / scale_texels), 2) + 2, max(int(cols / scale_texels), 2) + 2)).astype(np.float32)
    big = cv2.resize(coarse, (cols + 2 * int(scale_texels) + 2, rows + 2 * int(scale_texels) + 2), interpolation=cv2.INTER_CUBIC)
    k = int(scale_texels) + 1
    out = big[k : k + rows, k : k + cols]
    out = out - out.mean()
    return out / max(float(out.std()), 1e-6)


def fractal(rng: np.random.Generator, shape: tuple[int, int], scales: list[float], gains: list[float]) -> np.ndarray:
    out = cast(np.ndarray, sum(g * smooth_noise(rng, shape, s) for s, g in zip(scales, gains)))  # sum() starts from 0: an array all the same
    return out / max(float(out.std()), 1e-6)


def _mix(base: np.ndarray, color, alpha: np.ndarray) -> np.ndarray:
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    return base * (1.0 - a) + np.asarray(color, np.float32) * a


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def checkerboard(grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    iu = np.floor(grid.u_mm / CHECKER_MM).astype(int)
    iv = np.floor(grid.v_mm / CHECKER_MM).astype(int)
    white = ((iu[None, :] + iv[:, None]) % 2 == 0).astype(np.float32)
    g = cv2.GaussianBlur(0.1 + 0.78 * white, (0, 0), 0.6)
    return Texture(np.repeat(g[..., None], 3, axis=2), Material())


def kraft(grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    shape, t = grid.shape, grid.texel_mm
    base = np.empty(shape + (3,), np.float32)
    base[:] = (0.36, 0.52, 0.70)
    mottle = fractal(rng, shape, [60 / t, 12 / t, 3 / t], [1.0, 0.6, 0.3])
    lum = 1.0 + 0.05 * mottle
    fibres = np.zeros(shape, np.float32)
    n = int(grid.size_mm[0] * grid.size_mm[1] * 1.2)
    start = rng.uniform((0, 0), (shape[1], shape[0]), (n, 2))
    angle = rng.uniform(0, np.pi, n)
    bend = rng.normal(0, 0.25, n)
    length = rng.uniform(1.0, 6.0, n) / t
    level = rng.integers(0, 8, n)
    for k in range(8):
        sel = level == k
        a, ln, s0, b = angle[sel], length[sel], start[sel], bend[sel]
        d1 = np.stack([np.cos(a), np.sin(a)], -1) * (ln / 2)[:, None]
        d2 = np.stack([np.cos(a + b), np.sin(a + b)], -1) * (ln / 2)[:, None]
        pts = np.stack([s0, s0 + d1, s0 + d1 + d2], 1)
        value = (k - 3.5) / 3.5  # -1 .. 1: dark and light fibres
        cv2.polylines(fibres, list(np.round(pts * 4).astype(np.int32)), False, float(value), 1, cv2.LINE_AA, shift=2)
    lum = lum + 0.12 * cv2.GaussianBlur(fibres, (0, 0), 0.5)
    return Texture(np.clip(base * lum[..., None], 0, 1), Material(ambient=0.35, diffuse=0.65))


def _vessels(grid: PlaneGrid, rng: np.random.Generator, count: int) -> np.ndarray:
    """Coverage (0..1) of branching, meandering vessels."""
    shape, t = grid.shape, grid.texel_mm
    cover = np.zeros(shape, np.float32)

    def walk(p, heading, length_mm, width_mm, depth):
        step = 0.5 / t
        n = max(int(length_mm / 0.5), 2)
        turns = np.cumsum(rng.normal(0, 0.12, n)) + heading
        pts = p + np.cumsum(np.stack([np.cos(turns), np.sin(turns)], -1) * step, 0)
        thickness = max(int(round(width_mm / t)), 1)
        cv2.polylines(cover, [np.round(pts * 4).astype(np.int32)], False, 1.0, thickness, cv2.LINE_AA, shift=2)
        if depth < 2:
            for _ in range(rng.integers(1, 4)):
                i = int(rng.integers(n // 4, n))
                walk(pts[i], turns[i] + rng.choice([-1, 1]) * rng.uniform(0.4, 1.2), length_mm * 0.5, width_mm * 0.6, depth + 1)

    for _ in range(count):
        p = rng.uniform((0, 0), (shape[1], shape[0]))
        walk(p, rng.uniform(0, 2 * np.pi), rng.uniform(20, 50), rng.uniform(0.3, 0.8), 0)
    return cv2.GaussianBlur(cover, (0, 0), 0.7)


def tissue(grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    shape, t = grid.shape, grid.texel_mm
    albedo = np.empty(shape + (3,), np.float32)
    albedo[:] = (0.34, 0.38, 0.74)
    blotch = fractal(rng, shape, [25 / t, 8 / t, 3 / t], [1.0, 0.7, 0.4])
    albedo *= (1.0 + 0.12 * blotch)[..., None]
    albedo = _mix(albedo, (0.20, 0.20, 0.52), _smoothstep(blotch, 0.8, 1.6) * 0.8)  # darker muscle blotches
    fat = fractal(rng, shape, [10 / t, 4 / t, 1.5 / t], [1.0, 0.6, 0.3])
    albedo = _mix(albedo, (0.72, 0.78, 0.92), _smoothstep(fat, 1.1, 1.9))  # pale fat marbling
    albedo = _mix(albedo, (0.16, 0.14, 0.46), 0.85 * _vessels(grid, rng, count=max(int(grid.size_mm[0] * grid.size_mm[1] / 250), 4)))
    grain = smooth_noise(rng, shape, 0.6 / t)
    albedo *= (1.0 + 0.08 * grain)[..., None]
    return Texture(np.clip(albedo, 0, 1), Material(ambient=0.35, diffuse=0.65))


def plain(grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    lum = 0.9 * (1.0 + 0.003 * smooth_noise(rng, grid.shape, 30 / grid.texel_mm))
    return Texture(np.repeat(lum[..., None], 3, axis=2).astype(np.float32), Material(ambient=0.35, diffuse=0.65))


def specular(grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    shape, t = grid.shape, grid.texel_mm
    albedo = np.empty(shape + (3,), np.float32)
    albedo[:] = (0.15, 0.17, 0.45)
    albedo *= (1.0 + 0.04 * fractal(rng, shape, [20 / t, 6 / t], [1.0, 0.5]))[..., None]
    bump = (0.02 * fractal(rng, shape, [4.0 / t, 1.5 / t], [1.0, 0.6])).astype(np.float32)
    return Texture(np.clip(albedo, 0, 1), Material(ambient=0.30, diffuse=0.70, specular=0.8, shininess=300.0), bump)


GENERATORS = {"checkerboard": checkerboard, "kraft": kraft, "tissue": tissue, "plain": plain, "specular": specular}


def make_texture(kind: str, grid: PlaneGrid, seed: int) -> Texture:
    """The ``kind`` texture on ``grid``, reproducible from ``seed``."""
    return GENERATORS[kind](grid, np.random.default_rng(seed))
