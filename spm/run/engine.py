"""The engine: executes a validated :class:`~spm.plan.validate.Workflow` on a backend.

Phases and subtasks run in order. Each robot subtask is its plugin's state machine
(:mod:`spm.run.machine`) driven tick by tick: the engine calls the handler of the current state, fires
the trigger it returns, and owns the time limit, so a fault, timeout or failed check always takes
the machine through ``safe_stop`` with the reason logged. The first subtask that does not succeed
stops the run: every arm goes to its safe state and the remaining subtasks are ``skipped``.
Surgeon subtasks are hand-over points: on a backend that drives real hardware the operator confirms
each (unless ``--yes``); a simulator logs and continues (:mod:`spm.run.handover`). Everything is
written to the run record as it happens.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spm.backend import Backend, BackendError, MoveTimeout, NoFrame, capability_names
from spm.console.operator import WAIT_SLICE_S, Operator, wait_a_slice
from spm.plan.validate import ValidPhase, ValidSubtask, Workflow
from spm.run import interrupts
from spm.run.execution import RunContext
from spm.run.guarded_arm import GuardedArm, safe_stop_every_arm
from spm.run.handover import HandOvers
from spm.run.machine import FAILURE_TRIGGERS, SAFE_STOP, STOPPED, TERMINAL_STATUS, build_machine, machine_working_states, returned_trigger_problem
from spm.run.record import RecordError, RunRecorder
from spm.run.stall import StallWatch
from spm.subtask import Refusal, SubtaskAbort

MAX_TICKS = 100_000
"""A machine that has not terminated after this many ticks is a plugin bug: it is failed."""

EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass
class SubtaskResult:
    id: str
    type: str
    status: str
    reason: str | None = None
    iterations: int = 0
    duration_s: float = 0.0

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "type": self.type,
            "status": self.status,
            "reason": self.reason,
            "iterations": self.iterations,
            "duration_s": round(self.duration_s, 4),
        }


@dataclass
class RunResult:
    status: str
    exit_code: int
    out_dir: Path
    results: list[SubtaskResult] = field(default_factory=list)
    reason: str | None = None
    summary: dict = field(default_factory=dict)
    """What ``summary.json`` holds, or would hold if it could not be written."""
    record_problem: str | None = None
    """Why the run record is incomplete (disk full, I/O error...), if it is."""
    arms: dict[str, str] = field(default_factory=dict)
    """Where each arm ended, measured on the backend (not read from the record), for a run that
    did not succeed or whose record is incomplete."""


Confirm = Callable[[ValidSubtask], bool]


class Engine:
    def __init__(
        self,
        workflow: Workflow,
        out_dir: Path,
        seed: int | None = None,
        hand_overs: HandOvers | None = None,
        confirm: Confirm | None = None,
        listeners: list[Callable[[dict], None]] | None = None,
        operator: Operator | None = None,
    ):
        """``hand_overs``: whether surgeon hand-overs wait for the operator (None: the backend's
        default, :meth:`HandOvers.for_backend`: on real hardware they do); ``confirm(subtask)``
        asks the operator and returns the answer (None: nobody can be asked, so a hand-over that
        needs a confirmation is aborted)."""
        self.wf = workflow
        self.out_dir = Path(out_dir)
        self.seed = seed
        self.hand_overs = hand_overs if hand_overs is not None else HandOvers.for_backend(workflow.registry.backend(workflow.backend))
        self.confirm = confirm
        self.listeners = listeners or []
        self.operator = operator
        """The console's operator (``spm run --console``): pause, resume, stop, marks, hand-overs."""
        self.backend: Backend | None = None
        self.recorder: RunRecorder | None = None
        self.arms: dict[str, GuardedArm] = {}
        self.results: list[SubtaskResult] = []
        self.interrupted = False
        self.result: RunResult | None = None
        """Set once the run has ended and its summary is written (even if a signal lands then)."""
        self._stopping = 0
        """Depth of safe stops (and of the run's end) in progress: commands go on without a record."""
        self._current: ValidSubtask | None = None
        """The subtask being run, so that an interrupt can still end it in the summary."""

    # ------------------------------------------------------------------ record
    def _now(self) -> float:
        return self.backend.clock.now() if self.backend is not None else 0.0

    def event(self, type_: str, **fields) -> None:
        """Record an event. Once the record cannot be written, a robot command outside a safe stop
        raises :class:`RecordError` before it is sent: nothing moves unrecorded but a safe stop."""
        assert self.recorder is not None
        self.recorder.event(type_, **fields)
        if type_ == "command" and self.recorder.failure is not None and not self._stopping:
            raise RecordError(self._record_reason())

    def _record_reason(self) -> str | None:
        """Why the run stops because of its record, or None while the record is being written."""
        failure = self.recorder.failure if self.recorder is not None else None
        return None if failure is None else f"the run record could not be written ({failure.describe()})"

    @contextmanager
    def _safe_stopping(self, honour_signal: bool = True) -> Iterator[None]:
        """A safe stop (or the run's end) in progress: its commands go on without a record, and
        SIGINT/SIGTERM do not cut it short; a signal received meanwhile interrupts the run once it
        is over (``honour_signal``)."""
        self._stopping += 1
        kept = interrupts.Kept()
        try:
            with interrupts.deferred() as kept:
                yield
        finally:
            self._stopping -= 1
            if kept.signal is not None and honour_signal:
                self.interrupted = True

    # ------------------------------------------------------------------ run
    def run(self) -> RunResult:
        """Run every phase; the record is written as it happens. Raises :class:`RecordError` only
        if the run record cannot be opened at all (then nothing has moved)."""
        self.recorder = RunRecorder(self.out_dir, sim_clock=self._now)
        self.recorder.listeners.extend(self.listeners)
        status, reason = "succeeded", None
        try:
            self.event(
                "run_start",
                procedure=self.wf.procedure.id,
                procedure_name=self.wf.procedure.name,
                workflow=str(self.wf.path),
                backend=self.wf.backend,
                seed=self.seed,
                phases=[
                    {
                        "id": ph.id,
                        "name": ph.spec.name,
                        "subtasks": [{"id": s.id, "name": s.spec.name, "type": s.spec.type or "surgeon", "arm": s.spec.arm} for s in ph.subtasks],
                    }
                    for ph in self.wf.phases
                ],
            )
            status, reason = self._run_all()
        except KeyboardInterrupt:
            with self._safe_stopping():  # a signal does not cut short the handling of a signal
                self.interrupted = True
                status, reason = "aborted", "interrupted by the operator"
                self.event("fault", reason=reason)
                self._safe_stop_all(reason)
                seen = {r.id for r in self.results}
                current = self._current
                if current is not None and current.id not in seen:
                    self.results.append(SubtaskResult(current.id, current.spec.type or "surgeon", "aborted", reason))
                    self.event("subtask_end", subtask=current.id, status="aborted", reason=reason)
                    seen.add(current.id)
                self._skip([s for s in self.wf.subtasks() if s.id not in seen], "not run: the run was interrupted")
        except Exception as exc:  # noqa: BLE001 - the run record must survive any fault
            with self._safe_stopping():  # nor of a fault
                status, reason = "failed", f"internal error: {exc}"
                self.event("fault", reason=reason, traceback=traceback.format_exc())
                self._safe_stop_all(reason)
        finally:
            self.result = self._finish(status, reason)
        return self.result

    def _connect(self) -> None:
        plugin = self.wf.registry.backend(self.wf.backend)
        if plugin is None:  # spm validate refuses an unknown backend: a workflow built by hand may not
            raise BackendError(f"no backend plugin named {self.wf.backend!r}")
        self.backend = plugin.create(self.wf.setup, self.wf.backend_options, self.seed, self.wf.scene)
        self.backend.start()
        self.event(
            "backend",
            name=self.wf.backend,
            capabilities=capability_names(self.backend.capabilities),
            drives_hardware=plugin.drives_hardware,
            hand_overs={"confirm": self.hand_overs.confirm, "why": self.hand_overs.why},
        )
        for name, limits in self.wf.limits.items():
            arm = self.backend.arms[name]
            self.arms[name] = GuardedArm(arm, limits, self.event, self.backend.clock)
            if self.operator is not None:
                self.arms[name].interrupt = self._stop_mid_motion
            arm.enable(limits.move_timeout_s)
            arm.home(limits.move_timeout_s)
            op = arm.operating_state()
            self.event("state", arm=name, state=op.state.value, is_homed=op.is_homed)

    def _run_all(self) -> tuple[str, str | None]:
        unrecorded = self._record_reason()
        if unrecorded is not None:  # nothing moves, not even homing, unrecorded
            self._skip(list(self.wf.subtasks()), f"not run: {unrecorded}")
            return "failed", unrecorded
        try:
            self._connect()
        except BackendError as exc:
            reason = f"backend {self.wf.backend}: {exc}"
            self.event("fault", reason=reason)
            self._safe_stop_all(reason)
            return "failed", reason
        stopped: tuple[str, str] | None = None
        for phase in self.wf.phases:
            if stopped is not None:
                self._skip(phase.subtasks, f"not run: the run stopped at {stopped[1]}")
                continue
            self.event("phase_start", phase=phase.id)
            for i, sub in enumerate(phase.subtasks):
                if stopped is not None:
                    self._skip(phase.subtasks[i:], f"not run: the run stopped at {stopped[1]}")
                    break
                result = self._run_one(sub)
                self.results.append(result)
                if result.status != "succeeded":
                    stopped = (result.status, sub.id)
                    self._safe_stop_all(f"{sub.id} {result.status}: {result.reason}", failed=sub)
                    if self.interrupted:
                        raise KeyboardInterrupt
            if stopped is None:
                failure = self._end_phase(phase)
                if failure:
                    stopped = ("failed", failure)
            self.event("phase_end", phase=phase.id, status="stopped" if stopped else "succeeded")
        if stopped is None:
            return "succeeded", None
        first_bad = next(r for r in self.results if r.status not in ("succeeded", "skipped"))
        return first_bad.status, f"{first_bad.id}: {first_bad.reason}"

    def _skip(self, subs: list[ValidSubtask], reason: str) -> None:
        for sub in subs:
            self.results.append(SubtaskResult(sub.id, sub.spec.type or "surgeon", "skipped", reason))
            self.event("subtask_end", subtask=sub.id, status="skipped", reason=reason)

    # ------------------------------------------------------------------ subtasks
    def _run_one(self, sub: ValidSubtask) -> SubtaskResult:
        self._current = sub
        unrecorded = self._record_reason()
        if unrecorded is not None:  # the run stops: every arm to its safe state, the rest skipped
            self.event("subtask_end", subtask=sub.id, status="failed", reason=unrecorded)
            return SubtaskResult(sub.id, sub.spec.type or "surgeon", "failed", unrecorded)
        done = {r.id for r in self.results if r.status == "succeeded"}
        missing = [d for d in sub.spec.after if d not in done]
        if missing:
            reason = f"needs {', '.join(missing)} to have succeeded"
            self.event("subtask_end", subtask=sub.id, status="skipped", reason=reason)
            return SubtaskResult(sub.id, sub.spec.type or "surgeon", "skipped", reason)
        if sub.plugin is None:
            return self._hand_over(sub)
        return self._run_machine(sub)

    def _hand_over(self, sub: ValidSubtask) -> SubtaskResult:
        assert self.backend is not None
        t0 = self._now()
        what = sub.spec.name or sub.id
        policy = self.hand_overs
        self.event("hand_over", subtask=sub.id, name=what, confirm=policy.confirm, why=policy.why)
        if not policy.confirm:
            ok, reason = True, f"performed by the surgeon (confirmation skipped: {policy.why})"
        elif self.operator is not None:
            ok, reason = self._hand_over_on_console(sub, what, policy.why)
        elif self.confirm is None:
            ok, reason = False, f"the hand-over needs the operator's confirmation ({policy.why}) and nobody can be asked"
        else:
            for arm in self.arms.values():
                arm.arm.hold()
            ok = self.confirm(sub)
            reason = f"performed by the surgeon (confirmed by the operator: {policy.why})" if ok else f"the operator did not confirm the hand-over ({policy.why})"
        status = "succeeded" if ok else "aborted"
        self.event("subtask_end", subtask=sub.id, status=status, reason=reason)
        return SubtaskResult(sub.id, "surgeon", status, reason, 0, self._now() - t0)

    def _context(self, sub: ValidSubtask, plan) -> RunContext:
        assert self.backend is not None and self.recorder is not None and sub.plan_ctx is not None
        timeouts = {name: cam.frame_timeout_s for name, cam in self.wf.setup.cameras.items()}
        setup = self.wf.setup
        ctx = RunContext(sub.plan_ctx, list(plan or []), self.backend, self.arms, self.recorder, timeouts, setup.cameras, setup.hand_eye, self.wf.path.parent,
                         record_images=setup.record.images)
        if self.operator is not None:
            ctx.operator, ctx.pause_point = self.operator, self._pause_point
        return ctx

    # ------------------------------------------------------------------ the operator (spm run --console)
    def _record_operator_actions(self) -> None:
        """Each action the operator took on the console since the last call, as an ``operator`` event."""
        if self.operator is not None:
            for action in self.operator.take_actions():
                self.event("operator", **action)

    def _hold_while_paused(self) -> None:
        """At a safe point between motions: while the operator has paused the run, every arm holds
        where it is (the backend's clock does not run on) until resume or stop."""
        op = self.operator
        self._record_operator_actions()
        if op is None or not op.paused or op.stop_reason is not None:
            return
        for arm in self.arms.values():
            arm.arm.hold()
        self.event("paused", subtask=self._current.id if self._current else None, arms=sorted(self.arms))
        while op.paused and op.stop_reason is None:
            time.sleep(WAIT_SLICE_S)
            self._record_operator_actions()
        self._record_operator_actions()
        if op.stop_reason is None:
            self.event("resumed", subtask=self._current.id if self._current else None)

    def _pause_point(self) -> None:
        """Called by :meth:`RunContext.execute` before each motion step: pause holds here; the
        operator's stop aborts the subtask (its safe stop runs at once)."""
        self._hold_while_paused()
        if self.operator is not None and self.operator.stop_reason is not None:
            raise SubtaskAbort(self.operator.stop_reason)

    def _stop_mid_motion(self) -> None:
        """Polled by a guarded arm while its move is in progress (``spm run --console``): the
        operator's stop interrupts the move, the arm holding where it is, and aborts the subtask
        (its safe stop runs at once). A safe stop in progress is never interrupted."""
        if self._stopping or self.operator is None:
            return
        reason = self.operator.stop_reason
        if reason is not None:
            self._record_operator_actions()  # the stop itself, before the interruption it causes
            raise SubtaskAbort(reason)

    def _hand_over_on_console(self, sub: ValidSubtask, what: str, why: str) -> tuple[bool, str]:
        """Wait (every arm holding) until the operator confirms or declines the hand-over on the
        console, or stops the run. The wait is a safe point: a pause asked meanwhile is held (and
        recorded) here, and the answer is taken after the resume."""
        assert self.operator is not None and self.backend is not None
        for arm in self.arms.values():
            arm.arm.hold()
        self.operator.ask_hand_over(sub.id, what)
        answer = None
        while answer is None and self.operator.stop_reason is None:
            wait_a_slice(self.backend.clock)
            self._hold_while_paused()
            answer = self.operator.hand_over_answer()
        self._record_operator_actions()
        if answer is None:
            return False, self.operator.stop_reason or "stopped"
        if answer:
            return True, f"performed by the surgeon (confirmed by the operator on the console: {why})"
        return False, f"the operator declined the hand-over on the console ({why})"

    def _run_machine(self, sub: ValidSubtask) -> SubtaskResult:
        assert sub.plugin is not None and self.backend is not None and self.recorder is not None
        plugin = sub.plugin
        ctx = self._context(sub, sub.plan)
        run = plugin.new_run(ctx)
        machine = build_machine(plugin, run)
        clock = self.backend.clock
        t0, wall0 = clock.now(), time.monotonic()
        limit = plugin.timeout_s(ctx.params)
        self.event("subtask_start", subtask=sub.id, subtask_type=plugin.name, arm=sub.spec.arm)
        self.event("state", subtask=sub.id, state=run.state)
        watch = StallWatch(clock)
        self.recorder.listeners.append(watch.on_event)
        try:
            for _ in range(MAX_TICKS):
                if run.state in TERMINAL_STATUS:
                    break
                try:
                    self._step(run, machine, ctx, t0, limit, watch)
                except KeyboardInterrupt:  # between handlers: still end through safe_stop
                    self.interrupted = True
                    self._interrupt(run, sub.id)
            else:
                run.outcome = ("failed", f"state machine did not terminate within {MAX_TICKS} ticks")
                self._safe_stop_subtask(ctx, run.outcome[1])
        finally:
            self.recorder.listeners.remove(watch.on_event)
        status = TERMINAL_STATUS.get(run.state, "failed")
        reason = run.outcome[1] if run.outcome else None
        duration = clock.now() - t0
        self.event("subtask_end", subtask=sub.id, status=status, reason=reason, iterations=ctx.iterations, duration_s=round(duration, 6), wall_s=round(time.monotonic() - wall0, 6))
        return SubtaskResult(sub.id, plugin.name, status, reason, ctx.iterations, duration)

    def _step(self, run, machine, ctx: RunContext, t0: float, limit: float | None, watch: StallWatch) -> None:
        """One tick: the handler, the trigger it chose (or the failure one), and the stall check."""
        self._stop_if_unrecorded_or_signalled(run, machine, ctx)
        self._stop_if_the_operator_says(run, machine, ctx)
        before = run.state
        trigger = self._tick(run, machine, ctx, t0, limit)
        self._fire(run, trigger, ctx)
        stalled = watch.tick(before, trigger, run.state)
        if stalled is not None and run.state in machine_working_states(machine):
            self._fail(run, ctx, stalled)

    def _stop_if_unrecorded_or_signalled(self, run, machine, ctx: RunContext) -> None:
        """Between two ticks: a record that can no longer be written fails a working machine (it
        goes through its safe stop); so does a SIGINT/SIGTERM whose KeyboardInterrupt a plugin
        swallowed."""
        unrecorded = self._record_reason()
        swallowed = interrupts.received() is not None and not self.interrupted
        if (unrecorded is None and not swallowed) or run.state not in machine_working_states(machine):
            return
        if unrecorded is not None:
            self._fail(run, ctx, unrecorded)
        else:
            self.interrupted = True
            self._interrupt(run, ctx.spec.id)

    def _stop_if_the_operator_says(self, run, machine, ctx: RunContext) -> None:
        """Between two ticks: hold while paused; the operator's stop sends a working machine to
        its safe stop as ``aborted``."""
        if self.operator is None or run.state not in machine_working_states(machine):
            return
        self._hold_while_paused()
        reason = self.operator.stop_reason
        if reason is None:
            return
        run.outcome = ("aborted", reason)
        self.event("fault", subtask=ctx.spec.id, state=run.state, status="aborted", reason=reason)
        before = run.state
        run.trigger(FAILURE_TRIGGERS["aborted"])
        self.event("state", subtask=ctx.spec.id, source=before, trigger=FAILURE_TRIGGERS["aborted"], state=run.state)

    def _fire(self, run, trigger: str, ctx: RunContext) -> None:
        """Fire ``trigger``; a plugin callback (condition, ``on_enter``...) that raises fails the subtask."""
        before = run.state
        try:
            run.trigger(trigger)
        except Exception as exc:  # noqa: BLE001 - a plugin bug must still stop safely
            self.event("state", subtask=ctx.spec.id, source=before, trigger=trigger, state=run.state, error=repr(exc))
            if before != SAFE_STOP and run.state not in TERMINAL_STATUS and run.state != SAFE_STOP:
                self._fail(run, ctx, f"firing {trigger!r} from state {before!r} raised {exc!r}")
            return
        self.event("state", subtask=ctx.spec.id, source=before, trigger=trigger, state=run.state)

    def _fail(self, run, ctx: RunContext, reason: str) -> None:
        """Send a machine in a working state to safe_stop as ``failed`` with ``reason``."""
        run.outcome = ("failed", reason)
        self.event("fault", subtask=ctx.spec.id, state=run.state, status="failed", reason=reason)
        before = run.state
        run.trigger(FAILURE_TRIGGERS["failed"])
        self.event("state", subtask=ctx.spec.id, source=before, trigger=FAILURE_TRIGGERS["failed"], state=run.state)

    def _interrupt(self, run, subtask: str) -> None:
        """Ctrl-C landed outside a handler: send a working machine to safe_stop as ``aborted``."""
        self.event("state", subtask=subtask, state=run.state, note="interrupted by the operator")
        if run.state in TERMINAL_STATUS or run.state == SAFE_STOP:
            return  # a safe stop in progress is simply run (again) on the next tick
        run.outcome = ("aborted", "interrupted by the operator")
        before = run.state
        run.trigger(FAILURE_TRIGGERS["aborted"])
        self.event("state", subtask=subtask, source=before, trigger=FAILURE_TRIGGERS["aborted"], state=run.state)

    def _tick(self, run, machine, ctx: RunContext, t0: float, limit: float | None) -> str:
        """Run the current state's handler; return the trigger to fire (failures included)."""
        if run.state == SAFE_STOP:
            return self._safe_stop_tick(run, ctx)
        outcome: tuple[str, str] | None = None
        if limit is not None and ctx.clock.now() - t0 > limit:
            outcome = ("aborted", f"time limit of {limit:g} s reached")
        else:
            handler = getattr(run, f"do_{run.state}", None)
            if handler is None:
                outcome = ("failed", f"subtask plugin has no handler do_{run.state}")
            else:
                try:
                    trigger = handler()
                except KeyboardInterrupt:
                    self.interrupted = True
                    outcome = ("aborted", "interrupted by the operator")
                except MoveTimeout as exc:
                    outcome = ("aborted", f"timeout: {exc}")
                except SubtaskAbort as exc:
                    outcome = ("aborted", str(exc))
                except Refusal as exc:
                    outcome = ("refused", str(exc))
                except NoFrame as exc:
                    outcome = ("failed", f"camera: {exc}")
                except RecordError as exc:
                    outcome = ("failed", str(exc))
                except BackendError as exc:
                    outcome = ("failed", f"{type(exc).__name__}: {exc}")
                except Exception as exc:  # noqa: BLE001 - a plugin bug must still stop safely
                    outcome = ("failed", f"internal error in subtask plugin {run.plugin.name}: {exc!r}")
                    self.event("fault", subtask=ctx.spec.id, reason=outcome[1], traceback=traceback.format_exc())
                else:
                    wrong = returned_trigger_problem(machine, run.state, trigger)
                    if wrong is None:
                        return trigger
                    outcome = ("failed", f"subtask plugin {run.plugin.name}: {wrong}")
        run.outcome = outcome
        self.event("fault", subtask=ctx.spec.id, state=run.state, status=outcome[0], reason=outcome[1])
        return FAILURE_TRIGGERS[outcome[0]]

    def _safe_stop_tick(self, run, ctx: RunContext) -> str:
        if run.outcome is None:  # cannot happen through the engine; never leave the machine stuck in safe_stop
            run.outcome = ("failed", "safe stop without a recorded reason")
        try:
            problems = self._safe_stop_subtask(ctx, run.outcome[1])
        except KeyboardInterrupt:  # the run-level safe stop tries again
            self.interrupted = True
            problems = ["interrupted during the safe stop"]
        if problems:
            run.outcome = (run.outcome[0], run.outcome[1] + "; safe stop incomplete: " + "; ".join(problems))
        return STOPPED

    # ------------------------------------------------------------------ safety
    def _safe_stop_subtask(self, ctx: RunContext, reason: str) -> list[str]:
        arm = ctx.arm
        if arm is not None:
            arm.subtask = ctx.spec.id  # the safe stop is this subtask's, even if it never moved the arm
        with self._safe_stopping():
            return arm.safe_stop(reason) if arm is not None else []

    def _safe_stop_all(self, reason: str, failed: ValidSubtask | None = None) -> None:
        """Every arm to its safe state. ``failed``: the subtask whose failure (``reason``) stops the
        run: its arm is told ``reason``, every other arm that the run stopped because of it.
        Neither a record that cannot be written nor SIGINT/SIGTERM cut it short."""
        with self._safe_stopping():
            self._safe_stop_arms(reason, failed)

    def _safe_stop_arms(self, reason: str, failed: ValidSubtask | None) -> None:
        def own(arm: GuardedArm) -> str:
            return reason if failed is None or arm.name == failed.spec.arm else f"the run stopped because {reason}"

        safe_stop_every_arm(self.arms.values(), own, self.event)

    def _end_phase(self, phase: ValidPhase) -> str | None:
        """Release the tissue still held by this phase's subtasks. Returns a failure reason, if any."""
        for holder, calls in phase.releases:
            arm = self.arms.get(holder.spec.arm or "")
            if arm is None or arm.sense_grasp() != holder.id or not calls:
                continue
            ctx = self._context(holder, calls)
            self.event("release", subtask=holder.id, arm=arm.name, phase=phase.id)
            try:
                for call in calls:
                    ctx.execute(call)
            except BackendError as exc:
                reason = f"releasing {holder.id} at the end of phase {phase.id}: {exc}"
                self.event("fault", subtask=holder.id, reason=reason)
                self._safe_stop_all(reason, failed=holder)
                self.results.append(SubtaskResult(holder.id + "_release", holder.plugin.name if holder.plugin else "", "failed", reason))
                return reason
        return None

    # ------------------------------------------------------------------ end
    def _finish(self, status: str, reason: str | None) -> RunResult:
        """``run_end``, the backend stopped, ``summary.json`` (written or not), and the result: it
        says, for a run that did not succeed or lost its record, where each arm ended. A signal
        does not cut it short, nor change the outcome decided by then."""
        assert self.recorder is not None
        with self._safe_stopping(honour_signal=False):
            summary: dict[str, Any] = {
                "status": status,
                "reason": reason,
                "procedure": self.wf.procedure.id,
                "backend": self.wf.backend,
                "seed": self.seed,
                "subtasks": [r.to_json() for r in self.results],
            }
            arms: dict[str, str] = {}
            try:
                self.event("run_end", status=status, reason=reason)
                if status != "succeeded" or self.recorder.failure is not None:
                    arms = self._where_the_arms_are()
                if self.backend is not None:
                    self.backend.stop()
            finally:
                if self.recorder.failure is not None:
                    summary["record"] = self._record_state()
                self.recorder.write_summary(summary)
                self.recorder.close()
            problem = self._record_reason()
            if self.interrupted:
                code = EXIT_INTERRUPTED
            else:
                code = EXIT_OK if status == "succeeded" and problem is None else EXIT_FAILED
            return RunResult(status, code, self.out_dir, self.results, reason, summary, problem, arms)

    def _record_state(self) -> dict:
        """The ``record`` entry of a summary whose events could not all be written."""
        assert self.recorder is not None and self.recorder.failure is not None
        return {
            "complete": False,
            "problem": self.recorder.failure.describe(),
            "events_written": self.recorder.events_written,
            "events_not_written": self.recorder.unwritten,
        }

    def _where_the_arms_are(self) -> dict[str, str]:
        """Each arm's measured distance to its safe pose (and what it holds), asked of the backend:
        what the operator is told when the record cannot say it."""
        where: dict[str, str] = {}
        for name, arm in self.arms.items():
            try:
                distance_mm = arm.pose().distance_to(arm.limits.safe_state().pose) * 1000.0
            except Exception as exc:  # noqa: BLE001 - say so rather than guess
                where[name] = f"position unknown ({type(exc).__name__}: {exc})"
                continue
            text = "at its safe pose" if distance_mm < 1.0 else f"{distance_mm:.1f} mm from its safe pose"
            where[name] = text + (f", holding {arm.holding}" if arm.holding else "")
        return where
