"""Does a backend plugin keep the contract of :mod:`spm.backend`? Checks for its author.

From a test (pytest shows every failed check with what was seen)::

    from spm.testing.backend_conformance import Subject, assert_conforms

    def test_my_backend_keeps_the_contract():
        assert_conforms(Subject.from_workflow("my_setup.yaml", backend="my-backend"))

or from a shell: ``python -m spm.testing.backend_conformance WORKFLOW [--backend NAME] [--json]``
(exit 0: every check passed; 1: one failed; 2: the workflow is invalid). Each ``check_*`` function
is also usable alone; each raises :class:`ConformanceError` saying what the contract asks and
what the backend did.

The checks, in order, on one backend created from the workflow's setup (``run_conformance``):

1. the plugin's declaration: ``name``, ``summary``, ``Options`` and ``Scene`` (pydantic models),
   ``capabilities`` (:class:`~spm.backend.Capability` members), ``drives_hardware`` (a bool),
   ``create(setup, options, seed, scene)``; and its optional protocols
   (:class:`~spm.backend.OpensWindow`, :class:`~spm.backend.DrawsToolMarker`) return its models;
2. ``create()`` and ``start()``: the required members are there and typed after ``start`` (an
   :class:`~spm.backend.Arm` per ``setup.arms``, a :class:`~spm.backend.Camera` per
   ``setup.cameras``, a :class:`~spm.backend.Clock`); they moved nothing: no arm is busy, and
   none moves while the backend's clock runs 0.2 s (a move begun and finished inside ``create()``
   is not seen from here: spm's own dVRK test also listens on the robot's command topics);
3. capabilities: enumeration members, the plugin's all present, and each optional protocol a
   capability promises (:data:`~spm.backend.PROTOCOL_OF`) really implemented, its answers typed;
4. each arm: ``enable``/``home`` give ENABLED and homed; ``measured_cp`` is in m (within 1 m of
   the RCM); a 5 mm ``move_cp`` at 10 mm/s ends within 1 mm of its goal, lasting at least half its
   nominal duration in the backend's time (speeds in m/s) and within its timeout (1.5 x nominal +
   1 s); ``setpoint_cp`` is the goal; after ``hold`` the arm stays ENABLED and still;
5. each jaw: ``measured_js`` in rad; a 0.3 rad ``move_jp`` ends within 0.05 rad of its goal;
6. each camera: ``get_stereo`` gives a :class:`~spm.backend.StereoFrame` named after the camera,
   two H x W x 3 uint8 images of ``image_size_px``, stamps that do not go back;
7. an unreachable goal (0.3 m behind the RCM of the first arm: no PSM inserts backwards) raises
   :class:`~spm.backend.ArmFault`, or the move completes within its timeout; a
   :class:`~spm.backend.MoveTimeout` or a return short of the goal is a failure;
8. ``stop()`` twice (also after that fault) raises nothing.

**It moves the arms**: a few mm from their home pose (inside ``setup.arms.<arm>.workspace``), the
jaws by 0.3 rad, and towards the unreachable goal (``unreachable=False`` / ``--no-unreachable``
leaves that out). Run it against a simulator, or a robot with clear, watched arms.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from spm.backend import (
    PROTOCOL_OF,
    Arm,
    ArmFault,
    Backend,
    BackendPlugin,
    CalibrationSource,
    Camera,
    Capability,
    Clock,
    DrawsToolMarker,
    GraspSensing,
    Jaw,
    JointState,
    MeasuredPose,
    MoveTimeout,
    OpensWindow,
    OperatingState,
    SafeStopBracketing,
    SimulatorTruth,
    State,
    StereoFrame,
    move_duration,
)
from spm.geometry import Pose
from spm.plan.motion import ArmLimits
from spm.run.guarded_arm import move_timeout

AT_REST_S = 0.2
"""Backend time the arms are watched for, at rest and after ``hold``."""
STILL_M = 0.5e-3
"""An arm at rest moves less than this (m)."""
GOAL_TOLERANCE_M = 1e-3
"""A completed move ends this close to its goal (m)."""
STEP_M = 5e-3
"""Length of the test move (m)."""
STEP_SPEED_M_S = 0.01
"""Speed of the test move (m/s), or the arm's limit if lower."""
JAW_STEP_RAD = 0.3
JAW_SPEED_RAD_S = 1.0
JAW_TOLERANCE_RAD = 0.05
REACH_M = 1.0
"""No PSM tip is this far from its RCM: a larger ``measured_cp`` is not in metres."""
UNREACHABLE_M = np.array([0.0, 0.0, 0.3])
"""0.3 m behind the RCM (the instrument points along base -z): an insertion no PSM has."""


class ConformanceError(AssertionError):
    """The backend broke the contract; the message says which part and what it did."""


@dataclass
class CheckResult:
    name: str
    passed: bool
    detail: str
    started_s: float
    """``time.monotonic()`` when the check began (the machine's clock, comparable across processes)."""
    ended_s: float

    def to_json(self) -> dict:
        return {"name": self.name, "passed": self.passed, "detail": self.detail, "started_s": self.started_s, "ended_s": self.ended_s}


@dataclass
class Subject:
    """A backend plugin and what its ``create`` takes."""

    plugin: BackendPlugin
    setup: Any
    """The validated :class:`~spm.model.workflow.SetupSpec`."""
    options: BaseModel
    scene: BaseModel | None = None
    seed: int | None = 0

    @classmethod
    def from_workflow(cls, path: str | Path, backend: str | None = None, seed: int | None = 0) -> Subject:
        """The backend of the workflow at ``path`` (``backend`` overrides ``setup.backend``), with
        its validated setup, options and scene. Raises :class:`~spm.diagnostics.WorkflowError`."""
        from spm.plan.validate import validate_file

        wf = validate_file(path, backend=backend)
        plugin = wf.registry.backend(wf.backend)
        if plugin is None:  # validate_file refuses an unknown backend
            raise ConformanceError(f"no backend plugin named {wf.backend!r}")
        return cls(plugin, wf.setup, wf.backend_options, wf.scene, seed)


def _require(ok: bool | np.bool_, message: str) -> None:
    if not ok:
        raise ConformanceError(message)


# ---------------------------------------------------------------------- the plugin


def check_plugin(plugin: BackendPlugin) -> str:
    """The declaration: attributes typed as :class:`~spm.backend.BackendPlugin` says, and ``create``
    callable as ``create(setup, options, seed, scene)``."""
    _require(isinstance(plugin, BackendPlugin), f"{plugin!r} is not a spm.backend.BackendPlugin")
    for attr in ("name", "summary"):
        value = getattr(plugin, attr, None)
        _require(isinstance(value, str) and value.strip() != "", f"BackendPlugin.{attr} must be a non-empty string, got {value!r}")
    options = getattr(plugin, "Options", None)
    _require(isinstance(options, type) and issubclass(options, BaseModel), f"BackendPlugin.Options must be a pydantic model class, got {options!r}")
    _require(plugin.Scene is None or (isinstance(plugin.Scene, type) and issubclass(plugin.Scene, BaseModel)), f"BackendPlugin.Scene must be None or a pydantic model class, got {plugin.Scene!r}")
    _check_capability_set(plugin.capabilities, "BackendPlugin.capabilities")
    _require(type(plugin.drives_hardware) is bool, f"BackendPlugin.drives_hardware must be True or False, got {plugin.drives_hardware!r}")
    try:
        inspect.signature(plugin.create).bind(None, None, 0, None)
    except TypeError as exc:
        raise ConformanceError(f"create must take (setup, options, seed, scene), positionally: {exc}") from None
    json.dumps(plugin.describe())
    hardware = "drives real hardware" if plugin.drives_hardware else "a simulator"
    return f"{plugin.name}: {hardware}; capabilities {', '.join(sorted(c.value for c in plugin.capabilities)) or '(none)'}"


def _check_capability_set(capabilities, where: str) -> None:
    _require(isinstance(capabilities, frozenset), f"{where} must be a frozenset, got {type(capabilities).__name__}")
    wrong = sorted(repr(c) for c in capabilities if type(c) is not Capability)
    _require(not wrong, f"{where}: not spm.backend.Capability members: {', '.join(wrong)}")


def check_plugin_protocols(subject: Subject) -> str:
    """A plugin that opens a window or draws a tool marker returns its own validated models."""
    plugin, found = subject.plugin, []
    if isinstance(plugin, OpensWindow):
        opened = plugin.with_window(subject.options)
        _require(isinstance(opened, plugin.Options), f"with_window must return a {plugin.Options.__name__}, got {type(opened).__name__}")
        found.append("OpensWindow")
    if isinstance(plugin, DrawsToolMarker):
        if plugin.Scene is None:
            raise ConformanceError("a DrawsToolMarker plugin must take a scene (Scene is None)")
        arm = next(iter(subject.setup.arms))
        scene = plugin.with_tool_marker(subject.scene, arm, (3, 3), 2.5)
        _require(isinstance(scene, plugin.Scene), f"with_tool_marker must return a {plugin.Scene.__name__}, got {type(scene).__name__}")
        found.append("DrawsToolMarker")
    return "implements " + ", ".join(found) if found else "no plugin-level optional protocol"


# ---------------------------------------------------------------------- the backend


def check_required_members(backend: Backend, setup) -> str:
    """The :class:`~spm.backend.Backend` protocol of a started backend: an arm per ``setup.arms``
    and a camera per ``setup.cameras`` (keyed by those names), each typed."""
    missing = [m for m in ("name", "arms", "cameras", "clock", "capabilities", "start", "stop") if not hasattr(backend, m)]
    _require(not missing, f"the backend lacks {', '.join(missing)} (spm.backend.Backend)")
    _require(isinstance(backend, Backend), f"{type(backend).__name__} is not a spm.backend.Backend")
    _require(isinstance(backend.name, str) and backend.name != "", f"Backend.name must be a non-empty string, got {backend.name!r}")
    _require(
        isinstance(backend.arms, dict) and set(backend.arms) == set(setup.arms),
        f"Backend.arms must be keyed by the arms of the setup {sorted(setup.arms)}, got {sorted(backend.arms) if isinstance(backend.arms, dict) else backend.arms!r}",
    )
    _require(
        isinstance(backend.cameras, dict) and set(backend.cameras) == set(setup.cameras),
        f"Backend.cameras must be keyed by the cameras of the setup {sorted(setup.cameras)}, got {sorted(backend.cameras) if isinstance(backend.cameras, dict) else backend.cameras!r}",
    )
    for name, arm in backend.arms.items():
        _require(isinstance(arm, Arm), f"arm {name}: {type(arm).__name__} is not a spm.backend.Arm")
        _require(arm.name == name, f"arm {name}: Arm.name is {arm.name!r}")
        _require(arm.jaw is None or isinstance(arm.jaw, Jaw), f"arm {name}: its jaw ({type(arm.jaw).__name__}) is not a spm.backend.Jaw")
    for name, cam in backend.cameras.items():
        _require(isinstance(cam, Camera), f"camera {name}: {type(cam).__name__} is not a spm.backend.Camera")
        _require(cam.name == name, f"camera {name}: Camera.name is {cam.name!r}")
    _require(isinstance(backend.clock, Clock), f"{type(backend.clock).__name__} is not a spm.backend.Clock")
    _require(isinstance(backend.clock.now(), float), f"Clock.now() must be a float (s), got {backend.clock.now()!r}")
    _check_capability_set(backend.capabilities, "Backend.capabilities")
    return f"{len(backend.arms)} arm(s), {len(backend.cameras)} camera(s)"


def _measured(arm: Arm) -> MeasuredPose:
    m = arm.measured_cp()
    _require(isinstance(m, MeasuredPose) and isinstance(m.pose, Pose), f"arm {arm.name}: measured_cp() must return a MeasuredPose of a Pose, got {m!r}")
    _require(isinstance(m.stamp_s, float) and math.isfinite(m.stamp_s), f"arm {arm.name}: measured_cp().stamp_s must be a finite float (s), got {m.stamp_s!r}")
    distance = float(np.linalg.norm(m.pose.position))
    _require(distance < REACH_M, f"arm {arm.name}: measured_cp() is {distance:g} from the RCM: positions are in m (no PSM reaches {REACH_M:g} m)")
    return m


def _poses(backend: Backend) -> dict[str, Pose]:
    return {name: _measured(arm).pose for name, arm in backend.arms.items()}


def check_at_rest(backend: Backend, settle_s: float = AT_REST_S) -> str:
    """No arm busy, and none moves while the backend's clock runs ``settle_s``."""
    busy = [name for name, arm in backend.arms.items() if _operating_state(arm).is_busy]
    _require(not busy, f"arm(s) {', '.join(busy)} busy before any command")
    before = _poses(backend)
    backend.clock.sleep(settle_s)
    after = _poses(backend)
    moved = {name: after[name].distance_to(before[name]) for name in before}
    worst = max(moved, key=lambda name: moved[name], default=None)
    _require(worst is None or moved[worst] < STILL_M, f"arm {worst} moved {(moved[worst] if worst else 0.0) * 1000:.2f} mm in {settle_s:g} s without a command")
    return f"no arm busy; the largest drift in {settle_s:g} s was {max(moved.values(), default=0.0) * 1000:.3f} mm"


def _operating_state(arm: Arm) -> OperatingState:
    op = arm.operating_state()
    _require(isinstance(op, OperatingState) and isinstance(op.state, State), f"arm {arm.name}: operating_state() must return an OperatingState, got {op!r}")
    return op


def check_capabilities(backend: Backend, plugin: BackendPlugin) -> str:
    """Enumeration members; what the plugin declares, the started backend has."""
    _check_capability_set(backend.capabilities, "Backend.capabilities")
    lacking = sorted(c.value for c in plugin.capabilities - backend.capabilities)
    _require(not lacking, f"the plugin declares {', '.join(lacking)} but the backend does not have it")
    return ", ".join(sorted(c.value for c in backend.capabilities))


def check_optional_protocols(backend: Backend, setup) -> str:
    """Every optional protocol a capability promises is implemented where it says, and answers typed."""
    done = []
    for capability in sorted(backend.capabilities & PROTOCOL_OF.keys(), key=lambda c: c.value):
        where, protocol = PROTOCOL_OF[capability]
        for what, obj in _implementers(backend, where):
            _require(isinstance(obj, protocol), f"capability {capability.value}: {what} ({type(obj).__name__}) is not a spm.backend.{protocol.__name__}")
        CHECK_ANSWERS[protocol](backend, setup)
        done.append(protocol.__name__)
    return "implements " + ", ".join(done) if done else "no optional protocol declared"


def _implementers(backend: Backend, where: str) -> list[tuple[str, Any]]:
    if where == "backend":
        return [("the backend", backend)]
    if where == "arm":
        return [(f"arm {name}", arm) for name, arm in backend.arms.items()]
    return [(f"the jaw of {name}", arm.jaw) for name, arm in backend.arms.items() if arm.jaw is not None]


def _answers_safe_stop_bracketing(backend: Any, setup) -> None:
    for arm in backend.arms.values():
        arm.begin_safe_stop()
        arm.end_safe_stop()


def _answers_grasp_sensing(backend: Any, setup) -> None:
    for name, arm in backend.arms.items():
        if arm.jaw is not None:
            answer = arm.jaw.holding_lost()
            _require(answer is None or isinstance(answer, str), f"the jaw of {name}: holding_lost() must return None or a reason (str), got {answer!r}")


def _answers_calibration(backend: Any, setup) -> None:
    from spm.perception.calibration import StereoCalibration

    for camera, cfg in setup.cameras.items():
        calib = backend.camera_calibration(camera)
        _require(calib is None or isinstance(calib, StereoCalibration), f"camera_calibration({camera!r}) must return a StereoCalibration or None, got {type(calib).__name__}")
        if calib is not None:
            _require(list(calib.image_size) == list(cfg.image_size_px), f"camera_calibration({camera!r}) is for {list(calib.image_size)} px, the camera is {cfg.image_size_px}")
        for arm in setup.arms:
            answer = backend.hand_eye(arm, camera)
            if answer is None:
                continue
            _require(isinstance(answer, tuple) and len(answer) == 2, f"hand_eye({arm!r}, {camera!r}) must return (R, t_mm) or None, got {answer!r}")
            rot, t = np.asarray(answer[0], float), np.asarray(answer[1], float)
            _require(
                rot.shape == (3, 3) and np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0,
                f"hand_eye({arm!r}, {camera!r}): R must be a 3 x 3 rotation, got {rot.tolist()}",
            )
            _require(t.shape == (3,) and np.all(np.isfinite(t)), f"hand_eye({arm!r}, {camera!r}): t must be 3 finite values (mm), got {t.tolist()}")


def _answers_simulator_truth(backend: Any, setup) -> None:
    for camera in setup.cameras:
        depth = backend.scene_depth_mm(camera)
        _require(depth is None or (isinstance(depth, float) and depth > 0), f"scene_depth_mm({camera!r}) must be a positive float (mm) or None, got {depth!r}")


# each check is given a backend that claims the capability (Any: the members are checked, not assumed)
CHECK_ANSWERS: dict[type, Callable[[Any, Any], None]] = {
    SafeStopBracketing: _answers_safe_stop_bracketing,
    GraspSensing: _answers_grasp_sensing,
    CalibrationSource: _answers_calibration,
    SimulatorTruth: _answers_simulator_truth,
}


# ---------------------------------------------------------------------- motion


def check_arm(backend: Backend, setup, name: str) -> str:
    """Enable, home, a 5 mm move in SI units, its setpoint, a hold; then back to the start."""
    arm, limits = backend.arms[name], ArmLimits(name, setup.arms[name])
    arm.enable(limits.move_timeout_s)
    arm.home(limits.move_timeout_s)
    op = _operating_state(arm)
    _require(op.state == State.ENABLED and op.is_homed, f"after enable() and home(): {op.state.value}, homed {op.is_homed}")
    start = _measured(arm)
    goal = _nearby_goal(start.pose, limits)
    speed = min(STEP_SPEED_M_S, limits.max_speed)
    took = _move(backend, arm, goal, speed, limits)
    end = _measured(arm).pose
    nominal = move_duration(start.pose, goal, speed, limits.max_angular_speed)
    error = end.distance_to(goal)
    _require(error < GOAL_TOLERANCE_M, f"a {STEP_M * 1000:g} mm move_cp ended {error * 1000:.2f} mm from its goal, {end.distance_to(start.pose) * 1000:.2f} mm from its start (positions are in m)")
    _require(
        took >= 0.5 * nominal,
        f"a {STEP_M * 1000:g} mm move_cp at {speed * 1000:g} mm/s lasted {took:.3f} s of backend time, less than half its {nominal:.3f} s (speeds are in m/s, the clock in s)",
    )
    setpoint = arm.setpoint_cp()
    _require(isinstance(setpoint, Pose) and setpoint.distance_to(goal) < GOAL_TOLERANCE_M, f"setpoint_cp() after the move must be its goal, got {setpoint!r}")
    arm.hold()
    held = _measured(arm).pose
    backend.clock.sleep(AT_REST_S)
    drift = _measured(arm).pose.distance_to(held)
    op = _operating_state(arm)
    _require(op.state == State.ENABLED and not op.is_busy, f"after hold(): {op.state.value}, busy {op.is_busy}")
    _require(drift < STILL_M, f"after hold() the arm moved {drift * 1000:.2f} mm in {AT_REST_S:g} s")
    _move(backend, arm, start.pose, speed, limits)
    return f"{STEP_M * 1000:g} mm at {speed * 1000:g} mm/s in {took:.3f} s (nominal {nominal:.3f} s), ended {error * 1000:.3f} mm from the goal; still after hold"


def _move(backend: Backend, arm: Arm, goal: Pose, speed: float, limits: ArmLimits) -> float:
    """Move and wait (the guarded arm's timeout); the backend time it took (s)."""
    nominal = move_duration(arm.measured_cp().pose, goal, speed, limits.max_angular_speed)
    t0 = backend.clock.now()
    motion = arm.move_cp(goal, speed, limits.max_angular_speed)
    _require(callable(getattr(motion, "wait", None)), f"move_cp must return a Motion (with wait(timeout_s)), got {motion!r}")
    motion.wait(move_timeout(nominal, limits.move_timeout_s))
    return backend.clock.now() - t0


def _nearby_goal(start: Pose, limits: ArmLimits) -> Pose:
    """A goal ``STEP_M`` away (back along the tool first), on a straight path inside the workspace."""
    directions = [-start.tool_axis, start.tool_axis, *np.eye(3), *(-np.eye(3))]
    for direction in directions:
        goal = start.translated(np.asarray(direction, float) * STEP_M)
        path = start.position + np.outer(np.linspace(0.0, 1.0, 11), goal.position - start.position)
        if not limits.point_violations(path):
            return goal
    raise ConformanceError(f"arm {limits.name}: no straight {STEP_M * 1000:g} mm move from its home pose stays inside setup.arms.{limits.name}.workspace")


def check_jaw(backend: Backend, setup, name: str) -> str:
    """``measured_js`` in rad, and a 0.3 rad ``move_jp`` that arrives; then back."""
    arm, limits = backend.arms[name], ArmLimits(name, setup.arms[name])
    jaw = arm.jaw
    if jaw is None:
        return "no jaw (Arm.jaw is None)"
    a0 = _jaw_angle(jaw, name)
    lo, hi = limits.jaw if limits.jaw is not None else (0.0, 1.0)
    target = a0 + JAW_STEP_RAD if a0 + JAW_STEP_RAD <= hi else a0 - JAW_STEP_RAD
    _require(lo <= target <= hi, f"the jaw of {name} is at {a0:.3f} rad: no {JAW_STEP_RAD} rad move fits setup.arms.{name}.jaw")
    speed = min(JAW_SPEED_RAD_S, limits.max_jaw_speed)
    nominal = JAW_STEP_RAD / speed
    t0 = backend.clock.now()
    jaw.move_jp(target, speed).wait(move_timeout(nominal, limits.move_timeout_s))
    took = backend.clock.now() - t0
    a1 = _jaw_angle(jaw, name)
    _require(abs(a1 - target) < JAW_TOLERANCE_RAD, f"the jaw of {name}: move_jp({target:.3f} rad) ended at {a1:.3f} rad (angles are in rad)")
    _require(took >= 0.5 * nominal, f"the jaw of {name}: a {JAW_STEP_RAD} rad move at {speed:g} rad/s lasted {took:.3f} s, less than half its {nominal:.3f} s")
    jaw.move_jp(a0, speed).wait(move_timeout(nominal, limits.move_timeout_s))
    return f"{a0:.3f} -> {a1:.3f} rad (goal {target:.3f}) in {took:.3f} s (nominal {nominal:.3f} s)"


def _jaw_angle(jaw: Jaw, name: str) -> float:
    js = jaw.measured_js()
    _require(
        isinstance(js, JointState) and isinstance(js.position, tuple) and len(js.position) >= 1,
        f"the jaw of {name}: measured_js() must return a JointState with the angle as position[0], got {js!r}",
    )
    angle = float(js.position[0])
    _require(math.isfinite(angle) and abs(angle) <= math.pi, f"the jaw of {name}: measured_js() reads {angle:g}: angles are in rad")
    return angle


def check_camera(backend: Backend, setup, name: str) -> str:
    """Two frames of the right type and shape, stamped in order."""
    cfg = setup.cameras[name]
    width, height = cfg.image_size_px
    stamps = []
    for _ in range(2):
        frame = backend.cameras[name].get_stereo(cfg.frame_timeout_s)
        _require(isinstance(frame, StereoFrame), f"camera {name}: get_stereo() must return a StereoFrame, got {type(frame).__name__}")
        _require(frame.camera == name, f"camera {name}: StereoFrame.camera is {frame.camera!r}")
        for view in ("left", "right"):
            image = getattr(frame, view)
            _require(isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.shape == (height, width, 3),
                     f"camera {name}: the {view} image must be {height} x {width} x 3 uint8 (setup.cameras.{name}.image_size_px {cfg.image_size_px}), got "
                     f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
        _require(isinstance(frame.stamp_s, float) and math.isfinite(frame.stamp_s), f"camera {name}: stamp_s must be a finite float (s), got {frame.stamp_s!r}")
        stamps.append(frame.stamp_s)
    _require(stamps[1] >= stamps[0], f"camera {name}: the second frame is stamped {stamps[1]:.6f} s, before the first ({stamps[0]:.6f} s)")
    return f"{width} x {height}, stamps {stamps[0]:.3f} s, {stamps[1]:.3f} s"


def check_unreachable_goal(backend: Backend, setup, name: str) -> str:
    """A goal behind the RCM: :class:`ArmFault`, or a move that arrives within its timeout."""
    arm, limits = backend.arms[name], ArmLimits(name, setup.arms[name])
    here = _measured(arm).pose
    goal = Pose(UNREACHABLE_M.copy(), here.rotation)
    speed = min(0.05, limits.max_speed)
    timeout = 1.5 * move_duration(here, goal, speed, limits.max_angular_speed) + 1.0
    try:
        arm.move_cp(goal, speed, limits.max_angular_speed).wait(timeout)
    except ArmFault as exc:
        return f"refused: {exc}"
    except MoveTimeout as exc:
        raise ConformanceError(f"a move to {UNREACHABLE_M.tolist()} m (behind the RCM) must raise ArmFault or arrive within {timeout:.1f} s; it timed out: {exc}") from None
    error = _measured(arm).pose.distance_to(goal)
    _require(error < GOAL_TOLERANCE_M, f"a move to {UNREACHABLE_M.tolist()} m returned from wait() {error * 1000:.1f} mm short of its goal: raise ArmFault instead")
    return "reached (this backend has no reach limits)"


def check_stop_idempotent(backend: Backend) -> str:
    backend.stop()
    backend.stop()
    return "stop() twice raised nothing"


# ---------------------------------------------------------------------- all of them


def run_conformance(subject: Subject, unreachable: bool = True) -> list[CheckResult]:
    """Every check, in order (see the module doc); the backend is always stopped at the end."""
    results: list[CheckResult] = []

    def check(name: str, fn: Callable[..., str], *args) -> bool:
        t0 = time.monotonic()
        try:
            detail, passed = fn(*args), True
        except ConformanceError as exc:
            detail, passed = str(exc), False
        except Exception as exc:  # noqa: BLE001 - any exception breaks the contract
            detail, passed = f"{type(exc).__name__}: {exc}", False
        results.append(CheckResult(name, passed, detail or "", t0, time.monotonic()))
        return passed

    plugin, setup = subject.plugin, subject.setup
    if not check("plugin declaration", check_plugin, plugin):
        return results
    check("plugin optional protocols", check_plugin_protocols, subject)
    made: list[Backend] = []

    def create_and_start() -> str:
        backend = plugin.create(setup, subject.options, subject.seed, subject.scene)
        made.append(backend)
        _require(isinstance(backend, Backend), f"create() returned a {type(backend).__name__}, not a spm.backend.Backend")
        backend.start()
        return check_required_members(backend, setup)

    try:
        if not check("create() and start() give the required members", create_and_start):
            return results
        backend = made[0]
        check("create() and start() move nothing", check_at_rest, backend)
        check("capabilities", check_capabilities, backend, plugin)
        check("optional protocols", check_optional_protocols, backend, setup)
        for name in setup.arms:
            if check(f"arm {name}", check_arm, backend, setup, name):
                check(f"jaw of {name}", check_jaw, backend, setup, name)
        for name in setup.cameras:
            check(f"camera {name}", check_camera, backend, setup, name)
        if unreachable:
            check(f"unreachable goal ({next(iter(setup.arms))})", check_unreachable_goal, backend, setup, next(iter(setup.arms)))
    finally:
        if made:
            check("stop() is idempotent", check_stop_idempotent, made[0])
    return results


def assert_conforms(subject: Subject, unreachable: bool = True) -> list[CheckResult]:
    """:func:`run_conformance`, raising :class:`ConformanceError` that lists every failed check."""
    results = run_conformance(subject, unreachable)
    failed = [r for r in results if not r.passed]
    if failed:
        raise ConformanceError(f"backend {subject.plugin.name} breaks the contract:\n" + "\n".join(f"  {r.name}: {r.detail}" for r in failed))
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m spm.testing.backend_conformance", description="check a backend plugin against the contract of spm.backend (moves the arms)")
    parser.add_argument("workflow", help="a workflow whose setup the backend is created from")
    parser.add_argument("--backend", help="override setup.backend")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-unreachable", action="store_true", help="do not send the arm towards an unreachable goal")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    from spm.cli.common import report_workflow_error
    from spm.diagnostics import WorkflowError

    try:
        subject = Subject.from_workflow(args.workflow, backend=args.backend, seed=args.seed)
    except WorkflowError as exc:
        return report_workflow_error(exc, args.json)
    results = run_conformance(subject, unreachable=not args.no_unreachable)
    if args.json:
        print(json.dumps({"backend": subject.plugin.name, "results": [r.to_json() for r in results]}, indent=2))
    else:
        for r in results:
            print(f"{'ok  ' if r.passed else 'FAIL'} {r.name}: {r.detail}")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
