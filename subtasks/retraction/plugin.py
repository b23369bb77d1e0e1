"""Registers the ``retraction`` subtask (the second arm of blunt dissection)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from spm.hookspecs import hookimpl
from spm.models import PositiveFloat, StrictModel, Vec3
from spm.subtask import PlanContext, PrimitiveCall, Requirement, SubtaskPlugin, SubtaskRun


class RetractionParams(StrictModel):
    """Positions in mm in the retracting arm's base frame (origin at its RCM)."""

    grasp_point_mm: Vec3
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


class RetractionRun(SubtaskRun):
    """approach (open, go to the approach pose and the grasp point) -> grasp -> retract -> done."""

    STAGES = {"approach": 3, "grasp": 1, "retract": 1}

    def __init__(self, plugin, ctx):
        super().__init__(plugin, ctx)
        self.remaining = list(ctx.plan)

    def _stage(self, trigger: str) -> str:
        count = self.STAGES[self.state]
        for call in self.remaining[:count]:
            self.ctx.execute(call)
        self.remaining = self.remaining[count:]
        return trigger

    def do_approach(self) -> Literal["at_tissue"]:
        self.ctx.check_plan_from_measured(self.remaining)
        return self._stage("at_tissue")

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
    states = ["approach", "grasp", "retract"]
    transitions = [
        {"trigger": "at_tissue", "source": "approach", "dest": "grasp"},
        {"trigger": "grasped", "source": "grasp", "dest": "retract"},
        {"trigger": "retracted", "source": "retract", "dest": "done"},
    ]
    initial = "approach"
    run_class = RetractionRun

    def requirements(self, ctx: PlanContext) -> list[Requirement]:
        return [Requirement("jaw")]

    def static_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        p: RetractionParams = ctx.params
        grasp = np.array(p.grasp_point_mm, dtype=float)
        axis = grasp / max(np.linalg.norm(grasp), 1e-9)
        approach = grasp - axis * p.approach_offset_mm
        grasp_args = {} if p.grasp_jaw_deg is None else {"angle_deg": p.grasp_jaw_deg}
        to_grasp = {"position_mm": "grasp_point_mm", "speed_mm_s": "speed_mm_s"}  # computed, capped: named (spm validate points there)
        return [
            ctx.call("move_to", "approach", position_mm=approach.tolist(), speed_mm_s=p.speed_mm_s, from_param={"position_mm": "grasp_point_mm"}),
            ctx.call("open_jaw", "open_jaw", angle_deg=p.open_jaw_deg),
            ctx.call("move_to", "to_grasp_point", position_mm=grasp.tolist(), speed_mm_s=min(p.speed_mm_s, 5.0), from_param=to_grasp),
            ctx.call("grasp", "grasp", **grasp_args),
            ctx.call("move_relative", "pull", offset_mm=list(p.pull_mm), frame="base", speed_mm_s=p.pull_speed_mm_s),
        ]

    def release_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        p: RetractionParams = ctx.params
        if p.release_at == "never":
            return []
        calls = [ctx.call("release", "release", angle_deg=p.open_jaw_deg)]
        if p.retreat_after_release:
            calls.append(ctx.call("retreat", "retreat", speed_mm_s=p.speed_mm_s, withdraw_mm=p.approach_offset_mm / 2, from_param={"withdraw_mm": "approach_offset_mm"}))
        return calls


@hookimpl
def spm_register_subtasks(register):
    register(Retraction())
