"""Line plots drawn with OpenCV into PNG bytes (no matplotlib).

Only numbers are drawn into the image (OpenCV's Hershey fonts are ASCII-only): the title, the axis
names and the legend go into the HTML around it, with the colours :func:`line_plot` returns.
Nulls, NaN and infinities are gaps in a line; a point between two gaps is drawn as a dot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from spm.report.model import number

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f", "#bcbd22"]
FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass
class Plot:
    png: bytes
    legend: list[tuple[str, str]]
    """(series name, CSS colour) in drawing order."""
    width: int
    height: int


def nice_ticks(lo: float, hi: float, target: int = 6, integer: bool = False) -> list[float]:
    """Round tick values (1, 2, 5 x 10^k steps) covering [lo, hi]; whole numbers only if ``integer``."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / max(target - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    if integer:
        step = max(1.0, float(round(step)) if step >= 1 else 1.0)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    v = first
    while v <= hi + step * 1e-9:
        ticks.append(0.0 if abs(v) < step * 1e-9 else v)
        v += step
    return ticks


def tick_label(v: float) -> str:
    return f"{v:.6g}" if abs(v) < 1e5 else f"{v:.2e}"


def _bgr(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    return int(h[4:6], 16), int(h[2:4], 16), int(h[0:2], 16)


def _values(raw) -> np.ndarray:
    out = np.full(len(raw), np.nan)
    for i, v in enumerate(raw):
        f = number(v)
        if f is not None and math.isfinite(f):
            out[i] = f
    return out


def line_plot(series: dict[str, list], x: list | None = None, size: tuple[int, int] = (640, 260), integer_x: bool | None = None) -> Plot | None:
    """The series against ``x`` (default: the sample index). None if there is no finite value.

    ``integer_x`` (default: when every x is a whole number) keeps x ticks on whole numbers."""
    names = [str(n) for n in series]
    ys = [_values(v if isinstance(v, (list, tuple)) else []) for v in series.values()]
    n = max((len(y) for y in ys), default=0)
    xs = _values(x) if x is not None else np.arange(n, dtype=float)
    if n == 0 or not any(np.isfinite(y).any() for y in ys):
        return None
    if len(xs) < n:
        xs = np.concatenate([xs, np.full(n - len(xs), np.nan)])
    w, h = size
    frame = _Frame.inside(_axes(xs, ys, integer_x), w, h)
    img = np.full((h, w, 3), 255, np.uint8)
    _draw_axes(img, frame)
    legend = []
    for i, (name, y) in enumerate(zip(names, ys)):
        colour = PALETTE[i % len(PALETTE)]
        _draw_series(img, frame, xs, y, colour)
        legend.append((name, colour))
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - encoding an 8-bit BGR image does not fail
        return None
    return Plot(buf.tobytes(), legend, w, h)


@dataclass(frozen=True)
class _Axes:
    """The plotted ranges and their ticks (data units)."""

    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float
    xticks: list[float]
    yticks: list[float]


def _axes(xs: np.ndarray, ys: list[np.ndarray], integer_x: bool | None) -> _Axes:
    """Ranges padded around the finite values (y by 5 %) and widened to their round ticks."""
    finite_y = np.concatenate([y[np.isfinite(y)] for y in ys])
    finite_x = xs[np.isfinite(xs)]
    y_lo, y_hi = float(finite_y.min()), float(finite_y.max())
    x_lo, x_hi = (float(finite_x.min()), float(finite_x.max())) if finite_x.size else (0.0, 1.0)
    y_lo, y_hi = _pad(y_lo, y_hi)
    if x_hi <= x_lo:
        x_lo, x_hi = x_lo - 0.5, x_hi + 0.5
    yticks = nice_ticks(y_lo, y_hi, 5)
    y_lo, y_hi = min(y_lo, yticks[0]), max(y_hi, yticks[-1])
    if integer_x is None:
        integer_x = bool(finite_x.size) and bool(np.all(finite_x == np.round(finite_x)))
    return _Axes(x_lo, x_hi, y_lo, y_hi, nice_ticks(x_lo, x_hi, 8, integer=integer_x), yticks)


@dataclass(frozen=True)
class _Frame:
    """The axes' box in a ``w`` x ``h`` image (px: ``left``, ``top``, ``pw`` x ``ph``) and the map of data into it."""

    axes: _Axes
    w: int
    h: int
    left: int
    top: int
    pw: int
    ph: int

    @classmethod
    def inside(cls, axes: _Axes, w: int, h: int) -> _Frame:
        left = 12 + max(cv2.getTextSize(tick_label(t), FONT, 0.4, 1)[0][0] for t in axes.yticks)
        right, top, bottom = 14, 10, 26
        return cls(axes, w, h, left, top, w - left - right, h - top - bottom)

    def px(self, xv: float, yv: float) -> tuple[float, float]:
        a = self.axes
        return (self.left + (xv - a.x_lo) / (a.x_hi - a.x_lo) * self.pw, self.top + (a.y_hi - yv) / (a.y_hi - a.y_lo) * self.ph)


def _draw_axes(img: np.ndarray, f: _Frame) -> None:
    """Grid lines and tick labels, the zero line if zero is inside, the box."""
    a, left, top, pw, ph = f.axes, f.left, f.top, f.pw, f.ph
    grey, dark = (225, 225, 225), (90, 90, 90)
    for t in a.yticks:
        _, yy = f.px(a.x_lo, t)
        yy = int(round(yy))
        cv2.line(img, (left, yy), (left + pw, yy), grey, 1)
        label = tick_label(t)
        tw = cv2.getTextSize(label, FONT, 0.4, 1)[0][0]
        cv2.putText(img, label, (left - 6 - tw, yy + 4), FONT, 0.4, dark, 1, cv2.LINE_AA)
    for t in a.xticks:
        xx, _ = f.px(t, a.y_lo)
        xx = int(round(xx))
        if left <= xx <= left + pw:
            cv2.line(img, (xx, top), (xx, top + ph), grey, 1)
            cv2.line(img, (xx, top + ph), (xx, top + ph + 4), dark, 1)
            label = tick_label(t)
            tw = cv2.getTextSize(label, FONT, 0.4, 1)[0][0]
            cv2.putText(img, label, (min(max(xx - tw // 2, 0), f.w - tw), f.h - 8), FONT, 0.4, dark, 1, cv2.LINE_AA)
    if a.y_lo < 0 < a.y_hi:
        _, y0 = f.px(a.x_lo, 0.0)
        cv2.line(img, (left, int(round(y0))), (left + pw, int(round(y0))), (170, 170, 170), 1)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), dark, 1)


def _draw_series(img: np.ndarray, f: _Frame, xs: np.ndarray, y: np.ndarray, colour: str) -> None:
    """One series: a line through each run of finite points, a dot for a point between two gaps."""
    shift = 4  # sub-pixel precision for anti-aliased lines
    ok = np.isfinite(y) & np.isfinite(xs[: len(y)])
    pts = [_fixed(f.px(xv, yv), shift) if good else None for xv, yv, good in zip(xs[: len(y)], y, ok)]
    run: list[tuple[int, int]] = []
    for j in range(len(y) + 1):
        if j < len(y) and ok[j]:
            point = pts[j]
            assert point is not None
            run.append(point)
            continue
        if len(run) == 1:
            cv2.circle(img, run[0], 3 << shift, _bgr(colour), -1, cv2.LINE_AA, shift)
        elif run:
            cv2.polylines(img, [np.array(run, np.int32)], False, _bgr(colour), 2, cv2.LINE_AA, shift)
        run = []


def _fixed(point: tuple[float, float], shift: int) -> tuple[int, int]:
    return int(round(point[0] * (1 << shift))), int(round(point[1] * (1 << shift)))


def _pad(lo: float, hi: float) -> tuple[float, float]:
    if hi > lo:
        margin = (hi - lo) * 0.05
        return lo - margin, hi + margin
    d = abs(lo) * 0.1 or 1.0
    return lo - d, hi + d
