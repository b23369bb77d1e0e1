"""Simulated time: advances only when something waits, so runs are faster than real time, or paced
against the wall clock (``setup.backends.dry-run.real_time_factor``) for an operator who watches."""

from __future__ import annotations

import time


class SimClock:
    """Simulated seconds since the backend was created.

    ``real_time_factor`` 0: time jumps, a sleep returns at once (as fast as possible). ``f`` > 0: a
    sleep of ``d`` simulated seconds also lasts ``d / f`` seconds of wall time (1: real time, 10:
    ten times faster). Sleeps are paced back to back (the wall deadline of one follows the last),
    so a move cut in slices lasts what it would uncut; time spent computing between sleeps is not
    caught up (the simulation never runs faster than ``f`` to make up for it).
    """

    def __init__(self, real_time_factor: float = 0.0) -> None:
        if real_time_factor < 0:
            raise ValueError(f"real_time_factor {real_time_factor:g} is negative")
        self.real_time_factor = real_time_factor
        self._t = 0.0
        self._due_wall_s = 0.0
        """``time.monotonic()`` at which the last paced sleep ends."""

    def now(self) -> float:
        """Simulated time in s since the backend was created."""
        return self._t

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` simulated seconds pass (paced on the wall clock when the factor is > 0)."""
        if duration_s <= 0:
            return
        self._t += duration_s
        if self.real_time_factor > 0:
            self._due_wall_s = max(self._due_wall_s, time.monotonic()) + duration_s / self.real_time_factor
            left = self._due_wall_s - time.monotonic()
            if left > 0:
                time.sleep(left)
