"""Detecting a subtask's state machine that cycles without doing anything.

A tick makes progress when, since the last progress, an arm was commanded, a frame was captured or
the backend's clock moved on by at least :data:`MIN_CLOCK_ADVANCE_S`. A machine that ticks
:data:`MAX_STALLED_TICKS` times in a row without progress can only be spinning (a plugin bug, such
as a transition whose condition never holds): the engine fails it, naming the cycle, instead of
letting it run to :data:`spm.run.engine.MAX_TICKS` and fill the run record.
"""

from __future__ import annotations

from spm.backend import Clock

PROGRESS_EVENTS = frozenset({"command", "capture"})
"""Run-record event types that mean a subtask did something: commanded an arm, took a frame."""

MAX_STALLED_TICKS = 50
MIN_CLOCK_ADVANCE_S = 0.01
"""Backend time (s) that counts as progress: a handler waiting on the clock is not spinning."""

Step = tuple[str, str, str]
"""(source state, trigger, destination state) of one tick."""


class StallWatch:
    """Feed it every run-record event (:meth:`on_event`) and every tick (:meth:`tick`)."""

    def __init__(self, clock: Clock, limit: int = MAX_STALLED_TICKS):
        self.clock = clock
        self.limit = limit
        self._progressed = False
        self._since_s = clock.now()
        self._steps: list[Step] = []

    def on_event(self, event: dict) -> None:
        if event.get("type") in PROGRESS_EVENTS:
            self._progressed = True

    def tick(self, source: str, trigger: str, dest: str) -> str | None:
        """Count one tick; return why the machine is stalled once it has spun ``limit`` ticks."""
        now = self.clock.now()
        if self._progressed or now - self._since_s >= MIN_CLOCK_ADVANCE_S:
            self._progressed, self._since_s, self._steps = False, now, []
            return None
        self._steps.append((source, trigger, dest))
        if len(self._steps) < self.limit:
            return None
        return (
            f"the state machine ran {len(self._steps)} ticks without moving an arm, capturing a frame or "
            f"waiting on the clock, cycling {describe_cycle(self._steps)}: a handler must act, wait, or raise"
        )


def describe_cycle(steps: list[Step]) -> str:
    """The shortest repeating tail of ``steps``, written ``a --t--> b --u--> a``."""
    period = next(
        (k for k in range(1, len(steps) // 2 + 1) if steps[-k:] == steps[-2 * k : -k]),
        len(steps),
    )
    cycle = steps[-period:]
    text = cycle[0][0]
    for _source, trigger, dest in cycle:
        text += f" --{trigger}--> {dest}"
    return text
