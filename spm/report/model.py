"""What the record says, as the report shows it: the run, its phases and subtasks, and for each
subtask its state transitions, incidents, iterations and perception (media) events.

Statuses come from ``summary.json`` when there is one, else from the events (``subtask_end``,
terminal states, ``run_end``): a crashed run's record is still reported.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Real

from spm.report.load import Record
from spm.run.machine import TERMINAL_STATUS

INCIDENT_TYPES = ("fault", "safe_stop", "release")
OPERATOR_TYPES = ("operator", "operator_mark", "operator_mark_refused", "paused", "resumed")
"""What the operator did on the console (``spm run --console``): an action taken (``operator``), a
mark given or refused, and the run's pause (every arm holding) and resume."""
META_FIELDS = frozenset({"seq", "type", "t_sim_s", "t_wall_s", "wall_time", "subtask"})
KNOWN_TYPES = frozenset({"run_start", "run_end", "backend", "phase_start", "phase_end", "subtask_start", "subtask_end",
                         "hand_over", "state", "iteration", *INCIDENT_TYPES, *OPERATOR_TYPES})
"""Event types the report shows in their own places; any other type (a plugin's ``ctx.record``)
goes to the generic "Recorded events" list, unless it carries ``images`` or ``series`` (the gallery)."""
LOG_HEAD = 20
"""Events of one type (per subtask) listed from the start ..."""
LOG_TAIL = 5
"""... and from the end; the ones in between are counted, not kept."""
OPERATOR_HEAD = 500
"""The operator's actions listed from the start of the run ..."""
OPERATOR_TAIL = 100
"""... and from its end; the ones in between (a record no console writes) are counted, not kept."""
MAX_ITERATION = 2**53
"""The largest iteration index taken as one (every whole number up to it is exact as a float)."""


def number(value) -> float | None:
    """``value`` as a float if it is a finite real number (not a bool), else None: a record may
    hold NaN or Infinity (JSON from Python), and no time, duration or count of the page is one."""
    kind = type(value)
    if kind is float:  # the common case, without the slower ABC check
        return value if math.isfinite(value) else None
    if kind is int:
        return float(value) if abs(value) < 1e308 else None
    if isinstance(value, Real) and not isinstance(value, bool):
        f = float(value)
        return f if math.isfinite(f) else None
    return None


def iteration_index(value) -> int | None:
    """``value`` as an iteration index (a whole number in [0, :data:`MAX_ITERATION`]), else None."""
    f = number(value)
    if f is None or not f.is_integer() or not 0 <= f <= MAX_ITERATION:
        return None
    return int(f)


def _with_checked_iteration(event: dict) -> dict:
    """``event``, or a copy whose ``iteration`` is its text when it is not an iteration index (NaN,
    -1, 1e30): the page then shows it as written, and numbers no row or plot point by it."""
    if "iteration" not in event or event["iteration"] is None or iteration_index(event["iteration"]) is not None:
        return event
    return {**event, "iteration": str(event["iteration"])}


def _items(value) -> list:
    """``value`` if it is a list, else ``[]`` (a record's field that should hold a list)."""
    return value if isinstance(value, list) else []


@dataclass
class EventLog:
    """The events of one type: the first :data:`LOG_HEAD` and the last :data:`LOG_TAIL` kept, all
    counted, so that 200,000 of them cost a few rows on the page."""

    type: str
    count: int = 0
    head: list[dict] = field(default_factory=list)
    tail: deque = field(default_factory=lambda: deque(maxlen=LOG_TAIL))
    t_first: float | None = None
    t_last: float | None = None

    def add(self, event: dict, t: float | None) -> None:
        self.count += 1
        if t is not None:
            self.t_first = t if self.t_first is None else self.t_first
            self.t_last = t
        if len(self.head) < LOG_HEAD:
            self.head.append(event)
        else:
            self.tail.append(event)

    @property
    def left_out(self) -> int:
        """How many events between the head and the tail are not listed."""
        return self.count - len(self.head) - len(self.tail)


@dataclass(frozen=True)
class OperatorAction:
    """One operator event of the record (:data:`OPERATOR_TYPES`), as the page shows it."""

    kind: str
    """The event's type."""
    t: float | None
    """Simulated time (s, the backend's clock)."""
    when: str | None
    """Wall-clock time (UTC, ISO 8601) of the operator's click where the record has it, else of the event."""
    who: str | None
    subtask: str | None
    """The subtask it names, else the one running."""
    event: dict


@dataclass
class OperatorLog:
    """The operator's actions in order: the first :data:`OPERATOR_HEAD` and the last
    :data:`OPERATOR_TAIL` kept, all counted."""

    count: int = 0
    head: list[OperatorAction] = field(default_factory=list)
    tail: deque = field(default_factory=lambda: deque(maxlen=OPERATOR_TAIL))

    def add(self, action: OperatorAction) -> None:
        self.count += 1
        (self.head if len(self.head) < OPERATOR_HEAD else self.tail).append(action)

    @property
    def kept(self) -> list[OperatorAction]:
        return [*self.head, *self.tail]

    @property
    def left_out(self) -> int:
        return self.count - len(self.head) - len(self.tail)


@dataclass
class Transition:
    seq: int
    t: float | None
    source: str | None
    trigger: str | None
    state: str


@dataclass
class Subtask:
    id: str
    name: str | None = None
    type: str | None = None
    arm: str | None = None
    phase: str | None = None
    in_plan: bool = True
    status: str | None = None
    reason: str | None = None
    iterations: int | None = None
    duration_s: float | None = None
    t_start: float | None = None
    t_end: float | None = None
    started: bool = False
    ended: bool = False
    t_last: float | None = None
    """The time of its last event (where a cut record leaves a subtask that did not end)."""
    transitions: list[Transition] = field(default_factory=list)
    incidents: list[dict] = field(default_factory=list)
    iteration_events: list[dict] = field(default_factory=list)
    media: list[dict] = field(default_factory=list)
    """Events with an ``images`` or a ``series`` mapping."""
    logs: dict[str, EventLog] = field(default_factory=dict)
    """Events of types the report does not otherwise show (a plugin's own ``ctx.record``), per type."""
    operator: list[OperatorAction] = field(default_factory=list)
    """The operator's actions during it (those the run's :class:`OperatorLog` kept)."""

    @property
    def has_details(self) -> bool:
        return bool(self.transitions or self.incidents or self.iteration_events or self.media or self.logs)


@dataclass
class Phase:
    id: str
    name: str | None
    subtasks: list[Subtask]
    status: str | None = None


@dataclass
class Run:
    procedure: str | None = None
    procedure_name: str | None = None
    workflow: str | None = None
    backend: str | None = None
    capabilities: list[str] = field(default_factory=list)
    seed: object = None
    status: str = "incomplete"
    reason: str | None = None
    started_at: str | None = None
    wall_s: float | None = None
    sim_s: float | None = None
    phases: list[Phase] = field(default_factory=list)
    extra: list[Subtask] = field(default_factory=list)
    """Subtasks in the record but not in ``run_start``'s plan (or all, if it is missing)."""
    incidents: list[dict] = field(default_factory=list)
    """Faults and safe stops outside any subtask."""
    logs: dict[str, EventLog] = field(default_factory=dict)
    """Events of unknown types outside any subtask, per type."""
    operator: OperatorLog = field(default_factory=OperatorLog)
    """Every operator action of a console run, in the order recorded."""
    n_events: int = 0
    from_summary: bool = False
    finished: bool = False

    @property
    def subtasks(self) -> list[Subtask]:
        return [s for ph in self.phases for s in ph.subtasks] + self.extra


def build_run(record: Record) -> Run:
    """The run the events (and ``summary.json``, if any) describe; see the module doc."""
    builder = _Builder(record)
    for ev in record.events:
        builder.read(ev)
    run = builder.run
    for action in run.operator.kept:
        if action.subtask is not None:
            builder.subtask(action.subtask).operator.append(action)
    _end_times(run, record.events)
    _apply_summary(run, record.summary, builder.subtask)
    _derive_missing(run)
    return run


@dataclass
class _Seen:
    """One event as the builder reads it."""

    kind: str
    event: dict
    sid: str | None
    """The subtask the event names."""
    sub: Subtask | None
    """That subtask, else the one running."""
    t: float | None
    """Simulated time (s)."""


class _Builder:
    """The run as its events are read in order: the plan from ``run_start``, then each event by
    its kind (:data:`_HANDLERS`) and filed where the page shows it (:meth:`_file`)."""

    def __init__(self, record: Record):
        events = record.events
        self.run = Run(n_events=len(events))
        self.by_id: dict[str, Subtask] = {}
        self.current: Subtask | None = None
        start = next((e for e in events if e["type"] == "run_start"), None)
        if start is not None:
            self._read_plan(start)
        self.run.started_at = _text(events[0].get("wall_time"))
        self.phases = {ph.id: ph for ph in self.run.phases}

    def _read_plan(self, start: dict) -> None:
        run = self.run
        run.procedure = _text(start.get("procedure"))
        run.procedure_name = _text(start.get("procedure_name"))
        run.workflow = _text(start.get("workflow"))
        run.backend = _text(start.get("backend"))
        run.seed = start.get("seed")
        for ph in _items(start.get("phases")):
            if not isinstance(ph, dict):
                continue
            subs = []
            for s in _items(ph.get("subtasks")):
                if isinstance(s, dict) and isinstance(s.get("id"), str) and s["id"] not in self.by_id:
                    sub = Subtask(s["id"], _text(s.get("name")), _text(s.get("type")), _text(s.get("arm")), _text(ph.get("id")))
                    self.by_id[sub.id] = sub
                    subs.append(sub)
            run.phases.append(Phase(str(ph.get("id")), _text(ph.get("name")), subs))

    def subtask(self, sid: str) -> Subtask:
        """The subtask ``sid``; one not in the plan is added to ``run.extra``."""
        if sid not in self.by_id:
            self.by_id[sid] = Subtask(sid, in_plan=False)
            self.run.extra.append(self.by_id[sid])
        return self.by_id[sid]

    def read(self, ev: dict) -> None:
        kind = ev["type"]
        ev = _with_checked_iteration(ev)
        sid = ev.get("subtask") if isinstance(ev.get("subtask"), str) else None
        seen = _Seen(kind, ev, sid, self.subtask(sid) if sid is not None else self.current, number(ev.get("t_sim_s")))
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, seen)
        self._file(seen)

    def _file(self, seen: _Seen) -> None:
        """Where the page shows the event: incidents, iterations, the gallery, or the logs of
        types it has no other place for."""
        kind, ev, sub, t = seen.kind, seen.event, seen.sub, seen.t
        if kind in INCIDENT_TYPES:
            (sub.incidents if sub is not None else self.run.incidents).append(ev)
        if sub is not None:
            if t is not None and sub.started and not sub.ended:
                sub.t_last = t
            if kind == "iteration":
                sub.iteration_events.append(ev)
        is_media = isinstance(ev.get("images"), dict) or isinstance(ev.get("series"), dict)
        if sub is not None and is_media:
            sub.media.append(ev)
        elif kind not in KNOWN_TYPES and not is_media:
            logs = sub.logs if sub is not None else self.run.logs
            if kind not in logs:
                logs[kind] = EventLog(kind)
            logs[kind].add(ev, t)


def _on_backend(b: _Builder, seen: _Seen) -> None:
    b.run.backend = b.run.backend or _text(seen.event.get("name"))
    b.run.capabilities = [str(c) for c in _items(seen.event.get("capabilities"))]


def _on_subtask_start(b: _Builder, seen: _Seen) -> None:
    """``subtask_start``, or ``hand_over`` (a subtask the surgeon performs)."""
    sub = seen.sub
    if sub is None:
        return
    sub.started, sub.t_start = True, seen.t
    sub.type = sub.type or _text(seen.event.get("subtask_type"))
    sub.arm = sub.arm or _text(seen.event.get("arm"))
    b.current = sub


def _on_state(b: _Builder, seen: _Seen) -> None:
    ev, sub = seen.event, seen.sub
    if seen.sid is None or sub is None or not isinstance(ev.get("state"), str):
        return
    if not sub.started:
        sub.started, sub.t_start = True, seen.t
    sub.transitions.append(Transition(_int(ev.get("seq")) or 0, seen.t, _text(ev.get("source")), _text(ev.get("trigger")), ev["state"]))
    b.current = sub


def _on_subtask_end(b: _Builder, seen: _Seen) -> None:
    ev, sub = seen.event, seen.sub
    if sub is None:
        return
    sub.ended, sub.t_end = True, seen.t
    if sub.t_start is None:
        sub.t_start = seen.t
    sub.status, sub.reason = _text(ev.get("status")), _text(ev.get("reason"))
    sub.iterations = _int(ev.get("iterations"))
    sub.duration_s = number(ev.get("duration_s"))
    if b.current is sub:
        b.current = None


def _on_phase_end(b: _Builder, seen: _Seen) -> None:
    phase = seen.event.get("phase")
    if isinstance(phase, str) and phase in b.phases:
        b.phases[phase].status = _text(seen.event.get("status"))


def _on_run_end(b: _Builder, seen: _Seen) -> None:
    b.run.finished = True
    b.run.status, b.run.reason = _text(seen.event.get("status")) or "incomplete", _text(seen.event.get("reason"))


def _on_operator(b: _Builder, seen: _Seen) -> None:
    """Any of :data:`OPERATOR_TYPES`: kept in the run's operator log."""
    ev = seen.event
    when = ev.get("when") if isinstance(ev.get("when"), str) else ev.get("wall_time")
    b.run.operator.add(OperatorAction(seen.kind, seen.t, _text(when), _text(ev.get("who")), seen.sub.id if seen.sub is not None else None, ev))


_HANDLERS: dict[str, Callable[[_Builder, _Seen], None]] = {
    "backend": _on_backend,
    "subtask_start": _on_subtask_start,
    "hand_over": _on_subtask_start,
    "state": _on_state,
    "subtask_end": _on_subtask_end,
    "phase_end": _on_phase_end,
    "run_end": _on_run_end,
    **dict.fromkeys(OPERATOR_TYPES, _on_operator),
}
"""What an event of each kind changes in the run (every event is then filed: :meth:`_Builder._file`)."""


def _end_times(run: Run, events: list[dict]) -> None:
    """The run's wall-clock and simulated durations (s) from its ``run_end`` (else its last event)."""
    end = next((e for e in reversed(events) if e["type"] == "run_end"), events[-1])
    t0 = number(events[0].get("t_sim_s")) or 0.0
    run.wall_s = number(end.get("t_wall_s"))
    t_end = number(end.get("t_sim_s"))
    run.sim_s = None if t_end is None else t_end - t0
    if not run.finished:
        run.reason = "the record ends without run_end: the run was cut short (crash or kill) or the record is incomplete"


def _apply_summary(run: Run, summary: dict | None, subtask) -> None:
    if summary is None:
        return
    run.from_summary = True
    if isinstance(summary.get("status"), str):
        run.status, run.reason = summary["status"], _text(summary.get("reason"))
    run.procedure = run.procedure or _text(summary.get("procedure"))
    run.backend = run.backend or _text(summary.get("backend"))
    if run.seed is None:
        run.seed = summary.get("seed")
    for item in _items(summary.get("subtasks")):
        if not isinstance(item, dict) or not isinstance(item.get("id"), str):
            continue
        sub = subtask(item["id"])
        sub.type = sub.type or _text(item.get("type"))
        sub.status = _text(item.get("status")) or sub.status
        sub.reason = _text(item.get("reason"))
        sub.iterations = _int(item.get("iterations"))
        sub.duration_s = number(item.get("duration_s"))


def _derive_missing(run: Run) -> None:
    """Statuses the record does not state: from the terminal state reached, else from how far it got."""
    for sub in run.subtasks:
        if sub.status is not None:
            continue
        final = sub.transitions[-1].state if sub.transitions else None
        if final in TERMINAL_STATUS:
            sub.status = TERMINAL_STATUS[final]
            sub.reason = sub.reason or "(no subtask_end in the record: status from its final state)"
        elif sub.started:
            sub.status = "aborted"
            sub.reason = "the record ends while it was running (no subtask_end)"
            sub.t_end = sub.t_last
        else:
            sub.status = "skipped"
            sub.reason = "no record of it: the run stopped before it"
        if sub.duration_s is None and sub.transitions and sub.transitions[0].t is not None and sub.transitions[-1].t is not None:
            sub.duration_s = sub.transitions[-1].t - sub.transitions[0].t


def _text(value) -> str | None:
    return None if value is None else str(value)


def _int(value) -> int | None:
    v = number(value)
    return None if v is None else int(v)
