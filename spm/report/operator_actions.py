"""The operator's actions on the console (``spm run --console``) as the page shows them: a section
of their own (who, when, what, in the order recorded) and markers on the timelines.

The events (:data:`~spm.report.model.OPERATOR_TYPES`): ``operator`` (an action the operator took:
pause, resume, stop, a hand-over confirmed or declined, a mark given; recorded by the engine at
its next safe point), ``operator_mark`` and ``operator_mark_refused`` (a subtask took or refused
the mark), ``paused`` and ``resumed`` (the run held every arm, and went on). Everything the record
says is text here: escaped, never markup."""

from __future__ import annotations

from spm.report import fmt
from spm.report.fmt import esc
from spm.report.model import META_FIELDS, OperatorAction, OperatorLog
from spm.report.timeline import Marker

OPERATOR_COLOUR = "#1a5fb4"
"""The operator's markers on the timelines (faults are red)."""
ACTIONS = {
    "pause": "paused the run",
    "resume": "resumed the run",
    "stop": "stopped the run",
    "confirm_hand_over": "confirmed the hand-over",
    "decline_hand_over": "declined the hand-over",
    "mark": "gave a mark",
}
"""What an ``operator`` event's ``action`` did, in words."""
_NOT_DETAILS = META_FIELDS | {"action", "who", "when", "reason", "kind"}
"""Fields the table shows in their own columns (or in the "what")."""


def what(action: OperatorAction) -> str:
    """The action in words (plain text)."""
    ev, kind = action.event, action.kind
    if kind == "operator":
        name = ev.get("action")
        return ACTIONS.get(name, f"action {fmt.value(name)}") if isinstance(name, str) else f"action {fmt.value(name)}"
    mark = f"the {fmt.value(ev['kind'])}" if "kind" in ev else "a mark"
    if kind == "operator_mark":
        return f"marked {mark}"
    if kind == "operator_mark_refused":
        return f"{mark} refused: {fmt.value(ev.get('reason'))}"
    if kind == "paused":
        return "the run paused: every arm holds"
    return "the run resumed"


def details(action: OperatorAction) -> str:
    """The event's other compact fields (HTML, escaped): ``request 3 · pixels [[219, 241], ...]``."""
    fields = {k: v for k, v in action.event.items() if k not in _NOT_DETAILS and fmt.is_compact(v)}
    return " · ".join(f'<span class="k">{esc(k)}</span> {esc(fmt.value(v))}' for k, v in fields.items())


def markers(actions: list[OperatorAction]) -> list[Marker]:
    """A marker per action with a simulated time, its tooltip saying who did what."""
    return [Marker(a.t, OPERATOR_COLOUR, (f"{a.who}: " if a.who else "") + f"{what(a)} (t = {a.t:.2f} s)") for a in actions if a.t is not None]


def operator_section(log: OperatorLog, anchors: dict[str, str]) -> str:
    """The section: one row per action kept (the first and the last ones of a huge record, with
    the count of those left out). ``anchors``: subtask id -> the id of its section on the page."""
    head = "<tr><th>#</th><th>t (s)</th><th>when (UTC)</th><th>who</th><th>subtask</th><th>what</th><th>details</th></tr>"

    def row(n: int, a: OperatorAction) -> str:
        sub = "—" if a.subtask is None else (f'<a href="#{anchors[a.subtask]}">{esc(a.subtask)}</a>' if a.subtask in anchors else esc(a.subtask))
        cells = [f"{n:,}", esc(fmt.value(a.t)), esc(a.when or "—"), esc(a.who or "—"), sub, esc(what(a)), details(a)]
        return f'<tr class="op-{esc(a.kind)}">' + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"

    rows = [row(i + 1, a) for i, a in enumerate(log.head)]
    first_tail = log.count - len(log.tail) + 1
    if log.left_out:
        rows.append(f'<tr class="gap"><td colspan="7">… {log.left_out:,} operator actions left out (#{len(log.head) + 1:,} – #{first_tail - 1:,}) …</td></tr>')
    rows += [row(first_tail + i, a) for i, a in enumerate(log.tail)]
    n = log.count
    intro = (f"{n:,} event{'s' if n != 1 else ''} of the operator on the console, in the order recorded; "
             f"the blue markers on the timelines show them (the tooltip says who did what).")
    return (f'<h2 id="operator">Operator actions</h2><p class="muted small">{esc(intro)}</p>'
            f'<div class="scroll"><table class="grid small log operator">{head}{"".join(rows)}</table></div>')
