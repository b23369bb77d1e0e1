"""The backend's clock: ROS time (the simulator's /clock under /use_sim_time, else wall time),
counted from the moment the backend connected, in s."""

from __future__ import annotations


class TransportClock:
    def __init__(self) -> None:
        self.transport = None
        self.origin_s = 0.0

    def attach(self, transport) -> None:
        self.transport = transport
        self.origin_s = transport.now()

    def absolute(self, t_s: float) -> float:
        """Backend time ``t_s`` as ROS time."""
        return t_s + self.origin_s

    def relative(self, ros_s: float) -> float:
        """ROS time as backend time."""
        return ros_s - self.origin_s

    def now(self) -> float:
        """Backend time in s (0 before the backend connected)."""
        return 0.0 if self.transport is None else self.transport.now() - self.origin_s

    def sleep(self, duration_s: float) -> None:
        if self.transport is not None:
            self.transport.sleep(duration_s)
