"""Phantoms that fit a rig: the recommended phantom for a rig's view at a working distance.

The default phantom (100 x 80 mm, a 60 mm line, 0.2 mm texels) is made for the paper's rig at
350 mm. A stereo laparoscope at 50-150 mm sees 60-175 mm wide with pixels 0.05-0.14 mm wide, so
there the phantom should be sized to the view and its texels made as fine as the pixels
(coarser texels look blurred: a 0.2 mm texel is 3 pixels at 80 mm). The groove keeps its physical
size (6 mm wide, 2 mm deep): it is the same tissue seen closer.

    from spm_builtins.backends.phantom import LAPAROSCOPE_RIG, Phantom, phantom_for_rig, render
    params = phantom_for_rig(LAPAROSCOPE_RIG, 80.0, texture="photo:porcine_opencas", rotation_deg=30)
    frame = render(Phantom(params), LAPAROSCOPE_RIG)
"""

from __future__ import annotations

import math
from typing import Any

from spm_builtins.backends.phantom.params import PhantomParams, StereoRigParams
from spm_builtins.backends.phantom.rig import principal_point

TEXELS_PER_PIXEL = 1.5
"""Texels across one pixel's footprint at the phantom centre (the default phantom at 350 mm with f 1200 has 1.46)."""
MIN_TEXEL_MM, MAX_TEXEL_MM = 0.05, 0.5
"""The range PhantomParams.texel_mm allows."""


def view_size_mm(rig: StereoRigParams, distance_mm: float) -> tuple[float, float]:
    """Width and height (mm) of the left camera's view of a fronto-parallel plane at ``distance_mm``."""
    w, h = rig.image_size_px
    return w * distance_mm / rig.focal_px, h * distance_mm / rig.focal_px


def stereo_half_width_mm(rig: StereoRigParams, distance_mm: float) -> float:
    """Half width (mm, at ``distance_mm``, about the optical axis) of the band that both cameras see:
    a left pixel x has a correspondence only if x - f B / Z >= 0, so the band left of the axis is
    ``cx - f B / Z`` pixels wide; the right side is limited by the left image's edge."""
    w, _ = rig.image_size_px
    cx, _ = principal_point(rig)
    disparity_px = rig.focal_px * rig.baseline_mm / distance_mm
    return max(min(cx - disparity_px, w - 1 - cx), 0.0) * distance_mm / rig.focal_px


def texel_for(rig: StereoRigParams, distance_mm: float) -> float:
    """Texel size (mm) giving :data:`TEXELS_PER_PIXEL` texels per pixel at ``distance_mm``, within the allowed range."""
    footprint = distance_mm / rig.focal_px
    return round(min(max(footprint / TEXELS_PER_PIXEL, MIN_TEXEL_MM), MAX_TEXEL_MM), 3)


def phantom_for_rig(rig: StereoRigParams, distance_mm: float, *, fill: float = 0.9, line_fraction: float = 0.6, **fields: Any) -> PhantomParams:
    """PhantomParams that fit ``rig``'s view at ``distance_mm`` (mm, camera to phantom centre).

    The phantom covers ``fill`` of the left view's width and height (clipped to the 20-300 mm
    allowed), the line is straight along u through the centre, ``line_fraction`` of the phantom's
    width long but short enough that, unrotated, both its ends are seen by both cameras (with a
    10 % margin), and the texels are as fine as :func:`texel_for` says. ``fields`` are any other
    PhantomParams fields (texture, rotation_deg, seed, groove_asymmetry, ...), and override these
    (``line`` may be given in part, e.g. ``line={"bend_mm": 3.0}`` keeps the fitted ends).
    """
    if not 0 < fill <= 1 or not 0 < line_fraction <= 1:
        raise ValueError(f"fill {fill} and line_fraction {line_fraction} must be in (0, 1]")
    view_w, view_h = view_size_mm(rig, distance_mm)
    size = [round(min(max(fill * view_w, 20.0), 300.0), 1), round(min(max(fill * view_h, 20.0), 300.0), 1)]
    half = min(line_fraction * size[0] / 2, 0.9 * stereo_half_width_mm(rig, distance_mm), size[0] / 2 - 1.0)
    half = math.floor(max(half, 2.5) * 10) / 10
    line = {"start_mm": [-half, 0.0], "end_mm": [half, 0.0], **fields.pop("line", {})}
    base = {"size_mm": size, "distance_mm": float(distance_mm), "texel_mm": texel_for(rig, distance_mm), "line": line}
    return PhantomParams(**{**base, **fields})
