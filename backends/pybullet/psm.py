"""A PSM-like arm in PyBullet behind the backend protocol (:class:`spm.backend.Arm`).

Joint position control at the physics rate follows a straight Cartesian line at the commanded
speed; every control step solves the closed-form inverse kinematics
(:class:`spm_builtins.backends.psm_kinematics.PSM`) for the next point of the line. ``measured_cp`` is the
forward kinematics of the *simulated* joints, so the tracking error is the physics' own.
Protocol units are SI (m, rad, s) in the arm's base frame (origin at the RCM); the world is mm.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spm.backend import DEFAULT_ANGULAR_SPEED_RAD_S, ArmFault, JointState, MeasuredPose, MoveTimeout, OperatingState, State, move_duration
from spm.geometry import Pose
from spm_builtins.backends import quaternion
from spm_builtins.backends.psm_kinematics import JOINTS, LIMITS, PSM, Unreachable
from spm_builtins.backends.pybullet.units import FORCE_PER_N, MM_PER_M, TORQUE_PER_NM
from spm_builtins.backends.pybullet.urdf import JOINT_NAMES, psm_urdf
from spm_builtins.backends.pybullet.world import World

_JOINT_LABEL = dict(zip(JOINTS, JOINT_NAMES))


@dataclass
class Gains:
    """Force and torque limits of the joint position controllers (SI)."""

    force_n: float = 20.0
    torque_nm: float = 5.0
    jaw_torque_nm: float = 0.2
    settle_tolerance_m: float = 2e-5
    settle_max_s: float = 0.3
    position_gain: float = 0.5
    """PyBullet's position-control gain (the fraction of the position error corrected per step)."""


class PSMBody:
    """One arm loaded from :func:`spm_builtins.backends.pybullet.urdf.psm_urdf`, its base at ``mount`` (the RCM's
    pose in the world, mm)."""

    def __init__(self, world: World, name: str, position_mm: np.ndarray, rotation: np.ndarray, folder: Path, gains: Gains, psm: PSM = PSM()):
        self.world = world
        self.psm = psm
        self.gains = gains
        self.base_position_mm = np.asarray(position_mm, float)
        self.base_rotation = np.asarray(rotation, float)
        path = folder / f"{name}.urdf"
        path.write_text(psm_urdf(name, psm))
        c = world.client
        self.id = c.loadURDF(str(path), self.base_position_mm.tolist(), quaternion.from_matrix(self.base_rotation), useFixedBase=True, flags=c.URDF_USE_INERTIA_FROM_FILE)
        index = {c.getJointInfo(self.id, j)[1].decode(): j for j in range(c.getNumJoints(self.id))}
        self.arm_joints = [index[n] for n in JOINT_NAMES[:6]]
        self.jaw_joints = [index["jaw_1"], index["jaw_2"]]
        self.jaw_links = list(self.jaw_joints)  # a link's index is its joint's
        self.tip_link = index["wrist_yaw"]
        """The link whose frame carries the tool tip (``tip_length`` along its z)."""
        self.limits = {name: tuple(LIMITS[name]) for name in JOINTS}
        """Hardware limits in force (SI); a ``joint_limit`` fault narrows one (a mechanical stop the
        controller does not know of: only the physics enforces it)."""
        for j in self.arm_joints + self.jaw_joints:
            c.changeDynamics(self.id, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        self.targets = np.zeros(6)
        self.jaw_target = 0.0
        self.apply_targets()

    # -- joints (SI: rad, and m for the insertion) -------------------------------------------------
    def joints(self) -> np.ndarray:
        states = self.world.client.getJointStates(self.id, self.arm_joints)
        q = np.array([s[0] for s in states])
        q[2] /= MM_PER_M
        return q

    def jaw_angle(self) -> float:
        a, b = self.world.client.getJointStates(self.id, self.jaw_joints)
        return float(a[0] - b[0])

    def set_targets(self, q: np.ndarray) -> None:
        self.targets = np.asarray(q, float).copy()
        self.apply_targets()

    def set_jaw_target(self, angle_rad: float) -> None:
        self.jaw_target = float(angle_rad)
        self.apply_targets()

    def apply_targets(self) -> None:
        g = self.gains
        q = self.targets.copy()
        q[2] *= MM_PER_M
        forces = [g.torque_nm * TORQUE_PER_NM] * 6
        forces[2] = g.force_n * FORCE_PER_N
        c = self.world.client
        c.setJointMotorControlArray(self.id, self.arm_joints, c.POSITION_CONTROL, targetPositions=q.tolist(), forces=forces, positionGains=[g.position_gain] * 6)
        half = self.jaw_target / 2
        c.setJointMotorControlArray(self.id, self.jaw_joints, c.POSITION_CONTROL, targetPositions=[half, -half], forces=[g.jaw_torque_nm * TORQUE_PER_NM] * 2)

    def reset(self, q: np.ndarray, jaw_rad: float = 0.0) -> None:
        """Place the joints (no motion); used once, when the arm is built."""
        c = self.world.client
        for j, v in zip(self.arm_joints, q):
            c.resetJointState(self.id, j, float(v) * (MM_PER_M if j == self.arm_joints[2] else 1.0))
        for j, v in zip(self.jaw_joints, (jaw_rad / 2, -jaw_rad / 2)):
            c.resetJointState(self.id, j, v)
        self.set_targets(q)
        self.set_jaw_target(jaw_rad)

    # -- kinematics ---------------------------------------------------------------------------------
    def tip_pose(self) -> Pose:
        """Forward kinematics of the simulated joints: the tool tip in the base frame (m)."""
        position, rotation, _ = self.psm.forward(self.joints())
        return Pose(position, rotation)

    def tip_world_mm(self) -> np.ndarray:
        """The tool tip in the world (left camera) frame, mm: PyBullet's own forward kinematics of the
        simulated joints (the tip link's frame), cheaper than :meth:`tip_pose` for the monitors."""
        c = self.world.client
        state = c.getLinkState(self.id, self.tip_link, computeForwardKinematics=True)
        z = c.getMatrixFromQuaternion(state[5])[2::3]
        return np.asarray(state[4]) + np.asarray(z) * (self.psm.tip_length_m * MM_PER_M)

    def base_to_world(self, p_base_mm: np.ndarray) -> np.ndarray:
        return self.base_rotation @ np.asarray(p_base_mm, float) + self.base_position_mm

    def inverse(self, pose: Pose, roll_hint: float) -> np.ndarray:
        """Closed-form IK within the PSM's nominal limits; raises :class:`Unreachable` naming the joint."""
        return self.psm.inverse(pose.position, pose.rotation, roll_hint)

    def stalled(self) -> str | None:
        """A joint more than :data:`STALL` behind its target (the controller's tracking-error check),
        and why: at a limit in force, or obstructed. None while every joint follows."""
        q = self.joints()
        for i, name in enumerate(JOINTS):
            behind = abs(self.targets[i] - q[i])
            if behind <= STALL[name]:
                continue
            lo, hi = self.limits[name]
            unit = "m" if name == "insertion" else "rad"
            where = f"held at {q[i]:.4f} {unit} by its limit" if min(q[i] - lo, hi - q[i]) < STALL[name] / 4 else f"stopped at {q[i]:.4f} {unit}"
            return f"{_JOINT_LABEL[name]} {where}, {behind:.4f} {unit} behind its target"
        return None

    def place_stop(self, joint: str, at: float) -> None:
        """An injected mechanical stop: ``joint`` (a JOINT_NAMES label) cannot pass ``at`` (SI) in the
        direction it is commanded to move; PyBullet enforces it, the controller is not told."""
        name = dict(zip(JOINT_NAMES, JOINTS))[joint]
        i = JOINTS.index(name)
        lo, hi = self.limits[name]
        self.limits[name] = (lo, min(hi, at)) if at >= self.joints()[i] else (max(lo, at), hi)
        scale = MM_PER_M if name == "insertion" else 1.0
        new_lo, new_hi = self.limits[name]
        self.world.client.changeDynamics(self.id, self.arm_joints[i], jointLowerLimit=new_lo * scale, jointUpperLimit=new_hi * scale)


STALL = {"yaw": 0.03, "pitch": 0.03, "insertion": 0.003, "roll": 0.1, "wrist_pitch": 0.05, "wrist_yaw": 0.05}
"""Tracking error (rad, m) past which a joint counts as stalled: about ten times the lag of a move
at the workspace's top speed."""


@dataclass
class CartesianMotion:
    """A straight-line move in progress; :meth:`wait` steps the world until it completes."""

    arm: PyBulletArm
    start: Pose
    goal: Pose
    speed_m_s: float
    angular_speed_rad_s: float
    t0: float
    on_command: Callable[[], None] = field(default=lambda: None)

    def wait(self, timeout_s: float) -> None:
        arm, world = self.arm, self.arm.world
        duration = max(move_duration(self.start, self.goal, self.speed_m_s, self.angular_speed_rad_s), world.dt)
        roll = float(arm.body.targets[3])
        along = quaternion.interpolator(self.start, self.goal)
        self.on_command()
        while True:
            t = world.now() - self.t0
            if t > timeout_s:
                arm.hold()
                raise MoveTimeout(f"{arm.name}: move did not complete within {timeout_s:.2f} s (tip {arm._error_mm(self.goal):.2f} mm from the goal)")
            fraction = min(1.0, (t + world.dt) / duration)
            point = along(fraction)
            try:
                q = arm.body.inverse(point, roll)
            except Unreachable as exc:
                arm.fault(f"joint limit reached mid-move at {fraction:.0%} of the path: {exc}")
            roll = float(q[3])
            arm.body.set_targets(q)
            world.step()
            stalled = arm.body.stalled()
            if stalled is not None:
                arm.fault(("joint limit reached mid-move: " if "limit" in stalled else "joint stalled mid-move: ") + stalled)
            if fraction >= 1.0:
                settled = arm._error_mm(self.goal) <= arm.body.gains.settle_tolerance_m * MM_PER_M
                if settled or t - duration >= arm.body.gains.settle_max_s:
                    return


@dataclass
class JawMotion:
    jaw: PyBulletJaw
    start: float
    goal: float
    speed_rad_s: float
    t0: float

    def wait(self, timeout_s: float) -> None:
        jaw, world = self.jaw, self.jaw.arm.world
        duration = max(abs(self.goal - self.start) / self.speed_rad_s, world.dt)
        while True:
            t = world.now() - self.t0
            if t > timeout_s:
                jaw.arm.hold()
                raise MoveTimeout(f"{jaw.arm.name}: jaw did not reach {math.degrees(self.goal):.1f} deg within {timeout_s:.2f} s (at {math.degrees(jaw.arm.body.jaw_angle()):.1f} deg)")
            fraction = min(1.0, (t + world.dt) / duration)
            jaw.arm.body.set_jaw_target(self.start + (self.goal - self.start) * fraction)
            world.step()
            if fraction >= 1.0:
                error = abs(jaw.arm.body.jaw_angle() - self.goal)
                if error < math.radians(0.5) or t - duration >= jaw.arm.body.gains.settle_max_s:
                    for listener in jaw.listeners:
                        listener(jaw.arm, self.start, self.goal)
                    return


class PyBulletJaw:
    def __init__(self, arm: PyBulletArm):
        self.arm = arm
        self.listeners: list[Callable[[PyBulletArm, float, float], None]] = []
        """Called as ``listener(arm, from_rad, to_rad)`` when a jaw move completes (the grasp monitor)."""
        self.lost: str | None = None
        """Why the jaws lost what they held (set by the grasp monitor), until the next grasp."""
        self.empty: Callable[[PyBulletArm], str | None] = lambda arm: None
        """Why the closed jaws hold nothing, if they do (set by the backend: the grasp monitor)."""

    def measured_js(self) -> JointState:
        return JointState((self.arm.body.jaw_angle(),), self.arm.world.now())

    def move_jp(self, angle_rad: float, speed_rad_s: float) -> JawMotion:
        self.arm.command_ready()
        lo, hi = LIMITS["jaw"]
        if not lo <= angle_rad <= hi:
            raise ArmFault(f"{self.arm.name}: jaw goal {angle_rad:.3f} rad outside [{lo}, {hi}]")
        return JawMotion(self, self.arm.body.jaw_target, float(angle_rad), float(speed_rad_s), self.arm.world.now())

    def holding_lost(self) -> str | None:
        """Why the jaws do not hold what the arm believes they hold: the grasp slipped, or they
        closed on nothing. Asked only while the arm believes it holds something."""
        return self.lost or self.empty(self.arm)


class PyBulletArm:
    """The protocol's :class:`~spm.backend.Arm` over a :class:`PSMBody`."""

    def __init__(self, name: str, body: PSMBody, home_pose: Pose, faults=()):
        self.name = name
        self.body = body
        self.world = body.world
        self.home_pose = home_pose
        self.jaw = PyBulletJaw(self)
        self._state = State.DISABLED
        self._homed = False
        self._busy = False
        self._setpoint = home_pose
        self.commands = 0
        self.faults = list(faults)
        self.fault_reason: str | None = None
        body.reset(body.inverse(home_pose, 0.0))

    # -- CRTK state ---------------------------------------------------------------------------
    def operating_state(self) -> OperatingState:
        return OperatingState(self._state, self._homed, self._busy)

    def enable(self, timeout_s: float) -> None:
        if self._state == State.FAULT:
            raise ArmFault(f"{self.name} is in FAULT: {self.fault_reason}")
        self.world.sleep(0.01)
        self._state = State.ENABLED

    def home(self, timeout_s: float) -> None:
        """Move (joint space, in simulated time) to the home pose."""
        if self._state != State.ENABLED:
            raise ArmFault(f"{self.name} must be ENABLED to home")
        self.body.set_targets(self.body.inverse(self.home_pose, 0.0))
        self.world.sleep(0.2)
        self._homed = True
        self._setpoint = self.home_pose

    # -- motion -------------------------------------------------------------------------------
    def command_ready(self) -> None:
        if self._state != State.ENABLED:
            raise ArmFault(f"{self.name} is {self._state.value}" + (f": {self.fault_reason}" if self.fault_reason else ""))
        self.commands += 1

    def _error_mm(self, goal: Pose) -> float:
        return self.body.tip_pose().distance_to(goal) * MM_PER_M

    def measured_cp(self) -> MeasuredPose:
        return MeasuredPose(self.body.tip_pose(), self.world.now())

    def setpoint_cp(self) -> Pose:
        return self._setpoint

    def move_cp(self, goal: Pose, speed_m_s: float, angular_speed_rad_s: float = DEFAULT_ANGULAR_SPEED_RAD_S) -> CartesianMotion:
        self.command_ready()
        try:
            self.body.inverse(goal, float(self.body.targets[3]))
        except Unreachable as exc:
            raise ArmFault(f"{self.name} refused the goal (inverse kinematics): {exc}") from None
        self._setpoint = goal
        index = self.commands
        return CartesianMotion(self, self.body.tip_pose(), goal, float(speed_m_s), float(angular_speed_rad_s), self.world.now(), on_command=lambda: self._inject(index, goal))

    def _inject(self, index: int, goal: Pose) -> None:
        """A ``joint_limit`` fault due by this command (commands count jaw moves too; a fault due on
        a jaw move fires on the next Cartesian move): a stop half-way along the joint's travel."""
        for fault in list(self.faults):
            if fault.kind == "joint_limit" and fault.at_command <= index:
                self.faults.remove(fault)
                i = JOINT_NAMES.index(fault.joint)
                start = float(self.body.joints()[i])
                end = float(self.body.inverse(goal, float(self.body.targets[3]))[i])
                self.body.place_stop(fault.joint, start + 0.5 * (end - start))

    def hold(self) -> None:
        """Stop where the arm is: the targets become the measured joints."""
        self.body.set_targets(self.body.joints())
        self.body.set_jaw_target(self.body.jaw_angle())
        self._setpoint = self.body.tip_pose()

    def fault(self, reason: str, to_fault_state: bool = False) -> None:
        """Stop (hold still) and raise :class:`ArmFault`. A joint limit leaves the arm ENABLED, so
        the safe stop can still back away; ``to_fault_state`` puts it in FAULT (no further motion)."""
        self.hold()
        if to_fault_state:
            self._state = State.FAULT
            self.fault_reason = reason
        raise ArmFault(f"{self.name}: {reason}")
