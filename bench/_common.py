"""Helpers shared by the benchmarks: plain OpenCV SGBM as a baseline, error statistics,
geometry against ground truth, text tables, and charts drawn with OpenCV (no matplotlib).

Units: pixels (px) and millimetres (mm) as in the names; camera frames as in ``spm.perception``
(x right, y down, z forward).
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Iterable, Sequence

import cv2
import numpy as np

# ----------------------------------------------------------------------------- stereo settings


def plain_sgbm(left: np.ndarray, right: np.ndarray, num_disparities: int = 64, min_disparity: int = 0) -> np.ndarray:
    """Bare ``cv2.StereoSGBM`` with OpenCV's sample parameters (blockSize 5, P1 = 8*3*25, P2 = 32*3*25,
    uniqueness 10, speckle 100/2, disp12MaxDiff 1, preFilterCap 63, mode SGBM): float32 disparity,
    NaN where invalid. No padding, no extra checks."""
    gl = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
    gr = right if right.ndim == 2 else cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
    m = cv2.StereoSGBM_create(minDisparity=min_disparity, numDisparities=num_disparities, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                              disp12MaxDiff=1, preFilterCap=63, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                              mode=cv2.STEREO_SGBM_MODE_SGBM)
    raw = m.compute(gl, gr)
    d = raw.astype(np.float32) / 16.0
    d[raw < min_disparity * 16] = np.nan
    return d


# ----------------------------------------------------------------------------- statistics


def abs_stats(err: np.ndarray) -> dict[str, float | int | None]:
    """mean / std / median / p95 of |err| and the mean signed error (bias); None when empty."""
    e = np.asarray(err, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "mean": None, "std": None, "median": None, "p95": None, "bias": None}
    a = np.abs(e)
    return {"n": int(e.size), "mean": float(a.mean()), "std": float(a.std()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "bias": float(e.mean())}


def rounded(obj, digits: int = 4):
    """Nested JSON-safe copy: floats rounded, NaN/inf -> None, numpy scalars and arrays to Python."""
    if isinstance(obj, dict):
        return {str(k): rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return rounded(obj.tolist(), digits)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return round(f, digits) if math.isfinite(f) else None
    return obj


# ----------------------------------------------------------------------------- geometry


def point_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each of N points (N x D) to the polyline (M x D, segments between consecutive rows)."""
    p = np.asarray(points, float)[:, None, :]
    a, b = np.asarray(polyline, float)[:-1][None], np.asarray(polyline, float)[1:][None]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.sqrt(((p - closest) ** 2).sum(-1)).min(axis=1)


def band_mask(shape: tuple[int, int], start: np.ndarray, end: np.ndarray, half_width_px: float) -> np.ndarray:
    """Bool mask of the pixels within ``half_width_px`` of the segment start-end."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w]
    pts = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    return (point_to_polyline(pts, np.stack([start, end])) <= half_width_px).reshape(h, w)


# ----------------------------------------------------------------------------- tables


def table(title: str, columns: Sequence[str], rows: Iterable[Sequence], out=None, digits: int = 3) -> None:
    """A plain text table (right-aligned numbers) on ``out`` (default: the current sys.stderr)."""
    out = out or sys.stderr
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return "nan" if not math.isfinite(v) else (f"{v:.{digits}f}" if abs(v) < 100 else f"{v:.1f}")
        return str(v)

    body = [[fmt(v) for v in r] for r in rows]
    widths = [max(len(c), *(len(r[i]) for r in body)) if body else len(c) for i, c in enumerate(columns)]
    print(f"\n{title}", file=out)
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths)), file=out)
    print("  ".join("-" * w for w in widths), file=out)
    for r in body:
        print("  ".join(v.rjust(w) for v, w in zip(r, widths)), file=out)


# ----------------------------------------------------------------------------- drawing

WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (170, 170, 170)
PALETTE = [(200, 90, 30), (40, 140, 230), (60, 170, 60), (40, 40, 200), (160, 60, 160), (0, 160, 200), (120, 120, 120)]
"""BGR: blue, orange, green, red, purple, olive, grey."""
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def put_text(img, text, org, scale=0.45, colour=BLACK, thickness=1, outline=None) -> None:
    org = (int(org[0]), int(org[1]))
    if outline is not None:
        cv2.putText(img, text, org, _FONT, scale, outline, thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    span = max(hi - lo, 1e-9)
    raw = span / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw), default=10 * mag)
    return np.arange(math.ceil(lo / step) * step, hi + 1e-9 * span, step)


class Chart:
    """A minimal x-y chart on a white canvas: axes with ticks, lines, markers, error bars, legend."""

    def __init__(self, size=(560, 400), xlim=(0, 1), ylim=(0, 1), title="", xlabel="", ylabel="", margins=(62, 20, 36, 46)):
        self.w, self.h = size
        self.img = np.full((self.h, self.w, 3), 255, np.uint8)
        self.left, self.right, self.top, self.bottom = margins
        self.xlim, self.ylim = (float(xlim[0]), float(xlim[1])), (float(ylim[0]), float(ylim[1]))
        self.legend: list[tuple[str, tuple, str]] = []
        x0, y0, x1, y1 = self.left, self.top, self.w - self.right, self.h - self.bottom
        for t in _nice_ticks(*self.xlim):
            x = self.px(t, self.ylim[0])[0]
            cv2.line(self.img, (x, y0), (x, y1), (235, 235, 235), 1)
            cv2.line(self.img, (x, y1), (x, y1 + 4), BLACK, 1)
            put_text(self.img, f"{t:g}", (x - 4 * len(f"{t:g}"), y1 + 17), 0.4)
        for t in _nice_ticks(*self.ylim):
            y = self.px(self.xlim[0], t)[1]
            cv2.line(self.img, (x0, y), (x1, y), (235, 235, 235), 1)
            cv2.line(self.img, (x0 - 4, y), (x0, y), BLACK, 1)
            put_text(self.img, f"{t:g}", (x0 - 8 - 8 * len(f"{t:g}"), y + 4), 0.4)
        cv2.rectangle(self.img, (x0, y0), (x1, y1), BLACK, 1)
        put_text(self.img, title, (x0, y0 - 8), 0.5, thickness=1)
        put_text(self.img, xlabel, ((x0 + x1) // 2 - 4 * len(xlabel), self.h - 8), 0.45)
        if ylabel:
            tmp = np.full((22, 8 * len(ylabel) + 10, 3), 255, np.uint8)
            put_text(tmp, ylabel, (2, 16), 0.45)
            rot = cv2.rotate(tmp, cv2.ROTATE_90_COUNTERCLOCKWISE)
            yy = max((y0 + y1) // 2 - rot.shape[0] // 2, 0)
            hh = min(rot.shape[0], self.h - yy)
            self.img[yy:yy + hh, 0:rot.shape[1]] = rot[:hh]

    def px(self, x: float, y: float) -> tuple[int, int]:
        x0, y0, x1, y1 = self.left, self.top, self.w - self.right, self.h - self.bottom
        fx = (x - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (y - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return int(round(x0 + fx * (x1 - x0))), int(round(y1 - fy * (y1 - y0)))

    def _clip(self, y: float) -> float:
        return min(max(y, self.ylim[0]), self.ylim[1])

    def line(self, xs, ys, colour, label=None, marker="o", thickness=2, dashed=False) -> None:
        pts = [(x, y) for x, y in zip(xs, ys) if y is not None and np.isfinite(y)]
        pix = [self.px(x, self._clip(y)) for x, y in pts]
        for a, b in itertools.pairwise(pix):
            if dashed:
                n = max(int(math.hypot(b[0] - a[0], b[1] - a[1]) // 8), 1)
                for k in range(0, n, 2):
                    p = (int(a[0] + (b[0] - a[0]) * k / n), int(a[1] + (b[1] - a[1]) * k / n))
                    q = (int(a[0] + (b[0] - a[0]) * min(k + 1, n) / n), int(a[1] + (b[1] - a[1]) * min(k + 1, n) / n))
                    cv2.line(self.img, p, q, colour, thickness, cv2.LINE_AA)
            else:
                cv2.line(self.img, a, b, colour, thickness, cv2.LINE_AA)
        for p in pix:
            self.marker(p, colour, marker)
        if label:
            self.legend.append((label, colour, marker))

    def marker(self, p, colour, marker="o", size=4) -> None:
        if marker == "o":
            cv2.circle(self.img, p, size, colour, -1, cv2.LINE_AA)
        elif marker == "s":
            cv2.rectangle(self.img, (p[0] - size, p[1] - size), (p[0] + size, p[1] + size), colour, -1)
        elif marker == "x":
            cv2.line(self.img, (p[0] - size, p[1] - size), (p[0] + size, p[1] + size), colour, 2, cv2.LINE_AA)
            cv2.line(self.img, (p[0] - size, p[1] + size), (p[0] + size, p[1] - size), colour, 2, cv2.LINE_AA)
        elif marker == "*":
            cv2.drawMarker(self.img, p, colour, cv2.MARKER_STAR, 2 * size + 6, 2, cv2.LINE_AA)
        elif marker == "d":
            cv2.drawMarker(self.img, p, colour, cv2.MARKER_DIAMOND, 2 * size + 4, 2, cv2.LINE_AA)

    def errorbars(self, xs, ys, errs, colour) -> None:
        for x, y, e in zip(xs, ys, errs):
            if y is None or e is None or not (np.isfinite(y) and np.isfinite(e)):
                continue
            a, b = self.px(x, self._clip(y - e)), self.px(x, self._clip(y + e))
            cv2.line(self.img, a, b, colour, 1, cv2.LINE_AA)
            cv2.line(self.img, (a[0] - 4, a[1]), (a[0] + 4, a[1]), colour, 1)
            cv2.line(self.img, (b[0] - 4, b[1]), (b[0] + 4, b[1]), colour, 1)

    def scatter(self, xs, ys, colour, label=None, marker="o", size=3) -> None:
        for x, y in zip(xs, ys):
            if np.isfinite(x) and np.isfinite(y):
                self.marker(self.px(x, self._clip(y)), colour, marker, size)
        if label:
            self.legend.append((label, colour, marker))

    def hline(self, y, colour=GREY, label=None, dashed=True) -> None:
        self.line([self.xlim[0], self.xlim[1]], [y, y], colour, label, marker="", thickness=1, dashed=dashed)

    def circle(self, cx, cy, r, colour=GREY, label=None) -> None:
        c = self.px(cx, cy)
        rx = abs(self.px(cx + r, cy)[0] - c[0])
        ry = abs(self.px(cx, cy + r)[1] - c[1])
        cv2.ellipse(self.img, c, (rx, ry), 0, 0, 360, colour, 1, cv2.LINE_AA)
        if label:
            self.legend.append((label, colour, ""))

    def bars(self, xs, ys, colour, width=0.6, colours=None) -> None:
        for i, (x, y) in enumerate(zip(xs, ys)):
            if y is None or not np.isfinite(y):
                continue
            a, b = self.px(x - width / 2, self.ylim[0]), self.px(x + width / 2, self._clip(y))
            cv2.rectangle(self.img, (a[0], b[1]), (b[0], a[1]), colours[i] if colours else colour, -1)

    def render(self, legend_at: str = "tr") -> np.ndarray:
        if self.legend:
            rows = len(self.legend)
            wmax = max(len(t) for t, _, _ in self.legend) * 7 + 34
            x0 = self.w - self.right - wmax - 6 if legend_at.endswith("r") else self.left + 6
            y0 = self.top + 6 if legend_at.startswith("t") else self.h - self.bottom - 18 * rows - 8
            cv2.rectangle(self.img, (x0, y0), (x0 + wmax, y0 + 18 * rows + 4), WHITE, -1)
            cv2.rectangle(self.img, (x0, y0), (x0 + wmax, y0 + 18 * rows + 4), GREY, 1)
            for i, (text, colour, marker) in enumerate(self.legend):
                y = y0 + 13 + 18 * i
                cv2.line(self.img, (x0 + 5, y - 4), (x0 + 23, y - 4), colour, 2, cv2.LINE_AA)
                if marker:
                    self.marker((x0 + 14, y - 4), colour, marker, 3)
                put_text(self.img, text, (x0 + 28, y), 0.4)
        return self.img


def caption(img: np.ndarray, lines: Sequence[str], colour=WHITE) -> np.ndarray:
    out = img.copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for i, t in enumerate(lines):
        put_text(out, t, (6, 18 + 17 * i), 0.5, colour, 1, outline=BLACK)
    return out


def montage(tiles: Sequence[np.ndarray], cols: int, tile_size: tuple[int, int] | None = None, gap: int = 4) -> np.ndarray:
    """Tiles (BGR) on a grid, each resized to ``tile_size`` (w, h; default the first tile's)."""
    tw, th = tile_size or (tiles[0].shape[1], tiles[0].shape[0])
    rows = -(-len(tiles) // cols)
    out = np.full((rows * th + (rows + 1) * gap, cols * tw + (cols + 1) * gap, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        t = t if t.ndim == 3 else cv2.cvtColor(t, cv2.COLOR_GRAY2BGR)
        if (t.shape[1], t.shape[0]) != (tw, th):
            t = cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA)
        r, c = divmod(i, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        out[y:y + th, x:x + tw] = t
    return out


def colour_map(values: np.ndarray, lo: float, hi: float, invalid=(40, 40, 40), cmap=cv2.COLORMAP_TURBO) -> np.ndarray:
    """BGR image of ``values`` scaled from [lo, hi]; NaN drawn in ``invalid``."""
    v = np.asarray(values, np.float32)
    scaled = np.clip((np.nan_to_num(v, nan=lo) - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    out = cv2.applyColorMap(scaled, cmap)
    out[~np.isfinite(v)] = invalid
    return out


def colour_bar(height: int, lo: float, hi: float, unit: str, cmap=cv2.COLORMAP_TURBO, width: int = 70) -> np.ndarray:
    bar = np.full((height, width, 3), 255, np.uint8)
    top, bottom = 24, height - 10
    grad = np.linspace(255, 0, bottom - top).astype(np.uint8)[:, None].repeat(14, 1)
    bar[top:bottom, 4:18] = cv2.applyColorMap(grad, cmap)
    for f in (0.0, 0.5, 1.0):
        y = int(top + (1 - f) * (bottom - top - 1))
        put_text(bar, f"{lo + f * (hi - lo):.3g}", (21, y + 4), 0.38)
    put_text(bar, unit, (2, 14), 0.38)
    return bar
