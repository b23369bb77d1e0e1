"""The base of motion primitives: a params model, a plan checkable before motion, and execution.

A primitive never moves an arm itself: it returns a :class:`~spm.plan.motion.MotionPlan`; the engine
checks it against the arm's limits and executes it step by step through a guarded arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict

from spm.model.workflow import StrictModel
from spm.plan.motion import ArmLimits, ArmState, MotionPlan


class PrimitiveParams(StrictModel):
    """A base for primitives' params: a :class:`~spm.model.workflow.StrictModel` that is frozen.

    A frozen params object can be shared: validation then checks each distinct set of plain
    params once per workflow (``close_jaw: {}`` or ``open_jaw: {angle_deg: 40}`` written a
    thousand times is validated once) and gives every call the same object."""

    model_config = ConfigDict(frozen=True)


@dataclass(frozen=True, slots=True)
class PlanInput:
    """What a primitive may use to plan: the arm's state and limits, and which subtask runs it."""

    state: ArmState
    limits: ArmLimits
    subtask_id: str


class PrimitivePlugin:
    """Subclass and set ``name``, ``summary``, ``Params``; implement :meth:`plan`."""

    name: ClassVar[str]
    summary: ClassVar[str]
    Params: ClassVar[type[BaseModel]]
    needs_jaw: ClassVar[bool] = False

    def plan(self, params: Any, given: PlanInput) -> MotionPlan:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> dict:
        return {
            "kind": "primitive",
            "name": self.name,
            "summary": self.summary,
            "doc": (type(self).__doc__ or "").strip(),
            "needs_jaw": self.needs_jaw,
            "params_schema": self.Params.model_json_schema(),
        }
