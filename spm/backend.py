"""The protocol every backend implements: dry run, PyBullet, and the dVRK over ROS/CRTK.

Names follow CRTK (the dVRK's ROS interface) so the dVRK backend maps one to one:

=====================  ===========================================  ==========================
this protocol          meaning                                      dVRK / CRTK topic
=====================  ===========================================  ==========================
``Arm.operating_state``  DISABLED / ENABLED / PAUSED / FAULT, homed, busy  ``operating_state``
``Arm.enable/home``    state commands                               ``state_command``
``Arm.measured_cp``    measured tip pose in the arm's base frame     ``measured_cp``
``Arm.setpoint_cp``    last commanded tip pose                       ``setpoint_cp``
``Arm.move_cp``        interpolated Cartesian move                   ``move_cp``
``Arm.hold``           stop where you are                            ``hold``
``Jaw.measured_js``    jaw angle (rad)                               ``jaw/measured_js``
``Jaw.move_jp``        interpolated jaw move                         ``jaw/move_jp``
=====================  ===========================================  ==========================

All quantities are SI (m, rad, s). Moves are asynchronous, as in CRTK: ``move_cp`` returns a
:class:`Motion` whose ``wait`` blocks (in the backend's time) until the move completes, raising
:class:`MoveTimeout` past its timeout or :class:`ArmFault` if the arm faults or refuses the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from spm.geometry import Pose, move_duration  # noqa: F401 - move_duration is part of the protocol


DEFAULT_ANGULAR_SPEED_RAD_S = 1.0
"""The rate a backend turns the tool at when the caller gives none (the guarded arm always does:
``setup.arms.<arm>.speed_limits.angular_deg_s``)."""


class BackendError(Exception):
    """A backend could not do what it was asked; the subtask goes to its fault path."""


class MoveTimeout(BackendError):
    """A move did not complete within its timeout."""


class ArmFault(BackendError):
    """The arm reported a fault, refused a goal, or is not in a state to move."""


class NoFrame(BackendError):
    """A camera returned no frame within its timeout."""


class LimitViolation(BackendError):
    """A command was refused before it was sent because it breaks the arm's limits."""


class State(str, Enum):
    """CRTK operating states."""

    DISABLED = "DISABLED"
    ENABLED = "ENABLED"
    PAUSED = "PAUSED"
    FAULT = "FAULT"


@dataclass(frozen=True)
class OperatingState:
    state: State
    is_homed: bool
    is_busy: bool


@dataclass(frozen=True)
class JointState:
    """Positions in rad (or m for prismatic joints), with the backend time of the reading (s)."""

    position: tuple[float, ...]
    stamp_s: float


@dataclass(frozen=True)
class MeasuredPose:
    pose: Pose
    stamp_s: float


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair (H x W x 3 uint8, BGR) with the backend time of capture (s)."""

    left: np.ndarray
    right: np.ndarray
    stamp_s: float
    camera: str
    meta: dict = field(default_factory=dict)


class Motion(Protocol):
    def wait(self, timeout_s: float) -> None:
        """Block until the motion completes; raise :class:`MoveTimeout` or :class:`ArmFault`."""


@runtime_checkable
class Jaw(Protocol):
    def measured_js(self) -> JointState: ...

    def move_jp(self, angle_rad: float, speed_rad_s: float) -> Motion: ...


@runtime_checkable
class Arm(Protocol):
    name: str
    jaw: Jaw | None

    def operating_state(self) -> OperatingState: ...

    def enable(self, timeout_s: float) -> None: ...

    def home(self, timeout_s: float) -> None: ...

    def measured_cp(self) -> MeasuredPose: ...

    def setpoint_cp(self) -> Pose: ...

    def move_cp(self, goal: Pose, speed_m_s: float, angular_speed_rad_s: float = DEFAULT_ANGULAR_SPEED_RAD_S) -> Motion:
        """Move the tip along the straight line to ``goal`` at ``speed_m_s``, turning its orientation
        (about the common axis, slerp) at most at ``angular_speed_rad_s``: the move lasts
        ``max(distance / speed, angle / angular speed)``."""

    def hold(self) -> None: ...

    # optional: ``begin_safe_stop()`` / ``end_safe_stop()`` bracket the guarded arm's safe stop, for
    # an arm that latches faults (see :meth:`spm.guarded_arm.GuardedArm.safe_stop`)


@runtime_checkable
class Camera(Protocol):
    name: str

    def get_stereo(self, timeout_s: float) -> StereoFrame: ...


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Backend time in s (simulated for simulators, wall time on a robot)."""

    def sleep(self, duration_s: float) -> None: ...


@runtime_checkable
class Backend(Protocol):
    """A connected set of arms and cameras. Created by a backend plugin's ``create``."""

    name: str
    arms: dict[str, Arm]
    cameras: dict[str, Camera]
    clock: Clock
    capabilities: frozenset[str]
    """e.g. ``{"cartesian", "jaw", "stereo", "fault-injection", "faster-than-real-time"}``."""

    def start(self) -> None: ...

    def stop(self) -> None:
        """Disconnect; must be safe to call more than once and after a fault."""

    def camera_calibration(self, camera: str):
        """The camera's ``StereoCalibration`` if the backend knows it (simulators do), else None."""

    def hand_eye(self, arm: str, camera: str) -> tuple[np.ndarray, np.ndarray] | None:
        """``(R, t_mm)`` with p_arm_base = R p_camera + t, if the backend knows it, else None."""


class BackendPlugin:
    """Subclass and set ``name``, ``summary``, ``Options``, ``capabilities``; implement :meth:`create`.

    ``Scene``: the model of ``setup.scene`` for a simulating backend (None: it takes no scene).
    """

    name: str
    summary: str
    Options: type
    Scene: type | None = None
    capabilities: frozenset[str] = frozenset()

    def create(self, setup, options, seed: int | None, scene=None) -> Backend:  # pragma: no cover - abstract
        """Connect to (or build) the backend described by ``setup``; must not move anything.
        ``scene`` is the validated ``setup.scene`` (None if the backend takes none)."""
        raise NotImplementedError

    def describe(self) -> dict:
        return {
            "kind": "backend",
            "name": self.name,
            "summary": self.summary,
            "doc": (type(self).__doc__ or "").strip(),
            "capabilities": sorted(self.capabilities),
            "params_schema": self.Options.model_json_schema(),
        }
