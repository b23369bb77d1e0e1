"""Cartesian primitives. Positions in mm in the arm's base frame (origin at the RCM); the tool
axis is the direction the instrument points (from the RCM towards the tip for a straight wrist)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field

from spm.geometry import Pose
from spm.model.workflow import NonNegativeFloat, PositiveFloat, Vec3
from spm.plan.motion import ArmState, Dwell, MotionPlan, Move, Step
from spm.primitive import PlanInput, PrimitiveParams, PrimitivePlugin


def _end(given: PlanInput, pose: Pose) -> ArmState:
    return ArmState(pose, given.state.jaw_rad, given.state.holding)


def _along_tool_axis(pose: Pose, length_mm: float) -> Pose:
    """``pose`` moved ``length_mm`` along its tool axis (back if negative): the arithmetic of
    ``pose.translated(pose.tool_axis * length_mm / 1000.0)``, in Python floats (faster for three)."""
    (px, py, pz), rotation = pose.position.tolist(), pose.rotation
    _, _, ax, _, _, ay, _, _, az = rotation.ravel().tolist()  # the tool axis, the rotation's z column
    length_m = length_mm / 1000.0
    return Pose(np.array((px + ax * length_m, py + ay * length_m, pz + az * length_m)), rotation)


class MoveToParams(PrimitiveParams):
    position_mm: Vec3
    speed_mm_s: PositiveFloat = 10.0
    tool_axis: Vec3 | None = None
    """Direction the tool points, base frame (normalised); default: along the shaft from the RCM."""
    jaw_direction: Vec3 | None = None
    """Direction the jaws open along, base frame (the tool x axis, made perpendicular to the tool
    axis); default: as close to the base x axis as possible."""


class MoveTo(PrimitivePlugin):
    """Straight-line move of the tool tip to an absolute position in the arm's base frame."""

    name = "move_to"
    summary = "move the tool tip in a straight line to a position (mm, base frame)"
    Params = MoveToParams

    def plan(self, params: MoveToParams, given: PlanInput) -> MotionPlan:
        axis = params.tool_axis
        if axis is not None and math.hypot(*axis) < 1e-9:
            axis = None
        x, y, z = params.position_mm
        target = Pose.from_position(np.array((x / 1000.0, y / 1000.0, z / 1000.0)), axis, params.jaw_direction)
        return MotionPlan([Move(target, params.speed_mm_s / 1000.0, "move_to")], _end(given, target))


class MoveRelativeParams(PrimitiveParams):
    offset_mm: Vec3
    frame: Literal["base", "tool"] = "base"
    speed_mm_s: PositiveFloat = 10.0


class MoveRelative(PrimitivePlugin):
    """Straight-line move by an offset, in the base frame or in the tool frame (z along the tool axis)."""

    name = "move_relative"
    summary = "move the tool tip by an offset (mm) in the base or tool frame, keeping its orientation"
    Params = MoveRelativeParams

    def plan(self, params: MoveRelativeParams, given: PlanInput) -> MotionPlan:
        offset = np.array(params.offset_mm) / 1000.0
        pose = given.state.pose
        if params.frame == "tool":
            offset = pose.rotation @ offset
        target = pose.translated(offset)
        return MotionPlan([Move(target, params.speed_mm_s / 1000.0, "move_relative")], _end(given, target))


class PenetrateParams(PrimitiveParams):
    depth_mm: PositiveFloat = 3.0
    speed_mm_s: PositiveFloat = 2.0


class Penetrate(PrimitivePlugin):
    """Push the tool tip forward along its tool axis (into tissue). Defaults: 3 mm at 2 mm/s."""

    name = "penetrate"
    summary = "push the tip forward along the tool axis by depth_mm"
    Params = PenetrateParams

    def plan(self, params: PenetrateParams, given: PlanInput) -> MotionPlan:
        target = _along_tool_axis(given.state.pose, params.depth_mm)
        return MotionPlan([Move(target, params.speed_mm_s / 1000.0, "penetrate")], _end(given, target))


class PullOutParams(PrimitiveParams):
    distance_mm: PositiveFloat = 6.0
    speed_mm_s: PositiveFloat = 5.0


class PullOut(PrimitivePlugin):
    """Pull the tool tip back along its tool axis. Defaults: 6 mm at 5 mm/s."""

    name = "pull_out"
    summary = "pull the tip back along the tool axis by distance_mm"
    Params = PullOutParams

    def plan(self, params: PullOutParams, given: PlanInput) -> MotionPlan:
        target = _along_tool_axis(given.state.pose, -params.distance_mm)
        return MotionPlan([Move(target, params.speed_mm_s / 1000.0, "pull_out")], _end(given, target))


class RetreatParams(PrimitiveParams):
    speed_mm_s: PositiveFloat = 10.0
    withdraw_mm: NonNegativeFloat = 0.0
    """First pull back this far along the tool axis, then go to the safe pose."""


class Retreat(PrimitivePlugin):
    """Go to the arm's safe pose (``setup.arms.<arm>.safe_pose``), optionally withdrawing first."""

    name = "retreat"
    summary = "withdraw along the tool axis, then move to the arm's safe pose"
    Params = RetreatParams

    def plan(self, params: RetreatParams, given: PlanInput) -> MotionPlan:
        speed = params.speed_mm_s / 1000.0
        steps: list[Step] = []
        pose = given.state.pose
        if params.withdraw_mm > 0:
            pose = _along_tool_axis(pose, -params.withdraw_mm)
            steps.append(Move(pose, speed, "withdraw"))
        safe = given.limits.safe_state().pose
        steps.append(Move(safe, speed, "retreat"))
        return MotionPlan(steps, _end(given, safe))


class HoldParams(PrimitiveParams):
    duration_s: NonNegativeFloat = Field(default=1.0)


class Hold(PrimitivePlugin):
    """Keep the current pose and jaw for a time."""

    name = "hold"
    summary = "keep still for duration_s"
    Params = HoldParams

    def plan(self, params: HoldParams, given: PlanInput) -> MotionPlan:
        return MotionPlan([Dwell(params.duration_s, "hold")], given.state)
