"""Simulated time: advances only when something waits, so runs are faster than real time."""


class SimClock:
    def __init__(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        """Simulated time in s since the backend was created."""
        return self._t

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self._t += duration_s
