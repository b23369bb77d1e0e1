"""A move in progress on a dVRK arm: interpolated setpoints, then ``move_cp`` and the busy protocol.

CRTK's ``move_cp`` carries no speed, so the speed the guarded arm checked is honoured here: a thread
streams setpoints along the straight line (orientation by slerp) at the commanded speed on
``servo_cp`` (``jaw/servo_jp`` for the jaw) at ``servo_rate_hz`` of wall time, positions following
ROS time; then it sends the goal on ``move_cp`` (``jaw/move_jp``) and waits for completion:

1. an ``operating_state`` received after the command was sent, stamped no earlier than the last
   one received before it, with ``is_busy`` (within ``ack_timeout_s`` wall: else the command was
   lost). The arm's stamps are compared only with the arm's own (its PC's clock may lag ours or
   leave the stamps at 0), never with the command's;
2. a later ``operating_state`` with ``is_busy`` false;
3. no ``goal_reached`` false since the command (the arm refused the goal: an IK failure), and the
   measured position within ``goal_tolerance_mm`` of the goal.

Throughout, an ``error`` message, a FAULT state or a stale ``measured_cp`` (the watchdog) ends the
move as a fault. :meth:`Motion.wait` raises :class:`MoveTimeout` past its timeout (ROS time) and
:class:`ArmFault` for a fault; either way the arm is held and its fault latched.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np

from spm.backend import ArmFault, BackendError, MoveTimeout, State, move_duration
from spm.geometry import Pose
from spm_builtins.backends import quaternion
from spm_builtins.backends.dvrk.pacing import WallPacer


class Stop(Exception):
    """The move was stopped by ``hold``."""


def busy_ack(feed, mark: tuple[int, float | None]):
    """The first busy ``operating_state`` acknowledging a command sent after ``mark``
    (:meth:`~spm_builtins.backends.dvrk.feed.ArmFeed.mark`): received after it, and stamped no earlier than the
    state received before it (the arm's clock against itself; equal stamps count: a simulator
    stamps by its tick, a console may leave every stamp at 0). None if there is none yet."""
    seq, before_s = mark
    for _kind, item in feed.since(seq, "operating_state"):
        if item.value.is_busy and (before_s is None or item.stamp_s >= before_s):
            return item
    return None


class Motion:
    """Base: runs :meth:`run` in a thread; :meth:`wait` joins it (ROS-time timeout)."""

    kind = "move"

    def run(self) -> None:
        """The motion itself, on its thread (each kind of motion implements it)."""
        raise NotImplementedError

    def __init__(self, arm):
        self.arm = arm
        self.error: BackendError | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name=f"{arm.name}-{self.kind}", daemon=True)
        self.seq0 = arm.feed.seq()

    def start(self) -> Motion:
        self._thread.start()
        return self

    def _main(self) -> None:
        try:
            self.run()
        except Stop:
            pass
        except BackendError as exc:
            self.error = exc
        except Exception as exc:  # noqa: BLE001 - a transport error still ends the move as a fault
            self.error = ArmFault(f"{self.arm.name}: {self.kind} failed: {type(exc).__name__}: {exc}")

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(1.0)

    def wait(self, timeout_s: float) -> None:
        self._wait(timeout_s, None)

    def wait_interruptible(self, timeout_s: float, check) -> None:
        """:meth:`wait`, calling ``check()`` every 10 ms (wall) of the move; when it raises (the
        operator's stop), the stream ends and the arm holds where it is, not latched (the safe stop
        that follows commands it), and the exception propagates."""
        self._wait(timeout_s, check)

    def _wait(self, timeout_s: float, check) -> None:
        arm = self.arm
        t0 = arm.clock.now()
        while self._thread.is_alive():
            self._thread.join(0.01)
            if not self._thread.is_alive():
                break
            if check is not None:
                try:
                    check()
                except BaseException:
                    with contextlib.suppress(Exception):  # the interrupt's reason stands even if hold fails (the safe stop follows)
                        arm.hold()
                    raise
            if arm.clock.now() - t0 > timeout_s:
                self.stop()
                arm.link.hold()
                raise arm.latch(MoveTimeout(f"{arm.name}: {self.kind} did not complete within {timeout_s:.2f} s"))
        if self.error is not None:
            arm.link.hold()
            raise arm.latch(self.error)

    # -- checks shared by the stream and the completion --------------------------------------
    def check(self) -> None:
        """Raise for a stop request, an error message, a FAULT state or a stale measured_cp."""
        if self._stop.is_set():
            raise Stop
        arm = self.arm
        for kind, item in arm.feed.since(self.seq0):
            if kind == "error":
                raise ArmFault(f"{arm.name} reported an error during the {self.kind}: {item.value}")
            if kind == "operating_state" and item.value.state == State.FAULT:
                raise ArmFault(f"{arm.name} went to FAULT during the {self.kind}")
        arm.fresh_measured()

    def stream(self, duration_s: float, send) -> None:
        """Call ``send(s)`` for s from 0 to 1 over ``duration_s`` of ROS time, at the servo rate."""
        arm = self.arm
        pacer = WallPacer(1.0 / arm.options.servo_rate_hz)
        t0 = arm.transport.now()
        while True:
            self.check()
            s = 1.0 if duration_s <= 0 else min(1.0, (arm.transport.now() - t0) / duration_s)
            send(s)
            if s >= 1.0:
                return
            pacer.wait()

    def complete(self, command) -> int:
        """Send the goal with ``command()`` and wait for the busy protocol; returns the sequence
        number of the not-busy state that completed it."""
        arm, feed = self.arm, self.arm.feed
        mark = feed.mark()
        seq = mark[0]
        command()
        busy = None
        ack_deadline = time.monotonic() + arm.options.ack_timeout_s
        while busy is None:
            self.check()
            if any(not item.value for _k, item in feed.since(seq, "goal_reached")):
                raise ArmFault(f"{arm.name} refused the {self.kind} goal (goal_reached false: inverse kinematics failed or the arm is not ready){arm.recent_warnings(seq)}")
            busy = busy_ack(feed, mark)
            if busy is None:
                if time.monotonic() > ack_deadline:
                    raise MoveTimeout(f"{arm.name}: no busy state within {arm.options.ack_timeout_s:g} s of the {self.kind} command (command lost?)")
                with feed.cond:
                    feed.cond.wait(0.005)
        while True:
            self.check()
            done = None
            for kind, item in feed.since(busy.seq):
                if kind == "operating_state" and not item.value.is_busy:
                    done = item.seq
            refused = [item for kind, item in feed.since(seq, "goal_reached") if not item.value]
            if refused:
                raise ArmFault(f"{arm.name} refused the {self.kind} goal (goal_reached false){arm.recent_warnings(seq)}")
            if done is not None:
                return done
            with feed.cond:
                feed.cond.wait(0.005)


class CartesianMotion(Motion):
    kind = "move_cp"

    def __init__(self, arm, start: Pose, goal: Pose, speed_m_s: float, angular_speed_rad_s: float):
        super().__init__(arm)
        self.start_pose, self.goal, self.speed, self.turn = start, goal, speed_m_s, angular_speed_rad_s

    def run(self) -> None:
        arm, a, b = self.arm, self.start_pose, self.goal
        duration = move_duration(a, b, self.speed, self.turn)  # a turn of the wrist is streamed too, never a jump

        along = quaternion.interpolator(a, b)

        def send(s: float) -> None:
            arm.link.servo_cp(along(s))

        self.stream(duration, send)
        done = self.complete(lambda: arm.link.move_cp(b))
        tol = arm.options.goal_tolerance_mm / 1000.0
        reached = arm.measured_after(done).value
        if reached.distance_to(b) > tol:
            raise ArmFault(f"{arm.name}: move_cp ended {reached.distance_to(b) * 1000:.2f} mm from its goal (tolerance {tol * 1000:g} mm)")


class JawMotion(Motion):
    kind = "jaw/move_jp"

    def __init__(self, arm, start_rad: float, goal_rad: float, speed_rad_s: float):
        super().__init__(arm)
        self.a, self.b, self.speed = start_rad, goal_rad, speed_rad_s

    def run(self) -> None:
        arm, a, b = self.arm, self.a, self.b
        self.stream(abs(b - a) / self.speed, lambda s: arm.link.jaw_servo_jp(a + (b - a) * s))
        done = self.complete(lambda: arm.link.jaw_move_jp(b))
        jaw = arm.feed.wait(lambda: arm.feed.jaw_js if arm.feed.jaw_js is not None and arm.feed.jaw_js.seq > done else None, 0.2)
        tol = np.radians(arm.options.jaw_tolerance_deg)
        if jaw is None or abs(jaw.value[0] - b) > tol:
            got = "nothing" if jaw is None else f"{np.degrees(jaw.value[0]):.1f} deg"
            raise ArmFault(f"{arm.name}: jaw/move_jp ended at {got}, goal {np.degrees(b):.1f} deg")
