"""The pydantic models of an SPM workflow document (``spm: 1``).

Units are carried by field names (``_mm``, ``_deg``, ``_mm_s``, ``_s``); code converts to SI
(m, rad, s) at the boundary, see the ``*_si`` helpers. Positions are in the arm's base frame, whose
origin is the arm's remote centre of motion (RCM), z pointing away from the patient.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from annotated_types import Len
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

Id = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*$")]
"""Identifier of a procedure, phase, subtask, arm or camera."""

Vec3 = Annotated[list[float], Len(3, 3)]
Range = Annotated[list[float], Len(2, 2)]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]


class StrictModel(BaseModel):
    """Base of every model read from YAML: no unknown keys, no silent type coercion, and no
    ``.nan`` or ``.inf`` (YAML floats) where a number is expected: a position or speed that is not
    finite would pass every comparison with a limit."""

    model_config = ConfigDict(strict=True, extra="forbid", use_attribute_docstrings=True, allow_inf_nan=False)


def _check_range(name: str, r: list[float] | None) -> None:
    if r is not None and r[0] > r[1]:
        raise ValueError(f"{name}: minimum {r[0]} is above maximum {r[1]}")


class WorkspaceLimits(StrictModel):
    """Where the tool tip may go, around the RCM. Defaults: dVRK PSM with a large needle driver."""

    yaw_deg: Range = [-90.98, 90.98]
    pitch_deg: Range = [-53.0, 53.0]
    insertion_mm: Range = [0.0, 240.0]
    box_min_mm: Vec3 | None = None
    box_max_mm: Vec3 | None = None
    wrist_deg: PositiveFloat = 80.0

    @model_validator(mode="after")
    def _ranges(self) -> "WorkspaceLimits":
        _check_range("yaw_deg", self.yaw_deg)
        _check_range("pitch_deg", self.pitch_deg)
        _check_range("insertion_mm", self.insertion_mm)
        if (self.box_min_mm is None) != (self.box_max_mm is None):
            raise ValueError("box_min_mm and box_max_mm go together")
        if self.box_min_mm and any(a > b for a, b in zip(self.box_min_mm, self.box_max_mm or [])):
            raise ValueError("box_min_mm must be below box_max_mm on every axis")
        return self


class SpeedLimits(StrictModel):
    """Upper bounds on commanded speeds."""

    linear_mm_s: PositiveFloat = 50.0
    jaw_deg_s: PositiveFloat = 120.0
    angular_deg_s: PositiveFloat = 45.0
    """How fast the tool's orientation may turn: a move lasts the longer of its distance at its
    speed and its rotation at this rate (so a move that mostly turns the wrist is never a jump)."""


class JawConfig(StrictModel):
    """Jaw angle range; the dVRK large needle driver: -40..80 deg (-0.698..1.396 rad)."""

    min_deg: float = -40.0
    max_deg: float = 80.0
    grasp_deg: float = 0.0

    @model_validator(mode="after")
    def _ranges(self) -> "JawConfig":
        _check_range("jaw", [self.min_deg, self.max_deg])
        return self


class ArmPose(StrictModel):
    """A tip position in the arm's base frame and a jaw angle."""

    position_mm: Vec3
    jaw_deg: float = 0.0


class SafeStop(StrictModel):
    """What the arm does when its subtask faults, times out or fails a check."""

    jaw: Literal["open", "close", "keep"] = "open"
    withdraw_mm: NonNegativeFloat = 0.0
    """First pull back this far along the tool axis (out of tissue), then retreat."""
    retreat: bool = True
    speed_mm_s: PositiveFloat = 10.0
    jaw_open_deg: float = 30.0


class ArmConfig(StrictModel):
    """One PSM-like arm: its tool, limits and safe pose."""

    tool: str = "large_needle_driver"
    jaw: JawConfig | None = Field(default_factory=JawConfig)
    workspace: WorkspaceLimits = Field(default_factory=WorkspaceLimits)
    speed_limits: SpeedLimits = Field(default_factory=SpeedLimits)
    safe_pose: ArmPose = Field(default_factory=lambda: ArmPose(position_mm=[0.0, 0.0, -60.0]))
    safe_stop: SafeStop = Field(default_factory=SafeStop)
    move_timeout_s: PositiveFloat = 30.0


class CameraConfig(StrictModel):
    """A stereo camera. Rectified pinhole model unless a calibration file is given."""

    kind: Literal["stereo"] = "stereo"
    image_size_px: Annotated[list[int], Len(2, 2)] = [640, 480]
    focal_px: PositiveFloat = 800.0
    baseline_mm: PositiveFloat = 5.0
    calibration: str | None = None
    frame_timeout_s: PositiveFloat = 2.0


class RecordSpec(StrictModel):
    """What the run record keeps beyond its events."""

    images: Literal["decisions", "all", "none"] = "decisions"
    """Stereo pairs kept losslessly (PNG) in ``images/``: ``decisions`` those perception decided on
    (what ``spm replay`` re-runs), ``all`` every captured pair, ``none`` none."""


class SetupSpec(StrictModel):
    """The robot side: backend, arms, cameras and backend-specific options."""

    backend: str = "dry-run"
    arms: dict[Id, ArmConfig] = Field(min_length=1)
    cameras: dict[Id, CameraConfig] = {}
    backends: dict[str, dict[str, Any]] = {}
    """Options per backend name, validated by that backend's options model."""
    hand_eye: dict[Id, str] = {}
    """Per arm, a ``handeye.yaml`` (``spm calibrate hand-eye``), relative to the workflow file:
    the camera-to-arm transform. Simulated backends know theirs when none is given."""
    scene: dict[str, Any] = {}
    """The simulated scene (phantom, arm mounts), validated by a simulating backend's scene model."""
    record: RecordSpec = Field(default_factory=RecordSpec)


class SubtaskSpec(StrictModel):
    """One subtask: performed by the surgeon (a hand-over point) or by a robot plugin."""

    id: Id
    name: str | None = None
    description: str | None = None
    performed_by: Literal["surgeon", "robot"] = "robot"
    type: str | None = None
    arm: Id | None = None
    after: list[Id] = Field(default_factory=list)
    params: dict[str, Any] = Field(default_factory=dict)
    """(Empty defaults as factories: pydantic deep-copies a mutable default for every subtask.)"""
    primitives: list[Any] | None = None
    """Each item a one-key mapping ``{primitive name: params}``, checked item by item by the
    validator (which names the primitive), not here."""

    @model_validator(mode="after")
    def _roles(self) -> "SubtaskSpec":
        if self.performed_by == "surgeon":
            extra = [n for n in ("type", "arm", "primitives") if getattr(self, n) is not None]
            if extra or self.params:
                raise ValueError(f"a surgeon subtask is a hand-over point and takes no {', '.join(extra or ['params'])}")
        elif self.type is None:
            raise ValueError("a robot subtask needs a 'type' (a registered subtask plugin)")
        return self


class PhaseSpec(StrictModel):
    id: Id
    name: str | None = None
    description: str | None = None
    subtasks: list[Any] = Field(min_length=1)
    """Each item a :class:`SubtaskSpec` (or a ``use``), validated one by one with its own marks."""


class ProcedureSpec(StrictModel):
    id: Id
    name: str | None = None
    description: str | None = None
    phases: list[Any] = Field(min_length=1)
    """Each item a :class:`PhaseSpec` (or a ``use``), validated one by one with its own marks."""


class DocumentSpec(StrictModel):
    """The top level of a workflow file."""

    spm: Literal[1]
    procedure: dict[str, Any]
    setup: dict[str, Any]


def mm(value_mm: float) -> float:
    """Millimetres to metres."""
    return value_mm / 1000.0


def deg(value_deg: float) -> float:
    """Degrees to radians."""
    return math.radians(value_deg)
