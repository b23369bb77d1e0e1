"""The base of subtask plugins: params, requirements, a plan checkable before the run, and a
declarative state machine that the engine drives.

A subtask plugin declares its own states and transitions (``transitions``' dict form). The engine
adds, for every plugin, the same safety tail (see :mod:`spm.run.machine`): from any working state the
engine's triggers ``fail``, ``abort`` and ``refuse`` lead to ``safe_stop``, which stops the arms
(jaws as configured, retreat) and then ends in ``fault``, ``aborted`` or ``refused``; ``done`` is
success.

Each working state ``S`` has a handler ``do_S()`` on the run object (a :class:`SubtaskRun`) that
performs one step and returns the name of one of the plugin's own triggers from ``S``; annotate it
``-> Literal["t1", "t2"]`` and registration checks those triggers against the machine. To stop, a
handler raises, never returns a tail trigger:

- :class:`Refusal` (reason): perception or a precondition says do not act: status ``refused``;
- :class:`SubtaskAbort` (reason): an iteration, time or operator limit: status ``aborted``;
- :class:`~spm.backend.BackendError` (or any other exception, a plugin bug): status ``failed``.

Either way the engine records the reason and takes the subtask through ``safe_stop``. A trigger the
machine does not know, or a machine that ticks without commanding an arm, capturing a frame or
waiting on the clock (:mod:`spm.run.stall`), also ends in ``safe_stop`` as ``failed``.
"""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from pydantic import BaseModel, ValidationError

from spm.diagnostics import Loc, Mark
from spm.model.workflow import SubtaskSpec
from spm.plan.motion import ArmLimits
from spm.primitive import PrimitivePlugin

if TYPE_CHECKING:
    from spm.plan.origins import FromParam
    from spm.plugins.registry import Registry
    from spm.run.execution import RunContext


class Refusal(Exception):
    """Perception or a precondition says the subtask must not act; a reason is required."""


class SubtaskAbort(Exception):
    """An iteration, time or operator limit ends the subtask (status ``aborted``)."""


class PrimitiveCall:
    """A primitive with validated params, and where in the workflow it was written; immutable,
    equal (and hashed) by value.

    ``loc`` and ``mark`` are kept as plain tuples and handed out as a :class:`Loc` and a
    :class:`Mark`: the garbage collector stops tracking a plain tuple of strings and numbers, never
    a tuple subclass, and a long workflow has tens of thousands of calls (every full collection
    would walk two more objects for each)."""

    __slots__ = ("name", "primitive", "params", "_loc", "_mark", "origins")
    name: str
    primitive: PrimitivePlugin
    params: BaseModel
    _loc: tuple[str | int, ...]
    _mark: tuple[str, int, int] | None
    origins: tuple[tuple[str, str], ...]
    """For a call a plugin built: ``(primitive field, subtask param)`` pairs it named with
    ``from_param`` (see :meth:`PlanContext.call` and :mod:`spm.plan.origins`)."""

    def __init__(self, name: str, primitive: PrimitivePlugin, params: BaseModel, loc: tuple[str | int, ...], mark: Mark | None, origins: tuple[tuple[str, str], ...] = ()):
        for slot, value in (("name", name), ("primitive", primitive), ("params", params), ("origins", origins)):
            object.__setattr__(self, slot, value)
        object.__setattr__(self, "_loc", tuple(loc))
        object.__setattr__(self, "_mark", None if mark is None else (mark[0], mark[1], mark[2]))

    @property
    def loc(self) -> Loc:
        """Where it was written (or which subtask built it); ``str(loc)`` is the dotted path."""
        return Loc(self._loc)

    @property
    def mark(self) -> Mark:
        """The file, line and column where it was written (or where its subtask is)."""
        return Mark(*self._mark) if self._mark is not None else None  # type: ignore[return-value]  # None if built without one

    def _fields(self) -> tuple:
        return (self.name, self.primitive, self.params, self._loc, self._mark, self.origins)

    def __eq__(self, other: object) -> bool:
        if type(other) is not PrimitiveCall:
            return NotImplemented
        return self._fields() == other._fields()

    def __hash__(self) -> int:
        return hash(self._fields())

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}")

    def __reduce__(self) -> tuple:
        """Copied and pickled through the constructor (attributes cannot be set)."""
        return (PrimitiveCall, self._fields())

    def __repr__(self) -> str:
        return f"PrimitiveCall(name={self.name!r}, primitive={self.primitive!r}, params={self.params!r}, loc={self.loc!r}, mark={self.mark!r}, origins={self.origins!r})"


@dataclass(frozen=True)
class Requirement:
    """Something a subtask needs from the setup or from earlier subtasks, checked before the run.

    ``kind``: ``camera`` (``target`` a camera name, or None for any camera), ``jaw`` (its arm has
    a jaw), ``holding`` (``target`` is an earlier subtask that holds tissue, e.g. a retraction,
    on another arm). ``field`` names the param the requirement comes from, for error messages.
    """

    kind: Literal["camera", "jaw", "holding"]
    target: str | None = None
    field: str | None = None


class PlanError(Exception):
    """A plugin could not build its plan from its params (e.g. an unknown primitive); ``param``:
    the subtask param at fault, if known (``spm validate`` then points at it)."""

    def __init__(self, message: str, param: str | None = None):
        super().__init__(message)
        self.param = param


@dataclass
class PlanContext:
    """What a subtask plugin sees when it plans, before anything moves."""

    spec: SubtaskSpec
    params: Any
    arm: str | None
    limits: ArmLimits | None
    calls: list[PrimitiveCall]
    registry: Registry
    loc: Loc
    mark: Mark

    def call(self, name: str, label: str | None = None, *, from_param: FromParam = None, **params: Any) -> PrimitiveCall:
        """Build a call of the registered primitive ``name`` with ``params`` in the primitive's
        own (unit-named) fields; ``label`` names the call in messages and records (default ``name``).

        ``from_param`` names the subtask params the call's params come from, so that ``spm
        validate`` reports a problem of the call (a speed over the arm's limit, a position outside
        its workspace, a value the primitive refuses) at the line and column of that param: a
        mapping ``{primitive field: subtask param}``, or one subtask param for every field. Fields
        it leaves out are matched by value: ``speed_mm_s=p.speed_mm_s`` (same name, same value) or
        ``angle_deg=p.open_jaw_deg`` (the only param in degrees with that value) need no naming; a computed
        value does (``position_mm=approach, from_param={"position_mm": "grasp_point_mm"}``).
        Problems of a field with no origin point at the subtask. See :mod:`spm.plan.origins`.
        """
        from spm.plan.origins import declared_origins, origin_of

        primitive = self.registry.primitive(name)
        if primitive is None:
            raise PlanError(f"subtask {self.spec.type!r} needs primitive {name!r}, which no plugin registers")
        own = self.params if isinstance(self.params, BaseModel) else None
        try:
            origins = declared_origins(from_param, params, primitive.Params, type(own)) if own is not None else ()
        except ValueError as exc:
            raise PlanError(f"subtask {self.spec.type!r} calls primitive {name!r}: {exc}") from None
        try:
            validated = primitive.Params.model_validate(params)
        except ValidationError as exc:
            errors = exc.errors()
            problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors)
            fields = [str(e["loc"][0]) for e in errors if e["loc"]]
            param = next((p for f in fields if own is not None and (p := origin_of(f, origins, params.get(f), own))), None)
            raise PlanError(f"subtask {self.spec.type!r} built invalid params for primitive {name!r}: {problems}", param) from None
        return PrimitiveCall(name, primitive, validated, self.loc.child(label or name), self.mark, origins)


class SubtaskRun:
    """The model the state machine drives; subclass and add ``do_<state>`` handlers."""

    state: str

    def __init__(self, plugin: SubtaskPlugin, ctx: RunContext):
        self.plugin = plugin
        self.ctx = ctx
        self.outcome: tuple[str, str] | None = None
        """(status, reason) decided when the run leaves its working states."""

    # conditions used by the safety tail
    def outcome_failed(self) -> bool:
        return self.outcome is not None and self.outcome[0] == "failed"

    def outcome_aborted(self) -> bool:
        return self.outcome is not None and self.outcome[0] == "aborted"

    def outcome_refused(self) -> bool:
        return self.outcome is not None and self.outcome[0] == "refused"


class PlannedRun(SubtaskRun):
    """A run that executes a static plan, one primitive per tick, in state ``execute``."""

    def __init__(self, plugin: SubtaskPlugin, ctx: RunContext):
        super().__init__(plugin, ctx)
        self.remaining = list(ctx.plan)

    def do_check(self) -> Literal["checked"]:
        self.ctx.check_plan_from_measured(self.remaining)
        return "checked"

    def do_execute(self) -> Literal["next", "finished"]:
        if not self.remaining:
            return "finished"
        self.ctx.execute(self.remaining.pop(0))
        return "next" if self.remaining else "finished"


class SubtaskPlugin:
    """Subclass and set the class attributes; override the methods you need."""

    name: ClassVar[str]
    summary: ClassVar[str]
    Params: ClassVar[type[BaseModel]]
    accepts_primitives: ClassVar[bool] = False
    """True if the subtask takes a ``primitives:`` list in YAML."""
    needs_arm: ClassVar[bool] = True
    holds_tissue: ClassVar[bool] = False
    """True if the subtask leaves its arm holding tissue until :meth:`release_plan` runs."""

    states: ClassVar[list[str]] = ["check", "execute"]
    transitions: ClassVar[list[dict]] = [
        {"trigger": "checked", "source": "check", "dest": "execute"},
        {"trigger": "next", "source": "execute", "dest": "execute"},
        {"trigger": "finished", "source": "execute", "dest": "done"},
    ]
    initial: ClassVar[str] = "check"
    run_class: ClassVar[type[SubtaskRun]] = PlannedRun

    def requirements(self, ctx: PlanContext) -> list[Requirement]:
        """What must hold before the run; checked by ``spm validate``."""
        return []

    def check(self, ctx: PlanContext, setup) -> list[tuple[str, str]]:
        """Static checks of the params against ``setup`` (a ``SetupSpec``) that the schema cannot
        express: ``[(param field, message)]``, reported by ``spm validate`` at that field."""
        return []

    def static_plan(self, ctx: PlanContext) -> list[PrimitiveCall] | None:
        """The primitives this subtask will execute, if known before the run (else None)."""
        return None

    def release_plan(self, ctx: PlanContext) -> list[PrimitiveCall]:
        """For ``holds_tissue`` subtasks: what to do when the phase ends to let go of the tissue."""
        return []

    def timeout_s(self, params: Any) -> float | None:
        """The subtask's time limit in s (engine-enforced), from a ``timeout_s`` param if present."""
        return getattr(params, "timeout_s", None)

    def new_run(self, ctx: RunContext) -> SubtaskRun:
        return self.run_class(self, ctx)

    def describe(self) -> dict:
        from spm.run.machine import mermaid

        return {
            "kind": "subtask",
            "name": self.name,
            "summary": self.summary,
            "doc": (type(self).__doc__ or "").strip(),
            "accepts_primitives": self.accepts_primitives,
            "holds_tissue": self.holds_tissue,
            "params_schema": self.Params.model_json_schema(),
            "state_machine": mermaid(self),
        }
