"""Building a subtask's ``transitions`` state machine with the safety tail every subtask shares,
and checking a plugin's machine against the contract before it is ever run.

The tail: from every working state, ``fail`` / ``abort`` / ``refuse`` go to ``safe_stop``; from
``safe_stop``, ``stopped`` goes to ``fault``, ``aborted`` or ``refused`` depending on the outcome.
``done`` is reached by the plugin's own transitions. Terminal states map to run statuses as in
:data:`TERMINAL_STATUS`. The tail's triggers belong to the engine: a handler never returns them, it
raises (:class:`~spm.subtask.Refusal`, :class:`~spm.subtask.SubtaskAbort`,
:class:`~spm.backend.BackendError`) and the engine fires the trigger with the reason.
"""

from __future__ import annotations

import typing
from typing import TYPE_CHECKING, Any, Literal, get_args, get_origin

from transitions import Machine

if TYPE_CHECKING:
    from spm.subtask import SubtaskPlugin

TERMINAL_STATUS = {"done": "succeeded", "fault": "failed", "aborted": "aborted", "refused": "refused"}
SAFE_STOP = "safe_stop"
FAILURE_TRIGGERS = {"failed": "fail", "aborted": "abort", "refused": "refuse"}
STOPPED = "stopped"
ENGINE_TRIGGERS = frozenset({*FAILURE_TRIGGERS.values(), STOPPED})
"""Triggers only the engine fires: a plugin's transitions and handlers may not use them."""

HOW_TO_STOP = (
    "raise spm.subtask.Refusal(reason) (perception or a precondition says do not act), "
    "spm.subtask.SubtaskAbort(reason) (a limit was reached) or a spm.backend.BackendError (a fault); "
    "the engine then takes the subtask through safe_stop with that reason"
)


def machine_definition(plugin: SubtaskPlugin) -> dict:
    """States, transitions and initial state of ``plugin``'s machine, safety tail included."""
    working = list(plugin.states)
    for reserved in [SAFE_STOP, *TERMINAL_STATUS]:
        if reserved in working:
            raise ValueError(f"subtask {plugin.name!r} declares the reserved state {reserved!r}")
    transitions = [dict(t) for t in plugin.transitions]
    transitions += [{"trigger": trig, "source": working, "dest": SAFE_STOP} for trig in FAILURE_TRIGGERS.values()]
    transitions += [
        {"trigger": STOPPED, "source": SAFE_STOP, "dest": "fault", "conditions": "outcome_failed"},
        {"trigger": STOPPED, "source": SAFE_STOP, "dest": "aborted", "conditions": "outcome_aborted"},
        {"trigger": STOPPED, "source": SAFE_STOP, "dest": "refused", "conditions": "outcome_refused"},
    ]
    return {
        "states": working + [SAFE_STOP, *TERMINAL_STATUS],
        "transitions": transitions,
        "initial": plugin.initial,
    }


def build_machine(plugin: SubtaskPlugin, model: object, **kwargs) -> Machine:
    """A machine driving ``model`` (a :class:`spm.subtask.SubtaskRun`)."""
    definition = machine_definition(plugin)
    return Machine(model=model, auto_transitions=False, ignore_invalid_triggers=False, **definition, **kwargs)


def machine_working_states(machine: Machine) -> list[str]:
    """The plugin's own states of a built machine (not the safety tail)."""
    return [name for name in machine.states if name != SAFE_STOP and name not in TERMINAL_STATUS]


def returned_trigger_problem(machine: Machine, state: str, trigger: object) -> str | None:
    """Why ``trigger``, returned by the handler of ``state``, cannot be fired (None: it can)."""
    if trigger in ENGINE_TRIGGERS:
        return f"do_{state}() returned {trigger!r}, which only the engine fires: to stop, {HOW_TO_STOP}"
    own = sorted(t for t in machine.get_triggers(state) if t not in ENGINE_TRIGGERS)
    if not isinstance(trigger, str) or trigger not in own:
        return f"do_{state}() returned {trigger!r}, which is not a trigger from state {state!r} (its triggers: {', '.join(own) or 'none'})"
    return None


def _sources(transition: dict, working: list[str]) -> list[str]:
    source = transition.get("source")
    if source == "*":
        return list(working)
    return [source] if isinstance(source, str) else list(source or [])


def triggers_from(plugin: SubtaskPlugin, state: str) -> list[str]:
    """The plugin's own triggers that may fire from working state ``state``."""
    working = list(plugin.states)
    return sorted({t["trigger"] for t in plugin.transitions if state in _sources(t, working)})


def declared_triggers(handler: Any) -> list[str] | None:
    """The triggers a handler says it returns (``-> Literal["a", "b"]``), or None if it does not say."""
    try:
        hints = typing.get_type_hints(handler)
    except Exception:  # noqa: BLE001 - an annotation we cannot resolve says nothing
        return None
    returned = hints.get("return")
    if get_origin(returned) is Literal:
        return [str(a) for a in get_args(returned)]
    return None


def contract_problems(plugin: SubtaskPlugin) -> list[str]:
    """What is wrong with ``plugin``'s machine, found without running it (empty: nothing).

    Checked: reserved state and trigger names; the initial state; that every transition's source
    and destination exist and that none jumps to a terminal state other than ``done`` (that would
    skip the safe stop); that every working state has its ``do_<state>`` handler on ``run_class``
    and is reachable from the initial state, and that ``done`` is reachable; and, for handlers
    annotated ``-> Literal[...]``, that each trigger they may return can fire from their state.
    """
    problems: list[str] = []
    working = list(plugin.states)
    for reserved in [SAFE_STOP, *TERMINAL_STATUS]:
        if reserved in working:
            problems.append(f"declares the reserved state {reserved!r} (the engine adds it)")
    if plugin.initial not in working:
        problems.append(f"initial state {plugin.initial!r} is not one of its states {working}")
    known = set(working) | {"done"}
    for t in plugin.transitions:
        trig = t.get("trigger")
        if trig in ENGINE_TRIGGERS:
            problems.append(f"transition {t} uses the engine's trigger {trig!r}: to stop, {HOW_TO_STOP}")
        for src in _sources(t, working):
            if src not in working:
                problems.append(f"transition {trig!r} starts from {src!r}, which is not a working state")
        dest = t.get("dest")
        if dest in TERMINAL_STATUS and dest != "done" or dest == SAFE_STOP:
            problems.append(f"transition {trig!r} goes straight to {dest!r}, skipping the safe stop: {HOW_TO_STOP}")
        elif dest not in known:
            problems.append(f"transition {trig!r} goes to {dest!r}, which is not a state")
    for state in working:
        handler = getattr(plugin.run_class, f"do_{state}", None)
        if not callable(handler):
            problems.append(f"state {state!r} has no handler: {plugin.run_class.__name__}.do_{state}()")
            continue
        declared = declared_triggers(handler)
        for trig in declared or []:
            if trig in ENGINE_TRIGGERS:
                problems.append(f"do_{state} may return the engine's trigger {trig!r}: instead, {HOW_TO_STOP}")
            elif trig not in triggers_from(plugin, state):
                problems.append(
                    f"do_{state} may return {trig!r}, which is not a trigger from state {state!r} "
                    f"(its triggers: {', '.join(triggers_from(plugin, state)) or 'none'})"
                )
    reached = _reachable(plugin, working)
    for state in working:
        if state not in reached:
            problems.append(f"state {state!r} cannot be reached from the initial state {plugin.initial!r}")
    if "done" not in reached:
        problems.append("no transition leads to 'done': the subtask could never succeed")
    return problems


def _reachable(plugin: SubtaskPlugin, working: list[str]) -> set[str]:
    seen, todo = {plugin.initial}, [plugin.initial]
    while todo:
        state = todo.pop()
        for t in plugin.transitions:
            dest = t.get("dest")
            if state in _sources(t, working) and isinstance(dest, str) and dest not in seen:
                seen.add(dest)
                todo.append(dest)
    return seen


class _Model:
    def outcome_failed(self) -> bool:  # pragma: no cover - never evaluated while drawing
        return False

    outcome_aborted = outcome_refused = outcome_failed


def mermaid(plugin: SubtaskPlugin) -> str:
    """The machine as a Mermaid ``stateDiagram-v2`` (no graphviz needed): its states and
    transitions only, without the styling ``transitions`` adds to show a live machine (the
    ``classDef`` lines and a ``Class STATE s_...`` line per state, which marks the initial state
    "active")."""
    import re

    from transitions.extensions import GraphMachine

    model = _Model()
    GraphMachine(model=model, auto_transitions=False, graph_engine="mermaid", show_conditions=True, **machine_definition(plugin))
    text = model.get_graph().draw(None)  # type: ignore[attr-defined]  # GraphMachine adds get_graph to the model
    if text.startswith("---"):  # transitions writes a bare title line; Mermaid front matter wants 'title:'
        end = text.index("---", 3) + 3
        text = f"---\ntitle: {plugin.name}\n---" + text[end:]
    styling = re.compile(r"^\s*(?:classDef\s|[cC]lass\s+\S+\s+s_\w+\s*$)")
    lines = [line.rstrip() for line in text.splitlines() if not styling.match(line)]
    kept = [line for i, line in enumerate(lines) if line or (i > 0 and lines[i - 1])]  # no runs of blank lines
    return "\n".join(kept).strip("\n") + "\n"
