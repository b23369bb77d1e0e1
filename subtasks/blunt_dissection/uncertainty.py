"""How far the target is likely to be from the true groove bottom, and the chance it is within reach.

The expected error combines what the measurement itself shows at the target:

- depth: the spread of the profile disparity about its own running median within the target's group
  (px), turned into mm by the local depth slope of the rig, ``dZ/dd = Z^2 / (f B)``; a rig that sees
  the groove with fewer pixels per mm shows a larger spread and a larger slope;
- in plane: the spread of the reliable cross-window minima about the fitted line curve (px), turned
  into mm by ``Z / f``;
- a floor for what neither shows (the matcher's shared bias, the hand of the click).

``total_mm`` is the root of the weighted sum of squares: an RMS 3-D error. :func:`hit_probability`
reads it as a 2-D Gaussian error (depth and lateral: the distance to a line leaves out the error
along it; a Rayleigh-distributed distance) and gives P(distance <= r).
The weights were fitted on the benchmark's TUNE textures only (``bench/accuracy.py --only worlds
--fit-error-model``), then judged on the held-out ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from spm.model.workflow import StrictModel
from spm_builtins.subtasks.blunt_dissection.signal import rolling_median_sigma


class ErrorModel(StrictModel):
    """Weights of the expected-error model (dimensionless unless named): least squares of the squared
    3-D target error on the terms at unit weight, over the status-ok targets of the TUNE split of
    ``bench/accuracy.py --only worlds --world-seeds 1 --fit-error-model`` (78 targets: depth 2.56,
    lateral 0.0, floor 0.77 mm)."""

    depth_weight: float = Field(2.56, ge=0)
    lateral_weight: float = Field(0.25, ge=0)
    """The fit gave 0 (the line's spread did not predict the error on the tune split); 0.25 keeps a
    grossly scattered line (about 5 mm of spread) from passing on the depth term alone."""
    floor_mm: float = Field(0.77, ge=0)
    match_weight: float = Field(1.0, ge=0)
    """Scale of the re-match's own standard deviation (its formula holds up to a constant)."""
    min_disparity_sigma_px: float = Field(0.03, ge=0)
    """The disparity spread is never taken below this (the refinement's own resolution)."""
    unrefined_floor_mm: float = Field(1.0, ge=0)
    """The floor without the re-match (no right image): SGBM's disparity is smooth and quantised,
    so its spread hides its bias (five tune scenes measured 0.2-1.9 mm, RMS 1.35 mm)."""
    hit_radius_mm: float = Field(2.0, gt=0)
    """``confidence`` is the probability that the target lies within this distance of the true line."""


@dataclass(frozen=True)
class ExpectedError:
    total_mm: float
    depth_mm: float
    lateral_mm: float
    disparity_sigma_px: float
    line_sigma_px: float
    z_mm: float

    def to_json(self) -> dict[str, float | None]:
        return {k: (round(v, 4) if math.isfinite(v) else None) for k, v in self.__dict__.items()}


def expected_target_error(Q: np.ndarray, target_mm: np.ndarray, profile_disparity_px: np.ndarray, group: np.ndarray,
                          line_sigma_px: float, model: ErrorModel, match_sigma_px: np.ndarray | None = None,
                          refined: bool = True) -> ExpectedError:
    """The expected RMS 3-D error (mm) of a target at ``target_mm`` (left camera frame) chosen in the
    profile samples ``group`` = [first, stop); ``Q`` the OpenCV reprojection matrix;
    ``match_sigma_px``: the re-match's own standard deviation per profile sample (px), if any: the
    disparity term is the larger of it (median over the group) and the spread along the line;
    ``refined``: whether the profile was re-matched (else the floor is ``unrefined_floor_mm``)."""
    f, baseline = float(Q[2, 3]), 1.0 / float(Q[3, 2])
    z = float(target_mm[2])
    a, b = int(group[0]), int(group[1])
    med, _ = rolling_median_sigma(profile_disparity_px, 9)
    resid = (profile_disparity_px - med)[a:b]
    resid = resid[np.isfinite(resid)]
    sigma_d = float(1.4826 * np.median(np.abs(resid - np.median(resid)))) if resid.size >= 5 else float("nan")
    if match_sigma_px is not None:
        own = np.asarray(match_sigma_px, float)[a:b]
        own = own[np.isfinite(own)]
        if own.size and math.isfinite(sigma_d):
            sigma_d = max(sigma_d, float(model.match_weight * np.median(own)))
    sigma_d = max(sigma_d, model.min_disparity_sigma_px) if math.isfinite(sigma_d) else sigma_d
    depth = model.depth_weight * sigma_d * z * z / (f * abs(baseline))
    lateral = model.lateral_weight * (line_sigma_px if math.isfinite(line_sigma_px) else 0.0) * z / f
    floor = model.floor_mm if refined else max(model.floor_mm, model.unrefined_floor_mm)
    total = math.sqrt(depth**2 + lateral**2 + floor**2) if math.isfinite(depth) else float("nan")
    return ExpectedError(total, depth, lateral, sigma_d, line_sigma_px, z)


def hit_probability(expected_rms_mm: float, radius_mm: float) -> float:
    """P(distance <= radius) for a 2-D isotropic Gaussian error of RMS ``expected_rms_mm`` (the
    distance to a line leaves out the error along it: depth and lateral remain; Rayleigh,
    ``1 - exp(-r^2 / rms^2)``); 0 if unknown."""
    if not math.isfinite(expected_rms_mm):
        return 0.0
    if expected_rms_mm <= 0:
        return 1.0
    return float(1.0 - math.exp(-((radius_mm / expected_rms_mm) ** 2)))
