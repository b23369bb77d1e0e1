"""A loop paced at a fixed wall-clock period, shared by the servo stream and the simulator."""

from __future__ import annotations

import time
from collections.abc import Callable


class WallPacer:
    """Call :meth:`wait` once per iteration: it sleeps (with ``wait``, e.g. ``time.sleep`` or an
    ``Event.wait`` that a stop can cut short) until the next multiple of ``period_s`` (wall s)
    after the pacer was made. An iteration that ran late restarts the schedule from now, so a
    stall is never followed by a burst of iterations catching up."""

    def __init__(self, period_s: float, wait: Callable[[float], object] = time.sleep):
        self.period_s = period_s
        self._wait = wait
        self._next = time.monotonic()

    def wait(self) -> None:
        self._next += self.period_s
        delay = self._next - time.monotonic()
        if delay > 0:
            self._wait(delay)
        else:
            self._next = time.monotonic()
