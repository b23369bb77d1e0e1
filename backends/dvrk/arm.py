"""A dVRK arm (and its jaw) over a :class:`~spm_builtins.backends.dvrk.link.ArmLink`, implementing the backend
protocol's :class:`~spm.backend.Arm` with the safety the real arm needs.

- The **watchdog**: ``measured_cp`` older than ``watchdog_max_age_s`` (wall time since the last
  message whose stamp advanced arrived: a bridge re-sending an old pose goes stale) is a fault;
  every read of the pose and every step of a move checks it. One 5 ms grace re-check lets the
  receive thread deliver a message that is already queued.
- The **fault latch**: any fault (FAULT state, an ``error`` message, ``goal_reached`` false, a
  move not completed in time, a stale pose) is latched; from then on the arm refuses every command
  except the guarded arm's safe stop, between :meth:`DvrkArm.begin_safe_stop` and
  :meth:`DvrkArm.end_safe_stop`. :meth:`DvrkArm.hold` is always allowed and opens nothing (a
  Dwell step and a hand-over hold too).
- The **grasp**: :meth:`DvrkJaw.holding_lost` tells the guarded arm that jaws which held tissue
  can no longer be trusted to (a fault, not ENABLED, a stale pose), e.g. the retractor during a
  dissection by the other arm.
- **Start-up**: with ``home: false`` the arm must already be ENABLED and homed (the dVRK console
  does it); with ``home: true`` :meth:`enable` and :meth:`home` run the CRTK sequence: enable, wait
  for ENABLED; home, wait for ``is_homed`` and not busy.

Poses are in the arm's base frame (m); jaw angles in rad.
"""

from __future__ import annotations

import logging
import time

from spm.backend import DEFAULT_ANGULAR_SPEED_RAD_S, ArmFault, BackendError, JointState, MeasuredPose, MoveTimeout, OperatingState, State
from spm.geometry import Pose
from spm_builtins.backends.dvrk.motion import CartesianMotion, JawMotion, Motion

log = logging.getLogger("spm.dvrk")


class DvrkJaw:
    def __init__(self, arm: DvrkArm):
        self.arm = arm

    def measured_js(self) -> JointState:
        js = self.arm.feed.jaw_js
        if js is None:
            raise self.arm.latch(ArmFault(f"{self.arm.name}: nothing received on {self.arm.namespace}/jaw/measured_js"))
        return JointState(tuple(js.value), self.arm.clock.relative(js.stamp_s))

    def move_jp(self, angle_rad: float, speed_rad_s: float) -> Motion:
        arm = self.arm
        arm.check_command("jaw/move_jp")
        start = self.measured_js().position[0]
        return arm.begin(JawMotion(arm, start, float(angle_rad), float(speed_rad_s)))

    def holding_lost(self) -> str | None:
        """Why jaws that hold tissue can no longer be trusted to: the arm has a latched fault (or
        reports an error or FAULT now), is not ENABLED, or its ``measured_cp`` is stale (the
        watchdog's rule); None while none of these. A fault found here is latched."""
        arm = self.arm
        if arm.fault is None:
            reason = arm.fault_now()
            if reason is not None:
                arm.latch(ArmFault(reason))
        return arm.fault


class DvrkArm:
    def __init__(self, name: str, namespace: str, link, transport, options, clock, jaw: bool):
        self.name = name
        self.namespace = namespace
        self.link = link
        self.feed = link.feed
        self.transport = transport
        self.options = options
        self.clock = clock
        self.jaw = DvrkJaw(self) if jaw else None
        self.fault: str | None = None
        """The first fault, latched (None: none)."""
        self._safe_stops = 0
        """How many safe stops are open (:meth:`begin_safe_stop`): after a fault only their commands pass."""
        self.closed = False
        self._motion: Motion | None = None
        self.armed_seq = 0
        """Errors received before this (latched ones from before we connected) are logged, not faults."""
        self.feed.on_message = self._on_message

    def _on_message(self, kind: str, text: str) -> None:
        getattr(log, {"error": "error", "warning": "warning"}.get(kind, "info"))("%s %s: %s", self.namespace, kind, text)

    # -- faults -------------------------------------------------------------------------------
    def latch(self, exc: BackendError) -> BackendError:
        """Remember the first fault; returns ``exc`` for ``raise``."""
        if self.fault is None:
            self.fault = str(exc)
            log.error("%s: fault latched: %s", self.name, exc)
        return exc

    def recent_warnings(self, seq: int) -> str:
        texts = [item.value for _k, item in self.feed.since(seq, "warning")]
        return f"; warnings: {' | '.join(texts)}" if texts else ""

    def begin_safe_stop(self) -> None:
        """The guarded arm's safe stop begins: after a fault, its commands (and only those) are
        accepted until :meth:`end_safe_stop`; an arm in FAULT still refuses them."""
        self._safe_stops += 1

    def end_safe_stop(self) -> None:
        """The safe stop ended: after a fault, every command is refused again."""
        self._safe_stops = max(0, self._safe_stops - 1)

    @property
    def in_safe_stop(self) -> bool:
        return self._safe_stops > 0

    def fault_now(self) -> str | None:
        """A fault visible now, without commanding: an ``error`` message since start, a state other
        than ENABLED, or a stale ``measured_cp``; None if there is none (latches nothing)."""
        errors = self.feed.since(self.armed_seq, "error")
        if errors:
            return f"{self.name} reported an error: {errors[-1][1].value}"
        op = self.feed.op_state
        if op is None:
            return f"{self.name}: nothing received on {self.namespace}/operating_state"
        if op.value.state != State.ENABLED:
            return f"{self.name} is {op.value.state.value}, not ENABLED"
        return self.watchdog_problem()

    def check_command(self, what: str) -> None:
        """Refuse a command after a fault (unless in the safe stop) or when not ENABLED and homed."""
        if self.closed:
            raise ArmFault(f"{self.name}: {what} refused: the backend stopped")
        if self.fault is not None and not self.in_safe_stop:
            raise ArmFault(f"{self.name}: {what} refused: the arm faulted ({self.fault}); only the safe stop may command it now")
        errors = self.feed.since(self.armed_seq, "error")
        if errors and self.fault is None:
            raise self.latch(ArmFault(f"{self.name} reported an error: {errors[-1][1].value}"))
        op = self.operating_state()
        if op.state != State.ENABLED or not op.is_homed:
            raise self.latch(ArmFault(f"{self.name}: {what} refused: the arm is {op.state.value}{'' if op.is_homed else ', not homed'}"))

    def begin(self, motion: Motion) -> Motion:
        if self._motion is not None:
            self._motion.stop()
        self._motion = motion
        return motion.start()

    # -- CRTK state ---------------------------------------------------------------------------
    def operating_state(self) -> OperatingState:
        op = self.feed.op_state
        if op is None:
            raise ArmFault(f"{self.name}: nothing received on {self.namespace}/operating_state")
        return OperatingState(op.value.state, op.value.is_homed, op.value.is_busy)

    def _wait_state(self, what: str, predicate, seq: int, timeout_s: float) -> None:
        """Wait (ROS time, watchdog on) for an operating_state received after ``seq`` satisfying ``predicate``."""
        t0 = self.clock.now()
        while True:
            for _k, item in self.feed.since(seq, "operating_state"):
                if item.value.state == State.FAULT:
                    raise self.latch(ArmFault(f"{self.name} went to FAULT while waiting to {what}"))
                if predicate(item):
                    return
            errors = self.feed.since(seq, "error")
            if errors:
                raise self.latch(ArmFault(f"{self.name} reported an error while waiting to {what}: {errors[0][1].value}"))
            self.fresh_measured()
            if self.clock.now() - t0 > timeout_s:
                raise self.latch(MoveTimeout(f"{self.name}: did not {what} within {timeout_s:g} s"))
            with self.feed.cond:
                self.feed.cond.wait(0.01)

    def _require_ready(self) -> None:
        op = self.operating_state()
        if op.state != State.ENABLED or not op.is_homed:
            raise ArmFault(
                f"{self.name} ({self.namespace}) is {op.state.value}{'' if op.is_homed else ' and not homed'}: enable and home it "
                "from the dVRK console, or set setup.backends.dvrk.home: true to home it at start (the arm moves)"
            )

    def enable(self, timeout_s: float) -> None:
        if not self.options.home:
            self._require_ready()
            return
        op = self.operating_state()
        if op.state == State.FAULT:
            raise self.latch(ArmFault(f"{self.name} is in FAULT: clear it from the dVRK console first"))
        if op.state == State.ENABLED:
            return
        seq = self.feed.seq()
        self.link.state_command("enable")
        self._wait_state("enable", lambda item: item.value.state == State.ENABLED, seq, timeout_s)

    def home(self, timeout_s: float) -> None:
        if not self.options.home:
            self._require_ready()
            return
        if self.operating_state().state != State.ENABLED:
            raise self.latch(ArmFault(f"{self.name} must be ENABLED to home"))
        seq = self.feed.seq()
        self.link.state_command("home")
        busy = []

        def homed(item) -> bool:
            if item.value.is_busy:
                busy.append(item)
            return bool(busy) and item.value.is_homed and not item.value.is_busy

        self._wait_state("home", homed, seq, timeout_s)

    # -- poses --------------------------------------------------------------------------------
    def watchdog_problem(self) -> str | None:
        """The watchdog's rule: why the last ``measured_cp`` cannot be trusted (none received, or
        older than ``watchdog_max_age_s`` since the last message whose stamp advanced arrived),
        after one 5 ms grace re-check; None when it is fresh."""
        limit = self.options.watchdog_max_age_s
        for attempt in (0, 1):
            m = self.feed.measured_cp
            if m is None:
                return f"{self.name}: nothing received on {self.namespace}/measured_cp"
            age = time.monotonic() - m.wall_s
            if age <= limit:
                return None
            if attempt == 0:
                time.sleep(0.005)
        repeats = self.feed.cp_repeats
        why = f"; {repeats} later messages carried no newer stamp than {m.stamp_s:.3f} s (an old pose re-sent?)" if repeats else ""
        return f"{self.name}: watchdog: {self.namespace}/measured_cp is {age * 1000:.0f} ms old (limit {limit * 1000:.0f} ms){why}"

    def fresh_measured(self):
        """The last ``measured_cp`` (a :class:`~spm_builtins.backends.dvrk.feed.Stamped`), or a latched fault if stale."""
        problem = self.watchdog_problem()
        if problem is not None:
            raise self.latch(ArmFault(problem))
        return self.feed.measured_cp

    def measured_after(self, seq: int, timeout_s: float = 0.2):
        """The first ``measured_cp`` received after ``seq`` (wall timeout), watchdog-checked."""
        m = self.feed.wait(lambda: self.feed.measured_cp if self.feed.measured_cp is not None and self.feed.measured_cp.seq > seq else None, timeout_s)
        return m if m is not None else self.fresh_measured()

    def measured_cp(self) -> MeasuredPose:
        m = self.fresh_measured()
        return MeasuredPose(m.value, self.clock.relative(m.stamp_s))

    def setpoint_cp(self) -> Pose:
        sp = self.feed.setpoint_cp
        return sp.value if sp is not None else self.measured_cp().pose

    # -- motion -------------------------------------------------------------------------------
    def move_cp(self, goal: Pose, speed_m_s: float, angular_speed_rad_s: float = DEFAULT_ANGULAR_SPEED_RAD_S) -> Motion:
        self.check_command("move_cp")
        if not (speed_m_s > 0 and angular_speed_rad_s > 0):
            raise ArmFault(f"{self.name}: move_cp speeds must be positive, got {speed_m_s} m/s, {angular_speed_rad_s} rad/s")
        start = self.fresh_measured().value
        return self.begin(CartesianMotion(self, start, goal, float(speed_m_s), float(angular_speed_rad_s)))

    def hold(self) -> None:
        """Stop any move where it is. Always allowed, even after a fault; it lets nothing else through."""
        if self._motion is not None:
            self._motion.stop()
            self._motion = None
        self.link.hold()

    def close(self) -> None:
        """Stop for good: ``hold`` (the arm stops where it is), end the streaming thread, ``hold``
        again (over any setpoint the thread sent meanwhile); later commands are refused."""
        self.closed = True
        self._hold_quietly()
        if self._motion is not None:
            self._motion.stop()
            self._motion = None
            self._hold_quietly()

    def _hold_quietly(self) -> None:
        try:
            self.link.hold()
        except Exception as exc:  # noqa: BLE001 - closing goes on; the transport may be gone already
            log.warning("%s: hold at close failed: %s", self.name, exc)
