"""How an event's images are shown: cropped around a region, with a colour bar.

An event with ``images`` ({caption: path}) may add ``image_views`` ({caption: view}), one view per
image it wants shown other than whole and plain::

    {"region_px": [u0, v0, u1, v1],          # the part that matters, in the image's own pixels
     "colour_bar": {"quantity": "disparity", "unit": "px", "range": [lo, hi], "colormap": "jet",
                    "invalid": "black: no disparity"}}

The report crops the image to the region plus a margin (:func:`crop_box`; the file in the record
stays whole) and draws the colour bar below it (OpenCV's colour map ``colormap`` from ``lo`` at
the left to ``hi`` at the right). Build views with :func:`image_view`::

    ctx.record("perception", images={"disparity": path},
               image_views={"disparity": image_view(around_px=line_points, colour_bar=ColourBar("disparity", "px", lo, hi))})

A view the report cannot use (a malformed region, an unknown colour map) is a warning on the page;
the image is then shown whole and plain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from spm.report.model import number
from spm.report.plot import FONT, nice_ticks, tick_label

MARGIN_FRACTION = 0.3
"""The crop's margin on every side: this fraction of the region's longer side ..."""
MIN_MARGIN_PX = 40
"""... and at least this many pixels (a line one pixel high still shows the tissue around it)."""
BAR_HEIGHT_PX = 16


@dataclass(frozen=True)
class ColourBar:
    """What the colours of a colour-mapped image mean: ``quantity`` in ``unit`` from ``lo`` (the
    colour map's first colour) to ``hi`` (its last), OpenCV colour map ``colormap`` (``"jet"`` is
    ``cv2.COLORMAP_JET``); ``invalid`` says how pixels without a value look."""

    quantity: str
    unit: str
    lo: float
    hi: float
    colormap: str = "jet"
    invalid: str | None = None

    def to_json(self) -> dict:
        out = {"quantity": self.quantity, "unit": self.unit, "range": [float(self.lo), float(self.hi)], "colormap": self.colormap}
        if self.invalid:
            out["invalid"] = self.invalid
        return out


@dataclass(frozen=True)
class View:
    """A parsed ``image_views`` entry."""

    region_px: tuple[float, float, float, float] | None = None
    colour_bar: ColourBar | None = None


def image_view(around_px=None, colour_bar: ColourBar | None = None) -> dict:
    """The ``image_views`` entry (plain JSON) for one image: crop it around the points ``around_px``
    (N x 2, ``[u, v]`` pixels of that image; NaN points ignored; None: whole image) and/or show
    ``colour_bar`` under it."""
    out: dict = {}
    if around_px is not None:
        pts = np.asarray(around_px, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            out["region_px"] = [round(float(lo[0]), 1), round(float(lo[1]), 1), round(float(hi[0]), 1), round(float(hi[1]), 1)]
    if colour_bar is not None:
        out["colour_bar"] = colour_bar.to_json()
    return out


def colormap_code(name: object) -> int | None:
    """OpenCV's code of the colour map called ``name`` (``"jet"``, ``"turbo"``, ...), or None."""
    if not isinstance(name, str) or not name.isidentifier():
        return None
    code = getattr(cv2, "COLORMAP_" + name.upper(), None)
    return code if isinstance(code, int) else None


def parse_view(raw: object) -> tuple[View, list[str]]:
    """The view an event gives for one image, and what in it could not be used."""
    if not isinstance(raw, dict):
        return View(), [f"not a mapping: {raw!r:.80}"]
    problems: list[str] = []
    region = None
    if "region_px" in raw:
        values = raw["region_px"] if isinstance(raw["region_px"], (list, tuple)) else []
        box = [v for v in (number(v) for v in values) if v is not None]
        if len(box) == len(values) == 4 and all(math.isfinite(v) for v in box) and box[2] >= box[0] and box[3] >= box[1]:
            region = (box[0], box[1], box[2], box[3])
        else:
            problems.append(f"region_px must be [u0, v0, u1, v1] with u0 <= u1 and v0 <= v1, got {raw['region_px']!r:.80}")
    bar = None
    if "colour_bar" in raw:
        bar, problem = _parse_bar(raw["colour_bar"])
        if problem:
            problems.append(problem)
    return View(region, bar), problems


def _parse_bar(raw: object) -> tuple[ColourBar | None, str | None]:
    if not isinstance(raw, dict):
        return None, f"colour_bar: not a mapping: {raw!r:.80}"
    rng = raw.get("range")
    if not isinstance(rng, (list, tuple)):
        rng = []
    lo, hi = (number(rng[0]), number(rng[1])) if len(rng) == 2 else (None, None)
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return None, f"colour_bar: range must be [lo, hi] with lo < hi, got {raw.get('range')!r:.80}"
    colormap = raw.get("colormap", "jet")
    if colormap_code(colormap) is None:
        return None, f"colour_bar: {colormap!r:.40} is not an OpenCV colour map (jet, turbo, viridis, ...)"
    invalid = raw.get("invalid")
    return ColourBar(str(raw.get("quantity") or "value"), str(raw.get("unit") or ""), lo, hi, colormap, None if invalid is None else str(invalid)), None


def crop_box(region: tuple[float, float, float, float], width: int, height: int) -> tuple[int, int, int, int] | None:
    """``(u0, v0, u1, v1)``, u1 and v1 exclusive: ``region`` grown by the margin on every side and
    kept inside the ``width`` x ``height`` image; None if the region is outside it or the crop
    would be the whole image anyway."""
    u0, v0, u1, v1 = region
    margin = max(MIN_MARGIN_PX, MARGIN_FRACTION * max(u1 - u0, v1 - v0))
    box = (max(0, math.floor(u0 - margin)), max(0, math.floor(v0 - margin)),
           min(width, math.ceil(u1 + margin) + 1), min(height, math.ceil(v1 + margin) + 1))
    if box[2] <= box[0] or box[3] <= box[1]:
        return None
    if box == (0, 0, width, height):
        return None
    return box


def colour_bar_png(bar: ColourBar, width: int) -> tuple[bytes, int, int]:
    """The bar as a PNG ``width`` wide (the colours from ``lo`` to ``hi``, ticks and their values
    underneath, no text but numbers): (png, width, height)."""
    code = colormap_code(bar.colormap)
    assert code is not None, "parse_view checked the colour map"
    left = right = 14
    span = max(width - left - right, 2)
    gradient = np.linspace(0, 255, span).round().astype(np.uint8)[None, :]
    colours = cv2.applyColorMap(np.repeat(gradient, BAR_HEIGHT_PX, axis=0), code)
    height = BAR_HEIGHT_PX + 22
    img = np.full((height, width, 3), 255, np.uint8)
    img[:BAR_HEIGHT_PX, left : left + span] = colours
    dark = (90, 90, 90)
    cv2.rectangle(img, (left - 1, 0), (left + span, BAR_HEIGHT_PX), dark, 1)
    for t in nice_ticks(bar.lo, bar.hi, max(2, min(8, span // 70))):
        x = int(round(left + (t - bar.lo) / (bar.hi - bar.lo) * (span - 1)))
        cv2.line(img, (x, BAR_HEIGHT_PX), (x, BAR_HEIGHT_PX + 4), dark, 1)
        label = tick_label(t)
        tw = cv2.getTextSize(label, FONT, 0.4, 1)[0][0]
        cv2.putText(img, label, (min(max(x - tw // 2, 0), width - tw), height - 4), FONT, 0.4, dark, 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    assert ok, "encoding an 8-bit BGR image does not fail"
    return buf.tobytes(), width, height
