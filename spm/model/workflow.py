"""The pydantic models of an SPM workflow document (``spm: 1``).

Units are carried by field names (``_mm``, ``_deg``, ``_mm_s``, ``_s``); code converts to SI
(m, rad, s) at the boundary, see the ``*_si`` helpers. Positions are in the arm's base frame, whose
origin is the arm's remote centre of motion (RCM), z pointing away from the patient.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from annotated_types import Len
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from spm.diagnostics import did_you_mean
from spm.model.field_docs import describe_fields

Id = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*$")]
"""Identifier of a procedure, phase, subtask, arm or camera."""

MAX_COORDINATE = 1e6
"""The largest magnitude of a vector's component (1 km in mm): far beyond any place an arm, a
camera or tissue can be, and small enough that sums of squares never overflow (a component of
1e308 passes ``allow_inf_nan`` but squares to infinity and divides by zero downstream)."""



def components_within(limit: float, why: str) -> AfterValidator:
    """A validator of a list of numbers: each within [-limit, limit], else an error at the
    component that is not, saying ``why`` no such value makes sense. (A validator rather than a
    bound on each item keeps ``spm describe`` showing ``[number, number, number]``.)"""

    def check(values: list[float]) -> list[float]:
        bad = [(i, v) for i, v in enumerate(values) if not -limit <= v <= limit]
        if bad:
            raise field_error("components", [((i,), f"{v:g} is beyond {limit:g} in magnitude: {why}", v) for i, v in bad])
        return values

    return AfterValidator(check)


Vec3 = Annotated[list[float], Len(3, 3), components_within(MAX_COORDINATE, "no position, offset or axis is that long (1 km in mm)")]
"""Three numbers: a position or offset in mm, or a direction; each within :data:`MAX_COORDINATE`."""
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
AngleDeg = Annotated[float, Field(ge=-180, le=180)]
"""An angle in degrees, in [-180, 180]."""
AngleRangeDeg = Annotated[list[AngleDeg], Len(2, 2)]
LengthMm = Annotated[float, Field(ge=0, le=1000)]
"""A length of an arm's motion in mm, in [0, 1000] (a PSM's insertion is about 240 mm)."""
SpeedMmS = Annotated[float, Field(gt=0, le=1000)]
"""A linear speed in mm/s, in (0, 1000] (a surgical arm moves at tens of mm/s)."""
RateDegS = Annotated[float, Field(gt=0, le=3600)]
"""An angular speed in deg/s, in (0, 3600]."""
DurationS = Annotated[float, Field(gt=0, le=3600)]
"""A time limit in s, in (0, 3600]: a limit of days never fires and only hides a stall."""
IMAGE_SIDE_PX = (16, 8192)
"""The smallest and largest side of a camera image, in pixels."""
ImageSizePx = Annotated[list[Annotated[int, Field(ge=IMAGE_SIDE_PX[0], le=IMAGE_SIDE_PX[1])]], Len(2, 2)]
"""Width and height of an image, each in [16, 8192] px."""
FIELD_OF_VIEW_DEG = (1.0, 170.0)
"""The plausible horizontal field of view of a pinhole camera, in degrees."""
BASELINE_MM = (0.1, 1000.0)
"""The plausible baseline of a stereo camera, in mm (a stereo laparoscope: 4-5 mm; the paper's rig: 50 mm)."""


def field_error(title: str, problems: list[tuple[tuple[str | int, ...], str, Any]]) -> ValidationError:
    """A :class:`~pydantic.ValidationError` with one error per ``(loc, message, value)``, for a
    model validator to raise: pydantic puts the model's own place in front of each ``loc``, so the
    error points at the field at fault rather than at the whole mapping."""
    return ValidationError.from_exception_data(
        title, [InitErrorDetails(type=PydanticCustomError("value_error", message), loc=loc, input=value) for loc, message, value in problems]
    )


def field_of_view_deg(width_px: float, focal_px: float) -> float:
    """Horizontal field of view, deg, of a pinhole ``width_px`` wide with focal length ``focal_px``."""
    return math.degrees(2.0 * math.atan(width_px / (2.0 * focal_px)))


def field_of_view_problem(width_px: float, focal_px: float) -> str | None:
    """Why a pinhole camera ``width_px`` wide with focal length ``focal_px`` (> 0, px) is
    implausible: a horizontal field of view, 2 atan(w / 2 f), outside :data:`FIELD_OF_VIEW_DEG`
    (None: it is plausible). The workflow's camera model and calibration files share it."""
    fov = field_of_view_deg(width_px, focal_px)
    lo, hi = FIELD_OF_VIEW_DEG
    if not lo <= fov <= hi:
        return f"focal_px {focal_px:g} with a {width_px:g} px wide image is a field of view of {fov:.3g} deg; a camera's is between {lo:g} and {hi:g} deg"
    return None


class StrictModel(BaseModel):
    """Base of every model read from YAML: no unknown keys, no silent type coercion, and no
    ``.nan`` or ``.inf`` (YAML floats) where a number is expected: a position or speed that is not
    finite would pass every comparison with a limit.

    Each model's validator is built when it is first used (``defer_build``): ``spm validate``
    imports every plugin, and builds only the models of what the workflow names."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, json_schema_extra=describe_fields, defer_build=True)  # field docs: see spm.model.field_docs


def _check_range(name: str, r: list[float] | None) -> None:
    if r is not None and r[0] > r[1]:
        raise ValueError(f"{name}: minimum {r[0]} is above maximum {r[1]}")


class WorkspaceLimits(StrictModel):
    """Where the tool tip may go, around the RCM. Defaults: dVRK PSM with a large needle driver."""

    yaw_deg: AngleRangeDeg = [-90.98, 90.98]
    pitch_deg: AngleRangeDeg = [-53.0, 53.0]
    insertion_mm: Annotated[list[LengthMm], Len(2, 2)] = [0.0, 240.0]
    box_min_mm: Vec3 | None = None
    box_max_mm: Vec3 | None = None
    wrist_deg: float = Field(80.0, gt=0, le=180)

    @model_validator(mode="after")
    def _ranges(self) -> WorkspaceLimits:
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

    linear_mm_s: SpeedMmS = 50.0
    jaw_deg_s: RateDegS = 120.0
    angular_deg_s: RateDegS = 45.0
    """How fast the tool's orientation may turn: a move lasts the longer of its distance at its
    speed and its rotation at this rate (so a move that mostly turns the wrist is never a jump)."""


class JawConfig(StrictModel):
    """Jaw angle range; the dVRK large needle driver: -40..80 deg (-0.698..1.396 rad)."""

    min_deg: AngleDeg = -40.0
    max_deg: AngleDeg = 80.0
    grasp_deg: AngleDeg = 0.0
    """The angle a grasp closes the jaws to (and a safe stop with ``jaw: close``)."""

    @model_validator(mode="after")
    def _ranges(self) -> JawConfig:
        _check_range("jaw", [self.min_deg, self.max_deg])
        if not self.min_deg <= self.grasp_deg <= self.max_deg:
            raise field_error("JawConfig", [(("grasp_deg",), f"grasp_deg {self.grasp_deg:g} is outside the jaw's range [{self.min_deg:g}, {self.max_deg:g}] deg", self.grasp_deg)])
        return self

    def outside(self, angle_deg: float) -> bool:
        """True if ``angle_deg`` is outside [min_deg, max_deg]."""
        return not self.min_deg <= angle_deg <= self.max_deg


class ArmPose(StrictModel):
    """A tip position in the arm's base frame and a jaw angle."""

    position_mm: Vec3
    jaw_deg: AngleDeg = 0.0


class SafeStop(StrictModel):
    """What the arm does when its subtask faults, times out or fails a check."""

    jaw: Literal["open", "close", "keep"] = "open"
    """``open``: to ``jaw_open_deg`` (letting go of what it holds); ``close``: to the jaw's
    ``grasp_deg``; ``keep``: as it is."""
    withdraw_mm: LengthMm = 0.0
    """First pull back this far along the tool axis (out of tissue), then retreat."""
    retreat: bool = True
    speed_mm_s: SpeedMmS = 10.0
    jaw_open_deg: float = 30.0
    """Within the arm's jaw range: ``spm validate`` plans the safe stop and checks its jaw move
    against the arm's limits (:func:`spm.plan.motion.safe_stop_plan`)."""


class ArmConfig(StrictModel):
    """One PSM-like arm: its tool, limits and safe pose."""

    tool: str = "large_needle_driver"
    jaw: JawConfig | None = Field(default_factory=JawConfig)
    workspace: WorkspaceLimits = Field(default_factory=WorkspaceLimits)
    speed_limits: SpeedLimits = Field(default_factory=SpeedLimits)
    safe_pose: ArmPose = Field(default_factory=lambda: ArmPose(position_mm=[0.0, 0.0, -60.0]))
    safe_stop: SafeStop = Field(default_factory=SafeStop)
    move_timeout_s: DurationS = 30.0

    @model_validator(mode="after")
    def _jaw_angles(self) -> ArmConfig:
        """The safe pose's jaw angle is one the jaw can take (the safe stop's own angles are
        checked with its plan, see :func:`spm.plan.motion.safe_stop_plan`)."""
        if self.jaw is not None and self.jaw.outside(self.safe_pose.jaw_deg):
            raise field_error(
                "ArmConfig",
                [(("safe_pose", "jaw_deg"), f"safe_pose.jaw_deg {self.safe_pose.jaw_deg:g} is outside the jaw's range [{self.jaw.min_deg:g}, {self.jaw.max_deg:g}] deg", self.safe_pose.jaw_deg)],
            )
        return self


class CameraConfig(StrictModel):
    """A stereo camera. Rectified pinhole model unless a calibration file is given."""

    kind: Literal["stereo"] = "stereo"
    image_size_px: ImageSizePx = [640, 480]
    """Width and height, each in [16, 8192] px."""
    focal_px: PositiveFloat = 800.0
    """With the image width, a horizontal field of view between 1 and 170 deg."""
    baseline_mm: float = Field(5.0, ge=BASELINE_MM[0], le=BASELINE_MM[1])
    calibration: str | None = None
    frame_timeout_s: DurationS = 2.0

    @model_validator(mode="after")
    def _plausible(self) -> CameraConfig:
        problem = field_of_view_problem(self.image_size_px[0], self.focal_px)
        if problem:
            raise field_error("CameraConfig", [(("focal_px",), problem, self.focal_px)])
        return self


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
    def _roles(self) -> SubtaskSpec:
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


def unknown_devices(items: list[Any], setup: SetupSpec, path: str = "faults") -> list[tuple[tuple, str]]:
    """``[(loc, message)]`` for each of ``items`` (injected faults, say) whose ``arm`` or ``camera``
    is not one of ``setup``'s: what names a device the run does not have never acts. For a
    backend's ``check_against(setup)`` (see :meth:`spm.plan.validate.Validator.against_setup`)."""
    out = []
    for i, item in enumerate(items):
        for field, known in (("arm", setup.arms), ("camera", setup.cameras)):
            name = getattr(item, field, None)
            if name is not None and name not in known:
                out.append(((path, i, field), f"unknown {field} '{name}'{did_you_mean(name, known)}: it is not in setup.{field}s, so this never fires"))
    return out


def limits_beyond_hardware(setup: SetupSpec, hardware: str, yaw_rad: tuple[float, float], pitch_rad: tuple[float, float],
                           insertion_m: tuple[float, float], jaw_rad: tuple[float, float] | None) -> list[tuple[tuple, str]]:
    """``[(loc from the document's root, message)]`` for each arm of ``setup`` whose configured
    workspace (yaw, pitch, insertion) or jaw range reaches beyond what the ``hardware`` can do (its
    joint limits, SI, allowed 5e-4 beyond them: they are written to 3 decimals, -0.698 rad for the
    -40 deg of a large needle driver's jaw): validation would pass a goal there that the arm refuses
    at run time. For a backend's ``check_against(setup)``; the loc is the setup's own field."""
    tol_deg, tol_mm = math.degrees(5e-4), 0.5
    out = []
    for name, arm in setup.arms.items():
        ws = arm.workspace
        pairs = [("workspace", "yaw_deg", ws.yaw_deg, [math.degrees(v) for v in yaw_rad], "deg", tol_deg),
                 ("workspace", "pitch_deg", ws.pitch_deg, [math.degrees(v) for v in pitch_rad], "deg", tol_deg),
                 ("workspace", "insertion_mm", ws.insertion_mm, [v * 1000.0 for v in insertion_m], "mm", tol_mm)]
        if arm.jaw is not None and jaw_rad is not None:
            pairs.append(("jaw", "min_deg", [arm.jaw.min_deg, arm.jaw.max_deg], [math.degrees(v) for v in jaw_rad], "deg", tol_deg))
        for group, field, (lo, hi), (hw_lo, hw_hi), unit, tol in pairs:
            if lo < hw_lo - tol or hi > hw_hi + tol:
                what = f"{group}.{field}" if group == "workspace" else "jaw [min_deg, max_deg]"
                out.append((("setup", "arms", name, group, field if group == "workspace" else ("min_deg" if lo < hw_lo - tol else "max_deg")),
                            f"{what} [{lo:g}, {hi:g}] {unit} reaches beyond the {hardware}'s joint limits [{hw_lo:.1f}, {hw_hi:.1f}] {unit}: "
                            f"the arm would refuse a goal there at run time"))
    return out
