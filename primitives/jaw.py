"""Jaw primitives. Angles in degrees in YAML (rad inside); 0 deg is closed."""

from __future__ import annotations

import math

from spm.model.workflow import PositiveFloat
from spm.plan.motion import ArmState, JawMove, MotionPlan
from spm.primitive import PlanInput, PrimitiveParams, PrimitivePlugin


class JawParams(PrimitiveParams):
    angle_deg: float = 40.0
    speed_deg_s: PositiveFloat = 60.0


class CloseParams(PrimitiveParams):
    angle_deg: float = 0.0
    speed_deg_s: PositiveFloat = 60.0


class GraspParams(PrimitiveParams):
    angle_deg: float | None = None
    """Jaw angle when closed on tissue; default: the arm's ``jaw.grasp_deg``."""
    speed_deg_s: PositiveFloat = 30.0


class ReleaseParams(PrimitiveParams):
    angle_deg: float = 30.0
    speed_deg_s: PositiveFloat = 60.0


def _jaw(given: PlanInput, angle_deg: float, speed_deg_s: float, label: str, grasp=False, release=False) -> MotionPlan:
    step = JawMove(math.radians(angle_deg), math.radians(speed_deg_s), grasp=grasp, release=release, label=label)
    holding = given.subtask_id if grasp else (None if release else given.state.holding)
    return MotionPlan([step], ArmState(given.state.pose, step.angle_rad, holding))


class OpenJaw(PrimitivePlugin):
    """Open the jaws to an angle (the paper's dissector: 40-50 deg)."""

    name = "open_jaw"
    summary = "open the jaws to angle_deg"
    Params = JawParams
    needs_jaw = True

    def plan(self, params: JawParams, given: PlanInput) -> MotionPlan:
        return _jaw(given, params.angle_deg, params.speed_deg_s, "open_jaw")


class CloseJaw(PrimitivePlugin):
    """Close the jaws (0 deg unless given)."""

    name = "close_jaw"
    summary = "close the jaws to angle_deg (default 0)"
    Params = CloseParams
    needs_jaw = True

    def plan(self, params: CloseParams, given: PlanInput) -> MotionPlan:
        return _jaw(given, params.angle_deg, params.speed_deg_s, "close_jaw")


class Grasp(PrimitivePlugin):
    """Close the jaws on tissue; the arm then holds that tissue until a release."""

    name = "grasp"
    summary = "close the jaws on tissue and hold it"
    Params = GraspParams
    needs_jaw = True

    def plan(self, params: GraspParams, given: PlanInput) -> MotionPlan:
        angle = params.angle_deg if params.angle_deg is not None else math.degrees(given.limits.grasp_jaw)
        return _jaw(given, angle, params.speed_deg_s, "grasp", grasp=True)


class Release(PrimitivePlugin):
    """Open the jaws to let go of held tissue."""

    name = "release"
    summary = "open the jaws to let go of held tissue"
    Params = ReleaseParams
    needs_jaw = True

    def plan(self, params: ReleaseParams, given: PlanInput) -> MotionPlan:
        return _jaw(given, params.angle_deg, params.speed_deg_s, "release", release=True)
