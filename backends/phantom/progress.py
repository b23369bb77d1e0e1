"""The state of the dissection: groove depth d(s) and width w(s) along the line, and how a
dissection changes them.

``s`` is the arc position along the dissection line in mm (0 at ``line.start_mm``, ``length`` at
``line.end_mm``). The profile is sampled every :data:`DS_MM` over ``[-MARGIN_MM, length + MARGIN_MM]``
so that the groove can taper off (and be extended by a dissection) just beyond the line ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spm_builtins.backends.phantom.params import DissectionParams

DS_MM = 0.1
MARGIN_MM = 15.0


@dataclass(frozen=True)
class GrooveProfile:
    """A read-only copy of the true groove along the line (mm)."""

    s_mm: np.ndarray
    depth_mm: np.ndarray
    width_mm: np.ndarray


@dataclass(frozen=True)
class DissectionStep:
    """What one :meth:`GrooveState.dissect` did (mm)."""

    s_mm: float
    """Nearest line position (clipped to the segment): the bump's centre."""
    offset_mm: float
    """Signed lateral distance of the dissection point from the line."""
    span_mm: float
    """FWHM of the bump along the line (the jaw tip separation)."""
    gain: float
    """1 inside the groove's half width, falling off beyond it (a dissection that misses the groove)."""
    depth_before_mm: float
    depth_after_mm: float


def taper(s_mm: np.ndarray, length_mm: float, taper_mm: float) -> np.ndarray:
    """1 on [0, length], falling smoothly (cos^2) to 0 over ``taper_mm`` beyond each end."""
    beyond = np.maximum(np.maximum(-s_mm, s_mm - length_mm), 0.0)
    x = np.clip(beyond / taper_mm, 0.0, 1.0)
    return np.square(np.cos(0.5 * np.pi * x))


class GrooveState:
    """Depth and width of the groove along the line; mutated by :meth:`dissect`."""

    def __init__(self, length_mm: float, depth_mm: float, width_mm: float, dissection: DissectionParams, asymmetry: float = 0.0):
        self.length_mm = float(length_mm)
        self.dissection = dissection
        self.asymmetry = float(asymmetry)
        """Cross-section asymmetry (:func:`spm_builtins.backends.phantom.geometry.cross_section`): the half width
        is ``(1 + a) w / 2`` on the side of positive offsets, ``(1 - a) w / 2`` on the other."""
        n = int(round((self.length_mm + 2 * MARGIN_MM) / DS_MM)) + 1
        self.s_mm = np.linspace(-MARGIN_MM, self.length_mm + MARGIN_MM, n)
        self.depth_mm = depth_mm * taper(self.s_mm, self.length_mm, max(width_mm / 2, 1.0))
        self.width_mm = np.full(n, float(width_mm))
        self.version = 0
        """Incremented by every change, so renderers can cache what depends on the shape."""
        self._on_line = (self.s_mm >= 0) & (self.s_mm <= self.length_mm + 1e-9)

    def depth_at(self, s_mm):
        """True groove depth (mm) at arc positions ``s_mm`` (scalar or array); 0 far beyond the ends."""
        out = np.interp(s_mm, self.s_mm, self.depth_mm, left=0.0, right=0.0)
        return float(out) if np.ndim(out) == 0 else out

    def width_at(self, s_mm):
        """True groove width at the surface (mm) at arc positions ``s_mm``."""
        out = np.interp(s_mm, self.s_mm, self.width_mm)
        return float(out) if np.ndim(out) == 0 else out

    def profile(self, spacing_mm: float = 0.5) -> GrooveProfile:
        """The groove on the line itself, s in [0, length], every ``spacing_mm``."""
        n = max(int(round(self.length_mm / spacing_mm)), 1) + 1
        s = np.linspace(0.0, self.length_mm, n)
        return GrooveProfile(s, np.asarray(self.depth_at(s)), np.asarray(self.width_at(s)))

    def exposure_fraction(self, target_depth_mm: float) -> float:
        """Fraction of the line (s in [0, length]) where the true depth >= ``target_depth_mm``."""
        return float(np.mean(self.depth_mm[self._on_line] >= target_depth_mm))

    def dissect(self, s_mm: float, offset_mm: float, jaw_open_deg: float, jaw_length_mm: float | None = None) -> DissectionStep:
        """One push-open-pull at arc position ``s_mm`` (clipped to the line), ``offset_mm`` off the line.

        Adds a Gaussian bump along s of FWHM = jaw tip separation ``2 L sin(angle / 2)`` (at least
        2 mm): depth += depth_step * bump * gain * (1 - depth / max_depth), width likewise with
        width_step and max_width. ``gain`` is 1 within the groove's half width (on the side of the
        offset, for an asymmetric groove) and falls off as a Gaussian of ``miss_sigma_mm`` beyond it.
        A closed jaw (angle <= 0) does nothing.
        """
        p = self.dissection
        s0 = float(np.clip(s_mm, 0.0, self.length_mm))
        before = self.depth_at(s0)
        length = p.jaw_length_mm if jaw_length_mm is None else jaw_length_mm
        angle = min(max(jaw_open_deg, 0.0), 180.0)
        span = max(2.0 * length * math.sin(math.radians(angle) / 2.0), 2.0)
        half_width = self.width_at(s0) / 2.0 * (1.0 + self.asymmetry * math.copysign(1.0, offset_mm))
        miss = max(abs(offset_mm) - half_width, 0.0)
        gain = math.exp(-0.5 * (miss / p.miss_sigma_mm) ** 2) if angle > 0 else 0.0
        if gain > 0:
            sigma = span / (2.0 * math.sqrt(2.0 * math.log(2.0)))
            bump = gain * np.exp(-0.5 * np.square((self.s_mm - s0) / sigma))
            self.depth_mm = self.depth_mm + p.depth_step_mm * bump * np.clip(1.0 - self.depth_mm / p.max_depth_mm, 0.0, 1.0)
            self.width_mm = self.width_mm + p.width_step_mm * bump * np.clip(1.0 - self.width_mm / p.max_width_mm, 0.0, 1.0)
            self.version += 1
        return DissectionStep(s0, float(offset_mm), span, gain, before, self.depth_at(s0))
