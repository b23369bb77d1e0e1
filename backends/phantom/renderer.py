"""Vectorised ray casting of the phantom into a rectified stereo pair, with ground truth.

For every pixel of a view, the ray ``C + t (x~, y~, 1)`` (``x~ = (x - cx) / f``, ``y~ = (y - cy) / f``,
so ``t`` is the depth Z in mm) is written in the phantom frame as ``(u, v)(w) = (u0, v0) + w (gu, gv)``
with ``(u0, v0)`` its crossing of the base plane ``w = 0``. Where the depth field is 0 there, that
crossing is the hit. Over the groove the ray is marched in w against the depth field (one batched
``cv2.remap``) and the bracketed crossing refined by regula falsi, so the *first* hit is found (steep
walls occlude correctly). Both views sample the same shaded texture at the hit's ``(u, v)``, which
makes the ground-truth disparity exact; the specular texture adds a Blinn-Phong map per view
(:mod:`spm_builtins.backends.phantom.shading`), so highlights sit on different surface points in the two views.

Ground truth is for the LEFT view: ``depth_mm`` = Z (NaN off the phantom); ``disparity_px`` =
``f B / Z`` where the point has a correspondence in the right image (NaN off the phantom, where the
groove wall hides the point from the right camera, or where it falls outside the right image).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from spm_builtins.backends.phantom.params import StereoRigParams
from spm_builtins.backends.phantom.phantom import Phantom
from spm_builtins.backends.phantom.rig import (
    camera_centres,
    camera_matrix,
    falloff_reference_mm,
    light_position,
    principal_point,
    project,
    q_matrix,
    vignetting_gain,
)
from spm_builtins.backends.phantom.shading import shaded_maps

BACKGROUND = 28.0
"""Grey level off the phantom (a dark drape)."""
MARCH_STEP_MM = 0.25
"""Depth step of the ray march over the groove (then refined to ~1e-3 mm)."""
OCCLUSION_STEPS = 16
OCCLUSION_TOL_MM = 0.02
PREFILTER = 0.45
"""Gaussian pre-filter of the textures: sigma = PREFILTER x texels per pixel (when > 1)."""
_BLOCK = 1024


@dataclass
class StereoRender:
    """A rendered pair and its ground truth (left view). Images H x W x 3 uint8 BGR, with noise."""

    left: np.ndarray
    right: np.ndarray
    depth_mm: np.ndarray
    """H x W float32: Z of the surface point in the left camera frame (mm); NaN off the phantom."""
    disparity_px: np.ndarray
    """H x W float32: x_left - x_right = f B / Z; NaN where the point has no correspondence."""
    uv_mm: np.ndarray
    """H x W x 2 float32: phantom-plane (u, v) of the surface point seen by each left pixel; NaN off."""
    line_s_mm: np.ndarray
    """(N,) arc positions of the line samples (every 0.5 mm from start to end)."""
    line_mm: np.ndarray
    """(N, 3) the true dissection line (groove bottom) in the left camera frame, mm."""
    line_px: np.ndarray
    """(N, 2) the same points in left pixels (x, y)."""
    K: np.ndarray
    baseline_mm: float
    Q: np.ndarray
    """4 x 4: cv2.reprojectImageTo3D(disparity_px, Q) gives left-camera mm."""
    highlight_left: np.ndarray
    """H x W float32: grey levels the specular term added to the left image (0 unless ``specular``)."""
    highlight_right: np.ndarray
    """H x W float32, in right-image pixels."""
    phantom_version: int


@dataclass(frozen=True)
class _Rays:
    """Per-view ray tables in the phantom frame (H x W float32); depend on the rig and pose only."""

    u0: np.ndarray
    v0: np.ndarray
    gu: np.ndarray
    gv: np.ndarray
    inv_dw: np.ndarray
    cw: float
    """w coordinate of the camera centre (< 0: in front of the phantom)."""
    col0: np.ndarray
    row0: np.ndarray
    on0: np.ndarray


@dataclass
class _Hit:
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    z: np.ndarray
    col: np.ndarray
    row: np.ndarray
    on: np.ndarray
    groove: np.ndarray
    """Flat indices of the pixels whose ray passes over the groove."""


def _sample(field: np.ndarray, grid, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of a plane field at plane points of any shape (0 outside the phantom)."""
    shape, n = u.shape, u.size
    m = -(-n // _BLOCK) * _BLOCK
    col, row = grid.to_texel(u.reshape(-1), v.reshape(-1))
    if m != n:
        col, row = np.pad(col, (0, m - n)), np.pad(row, (0, m - n))
    out = cv2.remap(field, col.reshape(-1, _BLOCK), row.reshape(-1, _BLOCK), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(-1)[:n].reshape(shape)


def _secant(w_lo, f_lo, w_hi, f_hi):
    den = f_hi - f_lo
    return w_lo - f_lo * (w_hi - w_lo) / np.where(den > 1e-9, den, 1e-9)


class StereoRenderer:
    """Renders phantoms with one rig; caches the ray tables per phantom pose."""

    def __init__(self, rig: StereoRigParams):
        self.rig = rig
        self.K = camera_matrix(rig)
        self.Q = q_matrix(rig)
        self.centres = camera_centres(rig)
        self.light_mm = light_position(rig)
        self.vignetting = vignetting_gain(rig)
        self._rays: dict[tuple, dict[str, _Rays]] = {}

    # -- geometry -------------------------------------------------------------------------------

    def rays(self, phantom: Phantom) -> dict[str, _Rays]:
        pose, grid = phantom.pose, phantom.grid
        key = (pose.rotation.tobytes(), pose.origin_mm.tobytes(), grid.size_mm, grid.texel_mm)
        if key not in self._rays:
            w, h = self.rig.image_size_px
            cx, cy = principal_point(self.rig)
            f = self.rig.focal_px
            xt = ((np.arange(w, dtype=np.float64) - cx) / f)[None, :]
            yt = ((np.arange(h, dtype=np.float64) - cy) / f)[:, None]
            r = pose.rotation
            d = [r[0, k] * xt + r[1, k] * yt + r[2, k] for k in range(3)]  # R^T (x~, y~, 1)
            if np.any(d[2] <= 1e-6):
                raise ValueError("some pixel rays do not meet the phantom plane")
            inv_dw = 1.0 / d[2]
            gu, gv = d[0] * inv_dw, d[1] * inv_dw
            f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
            tables = {}
            for view, c in self.centres.items():
                cu, cv_, cw = pose.to_plane(c)
                u0, v0 = f32(cu - cw * gu), f32(cv_ - cw * gv)
                col0, row0 = grid.to_texel(u0, v0)
                tables[view] = _Rays(u0, v0, f32(gu), f32(gv), f32(inv_dw), float(cw), col0, row0, grid.inside(u0, v0))
            if len(self._rays) > 8:
                self._rays.clear()
            self._rays[key] = tables
        return self._rays[key]

    def cast(self, phantom: Phantom, rays: _Rays) -> _Hit:
        """First hit of every pixel ray with the surface w = D(u, v)."""
        depth, grid = phantom.depth_field(), phantom.grid
        d0 = cv2.remap(depth, rays.col0, rays.row0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        groove = np.flatnonzero(d0 > 1e-6)
        if groove.size == 0:
            z = -rays.cw * rays.inv_dw
            return _Hit(rays.u0, rays.v0, np.zeros_like(rays.u0), z, rays.col0, rays.row0, rays.on0, groove)
        uf, vf, gu, gv = (a.reshape(-1)[groove] for a in (rays.u0, rays.v0, rays.gu, rays.gv))
        d_max = float(depth.max()) + 1e-3
        k = max(int(math.ceil(d_max / MARCH_STEP_MM)), 2)
        ws = np.linspace(0.0, d_max, k + 1, dtype=np.float32)
        f = ws[None, :] - _sample(depth, grid, uf[:, None] + ws * gu[:, None], vf[:, None] + ws * gv[:, None])
        first = np.clip(np.argmax(f >= 0, axis=1), 1, k)  # f[:, 0] = -D0 < 0; f[:, k] >= 0 as D <= d_max
        rows = np.arange(first.size)
        w_lo, w_hi, f_lo, f_hi = ws[first - 1], ws[first], f[rows, first - 1], f[rows, first]
        for _ in range(5):  # regula falsi on the bracket
            wm = _secant(w_lo, f_lo, w_hi, f_hi)
            fm = wm - _sample(depth, grid, uf + wm * gu, vf + wm * gv)
            below = fm < 0
            w_lo, f_lo = np.where(below, wm, w_lo), np.where(below, fm, f_lo)
            w_hi, f_hi = np.where(below, w_hi, wm), np.where(below, f_hi, fm)
        wm = _secant(w_lo, f_lo, w_hi, f_hi).astype(np.float32)
        u, v, w = rays.u0.copy(), rays.v0.copy(), np.zeros_like(rays.u0)
        ug, vg = uf + wm * gu, vf + wm * gv
        u.reshape(-1)[groove], v.reshape(-1)[groove], w.reshape(-1)[groove] = ug, vg, wm
        col, row = rays.col0.copy(), rays.row0.copy()
        col.reshape(-1)[groove], row.reshape(-1)[groove] = grid.to_texel(ug, vg)
        on = rays.on0.copy()
        on.reshape(-1)[groove] = grid.inside(ug, vg)
        z = (w - rays.cw) * rays.inv_dw
        return _Hit(u, v, w, z, col, row, on, groove)

    def occluded_in(self, phantom: Phantom, hit: _Hit, centre_mm: np.ndarray) -> np.ndarray:
        """H x W bool: the segment from the hit point to ``centre_mm`` passes through the phantom
        (only points in the groove can be hidden: the rest of the surface is the top plane)."""
        out = np.zeros(hit.u.shape, bool)
        idx = hit.groove
        if idx.size == 0:
            return out
        cu, cv_, cw = phantom.pose.to_plane(centre_mm)
        u, v, w = (a.reshape(-1)[idx][:, None] for a in (hit.u, hit.v, hit.w))
        lam = (w / np.maximum(w - cw, 1e-6)) * (np.arange(1, OCCLUSION_STEPS + 1, dtype=np.float32) / OCCLUSION_STEPS)
        pw = w + lam * (cw - w)
        d = _sample(phantom.depth_field(), phantom.grid, u + lam * (cu - u), v + lam * (cv_ - v))
        out.reshape(-1)[idx] = np.any(pw - d > OCCLUSION_TOL_MM, axis=1) & (w[:, 0] > 0)
        return out

    # -- the pair -------------------------------------------------------------------------------

    def blur_texels(self, phantom: Phantom) -> float:
        """Pre-filter sigma (texels) for the pixel footprint at the phantom centre."""
        texels_per_px = phantom.params.distance_mm / self.rig.focal_px / phantom.grid.texel_mm
        return round(PREFILTER * texels_per_px, 2) if texels_per_px > 1.0 else 0.0

    def view_texture(self, phantom: Phantom, view: str, blur: float) -> tuple[np.ndarray, np.ndarray | None]:
        """The shaded texture as ``view`` sees it (Lambert + that view's highlights, grey levels, 3
        channels) and the highlight map alone (None if matte), cached until the groove changes."""
        falloff = falloff_reference_mm(self.rig, phantom.pose.origin_mm)
        diffuse, *specs = shaded_maps(phantom, self.light_mm, [self.centres["left"], self.centres["right"]], blur, falloff)
        if not specs:
            return diffuse, None
        spec = specs[0 if view == "left" else 1]
        key = f"view:{view}:{self.light_mm.tobytes().hex()}:{self.centres[view].tobytes().hex()}:{blur}"
        if falloff is not None:
            key += f":falloff{falloff!r}"
        return phantom.cached(key, lambda: cv2.add(diffuse, cv2.merge([spec, spec, spec]))), spec

    def render(self, phantom: Phantom, rng: np.random.Generator | None = None) -> StereoRender:
        """Render both views and the left view's ground truth. ``rng`` drives the sensor noise
        (default a generator seeded with the rig's ``seed``: the same call gives the same images)."""
        rng = rng if rng is not None else np.random.default_rng(self.rig.seed)
        blur = self.blur_texels(phantom)
        tables = self.rays(phantom)
        images, hits, highlights = {}, {}, {}
        for view in ("left", "right"):
            hit = self.cast(phantom, tables[view])
            tex, spec = self.view_texture(phantom, view, blur)
            images[view] = self._vignetted(cv2.remap(tex, hit.col, hit.row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(BACKGROUND,) * 3))
            if spec is not None:
                spec = cv2.remap(spec, hit.col, hit.row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            hits[view], highlights[view] = hit, spec
        left, right = self._add_noise(images["left"], images["right"], rng)

        hit = hits["left"]
        f, b = self.rig.focal_px, self.rig.baseline_mm
        depth = np.where(hit.on, hit.z, np.float32(np.nan))
        disparity = np.float32(f * b) / depth
        xs = np.arange(depth.shape[1], dtype=np.float32)[None, :]
        with np.errstate(invalid="ignore"):
            disparity[~(xs - disparity >= 0)] = np.nan
        disparity[self.occluded_in(phantom, hit, self.centres["right"])] = np.nan
        nan = np.float32(np.nan)
        uv = cv2.merge([np.where(hit.on, hit.u, nan), np.where(hit.on, hit.v, nan)])
        s, line = phantom.line_points()
        zero = np.zeros(depth.shape, np.float32)
        return StereoRender(
            left=left,
            right=right,
            depth_mm=depth,
            disparity_px=disparity,
            uv_mm=uv,
            line_s_mm=s,
            line_mm=line,
            line_px=project(line, self.rig),
            K=self.K.copy(),
            baseline_mm=b,
            Q=self.Q.copy(),
            highlight_left=highlights["left"] if highlights["left"] is not None else zero,
            highlight_right=highlights["right"] if highlights["right"] is not None else zero.copy(),
            phantom_version=phantom.version,
        )

    def _vignetted(self, image: np.ndarray) -> np.ndarray:
        """The image (H x W x 3 float32 grey levels) darkened towards the corners by the rig's vignetting."""
        if self.vignetting is None:
            return image
        g = self.vignetting
        return cv2.multiply(image, cv2.merge([g, g, g]))

    def _add_noise(self, left: np.ndarray, right: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian sensor noise (``noise_sigma`` grey levels), rounded and saturated to uint8.

        Drawn with OpenCV's RNG (3x faster than numpy's here), reseeded from ``rng`` for every pair;
        this reseeds OpenCV's per-thread default RNG as a side effect.
        """
        sigma = self.rig.noise_sigma
        if sigma <= 0:
            return cv2.add(left, 0.0, dtype=cv2.CV_8U), cv2.add(right, 0.0, dtype=cv2.CV_8U)
        cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
        noise = np.empty_like(left)
        flat = noise.reshape(noise.shape[0], -1)  # one channel: a scalar sigma applies to every value
        out = []
        for img in (left, right):
            cv2.randn(flat, 0.0, sigma)  # type: ignore[call-overload]  # scalar mean and sigma: OpenCV takes them, its stubs list arrays only
            out.append(cv2.add(img, noise, dtype=cv2.CV_8U))
        return out[0], out[1]


@functools.lru_cache(maxsize=8)
def _renderer(rig_json: str) -> StereoRenderer:
    return StereoRenderer(StereoRigParams.model_validate_json(rig_json))


def render(phantom: Phantom, rig: StereoRigParams | None = None, rng: np.random.Generator | None = None) -> StereoRender:
    """Render ``phantom`` with ``rig`` (default :class:`StereoRigParams`); see :class:`StereoRenderer`."""
    rig = rig or StereoRigParams()
    return _renderer(rig.model_dump_json()).render(phantom, rng)
