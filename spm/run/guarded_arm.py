"""An arm wrapper that checks every command against the arm's limits before it is sent.

Nothing reaches the backend without passing :class:`~spm.plan.motion.ArmLimits`: the straight path
from the measured pose to the goal, the speed, the wrist angle, the jaw angle and speed. A move
must also complete within its timeout (1.5 x its nominal duration + 1 s, capped by the arm's
``move_timeout_s``). Every command and the pose measured after it go to the run record.

A move can be interrupted while it is in progress (the operator's stop on the console): with an
:attr:`GuardedArm.interrupt` set and a backend motion that is an :class:`InterruptibleMotion`, the
check is polled during the move; when it raises, the arm holds where it is, the record gets a
``motion_interrupted`` event (no ``measured`` at the target: the move never completed) and the
exception goes on to the engine (which runs the safe stop). Other motions are waited on whole.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Protocol, runtime_checkable

from spm.backend import Arm, ArmFault, GraspSensing, LimitViolation, SafeStopBracketing, State, move_duration
from spm.geometry import Pose
from spm.plan.motion import ArmLimits, ArmState, Dwell, JawMove, Move, Step, safe_stop_plan

SAFE_STOP_STEP = {"safe_stop_jaw": "jaw", "withdraw": "withdraw", "retreat": "retreat"}
"""The label of each step of a safe-stop plan -> the name its problem is reported under."""

Recorder = Callable[..., None]


def move_timeout(nominal_s: float, cap_s: float) -> float:
    return min(cap_s, 1.5 * nominal_s + 1.0)


@runtime_checkable
class InterruptibleMotion(Protocol):
    """A backend :class:`~spm.backend.Motion` whose wait can be cut short (optional for a backend)."""

    def wait_interruptible(self, timeout_s: float, check: Callable[[], None]) -> None:
        """As ``wait``, calling ``check()`` every few milliseconds of the move (the backend's time);
        when it raises, the arm holds where it is and the exception propagates."""


class GuardedArm:
    def __init__(self, arm: Arm, limits: ArmLimits, record: Recorder, clock):
        self.arm = arm
        self.limits = limits
        self.record = record
        self.clock = clock
        self._holding: str | None = None
        self.lost: tuple[str, str] | None = None
        """(what was held, why the grasp was lost) once a backend reported a lost grasp."""
        self.subtask: str | None = None
        """The subtask commanding the arm, recorded with each command."""
        self.interrupt: Callable[[], None] | None = None
        """Polled during a move (:class:`InterruptibleMotion`); raises to stop the arm where it is."""

    @property
    def name(self) -> str:
        return self.limits.name

    @property
    def holding(self) -> str | None:
        """The subtask whose tissue the jaws hold (None: nothing), as last set or sensed. A plain
        read: it asks the backend nothing (:meth:`sense_grasp` does)."""
        return self._holding

    @holding.setter
    def holding(self, value: str | None) -> None:
        self._holding = value
        if value is not None:
            self.lost = None

    def sense_grasp(self) -> str | None:
        """Ask the backend whether the grasp still holds, and return :attr:`holding` after that.

        Only a jaw that senses grasps (:class:`~spm.backend.GraspSensing`) can end one: a reason
        from ``holding_lost()`` is recorded (``grasp_lost``), kept in :attr:`lost`, and the arm
        holds nothing from then on. Other jaws are trusted; nothing is asked while nothing is held."""
        jaw = self.arm.jaw
        if self._holding is None or not isinstance(jaw, GraspSensing):
            return self._holding
        reason = jaw.holding_lost()
        if reason:
            self.lost = (self._holding, reason)
            self._record("grasp_lost", arm=self.name, holding=self._holding, reason=reason)
            self._holding = None
        return self._holding

    def state(self) -> ArmState:
        """The measured state (pose and jaw) of the arm, with what it holds (:attr:`holding`, not sensed)."""
        pose = self.arm.measured_cp().pose
        jaw = self.arm.jaw.measured_js().position[0] if self.arm.jaw is not None else 0.0
        return ArmState(pose, jaw, self.holding)

    def _ready(self) -> None:
        op = self.arm.operating_state()
        if op.state != State.ENABLED:
            raise ArmFault(f"{self.name} is {op.state.value}, not ENABLED")
        if not op.is_homed:
            raise ArmFault(f"{self.name} is not homed")

    def check(self, step: Step, state: ArmState | None = None) -> None:
        """Raise :class:`LimitViolation` if ``step`` from ``state`` (default: measured) breaks a limit."""
        state = state or self.state()
        problems = self.limits.step_violations(step, state)
        if problems:
            raise LimitViolation(f"{step.label} refused before motion: " + "; ".join(problems))

    def _record(self, type_: str, **fields) -> None:
        self.record(type_, subtask=self.subtask, **fields)

    def run_step(self, step: Step, primitive: str) -> None:
        """Check, send, wait and record one step."""
        self._ready()
        state = self.state()
        self.check(step, state)
        if isinstance(step, Move):
            turn = self.limits.max_angular_speed
            nominal = move_duration(state.pose, step.target, step.speed_m_s, turn)
            self._record(
                "command",
                arm=self.name,
                primitive=primitive,
                step=step.label,
                command="move_cp",
                target=step.target.to_json(),
                speed_mm_s=round(step.speed_m_s * 1000, 4),
                angular_deg_s=round(math.degrees(turn), 4),
                nominal_s=round(nominal, 4),
            )
            self._wait(self.arm.move_cp(step.target, step.speed_m_s, turn), move_timeout(nominal, self.limits.move_timeout_s), step)
            measured = self.arm.measured_cp()
            self._record(
                "measured",
                arm=self.name,
                pose=measured.pose.to_json(),
                error_mm=round(measured.pose.distance_to(step.target) * 1000, 4),
                stamp_s=round(measured.stamp_s, 6),
            )
        elif isinstance(step, JawMove):
            jaw = self.arm.jaw
            assert jaw is not None  # checked by jaw_violations
            nominal = abs(step.angle_rad - state.jaw_rad) / step.speed_rad_s
            self._record(
                "command",
                arm=self.name,
                primitive=primitive,
                step=step.label,
                command="jaw.move_jp",
                jaw_deg=round(math.degrees(step.angle_rad), 4),
                speed_deg_s=round(math.degrees(step.speed_rad_s), 4),
                grasp=step.grasp,
                release=step.release,
            )
            self._wait(jaw.move_jp(step.angle_rad, step.speed_rad_s), move_timeout(nominal, self.limits.move_timeout_s), step)
            self._record("measured", arm=self.name, jaw_deg=round(math.degrees(jaw.measured_js().position[0]), 4))
        elif isinstance(step, Dwell):
            self._record("command", arm=self.name, primitive=primitive, step=step.label, command="hold", duration_s=step.duration_s)
            self.arm.hold()
            self.clock.sleep(step.duration_s)

    def _wait(self, motion, timeout_s: float, step: Step) -> None:
        """Wait for ``motion``; with :attr:`interrupt` set and an interruptible motion, the move can
        be stopped part-way: recorded as ``motion_interrupted`` (where the arm holds), re-raised."""
        interrupt = self.interrupt
        if interrupt is None or not isinstance(motion, InterruptibleMotion):
            motion.wait(timeout_s)
            return
        raised: list[BaseException] = []

        def check() -> None:
            try:
                interrupt()
            except BaseException as exc:
                raised.append(exc)
                raise

        try:
            motion.wait_interruptible(timeout_s, check)
        except BaseException as exc:
            if raised and exc is raised[0]:
                self._record_interrupted(step, exc)
            raise

    def _record_interrupted(self, step: Step, why: BaseException) -> None:
        fields: dict = {"arm": self.name, "step": step.label, "reason": str(why)}
        try:
            if isinstance(step, Move):
                pose = self.arm.measured_cp().pose
                fields.update(pose=pose.to_json(), to_target_mm=round(pose.distance_to(step.target) * 1000, 4))
            elif isinstance(step, JawMove) and self.arm.jaw is not None:
                fields.update(jaw_deg=round(math.degrees(self.arm.jaw.measured_js().position[0]), 4), target_jaw_deg=round(math.degrees(step.angle_rad), 4))
        except Exception as exc:  # noqa: BLE001 - the interruption is recorded even if the arm cannot say where it is
            fields["where"] = f"unknown ({type(exc).__name__}: {exc})"
        self._record("motion_interrupted", **fields)

    def safe_stop(self, reason: str) -> list[str]:
        """Stop, set the jaw as configured, retreat to the safe pose. Returns what could not be done.

        Each action is tried even if an earlier one failed; all are still limit-checked. A backend
        arm that latches faults (refusing every command after one) is a
        :class:`~spm.backend.SafeStopBracketing`: its ``begin_safe_stop()`` and ``end_safe_stop()``
        bracket the commands of the safe stop, and only those.
        """
        if not isinstance(self.arm, SafeStopBracketing):
            return self._safe_stop(reason)
        self.arm.begin_safe_stop()
        try:
            return self._safe_stop(reason)
        finally:
            self.arm.end_safe_stop()

    def _safe_stop(self, reason: str) -> list[str]:
        """The steps of :func:`~spm.plan.motion.safe_stop_plan` from the measured state, the plan
        that validation checked; each step is tried even if an earlier one failed."""
        cfg = self.limits.config.safe_stop
        problems: list[str] = []
        if self._already_safe():
            self._record("safe_stop", arm=self.name, reason=reason, already_safe=True)
            return problems
        self._record("safe_stop", arm=self.name, reason=reason, jaw=cfg.jaw, retreat=cfg.retreat)
        try:
            self.arm.hold()
        except Exception as exc:  # noqa: BLE001 - a safe stop tries everything it can
            problems.append(f"hold: {exc}")
        try:
            start, unmeasured = self.state(), None
        except Exception as exc:  # noqa: BLE001 - the jaw and the retreat do not need the pose
            start, unmeasured = self.limits.safe_state(), exc
        for step in safe_stop_plan(self.limits, start).steps:
            what = SAFE_STOP_STEP[step.label]
            if isinstance(step, JawMove) and self.arm.jaw is None:
                continue
            if what == "withdraw" and unmeasured is not None:
                problems.append(f"withdraw: the pose to withdraw from cannot be measured: {unmeasured}")
                continue
            try:
                self.run_step(step, "safe_stop")
            except Exception as exc:  # noqa: BLE001 - a safe stop tries everything it can
                problems.append(f"{what}: {exc}")
            else:
                if isinstance(step, JawMove) and step.release:
                    self.holding = None
        return problems

    def _already_safe(self) -> bool:
        """At the safe pose (within 1 mm), holding nothing, and not in FAULT."""
        try:
            if self.arm.operating_state().state != State.ENABLED or self.holding is not None:
                return False
            return self.state().pose.distance_to(self.limits.safe_state().pose) < 1e-3
        except Exception:  # noqa: BLE001 - unknown means not safe
            return False

    def pose(self) -> Pose:
        return self.arm.measured_cp().pose


def safe_stop_every_arm(arms: Iterable[GuardedArm], reason_of: Callable[[GuardedArm], str], record: Callable[..., object]) -> None:
    """Every arm through its safe stop, whatever the others did; an arm whose safe stop could not
    do everything (or raised) gets a ``fault`` event naming what was left (``record(type, **fields)``)."""
    for arm in arms:
        try:
            problems = arm.safe_stop(reason_of(arm))
        except Exception as exc:  # noqa: BLE001 - a safe stop tries every arm
            problems = [repr(exc)]
        if problems:
            record("fault", arm=arm.name, reason="safe stop incomplete: " + "; ".join(problems))
