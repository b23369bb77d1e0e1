"""The hooks of the example plugin: one subtask, one primitive, one perception component.

Only numpy is imported at module import time; OpenCV is imported when an image is processed, so
that ``spm plugins`` and ``spm validate`` stay fast.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from spm.geometry import Pose
from spm.hookspecs import hookimpl
from spm.model.workflow import Id, NonNegativeFloat, PositiveFloat, StrictModel, Vec3
from spm.perception import PerceptionPlugin, PerceptionResult
from spm.plan.motion import ArmState, MotionPlan, Move
from spm.primitive import PlanInput, PrimitivePlugin
from spm.subtask import PlanContext, PrimitiveCall, Refusal, Requirement, SubtaskPlugin, SubtaskRun

Confidence = Annotated[float, Field(ge=0.0, le=1.0)]


# --------------------------------------------------------------------------- perception


class ImageStatsParams(StrictModel):
    texture_threshold: PositiveFloat = 100.0
    """Variance of the Laplacian (grey levels squared) at which the image counts as fully textured."""


class ImageStats(PerceptionPlugin):
    """Mean intensity and texture (variance of the Laplacian) of the left image of a frame.

    The confidence is the texture over ``texture_threshold``, clipped to [0, 1]: a flat, blurred or
    overexposed view gives a low confidence and a reason, so that a subtask can refuse to act on it.
    """

    name = "image_stats"
    summary = "mean intensity and Laplacian-variance texture of the left image; confidence = texture / threshold"
    Params = ImageStatsParams

    def process(self, frame: Any, params: ImageStatsParams | None = None) -> PerceptionResult:
        import cv2

        params = params or ImageStatsParams()
        image = np.asarray(getattr(frame, "left", frame))
        if image.dtype not in (np.uint8, np.float32):
            image = image.astype(np.float32)
        if image.ndim == 3 and image.shape[2] == 3:
            gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif image.ndim == 2:
            gray = image
        else:
            return PerceptionResult(self.name, 0.0, f"left image has shape {list(image.shape)}, expected H x W or H x W x 3")
        if gray.size == 0:
            return PerceptionResult(self.name, 0.0, "left image is empty")
        mean = float(gray.mean())
        texture = float(cv2.Laplacian(gray, cv2.CV_64F).var())
        confidence = float(np.clip(texture / params.texture_threshold, 0.0, 1.0))
        reason = None
        if texture < params.texture_threshold:
            reason = (
                f"texture (Laplacian variance {texture:.1f}) below {params.texture_threshold:g}: "
                "the view is flat, blurred or saturated"
            )
        return PerceptionResult(self.name, confidence, reason, {"mean_intensity": round(mean, 4), "laplacian_var": round(texture, 4)})


# --------------------------------------------------------------------------- primitive


class CircleParams(StrictModel):
    radius_mm: PositiveFloat
    waypoints: Annotated[int, Field(ge=3, le=720)] = 16
    """Points on the circle, evenly spaced; the tip moves in straight lines between them."""
    speed_mm_s: PositiveFloat = 5.0


class Circle(PrimitivePlugin):
    """Move the tool tip once around a circle in the base-frame xy-plane, centred on where it is.

    The tip goes out to the circle along +x, visits ``waypoints`` points counter-clockwise (seen
    from +z) back to the first one, and returns to the centre; its orientation is kept throughout.
    """

    name = "circle"
    summary = "move the tip around a circle of radius_mm (base-frame xy-plane) centred on its position, and back"
    Params = CircleParams

    def plan(self, params: CircleParams, given: PlanInput) -> MotionPlan:
        pose = given.state.pose
        centre = np.asarray(pose.position, dtype=float)
        radius = params.radius_mm / 1000.0
        speed = params.speed_mm_s / 1000.0
        steps = [Move(Pose(centre + [radius, 0.0, 0.0], pose.rotation), speed, "circle_out")]
        for k in range(1, params.waypoints + 1):
            theta = 2.0 * math.pi * k / params.waypoints
            point = centre + radius * np.array([math.cos(theta), math.sin(theta), 0.0])
            steps.append(Move(Pose(point, pose.rotation), speed, f"circle_{k}"))
        back = Pose(centre.copy(), pose.rotation)
        steps.append(Move(back, speed, "circle_back"))
        return MotionPlan(steps, ArmState(back, given.state.jaw_rad, given.state.holding))


# --------------------------------------------------------------------------- subtask


class PalpationParams(StrictModel):
    """Positions in mm in the arm's base frame (origin at its RCM)."""

    point_mm: Vec3
    """The tissue surface point to press on; the tip comes in along the shaft (from the RCM)."""
    depth_mm: PositiveFloat = 2.0
    """How far the tip is pressed in beyond the surface point, along the tool axis."""
    approach_offset_mm: PositiveFloat = 10.0
    """The approach pose lies this far back from the surface point along the tool axis."""
    speed_mm_s: PositiveFloat = 10.0
    """Speed of the approach and of the retreat."""
    press_speed_mm_s: PositiveFloat = 1.0
    dwell_s: NonNegativeFloat = 0.5
    """How long the tip stays pressed in."""
    camera: Id | None = None
    """If set: check the camera view with ``image_stats`` before anything moves, and refuse if it is poor."""
    min_confidence: Confidence = 0.5
    texture_threshold: PositiveFloat = 100.0
    timeout_s: PositiveFloat | None = None


class PalpationRun(SubtaskRun):
    """approach (look, approach pose, surface) -> palpate (press, dwell) -> withdraw (lift, retreat)."""

    STAGES = {"approach": 2, "palpate": 2, "withdraw": 2}

    def __init__(self, plugin, ctx):
        super().__init__(plugin, ctx)
        self.remaining = list(ctx.plan)

    def _stage(self) -> None:
        count = self.STAGES[self.state]
        for call in self.remaining[:count]:
            self.ctx.execute(call)
        self.remaining = self.remaining[count:]

    def _look(self) -> None:
        p: PalpationParams = self.ctx.params
        if p.camera is None:
            return
        component = self.ctx.plan_ctx.registry.perception("image_stats")
        if component is None:
            raise Refusal("perception component 'image_stats' is not registered")
        frame = self.ctx.capture(p.camera)
        result = component.process(frame, component.Params(texture_threshold=p.texture_threshold))
        self.ctx.record("perception", **result.to_json())
        if not result.accepted(p.min_confidence):
            raise Refusal(f"image_stats confidence {result.confidence:.2f} is below {p.min_confidence:g}: {result.reason}")

    def do_approach(self) -> Literal["at_surface"]:
        self.ctx.check_plan_from_measured(self.remaining)
        self._look()
        self._stage()
        return "at_surface"

    def do_palpate(self) -> Literal["palpated"]:
        self._stage()
        arm = self.ctx.arm
        assert arm is not None
        tip = arm.state().pose.position
        surface = np.array(self.ctx.params.point_mm) / 1000.0
        self.ctx.record(
            "palpation",
            arm=arm.name,
            tip_mm=[round(float(v) * 1000.0, 4) for v in tip],
            depth_reached_mm=round(float(np.linalg.norm(tip - surface)) * 1000.0, 4),
        )
        return "palpated"

    def do_withdraw(self) -> Literal["withdrawn"]:
        self._stage()
        return "withdrawn"


class Palpation(SubtaskPlugin):
    """Press the tool tip into tissue at a point, hold it there, lift off and retreat.

    The plan (approach pose, surface point, press by ``depth_mm``, dwell, lift back past the
    approach pose, retreat to the safe pose) is checked by ``spm validate`` and again from the
    measured pose before the first motion. With ``camera`` set, the view is checked with the
    ``image_stats`` perception component first; a poor view is a refusal, before anything moves.
    """

    name = "palpation"
    summary = "press the tip into tissue at a point by depth_mm, dwell, lift off and retreat"
    Params = PalpationParams
    states = ["approach", "palpate", "withdraw"]
    transitions = [
        {"trigger": "at_surface", "source": "approach", "dest": "palpate"},
        {"trigger": "palpated", "source": "palpate", "dest": "withdraw"},
        {"trigger": "withdrawn", "source": "withdraw", "dest": "done"},
    ]
    initial = "approach"
    run_class = PalpationRun

    def requirements(self, ctx: PlanContext) -> list[Requirement]:
        p: PalpationParams = ctx.params
        return [Requirement("camera", p.camera, "camera")] if p.camera is not None else []

    def static_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        p: PalpationParams = ctx.params
        point = np.array(p.point_mm, dtype=float)
        axis = point / max(float(np.linalg.norm(point)), 1e-9)
        approach = point - axis * p.approach_offset_mm
        return [
            ctx.call("move_to", "approach", position_mm=approach.tolist(), speed_mm_s=p.speed_mm_s),
            ctx.call("move_to", "to_surface", position_mm=point.tolist(), speed_mm_s=min(p.speed_mm_s, 5.0)),
            ctx.call("penetrate", "press", depth_mm=p.depth_mm, speed_mm_s=p.press_speed_mm_s),
            ctx.call("hold", "dwell", duration_s=p.dwell_s),
            ctx.call("pull_out", "lift", distance_mm=p.depth_mm + p.approach_offset_mm, speed_mm_s=min(p.speed_mm_s, 5.0)),
            ctx.call("retreat", "retreat", speed_mm_s=p.speed_mm_s),
        ]


# --------------------------------------------------------------------------- hooks


@hookimpl
def spm_register_subtasks(register):
    register(Palpation())


@hookimpl
def spm_register_primitives(register):
    register(Circle())


@hookimpl
def spm_register_perception(register):
    register(ImageStats())
