"""What a running subtask sees: its guarded arm, the cameras, the record, and primitive execution."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spm.backend import ArmFault, Backend, CalibrationSource, LimitViolation, NoFrame, StereoFrame
from spm.plan.motion import ArmState, apply_step
from spm.primitive import PlanInput
from spm.run.guarded_arm import GuardedArm
from spm.run.record import RecordError, RunRecorder
from spm.subtask import PlanContext, PrimitiveCall


def _png_threads() -> int:
    """Two threads encode a pair's PNGs at once (OpenCV frees the GIL; a third of the demo's time
    was PNG writing), unless the process was given one CPU (``cv2.setNumThreads(1)``, as a sweep
    sample is): then one, so that a sample uses the one CPU the pool or Ray reserved for it."""
    import cv2

    return 2 if cv2.getNumThreads() > 1 else 1


@dataclass
class RunContext:
    """Handed to a :class:`~spm.subtask.SubtaskRun`; ``arm`` is None for arm-less subtasks."""

    plan_ctx: PlanContext
    plan: list[PrimitiveCall]
    backend: Backend
    arms: dict[str, GuardedArm]
    recorder: RunRecorder
    camera_timeouts: dict[str, float]
    cameras_config: dict = field(default_factory=dict)
    hand_eye_files: dict = field(default_factory=dict)
    workflow_dir: Path = Path(".")
    data: dict[str, Any] = field(default_factory=dict)
    iterations: int = 0
    record_images: str = "decisions"
    """``setup.record.images``: which stereo pairs :meth:`save_stereo_pair` and :meth:`capture`
    keep (``decisions``, ``all``, ``none``)."""
    operator: Any = None
    """The console's :class:`~spm.console.operator.Operator` (``spm run --console``), else None:
    a handler that needs the operator's mark asks it (:meth:`wait_for_operator`)."""
    pause_point: Callable[[], None] | None = None
    """The engine's safe point between motions: holds while paused, raises on the operator's stop."""
    _saved_pairs: dict[int, tuple[StereoFrame, dict[str, str]]] = field(default_factory=dict, repr=False)
    _captures: int = field(default=0, repr=False)

    @property
    def spec(self):
        return self.plan_ctx.spec

    @property
    def params(self):
        return self.plan_ctx.params

    @property
    def arm(self) -> GuardedArm | None:
        return self.arms.get(self.plan_ctx.arm) if self.plan_ctx.arm else None

    @property
    def clock(self):
        return self.backend.clock

    def record(self, type_: str, **fields: Any) -> None:
        self.recorder.event(type_, subtask=self.spec.id, **fields)

    def _plan_from(self, call: PrimitiveCall, state: ArmState):
        arm = self._require_arm()
        return call.primitive.plan(call.params, PlanInput(state, arm.limits, self.spec.id))

    def _require_arm(self) -> GuardedArm:
        arm = self.arm
        if arm is None:
            raise LimitViolation(f"subtask {self.spec.id} has no arm to move")
        return arm

    def check_plan_from_measured(self, calls: list[PrimitiveCall]) -> None:
        """Re-plan ``calls`` from the measured state and check all of them before the first moves."""
        arm = self._require_arm()
        state = arm.state()
        for call in calls:
            plan = self._plan_from(call, state)
            problems, state = arm.limits.check_plan(plan, state)
            if problems:
                raise LimitViolation(f"{call.loc}: step {problems[0][0] + 1}: {problems[0][1]}")

    def execute(self, call: PrimitiveCall, guard: Callable[[], None] | None = None) -> ArmState:
        """Plan ``call`` from the measured state, check the whole plan, then execute it step by step.

        ``guard()`` runs before the first step and after every step (a subtask's condition that
        must keep holding while it moves, e.g. the retractor's grasp); it raises to stop."""
        arm = self._require_arm()
        arm.subtask = self.spec.id
        if arm.holding is not None and arm.sense_grasp() is None:  # the backend sensed the loss since the last step
            raise ArmFault(f"{arm.name} lost its grasp before {call.name}: {arm.lost[1] if arm.lost else 'reported by the backend'}")
        start = arm.state()
        if guard is not None:
            guard()
        plan = self._plan_from(call, start)
        problems, _ = arm.limits.check_plan(plan, start)
        if problems:
            raise LimitViolation(f"{call.loc}: step {problems[0][0] + 1}: {problems[0][1]}")
        self.record("primitive", arm=arm.name, primitive=call.name, params=call.params.model_dump())
        state = start
        for step in plan.steps:
            if self.pause_point is not None:
                self.pause_point()
            arm.run_step(step, call.name)
            state = apply_step(step, state)
            if state.holding is not None:  # a grasp the backend senses must still hold after each step
                arm.holding = state.holding
                if arm.sense_grasp() is None:
                    raise ArmFault(f"{arm.name} lost its grasp during {call.name}: {arm.lost[1] if arm.lost else 'reported by the backend'}")
            if guard is not None:
                guard()
        if plan.end is not None:
            arm.holding = plan.end.holding
        return arm.state()

    def wait_for_operator(self) -> None:
        """One slice of a handler's wait for the operator (its state loops on it): the engine's
        pause and stop apply, and the backend's clock runs on, so the wait is no stall."""
        from spm.console.operator import wait_a_slice

        if self.pause_point is not None:
            self.pause_point()
        wait_a_slice(self.clock)

    def camera_calibration(self, camera: str):
        """The camera's calibration: ``setup.cameras.<camera>.calibration`` if set, else the backend's
        (a :class:`~spm.backend.CalibrationSource`), else None."""
        from spm.perception.calibration import StereoCalibration

        cfg = self.cameras_config.get(camera)
        if cfg is not None and cfg.calibration:
            return StereoCalibration.load(self.workflow_dir / cfg.calibration)
        return self.backend.camera_calibration(camera) if isinstance(self.backend, CalibrationSource) else None

    def hand_eye(self, arm: str, camera: str):
        """``(R, t_mm)`` with p_arm_base = R p_camera + t: ``setup.hand_eye.<arm>`` if set, else the
        backend's (a :class:`~spm.backend.CalibrationSource`: simulators know theirs)."""
        if arm in self.hand_eye_files:
            from spm.calibration.hand_eye import load_hand_eye

            return load_hand_eye(self.workflow_dir / self.hand_eye_files[arm])
        return self.backend.hand_eye(arm, camera) if isinstance(self.backend, CalibrationSource) else None

    def save_image(self, name: str, image) -> str:
        """Write ``image`` as ``images/<subtask>_<name>`` in the run record (``.jpg``: quality 92,
        else a lossless PNG); returns the path relative to the record. Raises :class:`RecordError`
        if the record cannot take it (a full disk): the subtask then ends through its safe stop."""
        path = self.recorder.write_image(f"{self.spec.id}_{name}", image)
        if path is None:
            failure = self.recorder.failure
            raise RecordError(f"the run record could not be written ({failure.describe() if failure else name})")
        return path

    def save_stereo_pair(self, frame: StereoFrame, name: str, decision: bool = True) -> dict[str, str] | None:
        """Keep ``frame``'s two images losslessly (PNG, ``images/<subtask>_<name>_left.png`` and
        ``_right.png``) as ``setup.record.images`` says: a ``decision`` pair (one perception decided
        on) unless it is ``none``, any pair if it is ``all``. Returns ``{"left", "right"}`` paths
        relative to the record (the same ones again for a frame already kept), or None.

        Cost: two 8-bit PNGs of the camera's size per pair, e.g. about 1 MB for 640 x 480 texture."""
        known = self._saved_pairs.get(id(frame))
        if known is not None and known[0] is frame:
            return known[1]
        if self.record_images == "none" or (not decision and self.record_images != "all"):
            return None
        with ThreadPoolExecutor(max_workers=_png_threads()) as pool:
            futures = {side: pool.submit(self.save_image, f"{name}_{side}.png", getattr(frame, side)) for side in ("left", "right")}
        failed = [exc for f in futures.values() if (exc := f.exception()) is not None]
        if failed:  # half a pair is no pair: the side that was written goes too
            for f in futures.values():
                if f.exception() is None:
                    (self.recorder.dir / f.result()).unlink(missing_ok=True)
            raise failed[0]
        kept = {side: f.result() for side, f in futures.items()}
        self._saved_pairs[id(frame)] = (frame, kept)  # the frame itself is held, so its id is not reused
        while len(self._saved_pairs) > 4:
            self._saved_pairs.pop(next(iter(self._saved_pairs)))
        return kept

    def capture(self, camera: str | None = None) -> StereoFrame:
        """A stereo frame from ``camera`` (default: the first camera); raises :class:`NoFrame`."""
        if not self.backend.cameras:
            raise NoFrame("the setup has no camera")
        name = camera or next(iter(self.backend.cameras))
        frame = self.backend.cameras[name].get_stereo(self.camera_timeouts.get(name, 2.0))
        self._captures += 1
        if self.operator is not None:
            self.operator.show_frame(frame.left)
        pair = self.save_stereo_pair(frame, f"capture_{self._captures:03d}", decision=False) if self.record_images == "all" else None
        self.record("capture", camera=name, stamp_s=round(frame.stamp_s, 6), shape=list(frame.left.shape), **({"stereo_pair": pair} if pair else {}))
        return frame

    def perception(self, name: str):
        """The registered perception component ``name`` (a :class:`~spm.perception.PerceptionPlugin`);
        a :class:`~spm.subtask.Refusal` if no plugin registers it, so nothing moves on a guess."""
        component = self.plan_ctx.registry.perception(name)
        if component is None:
            from spm.subtask import Refusal

            known = ", ".join(self.plan_ctx.registry.names("perception")) or "none"
            raise Refusal(f"perception component {name!r} is not registered (registered: {known})")
        return component
