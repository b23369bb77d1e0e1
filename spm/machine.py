"""Building a subtask's ``transitions`` state machine with the safety tail every subtask shares.

The tail: from every working state, ``fail`` / ``abort`` / ``refuse`` go to ``safe_stop``; from
``safe_stop``, ``stopped`` goes to ``fault``, ``aborted`` or ``refused`` depending on the outcome.
``done`` is reached by the plugin's own transitions. Terminal states map to run statuses as in
:data:`TERMINAL_STATUS`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from transitions import Machine

if TYPE_CHECKING:
    from spm.subtask import SubtaskPlugin

TERMINAL_STATUS = {"done": "succeeded", "fault": "failed", "aborted": "aborted", "refused": "refused"}
SAFE_STOP = "safe_stop"
FAILURE_TRIGGERS = {"failed": "fail", "aborted": "abort", "refused": "refuse"}


def machine_definition(plugin: "SubtaskPlugin") -> dict:
    """States, transitions and initial state of ``plugin``'s machine, safety tail included."""
    working = list(plugin.states)
    for reserved in [SAFE_STOP, *TERMINAL_STATUS]:
        if reserved in working:
            raise ValueError(f"subtask {plugin.name!r} declares the reserved state {reserved!r}")
    transitions = [dict(t) for t in plugin.transitions]
    transitions += [{"trigger": trig, "source": working, "dest": SAFE_STOP} for trig in FAILURE_TRIGGERS.values()]
    transitions += [
        {"trigger": "stopped", "source": SAFE_STOP, "dest": "fault", "conditions": "outcome_failed"},
        {"trigger": "stopped", "source": SAFE_STOP, "dest": "aborted", "conditions": "outcome_aborted"},
        {"trigger": "stopped", "source": SAFE_STOP, "dest": "refused", "conditions": "outcome_refused"},
    ]
    return {
        "states": working + [SAFE_STOP, *TERMINAL_STATUS],
        "transitions": transitions,
        "initial": plugin.initial,
    }


def build_machine(plugin: "SubtaskPlugin", model: object, **kwargs) -> Machine:
    """A machine driving ``model`` (a :class:`spm.subtask.SubtaskRun`)."""
    definition = machine_definition(plugin)
    return Machine(model=model, auto_transitions=False, ignore_invalid_triggers=False, **definition, **kwargs)


class _Model:
    def outcome_failed(self) -> bool:  # pragma: no cover - never evaluated while drawing
        return False

    outcome_aborted = outcome_refused = outcome_failed


def mermaid(plugin: "SubtaskPlugin") -> str:
    """The machine as a Mermaid ``stateDiagram-v2`` (no graphviz needed)."""
    from transitions.extensions import GraphMachine

    model = _Model()
    GraphMachine(model=model, auto_transitions=False, graph_engine="mermaid", show_conditions=True, **machine_definition(plugin))
    text = model.get_graph().draw(None)
    if text.startswith("---"):  # transitions writes a bare title line; Mermaid front matter wants 'title:'
        end = text.index("---", 3) + 3
        text = f"---\ntitle: {plugin.name}\n---" + text[end:]
    return text
