"""The operator as the engine sees it: pause, resume and stop, hand-over confirmations and marks on
a frame, posted from another thread (the console's server) and taken by the engine's thread.

Threads: the engine runs in the main thread (it owns the run record and the signals); the console
serves the page from its own thread. Everything shared goes through :class:`Operator`'s lock; the
run record is written by the engine's thread only, which drains the operator's actions
(:meth:`Operator.take_actions`) at its safe points and records each as an ``operator`` event.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

WAIT_SLICE_S = 0.1
"""How long (s, wall and backend time) one wait for the operator lasts before the engine looks
again at stop, signals and the record."""

OPERATOR_VALUE = "operator"
"""A param's value that asks for the operator's mark at run time (``line: operator``)."""


@dataclass
class MarkRequest:
    """The subtask asks the operator to mark ``kind`` (``line``: two points, ``grasp_point``: one)
    on ``frame`` (a record-relative image path) of ``camera``."""

    id: int
    subtask: str
    kind: str
    frame: str
    image_size_px: tuple[int, int]
    camera: str
    problem: str | None = None
    """Why the previous mark was refused (shown on the page), or why the marks must be redone."""
    answer: list[list[float]] | None = None
    who: str | None = None
    answered_wall: str | None = None

    def to_json(self) -> dict:
        return {"id": self.id, "subtask": self.subtask, "kind": self.kind, "frame": self.frame, "image_size_px": list(self.image_size_px), "camera": self.camera, "problem": self.problem}


@dataclass
class Operator:
    """What the operator wants, as far as the engine is concerned; thread-safe."""

    on_change: Callable[[dict], None] | None = None
    """Called (any thread) with a message for the pages: pause, marks requested, hand-overs."""
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _paused: bool = False
    _stop: str | None = None
    _actions: list[dict] = field(default_factory=list)
    _requests: dict[int, MarkRequest] = field(default_factory=dict)
    _hand_over: dict | None = None
    _ids: Any = field(default_factory=lambda: itertools.count(1), repr=False)
    live_frame: np.ndarray | None = None
    """The latest left image captured (BGR), for the page's live view."""
    live_seq: int = 0

    # ------------------------------------------------------------ from the page (server thread)
    def command(self, action: str, who: str, **fields: Any) -> str | None:
        """Apply the operator's ``action``; return why it is refused (None: accepted)."""
        with self._lock:
            problem = self._apply(action, who, fields)
            if problem is None:
                self._actions.append({"action": action, "who": who, "wall_time": _now_iso(), **fields})
        if problem is None:
            self._tell({"type": "operator_state", **self.snapshot()})
        return problem

    def _apply(self, action: str, who: str, fields: dict) -> str | None:
        if action == "pause":
            if self._stop:
                return "the run is stopping"
            self._paused = True
        elif action == "resume":
            self._paused = False
        elif action == "stop":
            self._stop = f"stopped by the operator ({who}) from the console"
            self._paused = False
        elif action in ("confirm_hand_over", "decline_hand_over"):
            if self._hand_over is None or self._hand_over["subtask"] != fields.get("subtask"):
                return "no hand-over is waiting for a confirmation"
            self._hand_over["answer"] = action == "confirm_hand_over"
        elif action == "mark":
            return self._answer_mark(who, fields)
        else:
            return f"unknown action {action!r}"
        return None

    def _answer_mark(self, who: str, fields: dict) -> str | None:
        request_id = fields.get("request")
        request = self._requests.get(request_id) if isinstance(request_id, int) else None
        if request is None:
            return "no mark is awaited with that request id"
        points = fields.get("points")
        need = 2 if request.kind == "line" else 1
        problem = _points_problem(points, need, request.image_size_px)
        if problem or points is None:
            return problem or "no points given"
        request.answer, request.who, request.answered_wall = [[float(u), float(v)] for u, v in points], who, _now_iso()
        return None

    def snapshot(self) -> dict:
        """What a page that connects now must know."""
        with self._lock:
            return {
                "paused": self._paused,
                "stopping": self._stop,
                "requests": [r.to_json() for r in self._requests.values() if r.answer is None],
                "hand_over": None if self._hand_over is None else {k: v for k, v in self._hand_over.items() if k != "answer"},
            }

    # ------------------------------------------------------------ from the engine (its thread)
    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def stop_reason(self) -> str | None:
        return self._stop

    def take_actions(self) -> list[dict]:
        """The operator's actions since the last call, oldest first (to be recorded)."""
        with self._lock:
            actions, self._actions = self._actions, []
        return actions

    def request_mark(self, subtask: str, kind: str, frame: str, image_size_px: tuple[int, int], camera: str, problem: str | None = None) -> MarkRequest:
        with self._lock:
            request = MarkRequest(next(self._ids), subtask, kind, frame, image_size_px, camera, problem)
            self._requests[request.id] = request
        self._tell({"type": "operator_state", **self.snapshot()})
        return request

    def answered(self, request: MarkRequest) -> list[list[float]] | None:
        """The operator's points for ``request`` once given (the request is then closed)."""
        with self._lock:
            if request.answer is None:
                return None
            self._requests.pop(request.id, None)
        self._tell({"type": "operator_state", **self.snapshot()})
        return request.answer

    def ask_hand_over(self, subtask: str, name: str) -> None:
        with self._lock:
            self._hand_over = {"subtask": subtask, "name": name, "answer": None}
        self._tell({"type": "operator_state", **self.snapshot()})

    def hand_over_answer(self) -> bool | None:
        with self._lock:
            answer = None if self._hand_over is None else self._hand_over["answer"]
            if answer is not None:
                self._hand_over = None
        if answer is not None:
            self._tell({"type": "operator_state", **self.snapshot()})
        return answer

    def show_frame(self, left: np.ndarray) -> None:
        self.live_frame = left
        self.live_seq += 1
        self._tell({"type": "live_frame", "seq": self.live_seq})

    def _tell(self, message: dict) -> None:
        if self.on_change is not None:
            self.on_change(message)


def _points_problem(points: Any, need: int, size_px: tuple[int, int]) -> str | None:
    """Why ``points`` are no mark of ``need`` distinct pixels inside a ``size_px`` image."""
    w, h = size_px
    if not isinstance(points, list) or len(points) != need:
        return f"{need} point{'s' if need > 1 else ''} needed"
    for p in points:
        if not (isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) and np.isfinite(c) for c in p)):
            return "a point is [u, v] in pixels"
        if not (0 <= p[0] <= w - 1 and 0 <= p[1] <= h - 1):
            return f"point [{p[0]:.0f}, {p[1]:.0f}] is outside the {w}x{h} image"
    if need == 2 and points[0] == points[1]:
        return "the two ends of the line are the same point"
    return None


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def wait_a_slice(clock) -> None:
    """One slice of waiting for the operator: :data:`WAIT_SLICE_S` of wall time, and as much of
    the backend's time (a simulator's clock runs on; a robot's is the wall clock), so the engine's
    stall watch sees a handler that waits on the clock, not one that spins."""
    before = clock.now()
    time.sleep(WAIT_SLICE_S)
    if clock.now() - before < WAIT_SLICE_S * 0.5:  # a simulated clock: let its time pass too
        clock.sleep(WAIT_SLICE_S)


def marks_needed(workflow) -> list[tuple[str, str]]:
    """``[(subtask id, param)]`` of every param set to ``operator`` in ``workflow``: what needs a
    console to run."""
    out = []
    for sub in workflow.subtasks():
        params = getattr(sub, "plan_ctx", None)
        params = getattr(params, "params", None)
        if params is None:
            continue
        for name in type(params).model_fields:
            if getattr(params, name, None) == OPERATOR_VALUE:
                out.append((sub.id, name))
    return out
