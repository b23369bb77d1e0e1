"""Params of the ``blunt_dissection`` subtask. Defaults: the reference paper and its authors' code
(push 3 mm at 2 mm/s, jaws to 40-50 deg, pull out 6 mm at 5 mm/s, approach 40 mm back along the
tool axis)."""

from __future__ import annotations

from typing import Annotated

from annotated_types import Len
from pydantic import Field, model_validator

from spm.models import Id, PositiveFloat, StrictModel
from subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams

Px = Annotated[list[float], Len(2, 2)]


class DissectionLine(StrictModel):
    """The dissection line the surgeon draws, in the left image of the camera (raw pixels)."""

    start_px: Px
    end_px: Px

    @model_validator(mode="after")
    def _distinct(self) -> "DissectionLine":
        if self.start_px == self.end_px:
            raise ValueError("start_px and end_px are the same point: a dissection line needs two")
        return self


class BluntDissectionParams(StrictModel):
    line: DissectionLine
    retractor: Id
    """The retraction subtask that must be holding the top layer (an earlier subtask of the phase)."""
    camera: Id = "stereo"
    approach_offset_mm: PositiveFloat = 40.0
    """The approach pose lies this far back from the target along the tool axis."""
    penetration_depth_mm: PositiveFloat = 3.0
    penetration_speed_mm_s: PositiveFloat = 2.0
    jaw_open_deg: float = Field(default=45.0, gt=0, le=80)
    pull_out_mm: PositiveFloat = 6.0
    pull_out_speed_mm_s: PositiveFloat = 5.0
    speed_mm_s: PositiveFloat = 20.0
    """Speed of the free moves (approach, retreat)."""
    contact_speed_mm_s: PositiveFloat = 5.0
    """Speed of the last approach move, from the approach pose to the tissue."""
    target_depth_mm: PositiveFloat = 5.0
    """The target structure counts as exposed where the groove is at least this deep ..."""
    exposed_fraction: float = Field(default=0.9, gt=0, le=1)
    """... along at least this share of the dissection profile."""
    max_iterations: int = Field(default=60, ge=1)
    timeout_s: PositiveFloat = 1800.0
    """Simulated or robot time; one iteration takes about 20 s with the default speeds."""
    depth_range_mm: Annotated[list[float], Len(2, 2)] = [250.0, 500.0]
    """Nearest and farthest depth the camera may see the tissue at; sets the stereo search range
    (unless perception.stereo.disparity sets min_disparity itself)."""
    perception: BluntDissectionPerceptionParams = Field(default_factory=BluntDissectionPerceptionParams)

    @model_validator(mode="after")
    def _ranges(self) -> "BluntDissectionParams":
        lo, hi = self.depth_range_mm
        if not 0 < lo < hi:
            raise ValueError(f"depth_range_mm {self.depth_range_mm}: need 0 < near < far")
        return self
