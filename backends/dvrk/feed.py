"""What an arm or a camera last published, kept for the backend's thread (thread-safe).

A transport's receive threads call the ``put_*`` methods; the backend reads and waits. Every
message gets a sequence number on arrival, so that a waiter can ask for "a busy state received
after my command" without trusting clocks across processes. Times: ``stamp_s`` is the message's
header stamp (the publisher's clock: the robot PC's, which may lag ours or leave stamps at 0, so
a stamp is only ever compared with another stamp of the same topic), ``wall_s`` the local
``time.monotonic()`` at arrival (for the watchdog).

``measured_cp`` is kept only when its stamp advances: a copy of an older pose (a bridge re-sending
its last message) is counted in :attr:`ArmFeed.cp_repeats` and otherwise ignored, so the watchdog,
which ages the kept pose by its arrival, sees it go stale.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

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
        """The last ``measured_cp`` whose stamp advanced past the one kept before it."""
        self.cp_repeats = 0
        """``measured_cp`` messages received since then whose stamp did not advance."""
        self.setpoint_cp: Stamped | None = None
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
        """Keep the pose if its stamp is newer than the kept one's, else count a repeat."""
        with self.cond:
            if self.measured_cp is not None and stamp_s <= self.measured_cp.stamp_s:
                self.cp_repeats += 1
                return
            self.measured_cp = self._stamp(pose, stamp_s)
            self.cp_repeats = 0
            self.cond.notify_all()

    def put_setpoint_cp(self, pose: Pose, stamp_s: float) -> None:
        with self.cond:
            self.setpoint_cp = self._stamp(pose, stamp_s)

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
    def mark(self) -> tuple[int, float | None]:
        """(sequence number, stamp of the last ``operating_state``) now, read together: a state
        that acknowledges a command sent after this is received later and stamped no earlier."""
        with self.cond:
            return self._seq, (self.op_state.stamp_s if self.op_state is not None else None)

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
    """One view: H x W x 3 uint8 BGR, its header stamp (the camera's clock), arrival (monotonic)
    and arrival order (``seq``, counted over both views)."""

    pixels: object
    stamp_s: float
    wall_s: float
    seq: int = 0


@dataclass(frozen=True)
class StereoMark:
    """What a pair must be newer than: the arrivals so far and the newest stamp of each view."""

    seq: int
    left_s: float | None
    right_s: float | None


def newer(stamp_s: float, before_s: float | None) -> bool:
    """``stamp_s`` is a later exposure than ``before_s`` on the same camera's clock; a camera that
    leaves its stamps at 0 is judged by arrival alone."""
    return before_s is None or stamp_s > before_s or stamp_s == before_s == 0.0


class StereoFeed:
    """Left and right images of one camera, paired by header stamp, and their CameraInfo."""

    def __init__(self, tolerance_s: float, depth: int = 8) -> None:
        self.cond = threading.Condition()
        self._seq = 0
        self.tolerance_s = tolerance_s
        self.left: deque[Image] = deque(maxlen=depth)
        self.right: deque[Image] = deque(maxlen=depth)
        self.info: dict[str, dict] = {}
        """``left`` / ``right`` -> CameraInfo as a dict (width, height, K, D, R, P, distortion_model)."""
        self.errors: deque[str] = deque(maxlen=16)
        """Images that could not be decoded (named encodings, sizes)."""

    def put_image(self, side: str, pixels, stamp_s: float) -> None:
        with self.cond:
            self._seq += 1
            (self.left if side == "left" else self.right).append(Image(pixels, stamp_s, time.monotonic(), self._seq))
            self.cond.notify_all()

    def put_error(self, text: str) -> None:
        with self.cond:
            self.errors.append(text)
            self.cond.notify_all()

    def put_info(self, side: str, info: dict) -> None:
        with self.cond:
            self.info[side] = info
            self.cond.notify_all()

    def mark(self) -> StereoMark:
        """Now, for :meth:`latest_pair`: a pair newer than this was exposed after the call."""
        with self.cond:
            return StereoMark(self._seq, self.left[-1].stamp_s if self.left else None, self.right[-1].stamp_s if self.right else None)

    def latest_pair(self, mark: StereoMark) -> tuple[Image, Image] | None:
        """The newest left/right pair within the tolerance whose two images both arrived after
        ``mark`` and are stamped later than the newest of their view then (the camera's clock
        against itself: a re-sent image does not count, a camera clock behind ours does not matter)."""
        with self.cond:
            for left in reversed(self.left):
                if left.seq <= mark.seq or not newer(left.stamp_s, mark.left_s):
                    break
                for right in reversed(self.right):
                    if right.seq <= mark.seq or not newer(right.stamp_s, mark.right_s):
                        break
                    if abs(right.stamp_s - left.stamp_s) <= self.tolerance_s:
                        return left, right
            return None

    def wait_pair(self, mark: StereoMark, timeout_s: float) -> tuple[Image, Image] | None:
        """:meth:`latest_pair`, waiting up to ``timeout_s`` (wall) for one."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                pair = self.latest_pair(mark)
                if pair is not None:
                    return pair
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.05))
