"""Options of the dry-run backend (``setup.backends.dry-run``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from spm.models import Id, NonNegativeFloat, PositiveFloat, StrictModel


class FaultSpec(StrictModel):
    """One injected fault, triggered on the ``at_command``-th command (1-based) to its device.

    ``move_timeout``: the arm stalls half-way and the move never completes;
    ``arm_fault``: the arm goes to FAULT during the move;
    ``goal_refused``: the arm refuses the goal (as the dVRK does on an IK failure);
    ``camera_no_frame``: the camera returns no frame.
    Commands count ``move_cp`` and ``jaw.move_jp`` for an arm, captures for a camera.
    """

    kind: Literal["move_timeout", "arm_fault", "goal_refused", "camera_no_frame"]
    arm: Id | None = None
    camera: Id | None = None
    at_command: int = Field(default=1, ge=1)


class DryRunOptions(StrictModel):
    faults: list[FaultSpec] = []
    tracking_noise_mm: NonNegativeFloat = 0.0
    """Standard deviation of the measured tip position around the commanded one."""
    control_period_s: PositiveFloat = 0.001
    """Simulated time the arm needs to acknowledge a command."""
    scene_distance_mm: PositiveFloat = 350.0
    """Distance of the rendered textured plane from the camera."""
