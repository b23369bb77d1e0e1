"""Kinematic PSM-like arm: outer yaw, outer pitch and insertion about an RCM, a wrist, one jaw.

Hardware limits are the dVRK PSM's with a large needle driver (yaw +/-1.588 rad, pitch
+/-0.925 rad, insertion 0-0.24 m, jaw -0.698..1.396 rad); goals outside them are refused as the
real arm refuses an IK failure. Moves follow a straight line at the commanded speed in simulated
time; the measured pose is the commanded one plus optional Gaussian noise. A move waited on with
``wait_interruptible`` advances in slices and can be stopped part-way (the operator's stop).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spm.backend import DEFAULT_ANGULAR_SPEED_RAD_S, ArmFault, JointState, MeasuredPose, MoveTimeout, OperatingState, State, move_duration
from spm.geometry import Pose, rcm_joints
from spm_builtins.backends.dryrun.clock import SimClock
from spm_builtins.backends.dryrun.faults import FaultBook

YAW = (-1.588, 1.588)
PITCH = (-0.925, 0.925)
INSERTION = (0.0, 0.24)
JAW = (-0.698, 1.396)


SLICE_S = 0.02
"""Simulated time (s) of one slice of an interruptible move: how often its ``check`` is called."""


@dataclass
class _Motion:
    """A move in progress: completes in ``duration_s`` unless a fault says otherwise.

    ``partial(frac)`` puts the arm ``frac`` (0..1) of the way along; ``hold()`` makes it stay
    where it is (its setpoint the pose reached)."""

    finish: Callable[[], None]
    duration_s: float
    clock: SimClock
    fault: str | None
    partial: Callable[..., None]
    """``partial(frac, fault=False)``."""
    hold: Callable[[], None]

    def wait(self, timeout_s: float) -> None:
        """Block (in simulated time) until the move completes; :class:`MoveTimeout` past
        ``timeout_s``, :class:`ArmFault` for an injected fault."""
        self._run(timeout_s, None)

    def wait_interruptible(self, timeout_s: float, check) -> None:
        """:meth:`wait`, the move advancing in slices of :data:`SLICE_S`: ``check()`` is called
        after each; if it raises, the arm holds where the move has brought it and the exception
        propagates (the move never completes)."""
        self._run(timeout_s, check)

    def _run(self, timeout_s: float, check) -> None:
        if self.fault == "move_timeout":  # the arm stalls half-way
            self._advance(timeout_s, 0.5, check)
            self.partial(0.5)
            raise MoveTimeout(f"move did not complete within {timeout_s:.2f} s (injected fault)")
        if self.fault == "arm_fault":
            self._advance(self.duration_s / 2, 0.5, check)
            self.partial(0.5, fault=True)
            raise ArmFault("arm went to FAULT during the move (injected fault)")
        if self.duration_s > timeout_s:
            self._advance(timeout_s, 1.0, check)
            raise MoveTimeout(f"move needs {self.duration_s:.2f} s, more than its timeout {timeout_s:.2f} s")
        self._advance(self.duration_s, 1.0, check, complete=True)
        self.finish()

    def _advance(self, span_s: float, cap: float, check, complete: bool = False) -> None:
        """Let ``span_s`` of simulated time pass, the arm moving along at its speed up to ``cap``
        of the way; with ``check``, in slices, holding where it is if ``check`` raises.
        ``complete``: the move ends with ``finish()`` (no partial pose needed at its end)."""
        if check is None:
            self.clock.sleep(span_s)
            if not complete:
                self.partial(min(cap, span_s / self.duration_s))
            return
        elapsed = 0.0
        for _ in range(int(span_s / SLICE_S) + 2):  # bounded: the last slice takes what is left
            step = min(SLICE_S, span_s - elapsed)
            if step <= 0:
                return
            self.clock.sleep(step)
            elapsed += step
            if not (complete and elapsed >= span_s):
                self.partial(min(cap, elapsed / self.duration_s))
            try:
                check()
            except BaseException:
                self.hold()
                raise


class DryRunJaw:
    def __init__(self, arm: DryRunArm):
        self.arm = arm
        self.angle = 0.0
        self.on_opened: Callable[[DryRunArm, float], None] | None = None
        """Called as ``on_opened(arm, angle_rad)`` when an opening move completes (the scene hook)."""

    def measured_js(self) -> JointState:
        return JointState((self.angle,), self.arm.clock.now())

    def move_jp(self, angle_rad: float, speed_rad_s: float) -> _Motion:
        fault = self.arm._command()
        if not JAW[0] <= angle_rad <= JAW[1]:
            raise ArmFault(f"{self.arm.name}: jaw goal {angle_rad:.3f} rad outside {JAW}")
        start = self.angle
        duration = abs(angle_rad - start) / speed_rad_s + self.arm.control_period_s

        def finish() -> None:
            self.angle = angle_rad
            if angle_rad > start and self.on_opened is not None:
                self.on_opened(self.arm, angle_rad)

        def partial(frac: float, fault: bool = False) -> None:
            self.angle = start + (angle_rad - start) * frac
            if fault:
                self.arm._state = State.FAULT

        return _Motion(finish, duration, self.arm.clock, fault, partial, hold=lambda: None)


class DryRunArm:
    def __init__(self, name: str, clock: SimClock, faults: FaultBook, home_pose: Pose, noise_m: float, rng: np.random.Generator, control_period_s: float):
        self.name = name
        self.clock = clock
        self.faults = faults
        self.home_pose = home_pose
        self.noise_m = noise_m
        self.rng = rng
        self.control_period_s = control_period_s
        self._state = State.DISABLED
        self._homed = False
        self._pose = home_pose
        self._setpoint = home_pose
        self.jaw = DryRunJaw(self)
        self.commands = 0

    # -- CRTK state -----------------------------------------------------------------------
    def operating_state(self) -> OperatingState:
        return OperatingState(self._state, self._homed, False)

    def enable(self, timeout_s: float) -> None:
        if self._state == State.FAULT:
            raise ArmFault(f"{self.name} is in FAULT")
        self.clock.sleep(0.01)
        self._state = State.ENABLED

    def home(self, timeout_s: float) -> None:
        if self._state != State.ENABLED:
            raise ArmFault(f"{self.name} must be ENABLED to home")
        self.clock.sleep(0.05)
        self._homed = True
        self._pose = self._setpoint = self.home_pose

    # -- motion ---------------------------------------------------------------------------
    def _command(self) -> str | None:
        if self._state != State.ENABLED:
            raise ArmFault(f"{self.name} is {self._state.value}")
        self.commands += 1
        fault = self.faults.take(arm=self.name, index=self.commands)
        if fault == "goal_refused":
            raise ArmFault(f"{self.name} refused the goal (injected fault)")
        return fault

    def measured_cp(self) -> MeasuredPose:
        pose = self._pose
        if self.noise_m > 0:
            pose = pose.translated(self.rng.normal(0.0, self.noise_m, 3))
        return MeasuredPose(pose, self.clock.now())

    @property
    def actual_pose(self) -> Pose:
        """Where the tip really is (``measured_cp`` adds the tracking noise): the scene's ground truth."""
        return self._pose

    def setpoint_cp(self) -> Pose:
        return self._setpoint

    def move_cp(self, goal: Pose, speed_m_s: float, angular_speed_rad_s: float = DEFAULT_ANGULAR_SPEED_RAD_S) -> _Motion:
        fault = self._command()
        yaw, pitch, ins = rcm_joints(goal.position)
        if not (YAW[0] <= yaw <= YAW[1] and PITCH[0] <= pitch <= PITCH[1] and INSERTION[0] <= ins <= INSERTION[1]):
            raise ArmFault(f"{self.name}: goal outside the PSM's joint limits (yaw {yaw:.3f}, pitch {pitch:.3f}, insertion {ins:.3f} m)")
        start = self._pose
        self._setpoint = goal
        duration = move_duration(start, goal, speed_m_s, angular_speed_rad_s) + self.control_period_s

        def finish() -> None:
            self._pose = goal

        def partial(frac: float, fault: bool = False) -> None:
            self._pose = Pose(start.position + (goal.position - start.position) * frac, goal.rotation)
            if fault:
                self._state = State.FAULT

        return _Motion(finish, duration, self.clock, fault, partial, hold=self.hold)

    def hold(self) -> None:
        self._setpoint = self._pose
