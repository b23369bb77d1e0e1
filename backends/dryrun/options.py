"""Options of the dry-run backend (``setup.backends.dry-run``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import Field, model_validator

from spm.model.workflow import Id, StrictModel, field_error, limits_beyond_hardware, unknown_devices

if TYPE_CHECKING:
    from spm.model.workflow import SetupSpec

CAMERA_FAULTS = frozenset({"camera_no_frame"})
"""The fault kinds that fire on a camera's captures; the others fire on an arm's commands."""


class FaultSpec(StrictModel):
    """One injected fault, triggered on the ``at_command``-th command (1-based) to its device.

    ``move_timeout``: the arm stalls half-way and the move never completes;
    ``arm_fault``: the arm goes to FAULT during the move;
    ``goal_refused``: the arm refuses the goal (as the dVRK does on an IK failure);
    ``camera_no_frame``: the camera returns no frame.
    Commands count ``move_cp`` and ``jaw.move_jp`` for an arm, captures for a camera. Without
    ``arm`` (or ``camera``) the fault fires on the first arm (camera) to reach ``at_command``.
    """

    kind: Literal["move_timeout", "arm_fault", "goal_refused", "camera_no_frame"]
    arm: Id | None = None
    camera: Id | None = None
    at_command: int = Field(default=1, ge=1, le=1_000_000)

    @model_validator(mode="after")
    def _one_kind_of_device(self) -> FaultSpec:
        """An arm fault names no camera and a camera fault no arm: the other would be ignored."""
        wrong = "arm" if self.kind in CAMERA_FAULTS else "camera"
        if getattr(self, wrong) is not None:
            device = "a camera" if wrong == "arm" else "an arm"
            raise field_error("FaultSpec", [((wrong,), f"a {self.kind} fault fires on {device}'s commands; it takes no '{wrong}'", getattr(self, wrong))])
        return self


class DryRunOptions(StrictModel):
    faults: list[FaultSpec] = []
    tracking_noise_mm: float = Field(0.0, ge=0, le=10)
    """Standard deviation of the measured tip position around the commanded one."""
    control_period_s: float = Field(0.001, gt=0, le=1)
    """Simulated time the arm needs to acknowledge a command."""
    scene_distance_mm: float = Field(350.0, ge=10, le=10_000)
    """Distance of the rendered textured plane from the camera."""
    real_time_factor: float = Field(0.0, ge=0, le=1000)
    """Simulated seconds per wall-clock second: 0 as fast as possible (the default), 1 real time,
    10 ten times faster. A surgeon watching the console needs the motions paced."""

    def check_against(self, setup: SetupSpec) -> list[tuple[tuple, str]]:
        """Each fault's arm and camera exist in ``setup``, and each arm's workspace and jaw range fit
        the simulated PSM's joint limits (see :meth:`spm.plan.validate.Validator.against_setup`)."""
        from spm_builtins.backends.dryrun.arm import INSERTION, JAW, PITCH, YAW  # the arm module imports this one

        return unknown_devices(self.faults, setup) + limits_beyond_hardware(setup, "dry-run PSM", YAW, PITCH, INSERTION, JAW)
