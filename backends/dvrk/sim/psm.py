"""One simulated PSM with the dVRK 2.x state semantics, in simulated time (no ROS here).

- Starts ENABLED, homed, tool engaged (as after the dVRK console's Home) or, with ``ready=False``,
  DISABLED and not homed. ``enable`` -> ENABLED; ``home`` (ENABLED only) -> busy while the joints go
  to the home pose (``homing_s``) and the tool engages (``engage_s``); ``is_homed`` is set when the
  joints are homed, busy clears when the tool is engaged (never without a tool).
- ``move_cp`` / ``jaw/move_jp``: a straight-line trajectory (orientation by slerp) lasting the
  longer of its distance at ``move_speed_m_s`` and its rotation at ``angular_speed_rad_s``
  (:func:`spm.backend.move_duration`: a wrist turn in place takes time too) / at ``jaw_speed_rad_s``;
  busy from the command to the end, then ``goal_reached`` true. Refused with a warning and
  ``goal_reached`` false when not ENABLED and homed, the tool is not engaged, or the goal is outside
  the joint limits (closed-form IK of :mod:`spm_builtins.backends.psm_kinematics`).
- ``servo_cp`` / ``jaw/servo_jp``: the setpoint is taken at once (kinematic: the arm is there at the
  next tick); refused setpoints are ignored with a (rate-limited) warning. ``hold`` stops a trajectory.
- Faults: :mod:`spm_builtins.backends.dvrk.sim.faults`.

Poses are the tool tip in the arm's base frame (m); the jaw angle in rad. Events for the node to
publish accumulate in :attr:`SimPSM.outbox` as (topic, value).
"""

from __future__ import annotations

import math

import numpy as np

from spm.backend import State, move_duration
from spm.geometry import Pose
from spm_builtins.backends import quaternion
from spm_builtins.backends.psm_kinematics import LIMITS, PSM, Unreachable

KIN = PSM()


class SimPSM:
    def __init__(
        self,
        name: str,
        home: Pose,
        *,
        move_speed_m_s: float = 0.05,
        angular_speed_rad_s: float = math.radians(90.0),
        jaw_speed_rad_s: float = 2.0,
        homing_s: float = 1.0,
        engage_s: float = 0.5,
        tool: bool = True,
        ready: bool = True,
    ):
        self.name = name
        """The namespace without the slash (``PSM1``)."""
        self.home_pose = home
        self.move_speed = move_speed_m_s
        self.angular_speed = angular_speed_rad_s
        self.jaw_speed = jaw_speed_rad_s
        self.homing_s, self.engage_s, self.tool = homing_s, engage_s, tool
        self.state = State.ENABLED if ready else State.DISABLED
        self.is_homed = ready
        self.engaged = ready and tool
        self.is_busy = False
        self.pose = home
        self.setpoint = home
        self.q = KIN.inverse(home.position, home.rotation)
        self.jaw = 0.0
        self.jaw_setpoint = 0.0
        self._jaw_low = 0.0
        """The lowest jaw angle since the last jaw move completed (an opening starts there)."""
        self.traj: dict | None = None
        self.publishing = True
        self.frozen: dict | None = None
        """``replay``: the state (and its stamp) re-published unchanged instead of the live one."""
        self.unstamped = False
        """``unstamped``: operating_state goes out with a zero header stamp."""
        self.drops = 0
        self.move_commands = 0
        self.outbox: list[tuple[str, object]] = [("operating_state", None)]
        self.on_jaw_opened = None
        """Called as ``on_jaw_opened(psm, angle_rad)`` when a jaw opening completes (the world's hook)."""
        self.on_move_command = None
        """Called as ``on_move_command(psm)`` before each move command is handled (fault triggers)."""
        self._last_warning: tuple[str, float] = ("", -1e9)

    @property
    def actual_pose(self) -> Pose:
        return self.pose

    # -- events ---------------------------------------------------------------------------
    def _op_changed(self) -> None:
        self.outbox.append(("operating_state", None))

    def _set_busy(self, busy: bool) -> None:
        if busy != self.is_busy:
            self.is_busy = busy
            self._op_changed()

    def _warn(self, text: str, now: float, rate_limit: bool = False) -> None:
        if rate_limit and self._last_warning[0] == text and now - self._last_warning[1] < 1.0:
            return
        self._last_warning = (text, now)
        self.outbox.append(("warning", f"{self.name}: {text}"))

    def _refuse(self, text: str, now: float) -> None:
        self._warn(text, now)
        self.outbox.append(("goal_reached", False))

    # -- state commands -------------------------------------------------------------------
    def state_command(self, command: str, now: float) -> None:
        if command == "enable":
            if self.state == State.FAULT:
                self._warn("in FAULT: disable first to clear it", now)
                return
            if self.state != State.ENABLED:
                self.state = State.ENABLED
                self._op_changed()
                self.outbox.append(("status", f"{self.name}: ENABLED"))
        elif command == "disable":
            self.traj = None
            self.state, self.is_busy = State.DISABLED, False
            self._op_changed()
        elif command == "home":
            if self.state != State.ENABLED:
                self._warn(f"cannot home while {self.state.value}", now)
                return
            self.is_homed, self.engaged = False, False
            self.traj = {"kind": "home", "t0": now, "q0": self.q.copy(), "q1": KIN.inverse(self.home_pose.position, self.home_pose.rotation)}
            self.is_busy = True
            self._op_changed()
            self.outbox.append(("status", f"{self.name}: homing"))
        elif command == "unhome":
            self.is_homed, self.engaged = False, False
            self._op_changed()
        elif command == "pause" and self.state == State.ENABLED:
            self.traj, self.is_busy, self.state = None, False, State.PAUSED
            self._op_changed()
        elif command == "resume" and self.state == State.PAUSED:
            self.state = State.ENABLED
            self._op_changed()
        else:
            self._warn(f"state_command {command!r} ignored in {self.state.value}", now)

    # -- faults ---------------------------------------------------------------------------
    def inject(self, kind: str, now: float) -> None:
        if kind == "fault":
            self.traj = None
            self.state, self.is_busy = State.FAULT, False
            self._op_changed()
            self.outbox.append(("error", f"{self.name}: simulated fault (injected)"))
        elif kind == "stale":
            self.publishing = False
        elif kind == "replay":
            self.frozen = self.snapshot(now)
        elif kind == "fresh":
            self.publishing, self.frozen = True, None
        elif kind == "unstamped":
            self.unstamped = True
            self._op_changed()
        elif kind == "drop":
            self.drops += 1
        elif kind == "reset":
            self.traj, self.drops, self.publishing, self.frozen, self.unstamped = None, 0, True, None, False
            self.state, self.is_homed, self.engaged, self.is_busy = State.DISABLED, False, False, False
            self._op_changed()

    # -- motion commands ------------------------------------------------------------------
    def _ready(self, what: str, now: float, cartesian: bool) -> bool:
        if self.state != State.ENABLED or not self.is_homed:
            self._refuse(f"{what} refused: {self.state.value}{'' if self.is_homed else ', not homed'}", now)
            return False
        if cartesian and not self.engaged:
            self._refuse(f"{what} refused: tool not engaged, Cartesian commands are refused", now)
            return False
        return True

    def _move_command(self) -> bool:
        """Count a move command; False if it is to be dropped."""
        self.move_commands += 1
        if self.on_move_command is not None:
            self.on_move_command(self)
        if self.drops > 0:
            self.drops -= 1
            return False
        return True

    def move_cp(self, goal: Pose, now: float) -> None:
        if not self._move_command() or not self._ready("move_cp", now, cartesian=True):
            return
        try:
            KIN.inverse(goal.position, goal.rotation, float(self.q[3]))
        except Unreachable as exc:
            self._refuse(f"unable to solve inverse kinematics in move_cp: {exc}", now)
            return
        duration = move_duration(self.pose, goal, self.move_speed, self.angular_speed)
        self.traj = {"kind": "cp", "t0": now, "along": quaternion.interpolator(self.pose, goal), "duration": duration}
        self.setpoint = goal
        self._set_busy(True)

    def servo_cp(self, goal: Pose, now: float) -> None:
        if self.state != State.ENABLED or not self.is_homed or not self.engaged:
            self._warn("servo_cp ignored: not ready for Cartesian commands", now, rate_limit=True)
            return
        try:
            self.q = KIN.inverse(goal.position, goal.rotation, float(self.q[3]))
        except Unreachable as exc:
            self._warn(f"unable to solve inverse kinematics in servo_cp: {exc}", now, rate_limit=True)
            return
        if self.traj is not None and self.traj["kind"] == "cp":
            self.traj = None
            self._set_busy(False)
        self.pose = self.setpoint = goal

    def jaw_move_jp(self, angle: float, now: float) -> None:
        if not self._move_command() or not self._ready("jaw/move_jp", now, cartesian=False):
            return
        lo, hi = LIMITS["jaw"]
        if not lo <= angle <= hi:
            self._refuse(f"jaw/move_jp goal {angle:.3f} rad outside [{lo}, {hi}]", now)
            return
        self.traj = {"kind": "jaw", "t0": now, "a": self.jaw, "b": angle, "duration": abs(angle - self.jaw) / self.jaw_speed}
        self.jaw_setpoint = angle
        self._set_busy(True)

    def jaw_servo_jp(self, angle: float, now: float) -> None:
        lo, hi = LIMITS["jaw"]
        if self.state != State.ENABLED or not self.is_homed:
            self._warn("jaw/servo_jp ignored: not ready", now, rate_limit=True)
            return
        if not lo <= angle <= hi:
            self._warn(f"jaw/servo_jp {angle:.3f} rad outside [{lo}, {hi}]", now, rate_limit=True)
            return
        self.jaw = self.jaw_setpoint = angle
        self._jaw_low = min(self._jaw_low, angle)

    def hold(self, now: float) -> None:
        if self.traj is not None and self.traj["kind"] in ("cp", "jaw"):
            self.traj = None
            self.setpoint, self.jaw_setpoint = self.pose, self.jaw
            self._set_busy(False)

    # -- time -----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        traj = self.traj
        if traj is None:
            return
        kind, t = traj["kind"], now - traj["t0"]
        if kind == "home":
            s = min(1.0, t / self.homing_s) if self.homing_s > 0 else 1.0
            q = traj["q0"] + (traj["q1"] - traj["q0"]) * s
            self.q = q
            pos, rot, _ = KIN.forward(q)
            self.pose = self.setpoint = Pose(pos, rot)
            if s >= 1.0 and not self.is_homed:
                self.is_homed = True
                self._op_changed()
                self.outbox.append(("status", f"{self.name}: homed"))
            if self.is_homed and self.tool and t >= self.homing_s + self.engage_s:
                self.engaged = True
                self.traj = None
                self.outbox.append(("status", f"{self.name}: tool engaged"))
                self._set_busy(False)
            elif self.is_homed and not self.tool:
                self.traj = None
                self.outbox.append(("status", f"{self.name}: no tool: Cartesian commands will be refused"))
                self._set_busy(False)
            return
        s = 1.0 if t >= traj["duration"] - 1e-9 else t / traj["duration"]  # a zero duration ends at once
        if kind == "cp":
            self.pose = traj["along"](s)
            try:
                self.q = KIN.inverse(self.pose.position, self.pose.rotation, float(self.q[3]))
            except Unreachable:
                pass  # the interpolated point is reachable whenever both ends are, up to rounding
        else:
            self.jaw = traj["a"] + (traj["b"] - traj["a"]) * s
            self._jaw_low = min(self._jaw_low, self.jaw)
        if s >= 1.0:
            self.traj = None
            self._set_busy(False)
            self.outbox.append(("goal_reached", True))
            if kind == "jaw":
                if traj["b"] > self._jaw_low + 1e-3 and self.on_jaw_opened is not None:
                    self.on_jaw_opened(self, traj["b"])
                self._jaw_low = self.jaw

    def joints(self) -> list[float]:
        return [float(v) for v in self.q]

    def snapshot(self, now: float) -> dict:
        """The published state as of ``now``: its stamp, poses, joints and jaw."""
        return {"t": now, "pose": self.pose, "setpoint": self.setpoint, "q": self.joints(), "q_setpoint": self.setpoint_joints(), "jaw": self.jaw, "jaw_setpoint": self.jaw_setpoint}

    def setpoint_joints(self) -> list[float]:
        try:
            return [float(v) for v in KIN.inverse(self.setpoint.position, self.setpoint.rotation, float(self.q[3]))]
        except Unreachable:
            return self.joints()


def home_pose(position_m) -> Pose:
    """The tool along the shaft at ``position_m`` (base frame)."""
    p = np.asarray(position_m, float)
    if not math.isfinite(float(np.linalg.norm(p))) or np.linalg.norm(p) < 1e-6:
        raise ValueError("the home position must be away from the RCM")
    return Pose.from_position(p)
