"""The contract between spm and a backend: a small required protocol, and named optional ones.

A backend plugin (:class:`BackendPlugin`, registered by ``spm_register_backends``) creates a
:class:`Backend`: a connected set of arms, cameras and a clock. Names follow CRTK (the dVRK's ROS
interface) so the dVRK backend maps one to one:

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

**Required**: :class:`Backend` (``name``, ``arms``, ``cameras``, ``clock``, ``capabilities``,
``start``, ``stop``) with :class:`Arm`, :class:`Jaw`, :class:`Camera` and :class:`Clock`.

**Optional**, each a named protocol that spm checks with ``isinstance`` (all are
``runtime_checkable``; implement the members, no base class needed), and each declared by the
capability that names it (:data:`PROTOCOL_OF`):

==========================  ==========  ===========================  ======================================
protocol                    on          capability                   what spm does with it
==========================  ==========  ===========================  ======================================
:class:`SafeStopBracketing` each arm    ``safe-stop-bracketing``     brackets every safe stop of the arm
:class:`GraspSensing`       each jaw    ``grasp-sensing``            ends a grasp the backend says is lost
:class:`CalibrationSource`  backend     ``calibration``              camera calibration, hand-eye transform
:class:`SimulatorTruth`     backend     ``simulator-truth``          where the scene is (hand-eye collection)
:class:`OpensWindow`        plugin      (none)                       ``spm run --gui``
:class:`DrawsToolMarker`    plugin      (none)                       ``spm calibrate collect-hand-eye``
==========================  ==========  ===========================  ======================================

Whether the backend drives real hardware is the plugin's :attr:`BackendPlugin.drives_hardware`:
on hardware every surgeon hand-over waits for the operator unless ``spm run --yes`` says not to
(:mod:`spm.run.handover`). ``spm.testing.backend_conformance`` checks a plugin against all of this.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from spm.geometry import Pose, move_duration  # noqa: F401 - move_duration is part of the protocol

if TYPE_CHECKING:
    from pydantic import BaseModel

    from spm.model.workflow import SetupSpec
    from spm.perception.calibration import StereoCalibration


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


class Capability(str, Enum):
    """What a backend offers. Descriptive ones say what it is; the others each promise an optional
    protocol (:data:`PROTOCOL_OF`), which ``spm.testing`` checks. None of them decides whether a
    human confirms hand-overs: that is :attr:`BackendPlugin.drives_hardware`."""

    CARTESIAN = "cartesian"
    """Arms take Cartesian moves (``move_cp``)."""
    JAW = "jaw"
    """Arms may have a jaw (``Arm.jaw``)."""
    STEREO = "stereo"
    """Cameras give stereo pairs (``Camera.get_stereo``)."""
    PHYSICS = "physics"
    """Contact and tissue are simulated physically."""
    FAULT_INJECTION = "fault-injection"
    """Faults can be injected from ``setup.backends.<name>``."""
    SIMULATED_TIME = "simulated-time"
    """The clock is simulated (it may run faster than real time). Says nothing about the robot."""
    SAFE_STOP_BRACKETING = "safe-stop-bracketing"
    """Every arm is a :class:`SafeStopBracketing`."""
    GRASP_SENSING = "grasp-sensing"
    """Every jaw is a :class:`GraspSensing`."""
    CALIBRATION = "calibration"
    """The backend is a :class:`CalibrationSource`."""
    SIMULATOR_TRUTH = "simulator-truth"
    """The backend is a :class:`SimulatorTruth` and knows the scene it simulates."""

    def __str__(self) -> str:
        return self.value


def capability_names(capabilities) -> list[str]:
    """Sorted plain strings, for the run record and ``spm describe``."""
    return sorted(Capability(c).value for c in capabilities)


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
    """A tip pose (m, the arm's base frame) with the backend time of the reading (s)."""

    pose: Pose
    stamp_s: float


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair (H x W x 3 uint8, BGR; W x H is ``setup.cameras.<camera>.image_size_px``) with
    the backend time of capture (s). ``meta``: anything the backend knows about the capture."""

    left: np.ndarray
    right: np.ndarray
    stamp_s: float
    camera: str
    meta: dict = field(default_factory=dict)


# ---------------------------------------------------------------------- required


class Motion(Protocol):
    def wait(self, timeout_s: float) -> None:
        """Block until the motion completes; raise :class:`MoveTimeout` or :class:`ArmFault`."""


@runtime_checkable
class Jaw(Protocol):
    def measured_js(self) -> JointState:
        """The jaw angle (rad) as ``position[0]``."""

    def move_jp(self, angle_rad: float, speed_rad_s: float) -> Motion:
        """Move the jaw to ``angle_rad`` at ``speed_rad_s``."""


@runtime_checkable
class Arm(Protocol):
    name: str

    @property
    def jaw(self) -> Jaw | None:
        """The arm's jaw, None for an arm without one (read-only: a backend's own jaw class conforms)."""

    def operating_state(self) -> OperatingState: ...

    def enable(self, timeout_s: float) -> None:
        """Power the arm; ENABLED within ``timeout_s`` or raise :class:`ArmFault`."""

    def home(self, timeout_s: float) -> None:
        """Home the arm (it may move); homed within ``timeout_s`` or raise :class:`ArmFault`."""

    def measured_cp(self) -> MeasuredPose: ...

    def setpoint_cp(self) -> Pose: ...

    def move_cp(self, goal: Pose, speed_m_s: float, angular_speed_rad_s: float = DEFAULT_ANGULAR_SPEED_RAD_S) -> Motion:
        """Move the tip along the straight line to ``goal`` at ``speed_m_s``, turning its orientation
        (about the common axis, slerp) at most at ``angular_speed_rad_s``: the move lasts
        ``max(distance / speed, angle / angular speed)``. A goal the arm cannot reach raises
        :class:`ArmFault` (here or from ``wait``)."""

    def hold(self) -> None:
        """Stop where you are. Always allowed, also after a fault."""


@runtime_checkable
class Camera(Protocol):
    name: str

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        """The next stereo pair, or :class:`NoFrame` after ``timeout_s``."""


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Backend time in s (simulated for simulators, wall time on a robot)."""

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` of backend time pass."""


@runtime_checkable
class Backend(Protocol):
    """A connected set of arms and cameras, created by :meth:`BackendPlugin.create`.

    ``arms`` and ``cameras`` are keyed by the names of ``setup.arms`` and ``setup.cameras`` (from
    :meth:`start` on: a backend that connects may fill them there);
    ``capabilities`` holds :class:`Capability` members (it may grow in :meth:`start`, e.g. when the
    dVRK finds a simulator)."""

    name: str

    # read-only to the engine (properties here, so a backend's dict of its own arm class conforms)
    @property
    def arms(self) -> Mapping[str, Arm]: ...

    @property
    def cameras(self) -> Mapping[str, Camera]: ...

    @property
    def clock(self) -> Clock: ...

    @property
    def capabilities(self) -> frozenset[Capability]: ...

    def start(self) -> None:
        """Connect. May refuse (raise :class:`BackendError`) when the hardware is not ready; must
        not move an arm (``Arm.enable``/``home`` are the engine's to call)."""

    def stop(self) -> None:
        """Disconnect; must be safe to call more than once and after a fault."""


# ---------------------------------------------------------------------- optional


@runtime_checkable
class SafeStopBracketing(Protocol):
    """An arm that latches faults (refusing every command after one, as the dVRK backend does) lets
    the guarded arm's safe stop through: :meth:`spm.run.guarded_arm.GuardedArm.safe_stop` calls
    ``begin_safe_stop()`` before its first command and ``end_safe_stop()`` after its last (also
    when one failed); the commands between them are the safe stop's, and only those."""

    def begin_safe_stop(self) -> None: ...

    def end_safe_stop(self) -> None: ...


@runtime_checkable
class GraspSensing(Protocol):
    """A jaw that knows when what it holds is lost (a slip, a fault of its arm, a stale pose)."""

    def holding_lost(self) -> str | None:
        """Why jaws that were told to hold tissue can no longer be trusted to, or None while they
        can. Asked only while the guarded arm believes it holds something
        (:meth:`spm.run.guarded_arm.GuardedArm.sense_grasp`); a reason ends the grasp."""


@runtime_checkable
class CalibrationSource(Protocol):
    """A backend that knows its cameras' calibration and its camera-to-arm transforms (simulators
    know theirs exactly; the dVRK reads CameraInfo). Both may answer None (not known): a workflow's
    own ``setup.cameras.<camera>.calibration`` and ``setup.hand_eye.<arm>`` always take precedence."""

    def camera_calibration(self, camera: str) -> StereoCalibration | None: ...

    def hand_eye(self, arm: str, camera: str) -> tuple[np.ndarray, np.ndarray] | None:
        """``(R, t_mm)`` with p_arm_base = R p_camera + t (R 3 x 3, t in mm), or None."""


@runtime_checkable
class SimulatorTruth(Protocol):
    """A simulator's knowledge of its scene, for what a real robot would be told by the operator
    (``spm calibrate collect-hand-eye`` places its poses in front of the scene with it)."""

    def scene_depth_mm(self, camera: str) -> float | None:
        """Camera z (mm) of the nearest point of the scene's surface, or None if not known."""


@runtime_checkable
class OpensWindow(Protocol):
    """A backend plugin with a window (a simulator's GUI): ``spm run --gui`` uses it."""

    def with_window(self, options: BaseModel) -> BaseModel:
        """``options`` (a validated ``Options``) changed so that the backend opens its window."""


@runtime_checkable
class DrawsToolMarker(Protocol):
    """A backend plugin whose simulated cameras can draw a checkerboard at an arm's tool tip: the
    target ``spm calibrate collect-hand-eye`` triangulates."""

    def with_tool_marker(self, scene: BaseModel | None, arm: str, board: tuple[int, int], square_mm: float) -> BaseModel:
        """``scene`` (the validated ``Scene``) with the marker on ``arm``'s tip: ``board`` inner
        corners (columns, rows), squares of ``square_mm``."""


PROTOCOL_OF: dict[Capability, tuple[str, type]] = {
    Capability.SAFE_STOP_BRACKETING: ("arm", SafeStopBracketing),
    Capability.GRASP_SENSING: ("jaw", GraspSensing),
    Capability.CALIBRATION: ("backend", CalibrationSource),
    Capability.SIMULATOR_TRUTH: ("backend", SimulatorTruth),
}
"""The optional protocol each capability promises, and what implements it: every ``arm``, every
``jaw`` (of the arms that have one), or the ``backend`` itself."""


# ---------------------------------------------------------------------- the plugin


class BackendPlugin:
    """Subclass, set the class attributes below and implement :meth:`create`.

    - ``name``: the value of ``setup.backend``; ``summary``: one line for ``spm plugins``.
    - ``Options``: the pydantic model of ``setup.backends.<name>``.
    - ``Scene``: the pydantic model of ``setup.scene`` for a simulating backend (None: it takes no
      scene, and a workflow that has one is refused).
    - ``capabilities``: :class:`Capability` members every backend it creates has (plain strings
      are converted when the class is defined; an unknown one is an error).
    - ``drives_hardware``: True if it moves a real robot (default, the safe side): every surgeon
      hand-over then waits for the operator unless ``spm run --yes``. A simulator sets False.

    It may also implement :class:`OpensWindow` and :class:`DrawsToolMarker`.
    """

    name: ClassVar[str]
    summary: ClassVar[str]
    Options: ClassVar[type[BaseModel]]
    Scene: ClassVar[type[BaseModel] | None] = None
    capabilities: ClassVar[frozenset[Capability]] = frozenset()
    drives_hardware: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.capabilities = as_capabilities(cls.capabilities, f"{cls.__qualname__}.capabilities")

    def create(self, setup: SetupSpec, options: Any, seed: int | None, scene: Any) -> Backend:  # pragma: no cover - abstract
        """Build (or prepare to connect to) the backend described by ``setup``; must move nothing
        and should not connect (:meth:`Backend.start` does). ``options``: the validated
        ``setup.backends.<name>``, an instance of ``Options``; ``seed``: for simulated noise and
        scenes (None: unseeded); ``scene``: the validated ``setup.scene``, an instance of ``Scene``
        (None when ``Scene`` is None). Typed Any here: each plugin annotates its own models."""
        raise NotImplementedError

    def describe(self) -> dict:
        return {
            "kind": "backend",
            "name": self.name,
            "summary": self.summary,
            "doc": (type(self).__doc__ or "").strip(),
            "capabilities": capability_names(self.capabilities),
            "drives_hardware": self.drives_hardware,
            "params_schema": self.Options.model_json_schema(),
        }


def as_capabilities(values, where: str) -> frozenset[Capability]:
    """``values`` as :class:`Capability` members; an unknown one is a ``ValueError`` naming ``where``."""
    out = set()
    for value in values:
        try:
            out.add(Capability(value))
        except ValueError:
            known = ", ".join(c.value for c in Capability)
            raise ValueError(f"{where}: unknown capability {value!r} (known: {known})") from None
    return frozenset(out)
