"""Registers the ``sequence`` subtask."""

from pydantic import ConfigDict

from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.subtask import PlanContext, PrimitiveCall, SubtaskPlugin


class SequenceParams(StrictModel):
    """A sequence has no params of its own: its ``primitives:`` list is the plan."""

    model_config = ConfigDict(frozen=True)


class Sequence(SubtaskPlugin):
    """Execute the ``primitives:`` list in order on one arm.

    The whole list is planned and checked against the arm's limits by ``spm validate``, and again
    from the measured pose in state ``check`` before the first motion; ``execute`` runs one
    primitive per tick so that a fault stops between primitives.
    """

    name = "sequence"
    summary = "primitives composed in YAML, checked as a whole, executed in order"
    Params = SequenceParams
    accepts_primitives = True

    def static_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        return list(ctx.calls)


@hookimpl
def spm_register_subtasks(register):
    register(Sequence())
