"""Params of the ``blunt_dissection`` subtask. Defaults: the reference paper and its authors' code
(push 3 mm at 2 mm/s, jaws to 40-50 deg, pull out 6 mm at 5 mm/s, approach 40 mm back along the
tool axis)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from annotated_types import Len
from pydantic import Field, model_validator

from spm.model.workflow import Id, SpeedMmS, StrictModel, components_within, field_error
from spm_builtins.subtasks.blunt_dissection.perception_params import BAND_SUPPORT_PX, BluntDissectionPerceptionParams

if TYPE_CHECKING:
    from spm.model.workflow import CameraConfig

Px = Annotated[list[float], Len(2, 2), components_within(1e5, "no image is that large")]
"""A point in an image, [u, v] px."""
MotionMm = Annotated[float, Field(gt=0, le=1000)]
"""A length of the dissector's motion, mm: positive, at most 1 m (an arm reaches about 240 mm)."""
DEPTH_MM = (1.0, 10_000.0)
"""The depths a camera may see tissue at, mm: 1 mm to 10 m."""


class DissectionLine(StrictModel):
    """The dissection line the surgeon draws, in the left image of the camera (raw pixels)."""

    start_px: Px
    end_px: Px

    @model_validator(mode="after")
    def _distinct(self) -> DissectionLine:
        if self.start_px == self.end_px:
            raise ValueError("start_px and end_px are the same point: a dissection line needs two")
        return self


class BluntDissectionParams(StrictModel):
    line: DissectionLine | Literal["operator"]
    """The line in pixels, or ``operator``: marked by the operator on the console
    (``spm run --console``) on the first frame, then tracked from frame to frame."""
    track_max_jump_px: float = Field(default=25.0, gt=0, le=1000)
    """An operator's line whose end moves more than this between two frames (or whose track is
    lost) is not guessed: the operator marks it again."""
    retractor: Id
    """The retraction subtask that must be holding the top layer (an earlier subtask of the phase)."""
    camera: Id = "stereo"
    approach_offset_mm: MotionMm = 40.0
    """The approach pose lies this far back from the target along the tool axis."""
    penetration_depth_mm: MotionMm = 3.0
    penetration_speed_mm_s: SpeedMmS = 2.0
    jaw_open_deg: float = Field(default=45.0, gt=0, le=80)
    pull_out_mm: MotionMm = 6.0
    pull_out_speed_mm_s: SpeedMmS = 5.0
    speed_mm_s: SpeedMmS = 20.0
    """Speed of the free moves (approach, retreat)."""
    contact_speed_mm_s: SpeedMmS = 5.0
    """Speed of the last approach move, from the approach pose to the tissue."""
    target_depth_mm: float = Field(default=5.0, gt=0, le=100)
    """The target structure counts as exposed where the groove is at least this deep ..."""
    exposed_fraction: float = Field(default=0.9, gt=0, le=1)
    """... along at least this share of the dissection profile."""
    max_iterations: int = Field(default=60, ge=1)
    timeout_s: float = Field(default=1800.0, gt=0, le=86_400)
    """Simulated or robot time; one iteration takes about 20 s with the default speeds."""
    depth_range_mm: Annotated[list[float], Len(2, 2)] = [250.0, 500.0]
    """Nearest and farthest depth the camera may see the tissue at; sets the stereo search range
    (unless perception.stereo.disparity sets min_disparity itself)."""
    perception: BluntDissectionPerceptionParams = Field(default_factory=BluntDissectionPerceptionParams)

    @model_validator(mode="after")
    def _ranges(self) -> BluntDissectionParams:
        lo, hi = self.depth_range_mm
        if not DEPTH_MM[0] <= lo < hi <= DEPTH_MM[1]:
            raise field_error("BluntDissectionParams", [(("depth_range_mm",), f"depth_range_mm {self.depth_range_mm}: need {DEPTH_MM[0]:g} <= near < far <= {DEPTH_MM[1]:g} mm", self.depth_range_mm)])
        return self


def band_reach_px(perception: BluntDissectionPerceptionParams) -> float:
    """How far (px) either side of the line the profile finder reads the image: its cross window
    (``profile.cross_half_width_px``), the surface beyond it (``profile.surface_gap_px``) and the
    support of its bilinear sampling (:func:`~spm_builtins.subtasks.blunt_dissection.perception.locate_dissection`)."""
    return perception.profile.cross_half_width_px + perception.profile.surface_gap_px + BAND_SUPPORT_PX


def line_problems(p: BluntDissectionParams, camera_name: str, camera: CameraConfig) -> list[tuple[str, str]]:
    """``[(param field, message)]``: what makes the dissection line unusable on ``camera``, seen
    before the run. Each end inside the image; the band the profile is read in (the line and
    :func:`band_reach_px` either side of it) inside it too; and, for a rectified pinhole camera
    (no calibration file: its ``focal_px`` and ``baseline_mm`` are the ones the run uses), each
    end far enough from the left border for the right camera to see it from somewhere in
    ``depth_range_mm``, and a stereo search range narrower than the image."""
    if p.line == "operator":  # checked when the operator has marked it (the await_line state)
        return []
    w, h = camera.image_size_px
    ends = {"start_px": np.array(p.line.start_px, float), "end_px": np.array(p.line.end_px, float)}
    out = [
        ("line", f"line.{name} [{u:g}, {v:g}] is outside the {w}x{h} image of camera {camera_name}")
        for name, (u, v) in ends.items()
        if not (0 <= u <= w - 1 and 0 <= v <= h - 1)
    ]
    if out:
        return out
    start, end = ends["start_px"], ends["end_px"]
    along = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-along[1], along[0]])
    reach = band_reach_px(p.perception)
    corners = [a + s * BAND_SUPPORT_PX * along + k * reach * normal for a, s in ((start, -1), (end, 1)) for k in (-1, 1)]
    if not all(0 <= x <= w - 1 and 0 <= y <= h - 1 for x, y in corners):
        out.append(("line", f"the band the profile is read in, {reach:g} px either side of the line (perception.profile.cross_half_width_px "
                            f"+ surface_gap_px + {BAND_SUPPORT_PX:g}), leaves the {w}x{h} image of camera {camera_name}: draw the line farther inside"))
    if camera.calibration is None:
        out += _stereo_problems(p, camera_name, camera)
    return out


def _stereo_problems(p: BluntDissectionParams, camera_name: str, camera: CameraConfig) -> list[tuple[str, str]]:
    """The stereo side of :func:`line_problems` for a rectified pinhole camera: a point at x px in
    the left image is at x - d in the right one, d = f B / Z."""
    w = camera.image_size_px[0]
    f, b = camera.focal_px, camera.baseline_mm
    near, far = p.depth_range_mm
    out = []
    nearest_px = f * b / far  # the least disparity in the range
    for name in ("start_px", "end_px"):
        x = getattr(p.line, name)[0]
        if x < nearest_px:
            out.append(("line", f"line.{name} at x = {x:g} px: even at the far end of depth_range_mm ({far:g} mm) a point there is "
                                f"{nearest_px:.0f} px to the left in the right image of camera {camera_name}, outside it; no depth in the range is seen by both cameras"))
    disparity = p.perception.stereo.disparity
    if "min_disparity" in disparity.model_fields_set:  # the run searches this range as given
        if disparity.min_disparity + disparity.num_disparities > w:
            out.append(("perception", f"perception.stereo.disparity: min_disparity + num_disparities = {disparity.min_disparity + disparity.num_disparities} px "
                                      f"exceeds the {w} px width of the image of camera {camera_name}"))
    else:
        from spm.perception.disparity import disparity_range  # here: validation imports no image processing

        lo, num = disparity_range(f, b, near, far)
        if lo + num > w:
            out.append(("depth_range_mm", f"at the near end of depth_range_mm ({near:g} mm) a point is {f * b / near:.0f} px apart in the two images "
                                          f"of camera {camera_name} (focal_px {f:g}, baseline_mm {b:g}): the search range {lo}..{lo + num} px reaches "
                                          f"beyond the {w} px wide image, where no point is seen by both cameras"))
    return out
