"""What an arm or a camera last published, kept for the backend's thread (thread-safe).

A transport's receive threads call the ``put_*`` methods; the backend reads and waits. Every
message gets a sequence number on arrival, so that a waiter can ask for "a busy state received
after my command" without trusting clocks across processes. Times: ``stamp_s`` is the message's
header stamp (ROS time), ``wall_s`` the local ``time.monotonic()`` at arrival (for the watchdog).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from spm.backend import State
from spm.geometry import Pose

HISTORY = 512


@dataclass(frozen=True)
class Stamped:
    value: object
    stamp_s: float
    wall_s: float
    seq: int


@dataclass(frozen=True)
class OpState:
    """crtk_msgs/OperatingState as plain data."""

    state: State
    is_homed: bool
    is_busy: bool


class ArmFeed:
    """The state topics of one arm namespace."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self._seq = 0
        self.measured_cp: Stamped | None = None
        self.setpoint_cp: Stamped | None = None
        self.measured_js: Stamped | None = None
        self.jaw_js: Stamped | None = None
        self.op_state: Stamped | None = None
        self.events: deque[tuple[str, Stamped]] = deque(maxlen=HISTORY)
        """(kind, item) for operating_state, goal_reached, error, warning and status, in arrival order."""
        self.on_message: Callable[[str, str], None] | None = None
        """Called as ``on_message(kind, text)`` for error / warning / status (the backend logs them)."""

    def _stamp(self, value, stamp_s: float) -> Stamped:
        self._seq += 1
        return Stamped(value, stamp_s, time.monotonic(), self._seq)

    def seq(self) -> int:
        with self.cond:
            return self._seq

    # -- from the transport ---------------------------------------------------------------
    def put_measured_cp(self, pose: Pose, stamp_s: float) -> None:
        with self.cond:
            self.measured_cp = self._stamp(pose, stamp_s)
            self.cond.notify_all()

    def put_setpoint_cp(self, pose: Pose, stamp_s: float) -> None:
        with self.cond:
            self.setpoint_cp = self._stamp(pose, stamp_s)

    def put_measured_js(self, position: tuple[float, ...], stamp_s: float) -> None:
        with self.cond:
            self.measured_js = self._stamp(position, stamp_s)

    def put_jaw_js(self, position: tuple[float, ...], stamp_s: float) -> None:
        with self.cond:
            self.jaw_js = self._stamp(position, stamp_s)
            self.cond.notify_all()

    def put_operating_state(self, op: OpState, stamp_s: float) -> None:
        with self.cond:
            self.op_state = self._stamp(op, stamp_s)
            self.events.append(("operating_state", self.op_state))
            self.cond.notify_all()

    def put_goal_reached(self, reached: bool, stamp_s: float) -> None:
        with self.cond:
            self.events.append(("goal_reached", self._stamp(reached, stamp_s)))
            self.cond.notify_all()

    def put_message(self, kind: str, text: str, stamp_s: float) -> None:
        """``kind``: error, warning or status."""
        with self.cond:
            self.events.append((kind, self._stamp(text, stamp_s)))
            self.cond.notify_all()
        if self.on_message is not None:
            self.on_message(kind, text)

    # -- for the backend ------------------------------------------------------------------
    def since(self, seq: int, kind: str | None = None) -> list[tuple[str, Stamped]]:
        """Events received after ``seq`` (of ``kind``, if given). Call with ``cond`` held or not."""
        with self.cond:
            return [(k, e) for k, e in self.events if e.seq > seq and (kind is None or k == kind)]

    def wait(self, predicate: Callable[[], object], timeout_s: float) -> object:
        """Wait (wall time) until ``predicate()`` is truthy; returns its value, or None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.01))


@dataclass(frozen=True)
class Image:
    """One view: H x W x 3 uint8 BGR, its header stamp (ROS time) and arrival (monotonic)."""

    pixels: object
    stamp_s: float
    wall_s: float


class StereoFeed:
    """Left and right images of one camera, paired by header stamp, and their CameraInfo."""

    def __init__(self, tolerance_s: float, depth: int = 8) -> None:
        self.cond = threading.Condition()
        self.tolerance_s = tolerance_s
        self.left: deque[Image] = deque(maxlen=depth)
        self.right: deque[Image] = deque(maxlen=depth)
        self.info: dict[str, dict] = {}
        """``left`` / ``right`` -> CameraInfo as a dict (width, height, K, D, R, P, distortion_model)."""
        self.errors: deque[str] = deque(maxlen=16)
        """Images that could not be decoded (named encodings, sizes)."""

    def put_image(self, side: str, pixels, stamp_s: float) -> None:
        with self.cond:
            (self.left if side == "left" else self.right).append(Image(pixels, stamp_s, time.monotonic()))
            self.cond.notify_all()

    def put_error(self, text: str) -> None:
        with self.cond:
            self.errors.append(text)
            self.cond.notify_all()

    def put_info(self, side: str, info: dict) -> None:
        with self.cond:
            self.info[side] = info
            self.cond.notify_all()

    def latest_pair(self, not_before_s: float) -> tuple[Image, Image] | None:
        """The newest left/right pair within the tolerance whose stamp is at least ``not_before_s``."""
        with self.cond:
            for left in reversed(self.left):
                if left.stamp_s < not_before_s:
                    break
                for right in reversed(self.right):
                    if abs(right.stamp_s - left.stamp_s) <= self.tolerance_s:
                        return left, right
            return None

    def wait_pair(self, not_before_s: float, timeout_s: float) -> tuple[Image, Image] | None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                pair = self.latest_pair(not_before_s)
                if pair is not None:
                    return pair
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.05))
