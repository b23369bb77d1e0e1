"""Registers the ``retraction`` subtask (the second arm of blunt dissection)."""

from __future__ import annotations

from typing import Any, Literal, TypeVar

import numpy as np

from spm.hookspecs import hookimpl
from spm.model.workflow import Id, PositiveFloat, StrictModel, Vec3
from spm.subtask import PlanContext, PrimitiveCall, Refusal, Requirement, SubtaskPlugin, SubtaskRun


class RetractionParams(StrictModel):
    """Positions in mm in the retracting arm's base frame (origin at its RCM)."""

    grasp_point_mm: Vec3 | Literal["operator"]
    """The grasp point, or ``operator``: clicked by the operator on the console's live image
    (``spm run --console``), turned into 3-D through the stereo depth there and the hand-eye
    transform, and checked against the arm's workspace before anything moves."""
    camera: Id = "stereo"
    """The camera the operator marks the grasp point on (``grasp_point_mm: operator``)."""
    depth_range_mm: list[PositiveFloat] = [250.0, 500.0]
    """Nearest and farthest depth the camera may see the grasp point at (its stereo search range)."""
    pull_mm: Vec3
    """Displacement applied to the grasped tissue, base frame."""
    approach_offset_mm: PositiveFloat = 20.0
    """The approach pose lies this far back from the grasp point along the tool axis."""
    speed_mm_s: PositiveFloat = 10.0
    pull_speed_mm_s: PositiveFloat = 5.0
    open_jaw_deg: float = 40.0
    grasp_jaw_deg: float | None = None
    release_at: Literal["phase_end", "never"] = "phase_end"
    """``phase_end``: released when the phase ends; ``never``: only a later ``release`` lets go."""
    retreat_after_release: bool = True


Trigger = TypeVar("Trigger", bound=str)


class RetractionRun(SubtaskRun):
    """approach (open, go to the approach pose and the grasp point) -> grasp -> retract -> done."""

    STAGES = {"approach": 3, "grasp": 1, "retract": 1}

    def __init__(self, plugin, ctx):
        super().__init__(plugin, ctx)
        self.remaining = list(ctx.plan)
        self.request = None
        self.frame = None

    def _stage(self, trigger: Trigger) -> Trigger:
        count = self.STAGES[self.state]
        for call in self.remaining[:count]:
            self.ctx.execute(call)
        self.remaining = self.remaining[count:]
        return trigger

    def do_approach(self) -> Literal["at_tissue", "needs_grasp"]:
        if self.ctx.params.grasp_point_mm == "operator" and self.request is None:
            self._ask_grasp(None)
            return "needs_grasp"
        self.ctx.check_plan_from_measured(self.remaining)
        return self._stage("at_tissue")

    def _ask_grasp(self, problem: str | None) -> None:
        """Ask the operator to click the grasp point on a new frame (every arm holds meanwhile)."""
        ctx, p = self.ctx, self.ctx.params
        if ctx.operator is None:
            raise Refusal("grasp_point_mm: operator: the operator marks the grasp point on the console, and this run has none (spm run --console)")
        if self.frame is None:
            self.frame = ctx.capture(p.camera)
        path = ctx.save_image("grasp_mark_left.png", self.frame.left)
        for arm in ctx.arms.values():
            arm.arm.hold()
        h, w = self.frame.left.shape[:2]
        self.request = ctx.operator.request_mark(ctx.spec.id, "grasp_point", path, (w, h), p.camera, problem)
        ctx.record("operator_request", kind="grasp_point", request=self.request.id, frame=path, problem=problem)

    def do_await_grasp(self) -> Literal["waiting", "grasp_marked"]:
        """Every arm holds until the operator has clicked and confirmed a grasp point that has depth
        and is within the arm's reach."""
        from spm.backend import LimitViolation
        from spm_builtins.subtasks.retraction.grasp_mark import GraspMarkError, base_point_mm, camera_point_mm

        ctx, p = self.ctx, self.ctx.params
        points = ctx.operator.answered(self.request)
        if points is None:
            ctx.wait_for_operator()
            return "waiting"
        request, pixel = self.request, points[0]
        arm = ctx.arm
        assert arm is not None  # retraction requires a jaw, so an arm: validation refuses a subtask without one
        try:
            calib, hand_eye = ctx.camera_calibration(p.camera), ctx.hand_eye(arm.name, p.camera)
            if calib is None or hand_eye is None:
                raise GraspMarkError(f"no {'calibration' if calib is None else 'hand-eye transform'} for camera {p.camera} and arm {arm.name}")
            camera_mm = camera_point_mm(self.frame, calib, pixel, tuple(p.depth_range_mm))
            base_mm = base_point_mm(camera_mm, hand_eye)
            calls = grasp_calls(ctx.plan_ctx, p, base_mm)
            ctx.check_plan_from_measured(calls)
        except (GraspMarkError, LimitViolation) as exc:
            ctx.record("operator_mark_refused", kind="grasp_point", request=request.id, who=request.who, pixels=points, reason=str(exc))
            self.request = ctx.operator.request_mark(ctx.spec.id, "grasp_point", request.frame, request.image_size_px, p.camera, f"the grasp point was refused: {exc}; mark it again")
            return "waiting"
        ctx.record("operator_mark", kind="grasp_point", request=request.id, who=request.who, when=request.answered_wall, frame=request.frame, pixels=points,
                   camera_mm=np.round(camera_mm, 3).tolist(), base_mm=np.round(base_mm, 3).tolist())
        self.remaining = calls
        return "grasp_marked"

    def do_grasp(self) -> Literal["grasped"]:
        return self._stage("grasped")

    def do_retract(self) -> Literal["retracted"]:
        self._stage("retracted")
        self.ctx.record("holding", arm=self.ctx.arm.name if self.ctx.arm else None)
        return "retracted"


class Retraction(SubtaskPlugin):
    """Grasp tissue at a point, pull it by a displacement and hold it.

    The arm keeps holding after the subtask succeeds, until the phase ends (``release_at:
    phase_end``: the jaws open and the arm retreats) or a later subtask on the same arm runs
    ``release``. Subtasks that need the tissue held (blunt dissection) name it as their retractor.
    """

    name = "retraction"
    summary = "grasp tissue, pull it by a displacement, hold it until the phase ends or a release"
    Params = RetractionParams
    holds_tissue = True
    states = ["approach", "await_grasp", "grasp", "retract"]
    transitions = [
        {"trigger": "needs_grasp", "source": "approach", "dest": "await_grasp"},
        {"trigger": "waiting", "source": "await_grasp", "dest": "await_grasp"},
        {"trigger": "grasp_marked", "source": "await_grasp", "dest": "approach"},
        {"trigger": "at_tissue", "source": "approach", "dest": "grasp"},
        {"trigger": "grasped", "source": "grasp", "dest": "retract"},
        {"trigger": "retracted", "source": "retract", "dest": "done"},
    ]
    initial = "approach"
    run_class = RetractionRun

    def requirements(self, ctx: PlanContext) -> list[Requirement]:
        if ctx.params.grasp_point_mm == "operator":
            return [Requirement("jaw"), Requirement("camera", ctx.params.camera, "camera")]
        return [Requirement("jaw")]

    def static_plan(self, ctx: PlanContext) -> list[PrimitiveCall] | None:
        """The plan to the written grasp point; None (planned at run time) for the operator's."""
        p: RetractionParams = ctx.params
        if p.grasp_point_mm == "operator":
            return None
        return grasp_calls(ctx, p, np.array(p.grasp_point_mm, dtype=float))

    def release_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        p: RetractionParams = ctx.params
        if p.release_at == "never":
            return []
        calls = [ctx.call("release", "release", angle_deg=p.open_jaw_deg)]
        if p.retreat_after_release:
            calls.append(ctx.call("retreat", "retreat", speed_mm_s=p.speed_mm_s, withdraw_mm=p.approach_offset_mm / 2, from_param={"withdraw_mm": "approach_offset_mm"}))
        return calls


def grasp_calls(ctx: PlanContext, p: RetractionParams, grasp: np.ndarray) -> list[PrimitiveCall]:
    """approach (along the shaft, ``approach_offset_mm`` back), open, to the grasp point, grasp,
    pull: positions in mm in the arm's base frame."""
    axis = grasp / max(np.linalg.norm(grasp), 1e-9)
    approach = grasp - axis * p.approach_offset_mm
    grasp_args: dict[str, Any] = {} if p.grasp_jaw_deg is None else {"angle_deg": p.grasp_jaw_deg}
    to_grasp = {"position_mm": "grasp_point_mm", "speed_mm_s": "speed_mm_s"}  # computed, capped: named (spm validate points there)
    return [
        ctx.call("move_to", "approach", position_mm=approach.tolist(), speed_mm_s=p.speed_mm_s, from_param={"position_mm": "grasp_point_mm"}),
        ctx.call("open_jaw", "open_jaw", angle_deg=p.open_jaw_deg),
        ctx.call("move_to", "to_grasp_point", position_mm=grasp.tolist(), speed_mm_s=min(p.speed_mm_s, 5.0), from_param=to_grasp),
        ctx.call("grasp", "grasp", **grasp_args),
        ctx.call("move_relative", "pull", offset_mm=list(p.pull_mm), frame="base", speed_mm_s=p.pull_speed_mm_s),
    ]


@hookimpl
def spm_register_subtasks(register):
    register(Retraction())
