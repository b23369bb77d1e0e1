"""Options of the PyBullet backend (``setup.backends.pybullet``). Units in the names; SI inside."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import Field, model_validator

from spm.model.workflow import Id, NonNegativeFloat, PositiveFloat, StrictModel, field_error, limits_beyond_hardware, unknown_devices
from spm_builtins.backends.phantom.params import Vec2

if TYPE_CHECKING:
    from spm.model.workflow import SetupSpec


class PyBulletFault(StrictModel):
    """One injected fault.

    ``joint_limit``: during the ``at_command``-th command to ``arm``, the hardware limit of ``joint``
    closes in to where the joint is (a mechanical stop): the joint stalls there mid-move, which the
    arm detects from its measured joints. ``grip_loss``: at ``at_s`` (simulated s) the grip of
    ``arm``'s jaws weakens to ``grip_force_n``, so the tissue's pull tears the grasp open.
    ``camera_no_frame``: the ``at_command``-th capture of ``camera`` returns no frame.
    """

    kind: Literal["joint_limit", "grip_loss", "camera_no_frame"]
    arm: Id | None = None
    camera: Id | None = None
    joint: Literal["outer_yaw", "outer_pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw"] = "outer_pitch"
    at_command: int = Field(default=1, ge=1, le=1_000_000)
    at_s: float = Field(0.0, ge=0, le=86_400)
    grip_force_n: float = Field(0.05, ge=0, le=100)

    @model_validator(mode="after")
    def _one_kind_of_device(self) -> PyBulletFault:
        """A camera fault names no arm, an arm's fault no camera: the other would be ignored."""
        wrong = "arm" if self.kind == "camera_no_frame" else "camera"
        if getattr(self, wrong) is not None:
            device = "a camera" if wrong == "arm" else "an arm"
            raise field_error("PyBulletFault", [((wrong,), f"a {self.kind} fault acts on {device}; it takes no '{wrong}'", getattr(self, wrong))])
        return self


class TissueOptions(StrictModel):
    """The physical phantom: the connective layer's elements and fibres, the top layer's pull."""

    element_length_mm: float = Field(1.0, ge=0.5, le=5)
    """Length of one connective element along the dissection line."""
    layer_mm: float = Field(1.0, ge=0.25, le=4)
    """Thickness of one connective layer (depth)."""
    fibre_strength_n: PositiveFloat = 0.3
    """Force a fibre (the constraint holding one element) resists before it yields."""
    fibre_break_mm: PositiveFloat = 0.4
    """Stretch of a fibre beyond which it breaks (the element is torn out)."""
    cohesion_strength_n: PositiveFloat = 0.6
    """Force the fibres joining neighbouring elements along the line transmit before they yield:
    an element pushed out drags its neighbours, so the tear spreads a little beyond the jaw tips."""
    cohesion_break_mm: PositiveFloat = 0.6
    """Relative displacement of two neighbours beyond which the fibre joining them breaks."""
    groove_surface_width_mm: float = Field(6.0, gt=0, le=40)
    groove_bottom_width_mm: float = Field(2.0, gt=0, le=40)
    top_layer_uv_mm: Vec2 = [-10.0, -15.0]
    """Where the top layer's flap lies on the phantom (plane mm): where ``lib/calot.yaml``'s
    retraction grasps it with psm2 at its default mount."""
    tension_n: PositiveFloat = 1.5
    """The top layer's elastic pull back towards its rest place: the counter-traction the retractor holds."""
    grip_force_n: PositiveFloat = 4.0
    """Force the retractor's closed jaws hold the top layer with before it slips."""
    grasp_reach_mm: PositiveFloat = 4.0
    """Closing the jaws grasps the top layer when the tool tip is this close to its grasp point."""
    slip_mm: PositiveFloat = 2.0
    """The grasp is lost once the top layer has slipped this far from the jaws."""


class PyBulletOptions(StrictModel):
    gui: bool = False
    """Open PyBullet's window (needs a display); ``spm run --gui`` sets it."""
    physics_hz: float = Field(120.0, ge=60, le=1000)
    """Physics and control rate (steps per simulated second)."""
    joint_force_n: PositiveFloat = 20.0
    """Force limit of the insertion joint's position controller."""
    joint_torque_nm: PositiveFloat = 5.0
    """Torque limit of the revolute joints' position controllers."""
    jaw_torque_nm: PositiveFloat = 0.2
    settle_tolerance_mm: PositiveFloat = 0.02
    """A move is complete once the commanded trajectory has ended and the measured tip is this close."""
    settle_max_s: PositiveFloat = 0.3
    """...or this long after the trajectory ended (the remaining tracking error is in the record)."""
    noise_sigma: NonNegativeFloat = 1.0
    """Sensor noise of the rendered images (grey levels)."""
    renderer: Literal["tiny", "opengl"] = "tiny"
    """TinyRenderer (headless, default) or the OpenGL renderer of the GUI window."""
    tissue: TissueOptions = Field(default_factory=TissueOptions)
    faults: list[PyBulletFault] = []

    def check_against(self, setup: SetupSpec) -> list[tuple[tuple, str]]:
        """Each fault's arm and camera exist in ``setup``, and each arm's workspace and jaw range fit
        the simulated PSM's joint limits (see :meth:`spm.plan.validate.Validator.against_setup`)."""
        from spm_builtins.backends.psm_kinematics import LIMITS

        return unknown_devices(self.faults, setup) + limits_beyond_hardware(setup, "PyBullet PSM", LIMITS["yaw"], LIMITS["pitch"], LIMITS["insertion"], LIMITS["jaw"])
