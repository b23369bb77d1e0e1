"""Registers the ``pybullet`` backend: the scene (arms, phantom, camera) assembled in PyBullet."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from spm.backend import BackendError, BackendPlugin, Capability
from spm.geometry import Pose
from spm.hookspecs import hookimpl
from spm.model.workflow import SetupSpec
from spm_builtins.backends.phantom.scene import SceneSpec
from spm_builtins.backends.pybullet.options import PyBulletOptions


class PyBulletBackend:
    """Two (or more) PSM-like arms, the physical phantom and a stereo camera in one PyBullet world.

    Ground truth for tests and benchmarks: :attr:`tissue` (intact elements, broken fibres, true
    groove depth), :attr:`top_layer` (the flap, its tension, grasp events). Its jaws sense the
    grasp (:class:`~spm.backend.GraspSensing`); it is a :class:`~spm.backend.CalibrationSource` and
    a :class:`~spm.backend.SimulatorTruth`.

    Scene motion (``setup.scene.phantom.motion``): before each capture the motion is due for (counted
    over every camera, as on the dry run), :attr:`phantom` moves (the dry run's definition: a turn
    about the camera's z axis through the phantom's centre, then a shift, camera frame) and every
    body of the physical phantom follows it rigidly (:meth:`_follow_phantom`): the bottom layer, the
    connective elements and their fibres, the flap (a grasped flap stays in the jaws; see
    :mod:`~spm_builtins.backends.pybullet.top_layer`). The camera and the arms' bases stay, so the
    hand-eye transforms still hold. The truth follows: :meth:`Tissue.line_points` and
    ``phantom.line_points()`` are where the line is now; the groove depths are along the line.
    """

    name = "pybullet"
    capabilities = frozenset({
        Capability.CARTESIAN, Capability.JAW, Capability.STEREO, Capability.PHYSICS, Capability.FAULT_INJECTION,
        Capability.SIMULATED_TIME, Capability.GRASP_SENSING, Capability.CALIBRATION, Capability.SIMULATOR_TRUTH,
    })

    def __init__(self, setup: SetupSpec, options: PyBulletOptions, seed: int | None, scene: SceneSpec | None):
        from spm_builtins.backends.pybullet.world import World

        scene = scene if scene is not None else SceneSpec()
        if scene.phantom is None:
            raise BackendError("setup.scene.phantom: the pybullet backend simulates the phantom; it cannot be null")
        missing = [name for name in setup.arms if scene.mount(name) is None]
        if missing:
            raise BackendError(f"setup.scene.arms: no mount for arm(s) {', '.join(missing)} (only psm1 and psm2 have default mounts)")
        self.setup, self.options, self.scene = setup, options, scene
        gui = options.gui and bool(os.environ.get("DISPLAY"))
        if options.gui and not gui:
            print("spm: warning: pybullet: no display (DISPLAY is not set): running headless", file=sys.stderr)
        self.world = World(options.physics_hz, gui=gui)
        self._folder = tempfile.TemporaryDirectory(prefix="spm-pybullet-")
        try:
            self._build(setup, options, seed, scene)
        except Exception:
            self.stop()  # never leak a physics client or the temporary folder
            raise

    def _build(self, setup: SetupSpec, options: PyBulletOptions, seed: int | None, scene: SceneSpec) -> None:
        from spm_builtins.backends.phantom import Phantom
        from spm_builtins.backends.psm_kinematics import Unreachable
        from spm_builtins.backends.pybullet.camera import StereoCamera
        from spm_builtins.backends.pybullet.psm import Gains, PSMBody, PyBulletArm
        from spm_builtins.backends.pybullet.tissue import Tissue
        from spm_builtins.backends.pybullet.top_layer import TopLayer
        from spm_builtins.backends.pybullet.world import WorldClock

        self.clock = WorldClock(self.world)
        folder = Path(self._folder.name)
        self.phantom = Phantom(scene.phantom)
        self.tissue = Tissue(self.world, self.phantom, options.tissue, folder)
        self.top_layer = TopLayer(self.world, self.phantom, options.tissue.top_layer_uv_mm, options.tissue, self.tissue.orientation)
        gains = Gains(options.joint_force_n, options.joint_torque_nm, options.jaw_torque_nm, options.settle_tolerance_mm / 1000.0, options.settle_max_s)
        self.arms = {}
        for name, cfg in setup.arms.items():
            mount = scene.mount(name)
            assert mount is not None  # an arm without a mount was refused above
            body = PSMBody(self.world, name, np.asarray(mount.position_mm, float), mount.rotation(), folder, gains)
            home = Pose.from_position(np.asarray(cfg.safe_pose.position_mm, float) / 1000.0)
            try:
                arm = PyBulletArm(name, body, home, [f for f in options.faults if f.arm in (None, name) and f.kind == "joint_limit"])
            except Unreachable as exc:
                raise BackendError(f"setup.arms.{name}.safe_pose: {cfg.safe_pose.position_mm} mm is out of the PSM's reach ({exc})") from None
            self.tissue.add_arm(name, body.id, body.jaw_links, body.arm_joints, body.tip_world_mm)
            arm.jaw.listeners.append(self.top_layer.on_jaw_moved)
            arm.jaw.empty = self.top_layer.why_empty
            self.arms[name] = arm
        self.world.on_step(self.tissue.after_step)
        self.world.on_step(self.top_layer.after_step)
        self._grip_faults = sorted((f for f in options.faults if f.kind == "grip_loss"), key=lambda f: f.at_s)
        """Each weakens the grip of its ``arm`` (any arm's when None) at its simulated time."""
        if self._grip_faults:
            self.world.on_step(self._inject_grip_loss)
        rng = np.random.default_rng(seed)
        specular = self.phantom.texture.material.specular
        self.cameras = {
            name: StereoCamera(name, cfg, self.world, options.noise_sigma, int(rng.integers(2**31)), specular, options.renderer,
                               [f for f in options.faults if f.kind == "camera_no_frame"], before_capture=self._scene_motion)
            for name, cfg in setup.cameras.items()
        }

    def _scene_motion(self) -> None:
        """Count a capture of the phantom; if its motion is due, move the physical phantom with it."""
        moves = self.phantom.moves
        self.phantom.before_capture()
        if self.phantom.moves != moves:
            self._follow_phantom()

    def _follow_phantom(self) -> None:
        """Place every body of the physical phantom where :attr:`phantom`'s pose now says."""
        from spm_builtins.backends.pybullet.placement import Placement

        placement = Placement.between(self.tissue.geometry.pose, self.phantom.pose)
        self.tissue.follow(placement)
        self.top_layer.follow(placement)

    def _inject_grip_loss(self) -> None:
        while self._grip_faults and self.world.now() >= self._grip_faults[0].at_s:
            fault = self._grip_faults.pop(0)
            self.top_layer.weaken_grip(fault.grip_force_n, arm=fault.arm)

    # -- what a simulator knows -----------------------------------------------------------------
    def camera_calibration(self, camera: str):
        """The rendered pair's exact calibration (a rectified pinhole pair)."""
        from spm.perception.calibration import StereoCalibration

        cfg = self.setup.cameras[camera]
        width_px, height_px = cfg.image_size_px
        return StereoCalibration.rectified_pinhole((width_px, height_px), cfg.focal_px, cfg.baseline_mm)

    def hand_eye(self, arm: str, camera: str):
        """The true camera-to-arm transform, (R, t_mm): p_base = R p_camera + t."""
        mount = self.scene.mount(arm)
        return None if mount is None else mount.hand_eye()

    def scene_depth_mm(self, camera: str) -> float:
        """Depth (camera z, mm) of the phantom's nearest corner."""
        return self.phantom.nearest_depth_mm()

    def start(self) -> None:
        """Everything was built in the constructor."""

    def stop(self) -> None:
        """Disconnect and delete the temporary folder (safe more than once, and half-built)."""
        self.world.close()
        self._folder.cleanup()


class PyBullet(BackendPlugin):
    """Physics simulation in PyBullet (headless by default): PSM-like arms with an RCM under joint
    position control, a stereo camera rendered by TinyRenderer, and a phantom whose connective layer
    breaks where the dissector's jaws push it apart. Needs the ``pybullet`` extra."""

    name = "pybullet"
    summary = "PyBullet physics: PSM-like arms, a rendered stereo camera and a phantom with breakable connective fibres"
    Options = PyBulletOptions
    Scene = SceneSpec
    capabilities = PyBulletBackend.capabilities

    drives_hardware = False

    def create(self, setup: SetupSpec, options: PyBulletOptions, seed: int | None, scene: SceneSpec | None) -> PyBulletBackend:
        return PyBulletBackend(setup, options, seed, scene)

    def with_window(self, options: PyBulletOptions) -> PyBulletOptions:
        """``options`` with PyBullet's GUI window (:class:`~spm.backend.OpensWindow`; needs a display)."""
        return options.model_copy(update={"gui": True})


@hookimpl
def spm_register_backends(register):
    register(PyBullet())
