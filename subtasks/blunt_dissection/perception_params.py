"""The models of the blunt-dissection perception's params, apart from its algorithms
(:mod:`~spm_builtins.subtasks.blunt_dissection.perception`,
:mod:`~spm_builtins.subtasks.blunt_dissection.pipeline`): ``spm validate`` reads them and imports
none of the image processing."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from spm.model.workflow import NonNegativeFloat, PositiveFloat, StrictModel
from spm.perception.params import StereoParams
from spm_builtins.subtasks.blunt_dissection.uncertainty import ErrorModel

BAND_SUPPORT_PX = 1.5
"""The ROI band reaches this far beyond the cross windows, for the bilinear sampling."""


class DissectionPerceptionParams(StrictModel):
    """Parameters of the dissection-profile finder; defaults from the authors' code where it has them."""

    sample_step_px: PositiveFloat = 1.0
    """Largest spacing of the profile samples along the line (the authors: every pixel column)."""
    cross_half_width_px: int = Field(20, ge=4)
    """Half-length of the window across the line, in 1 px samples; also the ROI band half-width."""
    smoothing_span: int = Field(5, ge=1)
    """Moving-average span (odd, samples) applied to each cross window before the minimum search."""
    min_window_valid_fraction: float = Field(0.5, gt=0, le=1)
    """A cross window with fewer valid samples than this share falls back to the line."""
    endpoint_patch_px: int = Field(3, ge=0)
    """Half-size of the square patch whose median disparity gives the start / end depth."""
    roi_margin_mm: NonNegativeFloat = 15.0
    """The ROI reaches this much nearer to the camera than the nearer of start and end."""
    max_groove_depth_mm: PositiveFloat = 20.0
    """The ROI reaches this much deeper than the deeper of start and end."""
    hampel_window: int = Field(7, ge=3)
    """Hampel window length in profile samples (odd; MATLAB's k = 3 neighbours each side)."""
    hampel_sigmas: PositiveFloat = 3.0
    hampel_floor_px: NonNegativeFloat = 0.25
    """Deviations below this (offset and disparity, px) are never outliers, even where MAD = 0."""
    surface_end_px: int = Field(4, ge=1)
    """Samples at each end of a cross window whose median disparity is the surface there."""
    surface_gap_px: int = Field(8, ge=0)
    """The surface beside the groove is read this far beyond the ends of the cross window (its last
    ``surface_end_px`` samples shifted outwards): a groove widened by the dissections reaches past
    the +-``cross_half_width_px`` window, and the surface read inside it came out 0.35-0.5 mm too
    deep on the phantom (f 1200 px, 350 mm, 8-10 mm wide groove)."""
    group_size: int = Field(30, ge=1)
    """Profile points per target group (the authors' ``groupN``)."""
    recent_excluded: int = Field(3, ge=0)
    """The last picks skipped when choosing the next group (the authors' ``memN``)."""
    target_in_group: Literal["shallowest", "centre"] = "shallowest"
    """Where in the chosen group to aim: its shallowest point (of the groove depth smoothed over
    ``target_smooth`` samples), so that a ridge left between two earlier dissections is taken next;
    or the group's centre (the authors' code)."""
    target_smooth: int = Field(5, ge=1)
    target_fit_half_px: int = Field(15, ge=0)
    """The target's depth comes from a parabola fitted to the candidates' disparity within this many
    samples of it (0: its own sample). Chosen as the shallowest of noisy values, its own sample reads
    too shallow: on the tune textures (f 650/1200 px) the mean depth error of the target was -0.45 mm
    with 0; a parabola over 15 (candidates only) keeps a ridge's shape."""
    target_depth_mm: PositiveFloat = 5.0
    """Groove depth at which the layer counts as exposed there."""
    exposed_fraction: float = Field(0.9, gt=0, le=1)
    """Share of the profile that must reach ``target_depth_mm`` for the exposure to be complete."""
    exposure_margin_mm: NonNegativeFloat = 0.3
    exposure_sigmas: NonNegativeFloat = 2.0
    """A profile point counts as exposed where its measured groove depth exceeds ``target_depth_mm``
    by max(``exposure_margin_mm``, ``exposure_sigmas`` x the measured depth's own noise along the
    profile): a surgeon told "exposed" when it is not is a false success."""
    exposure_history: int = Field(1, ge=1, le=9)
    """The exposure decision reads, at each point along the line, the lower median of the groove
    depth measured there by the last this-many perceptions of the same line (this one included; an
    unmeasured point counts as the shallowest; the earlier profiles are given by the caller,
    ``earlier_depths_mm``). A dissection only deepens the groove, so the earlier readings can only
    delay the decision (the truth there was shallower then, never deeper); one reading that dips onto a wall or jumps too deep no
    longer decides a point. The margin stays that of this perception's own noise. 1 (the
    default): this perception only. Off by default because it did not help on unseen scenarios:
    ``bench/scenario.py --seed 9413`` (with ``try_other_groups``) exposed the target in 32 of 36 at 3
    against 33 of 36 at 1 (the lower median lags a clean reading by about one iteration; one
    scenario that made it at iteration 80 then did not), no false success either way."""
    max_offset_slope: NonNegativeFloat = 1.0
    """Continuity: the profile may drift across the line by this many px per px along (+1 px)."""
    min_confidence: float = Field(0.5, ge=0, le=1)
    """Below this the result is a refusal."""
    min_groove_contrast_px: NonNegativeFloat = 0.1
    """The groove must stand out of the surface by at least this much disparity (median along the
    profile); below it the stereo rig cannot resolve the groove at that depth and the result is a
    refusal. A 2 mm groove is 0.97 px at 350 mm and 0.48 px at 500 mm with f = 1200 px and B = 50 mm;
    SGBM measures about half of it on the phantom (0.50 px at 350 mm)."""
    groove_contrast_sigmas: NonNegativeFloat = 2.0
    """... and by at least this many times the surface noise (the robust spread of the surface
    disparity about a straight line along the profile). Measured on the phantom: textured surfaces
    6-80 x their noise, a repeated checkerboard 2-3 x, plain 1.1 x."""
    curve_degree: int | None = Field(3, ge=0, le=5)
    """Degree of the robust polynomial through the reliable minima that the profile is placed on
    (offset across the line against the position along it); None: the minima themselves."""
    refine_disparity: bool = True
    """Re-match the profile's disparity with patches long along the line (needs the right image)."""
    refine_half_length_px: int = Field(7, ge=2)
    refine_half_width_px: int = Field(1, ge=0)
    refine_search_px: PositiveFloat = 1.0
    refine_step_px: PositiveFloat = 0.25
    """Disparity step of the re-match's search; a parabola through the peak gives the sub-step part."""
    bottom_search_px: int = Field(3, ge=0, le=12)
    """The groove bottom is looked for this far either side of the curve by re-matching there (0: off)."""
    bottom_step_px: int = Field(1, ge=1, le=4)
    """Spacing of the re-matches across the curve."""
    refine_min_score: float = Field(0.8, ge=-1, le=1)
    """A re-match is kept where its peak ZNCC reaches this."""
    target_min_contrast_px: NonNegativeFloat = 0.25
    """A target is placed only where the groove stands out of the surface by at least this much
    disparity: where it does not, "shallow" cannot be told from "not seen" (a blurred photo texture
    at f 650 px put a target on the surface above a 2.9 mm groove)."""
    end_margin_px: NonNegativeFloat = 6.0
    """No target within this distance of a clicked end (the clicks are uncertain by a few px and the
    groove tapers off beyond its true ends)."""
    error_model: ErrorModel = Field(default_factory=ErrorModel)
    max_expected_error_mm: PositiveFloat = 1.5
    """A target whose expected RMS error exceeds this is refused (its hit probability is then below
    0.83). Chosen on the tune split (``bench/accuracy.py --only worlds``: no status-ok target
    beyond 3 mm) and the closed loop (``bench/scenario.py``: at 1.2 mm, 11 of 36 scenarios were
    refused mid-loop as the groove deepened and its bottom lost texture, none of them wrongly)."""
    try_other_groups: bool = True
    """When the target of the chosen group is too uncertain, take the next group in the same ranking
    (least deep first, the recent picks skipped) whose target is not; each target still meets
    ``max_expected_error_mm``. The refusal comes only when no group's target does. False: refuse
    at the first (before: a groove bottom that lost its texture in one group ended the subtask)."""
    texture_gradient_min: PositiveFloat | None = None
    """If set (grey levels per px, 8-bit scale) and the image is given: a texture component, the
    share of the band with a Sobel gradient at least this strong. Off by default."""

    @model_validator(mode="after")
    def _shapes(self) -> DissectionPerceptionParams:
        for name in ("smoothing_span", "hampel_window"):
            if getattr(self, name) % 2 == 0:
                raise ValueError(f"{name} must be odd, got {getattr(self, name)}")
        if 0 < self.bottom_search_px < self.bottom_step_px:
            raise ValueError(f"bottom_search_px {self.bottom_search_px} must be 0 or at least bottom_step_px {self.bottom_step_px}")
        if 2 * self.surface_end_px >= self.cross_half_width_px:
            raise ValueError("surface_end_px must be below half of cross_half_width_px")
        return self


class BluntDissectionPerceptionParams(StrictModel):
    """Stereo matching and profile-finding parameters (``spm locate --params``, the subtask's ``perception``)."""

    stereo: StereoParams = Field(default_factory=StereoParams)
    profile: DissectionPerceptionParams = Field(default_factory=DissectionPerceptionParams)
    roi_only: bool = True
    """Match only the band around the line (the rest of the disparity is NaN); False: the whole image."""
    core_fraction: float = Field(default=0.7, ge=0, lt=1)
    """The surface check leaves out the strip within this share of the cross half-width of the line
    (the groove walls: their shading is texture a plain surface does not have). Measured on the
    phantom, band texture beyond 0.7 x 20 px: plain 0.13-0.17, kraft 0.63, tissue 0.99."""
