"""Dry-run validation: a workflow file becomes a :class:`Workflow`, or every problem is reported.

Checks, in order, collecting all problems: YAML syntax, duplicate keys and ``use`` composition;
the schema and types of every node; that every subtask type, primitive, arm, camera and backend
named exists; params against each plugin's model; ``after`` naming only earlier subtasks; the
requirements each subtask declares; and the motion plan of every subtask whose plan is known
before the run, each step checked against its arm's workspace, speed and jaw limits.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from spm.diagnostics import Diagnostic, Loc, Mark, WorkflowError, did_you_mean, format_loc
from spm.geometry import Pose
from spm.load.compose import Composer, Unresolved
from spm.load.yamlio import MarkedDict, MarkedList, locate, read_yaml_file
from spm.model.schema_errors import validate_model
from spm.model.workflow import DocumentSpec, PhaseSpec, ProcedureSpec, SetupSpec, SubtaskSpec
from spm.plan.motion import ArmLimits, ArmState, Move, PlanBatch, Violation, safe_stop_plans
from spm.plan.origins import fields_for, origin_of
from spm.plugins.registry import Registry
from spm.primitive import PlanInput
from spm.subtask import PlanContext, PlanError, PrimitiveCall, SubtaskPlugin


@dataclass
class ValidSubtask:
    spec: SubtaskSpec
    plugin: SubtaskPlugin | None
    plan_ctx: PlanContext | None
    plan: list[PrimitiveCall] | None
    """Known before the run; None for surgeon subtasks and subtasks planned at run time."""
    loc: Loc
    mark: Mark

    @property
    def id(self) -> str:
        return self.spec.id


@dataclass
class ValidPhase:
    spec: PhaseSpec
    subtasks: list[ValidSubtask]
    releases: list[tuple[ValidSubtask, list[PrimitiveCall]]]
    """Holding subtasks still holding at the end of the phase, with the plan that releases them."""
    loc: Loc

    @property
    def id(self) -> str:
        return self.spec.id


@dataclass
class Workflow:
    path: Path
    procedure: ProcedureSpec
    phases: list[ValidPhase]
    setup: SetupSpec
    backend: str
    backend_options: BaseModel
    registry: Registry
    limits: dict[str, ArmLimits] = field(default_factory=dict)
    scene: BaseModel | None = None

    def subtasks(self) -> Iterator[ValidSubtask]:
        for phase in self.phases:
            yield from phase.subtasks

    def tree(self) -> str:
        """The hierarchy as indented text."""
        lines = [f"procedure {self.procedure.id}" + (f" ({self.procedure.name})" if self.procedure.name else "")]
        for pi, phase in enumerate(self.phases):
            last_phase = pi == len(self.phases) - 1
            lines.append(("└── " if last_phase else "├── ") + f"phase {phase.id}" + (f" ({phase.spec.name})" if phase.spec.name else ""))
            pad = "    " if last_phase else "│   "
            for si, sub in enumerate(phase.subtasks):
                branch = "└── " if si == len(phase.subtasks) - 1 else "├── "
                s = sub.spec
                if s.performed_by == "surgeon":
                    what = "surgeon (hand-over)"
                else:
                    what = f"{s.type} on {s.arm}" if s.arm else str(s.type)
                    if sub.plan is not None:
                        what += f", {len(sub.plan)} primitive{'s' if len(sub.plan) != 1 else ''} checked"
                    else:
                        what += ", planned at run time"
                after = f" after {', '.join(s.after)}" if s.after else ""
                lines.append(f"{pad}{branch}{s.id}: {what}{after}")
        lines.append(f"setup: backend {self.backend}; arms {', '.join(self.setup.arms)}; cameras {', '.join(self.setup.cameras) or 'none'}")
        return "\n".join(lines)


@dataclass
class _Written:
    """A subtask as it is written, to point the problems of its plan at their params."""

    node: MarkedDict
    loc: Loc
    mark: Mark
    plan_ctx: PlanContext

    def param_site(self, param: str) -> tuple[Mark, Loc]:
        """Where the subtask's param ``param`` is written (the subtask itself if it is not)."""
        params = self.node.get("params")
        mark = params.mark_of(param) if isinstance(params, MarkedDict) and param in params else self.mark
        return mark, self.loc.child("params", param)

    def primitive_params(self, call: PrimitiveCall) -> MarkedDict:
        """The params node of ``call``, one of the subtask's own ``primitives:`` items (an empty
        one if the item has none)."""
        items, index = self.node.get("primitives"), call.loc[len(self.loc) + 1]
        params = items[index].get(call.name) if isinstance(items, MarkedList) and isinstance(index, int) else None
        return params if isinstance(params, MarkedDict) else MarkedDict()

    def problem_site(self, call: PrimitiveCall, violation: str) -> tuple[Mark, Loc, bool]:
        """Where a plan problem of ``call`` is reported: ``(mark, loc, at_param)``, the param
        that set the quantity at fault if it can be told (``at_param``: a param of the subtask),
        else the call itself."""
        fields = fields_for(getattr(violation, "kind", None), list(type(call.params).model_fields))
        if any(c is call for c in self.plan_ctx.calls):  # one of the subtask's own primitives: the field as written there
            written = self.primitive_params(call)
            field = next((f for f in fields if f in written), None)
            return (written.mark_of(field), call.loc.child(field), False) if field else (call.mark, call.loc, False)
        given = call.params.model_fields_set
        own = self.plan_ctx.params
        for field in fields:
            param = origin_of(field, call.origins, getattr(call.params, field), own) if field in given and isinstance(own, BaseModel) else None
            if param is not None:
                return (*self.param_site(param), True)
        return call.mark, call.loc, False


def _top_level(doc: MarkedDict, errors: list[Diagnostic]) -> bool:
    version = doc.get("spm", None)
    if "spm" in doc and (type(version) is not int or version != 1):  # true and 1.0 equal 1
        errors.append(
            Diagnostic.at(doc.mark_of("spm"), "spm", f"unsupported schema version {version!r}: this spm reads 'spm: 1'")
        )
        return False
    before = len(errors)
    validate_model(DocumentSpec, doc, (), errors)
    return len(errors) == before


class Validator:
    def __init__(self, registry: Registry, backend_override: str | None = None):
        self.registry = registry
        self.backend_override = backend_override
        self.errors: list[Diagnostic] = []
        self.batches: dict[str, PlanBatch] = {}
        self.primitives = registry.components("primitive")
        self.params_seen: dict[tuple, BaseModel] = {}
        """Plugin params already validated, by model and value (see :meth:`params_once`)."""
        self.scene: BaseModel | None = None
        self.base_dir: Path | None = None
        self.setup_node: Any = None
        self.safe_stops: dict[str, _SafeStopChecks] = {}
        """Per arm, its safe stop checked from every distinct pose a checked plan moves it to (see
        :meth:`check_safe_stops`)."""
        self.problems_at_params: dict[tuple[Mark, Loc, Violation], list[str]] = {}
        """The plan problems traced to a subtask's param so far, with the calls they show in
        (reported once each, at the end: see :meth:`flush_plan_checks`)."""

    def error(self, mark: Mark | None, loc: tuple | str, message: str) -> None:
        self.errors.append(Diagnostic.at(mark, loc if isinstance(loc, str) else format_loc(loc), message))  # Loc too

    # ---------------------------------------------------------------- setup
    def setup_files(self, node: MarkedDict, spec: SetupSpec, base: Path) -> None:
        """Calibration and hand-eye files named in the setup exist and parse."""
        from spm.calibration.hand_eye import load_hand_eye
        from spm.perception.calibration import StereoCalibration

        cams = node.get("cameras")
        if not isinstance(cams, MarkedDict):
            cams = MarkedDict(mark=node.mark)
        for name, cam in spec.cameras.items():
            if cam.calibration:
                mark = cams[name].mark_of("calibration") if isinstance(cams.get(name), MarkedDict) else node.mark
                try:
                    calib = StereoCalibration.load(base / cam.calibration)
                except ValueError as exc:
                    self.error(mark, ("setup", "cameras", name, "calibration"), str(exc).replace(str(base / cam.calibration), cam.calibration))
                    continue
                if list(calib.image_size) != list(cam.image_size_px):
                    self.error(
                        mark, ("setup", "cameras", name, "calibration"),
                        f"{cam.calibration} is for {calib.image_size[0]}x{calib.image_size[1]} images, the camera is {cam.image_size_px[0]}x{cam.image_size_px[1]}",
                    )
        he = node.get("hand_eye")
        if not isinstance(he, MarkedDict):
            he = MarkedDict(mark=node.mark)
        for arm, file in spec.hand_eye.items():
            mark = he.mark_of(arm)
            if arm not in spec.arms:
                self.error(he.key_mark_of(arm), ("setup", "hand_eye", arm), f"unknown arm '{arm}'{did_you_mean(arm, spec.arms)}")
            if not (base / file).is_file():
                self.error(mark, ("setup", "hand_eye", arm), f"no such file: {file}")
                continue
            try:
                load_hand_eye(base / file)
            except ValueError as exc:
                self.error(mark, ("setup", "hand_eye", arm), str(exc).replace(str(base / file), file))

    def setup(self, node: Any) -> tuple[SetupSpec | None, str | None, BaseModel | None]:
        self.setup_node = node
        spec = validate_model(SetupSpec, node, ("setup",), self.errors)
        if spec is None:
            return None, None, None
        if self.base_dir is not None and (spec.hand_eye or any(c.calibration for c in spec.cameras.values())):
            self.setup_files(node, spec, self.base_dir)
        backend = self.backend_override or spec.backend
        known = self.registry.names("backend")
        if self.registry.backend(backend) is None:
            where = node.mark_of("backend") if isinstance(node, MarkedDict) else None
            how = " (from --backend)" if self.backend_override else ""
            self.error(where, "setup.backend", f"unknown backend '{backend}'{how}{did_you_mean(backend, known)}")
        bnode = node.get("backends", {}) if isinstance(node, MarkedDict) else {}
        for name in spec.backends:
            if self.registry.backend(name) is None:
                self.error(bnode.key_mark_of(name) if isinstance(bnode, MarkedDict) else None, ("setup", "backends", name), f"unknown backend '{name}'{did_you_mean(name, known)}")
        options = None
        self.scene = None
        plugin = self.registry.backend(backend)
        if plugin is not None:
            raw = bnode.get(backend, MarkedDict(mark=getattr(bnode, "mark", None))) if isinstance(bnode, dict) else {}
            options = validate_model(plugin.Options, raw, ("setup", "backends", backend), self.errors)
            self.against_setup(options, raw, ("setup", "backends", backend), spec)
            scene_node = node.get("scene") if isinstance(node, MarkedDict) else None
            if getattr(plugin, "Scene", None) is not None:
                scene_node = scene_node if scene_node is not None else MarkedDict(mark=node.mark)
                self.scene = validate_model(plugin.Scene, scene_node, ("setup", "scene"), self.errors)
                self.against_setup(self.scene, scene_node, ("setup", "scene"), spec)
            elif spec.scene:
                self.error(node.key_mark_of("scene"), "setup.scene", f"backend '{backend}' simulates no scene; remove setup.scene or use a simulating backend")
        return spec, backend, options

    def against_setup(self, model: BaseModel | None, node: Any, loc: tuple, setup: SetupSpec) -> None:
        """The problems of a backend's validated options or scene that only the setup shows (an
        injected fault on an arm or camera the setup does not have, a mount of an unknown arm, a
        workspace beyond the simulated arm's joints): the model's ``check_against(setup)``, if it
        has one, returns ``[(path, message)]``, each reported at its line; a path is inside the
        model, or the setup's own field if it starts with ``"setup"``."""
        check = getattr(model, "check_against", None)
        for path, message in check(setup) if check is not None else []:
            path = tuple(path)
            if path[:1] == ("setup",):
                self.error(locate(self.setup_node, path[1:]), path, message)
            else:
                self.error(locate(node, path), loc + path, message)

    # ---------------------------------------------------------------- subtasks
    def primitive_calls(self, node: MarkedDict, spec: SubtaskSpec, loc: tuple, arm: ArmLimits | None) -> list[PrimitiveCall]:
        items = node.get("primitives")
        calls: list[PrimitiveCall] = []
        if not isinstance(items, MarkedList):
            return calls
        lookup = self.primitives.get
        for i, item in enumerate(items):
            if not isinstance(item, MarkedDict) or len(item) != 1:
                self.error(items.mark_of(i), loc + ("primitives", i), "each primitive is a mapping with one key, the primitive's name (e.g. '- open_jaw: {angle_deg: 40}')")
                continue
            (name, params), = item.items()
            primitive = lookup(name)
            if primitive is None:
                known = self.registry.names("primitive")
                self.error(item.key_mark_of(name), loc + ("primitives", i), f"unknown primitive '{name}'{did_you_mean(str(name), known)}")
                continue
            call_loc = loc + ("primitives", i, name)
            validated = self.params_once(primitive.Params, params, call_loc, item.mark_of(name))
            if validated is None:
                continue
            if primitive.needs_jaw and arm is not None and arm.jaw is None:
                self.error(item.key_mark_of(name), loc + ("primitives", i), f"primitive '{name}' needs a jaw, and arm '{spec.arm}' has none")
                continue
            calls.append(PrimitiveCall(name, primitive, validated, call_loc, item.key_mark_of(name)))
        return calls

    def params_once(self, model: type[BaseModel], params: Any, loc: tuple, written_at: Mark | None = None) -> BaseModel | None:
        """``params`` validated by a plugin's ``model`` (None: no params were written); an error
        on params that carry no mark (None, or a scalar where a mapping belongs) is placed at
        ``written_at``. For a frozen model and params of plain scalars only, once per distinct
        params in the workflow, the same object then being shared."""
        key: tuple | None
        if params is None:
            key = ()
            params = MarkedDict(mark=written_at)
        else:
            key = _plain_key(params)
        if key is None or not model.model_config.get("frozen"):
            return validate_model(model, params, loc, self.errors, written_at)
        key = (model, key)
        validated = self.params_seen.get(key)
        if validated is None:
            validated = validate_model(model, params, loc, self.errors, written_at)
            if validated is not None:
                self.params_seen[key] = validated
        return validated

    # ---------------------------------------------------------------- the document's parts
    def arm_limits(self, setup_node: Any, setup: SetupSpec | None) -> dict[str, ArmLimits]:
        """Each arm's limits; a safe pose outside its workspace is an error (every retreat and safe stop goes there)."""
        limits = {name: ArmLimits(name, cfg) for name, cfg in (setup.arms.items() if setup else [])}
        arms_node = setup_node.get("arms") if isinstance(setup_node, MarkedDict) else None
        for name, lim in limits.items():
            for problem in lim.point_violations(lim.safe_state().pose.position[None, :]):
                arm_node = arms_node.get(name) if isinstance(arms_node, MarkedDict) else None
                mark = arm_node.mark_of("safe_pose") if isinstance(arm_node, MarkedDict) else None
                self.error(mark, ("setup", "arms", name, "safe_pose"), f"the safe pose must be inside the workspace: {problem}")
        return limits

    def expanded_phases(self, proc_node: Any, path: Path) -> Any:
        """``procedure.phases`` with every ``use:`` expanded (relative to the file's folder)."""
        composer = Composer(path.parent.resolve(), path.parent)
        phases_node = composer.expand(proc_node.get("phases"), "phase", path.resolve(), ("procedure", "phases")) if isinstance(proc_node, MarkedDict) else None
        self.errors.extend(composer.errors)
        return phases_node

    def phases(self, phases_node: Any, walk: _WalkState) -> list[ValidPhase]:
        phases: list[ValidPhase] = []
        phase_ids: dict[str, Mark] = {}
        for pi, pnode in enumerate(phases_node if isinstance(phases_node, MarkedList) else []):
            if isinstance(pnode, Unresolved):
                continue
            phase = self.phase(pnode, ("procedure", "phases", pi), phases_node.mark_of(pi), walk, phase_ids)
            if phase is not None:
                phases.append(phase)
            self.flush_plan_checks_if_many()  # between phases: a subtask's plans are checked together
        return phases

    def phase(self, pnode: Any, ploc: tuple, pmark: Mark, walk: _WalkState, phase_ids: dict[str, Mark]) -> ValidPhase | None:
        """One phase: a new id, its subtasks in order, and the release of what they still hold at its end."""
        pspec = validate_model(PhaseSpec, pnode, ploc, self.errors, pmark)
        if pspec is None:
            return None
        if pspec.id in phase_ids:
            self.error(pnode.mark_of("id"), ploc + ("id",), f"duplicate phase id '{pspec.id}' (first defined at line {phase_ids[pspec.id].line})")
        phase_ids.setdefault(pspec.id, pmark)
        walk.holders, walk.written, walk.marked = {}, {}, {}
        subs: list[ValidSubtask] = []
        snodes = pnode["subtasks"]
        for si, snode in enumerate(snodes):
            if isinstance(snode, Unresolved):
                continue
            sub = self.subtask(snode, ploc + ("subtasks", si), snodes.mark_of(si), walk)
            if sub is not None:
                subs.append(sub)
        return ValidPhase(pspec, subs, self.releases(walk), Loc(ploc))

    def releases(self, walk: _WalkState) -> list[tuple[ValidSubtask, list[PrimitiveCall]]]:
        """The plans that release what the phase's holders still hold at its end, each checked from
        where its holder left the arm (a holder whose point the operator marks: at run time)."""
        releases = []
        for holder in walk.holders.values():
            arm = holder.spec.arm
            assert arm is not None and holder.plugin is not None and holder.plan_ctx is not None  # a holder has its arm (follow_arm)
            state = walk.arm_state.get(arm)
            marked = walk.marked.get(holder.id) == arm and state is None  # its release is checked at run time
            if not marked and (state is None or state.holding != holder.id):
                continue
            written = walk.written[holder.id]
            try:
                calls = holder.plugin.release_plan(holder.plan_ctx)
            except PlanError as exc:
                self.plan_error(exc, written)
                continue
            if state is not None and not marked:
                walk.arm_state[arm] = self.check_calls(calls, state, walk.limits[arm], holder.id, written)
            releases.append((holder, calls))
        return releases

    def subtask(self, node: Any, loc: tuple, mark: Mark, ctx: _WalkState) -> ValidSubtask | None:
        """One subtask: its schema, its place in the order, its plugin, arm and primitives, its params
        and requirements, and its plan (checked against its arm's limits when it is known now)."""
        spec = validate_model(SubtaskSpec, node, loc, self.errors, mark)
        if spec is None:
            ctx.remember_invalid(node, mark)
            return None
        self.check_order(spec, node, loc, mark, ctx)
        if spec.performed_by == "surgeon":
            return ValidSubtask(spec, None, None, None, Loc(loc), mark)
        plugin: SubtaskPlugin | None = self.registry.subtask(spec.type or "")
        if plugin is None:
            self.error(node.mark_of("type"), loc + ("type",), f"unknown subtask type '{spec.type}'{did_you_mean(spec.type or '', self.registry.names('subtask'))}")
            return None
        limits, arm_ok = self.arm_of(plugin, spec, node, loc, mark, ctx)
        primitives_ok = self.primitives_fit(plugin, spec, node, loc, mark)
        params = self.params_once(plugin.Params, node["params"] if "params" in node else None, loc + ("params",), mark)
        calls = self.primitive_calls(node, spec, loc, limits)
        if params is None or not (arm_ok and primitives_ok):
            ctx.invalid.add(spec.id)
            return None
        where = Loc(loc)  # one object for the subtask, its plan context and its written form
        pctx = PlanContext(spec, params, spec.arm, limits, calls, self.registry, where, mark)
        self.requirements(plugin, pctx, node, loc, ctx)
        self.plugin_checks(plugin, pctx, node, loc, mark, ctx)
        written = _Written(node, where, mark, pctx)
        try:
            plan = plugin.static_plan(pctx)
        except PlanError as exc:
            self.plan_error(exc, written)
            return None
        sub = ValidSubtask(spec, plugin, pctx, plan, where, mark)
        if limits is not None and spec.arm is not None:
            self.follow_arm(sub, plugin, spec.arm, limits, written, ctx)
        return sub

    def check_order(self, spec: SubtaskSpec, node: MarkedDict, loc: tuple, mark: Mark, ctx: _WalkState) -> None:
        """A new id, and ``after`` naming only earlier subtasks; then the subtask counts as seen."""
        if spec.id in ctx.seen:
            self.error(node.mark_of("id"), loc + ("id",), f"duplicate subtask id '{spec.id}' (first defined at line {ctx.seen[spec.id].line})")
        for j, dep in enumerate(spec.after):
            if dep in ctx.seen and dep != spec.id:
                continue
            dmark = node["after"].mark_of(j) if isinstance(node.get("after"), MarkedList) else node.mark_of("after")
            if dep == spec.id:
                self.error(dmark, loc + ("after", j), f"subtask '{spec.id}' cannot come after itself")
            elif dep in ctx.all_ids:
                self.error(dmark, loc + ("after", j), f"'{dep}' comes later in the procedure; 'after' may only name earlier subtasks")
            else:
                self.error(dmark, loc + ("after", j), f"unknown subtask '{dep}'{did_you_mean(dep, ctx.seen)}")
        ctx.seen.setdefault(spec.id, mark)
        ctx.order.append(spec.id)

    def arm_of(self, plugin: SubtaskPlugin, spec: SubtaskSpec, node: MarkedDict, loc: tuple, mark: Mark, ctx: _WalkState) -> tuple[ArmLimits | None, bool]:
        """The limits of the subtask's arm (None: it uses none, or it is unknown), and whether the
        arm is as the subtask's type needs."""
        if not plugin.needs_arm:
            if spec.arm is not None:
                self.error(node.mark_of("arm"), loc + ("arm",), f"subtask type '{spec.type}' uses no arm")
            return None, True
        if spec.arm is None:
            self.error(mark, loc, f"subtask type '{spec.type}' needs an 'arm'")
            return None, False
        if spec.arm not in ctx.limits:
            if ctx.setup_ok:
                self.error(node.mark_of("arm"), loc + ("arm",), f"unknown arm '{spec.arm}'{did_you_mean(spec.arm, ctx.limits)}")
            return None, False
        return ctx.limits[spec.arm], True

    def primitives_fit(self, plugin: SubtaskPlugin, spec: SubtaskSpec, node: MarkedDict, loc: tuple, mark: Mark) -> bool:
        """Whether the subtask has a ``primitives`` list exactly when its type takes one."""
        if plugin.accepts_primitives and spec.primitives is None:
            self.error(mark, loc, f"subtask type '{spec.type}' needs a 'primitives' list")
            return False
        if not plugin.accepts_primitives and spec.primitives is not None:
            self.error(node.mark_of("primitives"), loc + ("primitives",), f"subtask type '{spec.type}' takes no 'primitives' (its plan comes from its params)")
            return False
        return True

    def plugin_checks(self, plugin: SubtaskPlugin, pctx: PlanContext, node: MarkedDict, loc: tuple, mark: Mark, ctx: _WalkState) -> None:
        """The plugin's own checks against the setup, each at the param it names."""
        if ctx.setup is None:
            return
        params_node = node.get("params")
        for field_name, message in plugin.check(pctx, ctx.setup):
            where = params_node.mark_of(field_name) if isinstance(params_node, MarkedDict) and field_name in params_node else mark
            self.error(where, loc + ("params", field_name), message)

    def follow_arm(self, sub: ValidSubtask, plugin: SubtaskPlugin, arm: str, limits: ArmLimits, written: _Written, ctx: _WalkState) -> None:
        """The subtask's plan checked from where the previous one left ``arm``; where it leaves the
        arm, and whether it still holds tissue there (released at the end of the phase)."""
        assert sub.plan_ctx is not None
        state = ctx.arm_state.get(arm) or limits.safe_state()
        if sub.plan is None:
            ctx.arm_state[arm] = None  # unknown until run time; assume the safe pose next
            if plugin.holds_tissue and _marked_by_the_operator(sub.plan_ctx.params):  # holds from run time on, at the operator's point
                ctx.holders[sub.id], ctx.written[sub.id], ctx.marked[sub.id] = sub, written, arm
            return
        end = self.check_calls(sub.plan, state, limits, sub.id, written)
        ctx.arm_state[arm] = end
        if plugin.holds_tissue and end is not None and end.holding == sub.id:
            ctx.holders[sub.id] = sub
            ctx.written[sub.id] = written

    def plan_error(self, exc: PlanError, written: _Written) -> None:
        """A plugin's :class:`PlanError`, at the param it names if it names one."""
        if exc.param is not None:
            self.error(*written.param_site(exc.param), str(exc))
        else:
            self.error(written.mark, written.loc, str(exc))

    def requirements(self, plugin: SubtaskPlugin, pctx: PlanContext, node: MarkedDict, loc: tuple, ctx: _WalkState) -> None:
        params_node = node.get("params")

        def where(field: str | None) -> tuple[Mark, tuple]:
            if field and isinstance(params_node, MarkedDict) and field in params_node:
                return params_node.mark_of(field), loc + ("params", field)
            return node.mark, loc

        for req in plugin.requirements(pctx):
            mark, rloc = where(req.field)
            if req.kind == "camera":
                if not ctx.cameras:
                    self.error(mark, rloc, f"subtask type '{plugin.name}' needs a camera, and setup.cameras is empty")
                elif req.target is not None and req.target not in ctx.cameras:
                    self.error(mark, rloc, f"unknown camera '{req.target}'{did_you_mean(req.target, ctx.cameras)}")
            elif req.kind == "jaw":
                if pctx.limits is not None and pctx.limits.jaw is None:
                    self.error(mark, rloc, f"subtask type '{plugin.name}' needs a jaw, and arm '{pctx.arm}' has none")
            elif req.kind == "holding":
                holder = ctx.holders.get(req.target or "")
                holder_state = ctx.arm_state.get(holder.spec.arm or "") if holder is not None else None
                held_from_run_time = holder is not None and ctx.marked.get(holder.id) == holder.spec.arm and holder_state is None
                if holder is not None and not held_from_run_time and (holder_state is None or holder_state.holding != holder.id):
                    self.error(mark, rloc, f"'{req.target}' no longer holds the tissue here (released earlier in the phase)")
                elif holder is None and req.target in ctx.invalid:
                    pass  # its own errors are reported; that it holds nothing follows from them
                elif holder is None:
                    in_phase = [h for h in ctx.holders]
                    self.error(
                        mark,
                        rloc,
                        f"needs '{req.target}' to be an earlier subtask of this phase that holds the tissue"
                        f"{did_you_mean(req.target or '', in_phase) if in_phase else ' (no retraction holds tissue here)'}",
                    )
                elif holder.spec.arm == pctx.arm:
                    self.error(mark, rloc, f"'{req.target}' holds the tissue with arm '{pctx.arm}', the arm this subtask needs")

    def check_calls(self, calls: list[PrimitiveCall], state: ArmState, limits: ArmLimits, subtask_id: str, written: _Written) -> ArmState:
        """Plan ``calls`` (of the subtask ``written``) in turn from ``state``; their checks are
        queued in the arm's batch."""
        batch = self.batches.get(limits.name)
        if batch is None:
            batch = self.batches[limits.name] = PlanBatch(limits)
        safe_stops = self.safe_stops.get(limits.name)
        if safe_stops is None:
            safe_stops = self.safe_stops[limits.name] = _SafeStopChecks(limits)
        for call in calls:
            plan = call.primitive.plan(call.params, PlanInput(state, limits, subtask_id))
            state = batch.add(plan, state, (call, plan, written))
            for index, step in enumerate(plan.steps):
                if type(step) is Move:
                    safe_stops.add_start(step.target, call, step.label, index)
        return state

    def check_safe_stops(self, limits: dict[str, ArmLimits]) -> None:
        """Plan every arm's safe stop (:func:`~spm.plan.motion.safe_stop_plan`) from its safe pose
        (a fault on the first command stops it there) and from every pose a checked plan moves it
        to, and check each against the arm's limits: the guarded arm would refuse at run time a step
        that fails here, and leave the arm where the fault caught it. One problem per arm, step
        (jaw, withdraw, retreat) and kind, at the ``safe_stop`` field that sets it, with the first
        pose it starts from and how many others. The poses are checked as plan checks are
        flushed (:meth:`flush_plan_checks`), those still waiting here."""
        for name, lim in limits.items():
            checks = self.safe_stops.get(name) or _SafeStopChecks(lim)
            checks.check_waiting()
            for (label, kind), (origin, violation, count) in checks.found.items():
                loc = ("setup", "arms", name, *_SAFE_STOP_FIELDS.get((label, kind), "safe_stop").split("."))
                mark = locate(self.setup_node, loc[1:]) if self.setup_node is not None else None
                self.error(mark, loc, f"the safe stop of {name}{_stop_origin(label, origin, count)} would be refused at run time: {label}: {violation}")

    def flush_plan_checks(self) -> None:
        """Check every plan queued, and the safe stops from the poses they reach, and let the
        queues go. A problem traced to a param of its subtask is kept for
        :meth:`report_problems_at_params`, a safe stop's for :meth:`check_safe_stops`; others are
        reported at the call, with the waypoint. A move that starts outside the workspace is not
        reported: the step that ended there is."""
        for batch in self.batches.values():
            for (call, plan, written), index, violation in batch.problems(from_outside=False):
                mark, loc, at_param = written.problem_site(call, violation)
                if at_param:
                    self.problems_at_params.setdefault((mark, loc, violation), []).append(str(call.loc[-1]))
                else:
                    label = getattr(plan.steps[index], "label", "step")
                    self.error(mark, loc, f"waypoint {index + 1} ({label}): {violation}")
        self.batches.clear()
        for safe_stops in self.safe_stops.values():
            safe_stops.check_waiting()

    def flush_plan_checks_if_many(self) -> None:
        """:meth:`flush_plan_checks` once :data:`FLUSH_STEPS` steps are queued: a long workflow's
        plans are then freed as it goes rather than all kept to its end (fewer objects for the
        garbage collector to walk), and the batches stay large enough to pay."""
        if sum(batch.queued() for batch in self.batches.values()) >= FLUSH_STEPS:
            self.flush_plan_checks()

    def report_problems_at_params(self) -> None:
        """Each plan problem traced to a param, once at that param, with the calls it shows in (a
        speed used by three moves is one error)."""
        for (mark, loc, violation), calls in self.problems_at_params.items():
            self.error(mark, loc, f"{violation} (in {', '.join(dict.fromkeys(calls))})")
        self.problems_at_params.clear()


class _SafeStopChecks:
    """One arm's safe stop, checked from its safe state and from each distinct pose a checked plan
    moves it to, in the order they are planned; the poses wait in :attr:`waiting` until
    :meth:`check_waiting`, so that a long workflow's are checked (and let go) as it goes."""

    def __init__(self, limits: ArmLimits):
        self.limits = limits
        self.seen: set[tuple[bytes, bytes]] = set()
        """Every pose added so far (position and rotation as bytes): each is checked once."""
        self.waiting: list[tuple[Pose, tuple[PrimitiveCall, str, int]]] = []
        """Poses not checked yet, each with where it is planned: ``(call, step label, step index)``."""
        self.safe_state_checked = False
        self.found: dict[tuple[str, str], tuple[tuple[PrimitiveCall, str, int] | None, Violation, int]] = {}
        """``{(step label, violation kind): (first origin, its violation, how many origins)}``, in
        the order first found; origin None for the safe state."""

    def add_start(self, pose: Pose, call: PrimitiveCall, step_label: str, index: int) -> None:
        """A pose step ``index`` (``step_label``) of ``call`` moves the arm to; a safe stop may start there."""
        key = (pose.position.tobytes(), pose.rotation.tobytes())
        if key not in self.seen:
            self.seen.add(key)
            self.waiting.append((pose, (call, step_label, index)))

    def check_waiting(self) -> None:
        """Plan and check, in one batch, the safe stop from the safe state (the first time) and
        from every waiting pose, adding what breaks a limit to :attr:`found`. A move that starts
        outside the workspace is left out (the step that got there is the problem)."""
        limits, batch = self.limits, PlanBatch(self.limits)
        safe = limits.safe_state()
        origins: list[tuple[PrimitiveCall, str, int] | None] = [] if self.safe_state_checked else [None]
        states = [] if self.safe_state_checked else [safe]
        origins += [origin for _pose, origin in self.waiting]
        states += [ArmState(pose, safe.jaw_rad) for pose, _origin in self.waiting]
        self.safe_state_checked, self.waiting = True, []
        for start, origin, stop in zip(states, origins, safe_stop_plans(limits, states)):
            batch.add(stop, start, (origin, stop))
        for (origin, stop), index, violation in batch.problems(from_outside=False):
            key = (stop.steps[index].label, violation.kind)
            first = self.found.get(key)
            self.found[key] = (origin, violation, 1) if first is None else (first[0], first[1], first[2] + 1)


def _stop_origin(label: str, origin: tuple[PrimitiveCall, str, int] | None, count: int) -> str:
    """Where a safe stop that breaks a limit starts, for its message: nothing for the jaw move (the
    same from every pose), else the safe pose or the planned waypoint, and how many others."""
    if label == "safe_stop_jaw":
        return ""
    if origin is None:
        where = " from its safe pose"
    else:
        call, step_label, index = origin
        where = f" from waypoint {index + 1} ({step_label}) of {call.loc}"
    return where + (f" (and from {count - 1} other planned pose{'s' if count > 2 else ''})" if count > 1 else "")


_SAFE_STOP_FIELDS = {
    ("safe_stop_jaw", "jaw_angle"): "safe_stop.jaw_open_deg",
    ("withdraw", "workspace"): "safe_stop.withdraw_mm",
    ("withdraw", "wrist"): "safe_stop.withdraw_mm",
    ("withdraw", "speed"): "safe_stop.speed_mm_s",
    ("withdraw", "timeout"): "safe_stop.speed_mm_s",
    ("retreat", "workspace"): "safe_stop.retreat",
    ("retreat", "speed"): "safe_stop.speed_mm_s",
    ("retreat", "timeout"): "safe_stop.speed_mm_s",
}
"""The ``setup.arms.<arm>`` field that sets what a safe-stop step breaks, by (step label, violation
kind); anything else: ``safe_stop``. (``jaw: close`` closes to ``jaw.grasp_deg``, which its model
keeps inside the jaw's range.)"""

_PLAIN = frozenset((str, int, float, bool, type(None)))

FLUSH_STEPS = 300
"""The plan checks queued are run (and their plans freed) between phases once this many steps
are queued (see :meth:`Validator.flush_plan_checks_if_many`): a few phases' worth, so that most
plans are freed before the garbage collector moves them to its oldest generation, whose
collections walk every object kept (on 10,000 subtasks: 9 full collections rather than 12 with
5,000), and batches still of hundreds of steps."""


def _plain_key(params: Any) -> tuple | None:
    """A hashable key equal for equal params of plain scalars, types and the sign of zero
    included (strict validation tells ``1``, ``1.0`` and ``true`` apart, which compare equal, and
    keeps ``-0.0``); None for anything else, a list for instance."""
    if type(params) is not MarkedDict:
        return None
    key = []
    for name, value in params.items():
        kind = type(value)
        if kind not in _PLAIN:
            return None
        key.append((name, kind, value, math.copysign(1.0, value) if kind is float else 0.0))  # -0.0 == 0.0
    return tuple(key)


@dataclass
class _WalkState:
    setup: SetupSpec | None
    limits: dict[str, ArmLimits]
    cameras: dict
    setup_ok: bool
    all_ids: set[str]
    seen: dict[str, Mark] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)
    arm_state: dict[str, ArmState | None] = field(default_factory=dict)
    holders: dict[str, ValidSubtask] = field(default_factory=dict)
    marked: dict[str, str] = field(default_factory=dict)
    """Holders whose grasp point the operator marks at run time (``operator`` params), by id: their
    arm. Their plan and release are checked at run time, once the mark is given."""
    written: dict[str, _Written] = field(default_factory=dict)
    """The holders as written (their release plans are checked at the end of the phase)."""
    invalid: set[str] = field(default_factory=set)
    """Subtasks whose params or arm were refused: a requirement naming one is not reported again."""

    def remember_invalid(self, node: Any, mark: Mark) -> None:
        """A subtask whose schema was refused still counts as seen, if it has an id: a later
        ``after`` naming it is not reported again."""
        if isinstance(node, MarkedDict) and isinstance(node.get("id"), str):
            self.seen[node["id"]] = mark
            self.order.append(node["id"])


def _all_ids(phases: Any) -> set[str]:
    ids: set[str] = set()
    for phase in phases if isinstance(phases, list) else []:
        if isinstance(phase, dict):
            subtasks = phase.get("subtasks")
            for sub in subtasks if isinstance(subtasks, list) else []:
                if isinstance(sub, dict) and isinstance(sub.get("id"), str):
                    ids.add(sub["id"])
    return ids


def validate_file(path: str | Path, registry: Registry | None = None, backend: str | None = None) -> Workflow:
    """Validate the workflow at ``path``; raise :class:`WorkflowError` with every problem found."""
    return _validate_file(path, registry, backend)


def _validate_file(path: str | Path, registry: Registry | None, backend: str | None) -> Workflow:
    if registry is None:
        from spm.plugins import get_registry

        registry = get_registry()
    path = Path(path)
    doc, errors = _read_document(path)
    v = Validator(registry, backend)
    v.base_dir = path.parent
    v.errors.extend(errors)
    if not _top_level(doc, v.errors):
        raise WorkflowError(v.errors)
    setup, backend_name, options = v.setup(doc["setup"])
    limits = v.arm_limits(doc["setup"], setup)
    procedure = validate_model(ProcedureSpec, doc["procedure"], ("procedure",), v.errors)
    phases_node = v.expanded_phases(doc["procedure"], path)
    walk = _WalkState(setup, limits, setup.cameras if setup else {}, setup is not None, _all_ids(phases_node))
    phases = v.phases(phases_node, walk)
    v.flush_plan_checks()
    v.report_problems_at_params()
    v.check_safe_stops(limits)
    if v.errors or procedure is None or setup is None or backend_name is None or options is None:
        raise WorkflowError(v.errors or [Diagnostic.at(doc.mark, "", "invalid workflow")])
    return Workflow(path, procedure, phases, setup, backend_name, options, registry, limits, v.scene)


def _read_document(path: Path) -> tuple[MarkedDict, list[Diagnostic]]:
    """The document's top-level mapping and the problems reading it found (duplicate keys, ...);
    :class:`WorkflowError` if it has no top-level mapping."""
    display = str(path)
    doc, errors = read_yaml_file(path, display)
    if doc is None and errors:
        raise WorkflowError(errors)
    if not isinstance(doc, MarkedDict):
        raise WorkflowError(errors + [Diagnostic.at(getattr(doc, "mark", Mark(display, 1, 1)), "", "the top level must be a mapping with 'spm', 'procedure' and 'setup'")])
    return doc, errors


def _marked_by_the_operator(params) -> bool:
    """Whether any of a subtask's params is ``operator``: given by the operator at run time."""
    from spm.console.operator import OPERATOR_VALUE

    return any(getattr(params, name, None) == OPERATOR_VALUE for name in type(params).model_fields)
