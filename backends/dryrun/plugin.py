"""Registers the ``dry-run`` backend."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from spm.backend import BackendError, BackendPlugin, Capability
from spm.geometry import Pose
from spm.hookspecs import hookimpl
from spm.model.workflow import SetupSpec
from spm_builtins.backends.dryrun.arm import DryRunArm
from spm_builtins.backends.dryrun.clock import SimClock
from spm_builtins.backends.dryrun.faults import FaultBook
from spm_builtins.backends.dryrun.options import DryRunOptions
from spm_builtins.backends.phantom.scene import SceneSpec, ToolMarkerSpec

if TYPE_CHECKING:
    from spm.backend import Camera
    from spm_builtins.backends.phantom.phantom import Phantom


class DryRunBackend:
    """Kinematic arms and phantom cameras in simulated time; a :class:`~spm.backend.CalibrationSource`
    and a :class:`~spm.backend.SimulatorTruth` (it knows its rig and scene exactly)."""

    name = "dry-run"
    capabilities = frozenset({
        Capability.CARTESIAN, Capability.JAW, Capability.STEREO, Capability.FAULT_INJECTION,
        Capability.SIMULATED_TIME, Capability.CALIBRATION, Capability.SIMULATOR_TRUTH,
    })

    def __init__(self, setup: SetupSpec, options: DryRunOptions, seed: int | None, scene=None):
        self.setup = setup
        self.clock = SimClock(options.real_time_factor)
        self.faults = FaultBook(options.faults)
        rng = np.random.default_rng(seed)
        self.arms = {
            name: DryRunArm(
                name,
                self.clock,
                self.faults,
                Pose.from_position(np.array(cfg.safe_pose.position_mm) / 1000.0),
                options.tracking_noise_mm / 1000.0,
                rng,
                options.control_period_s,
            )
            for name, cfg in setup.arms.items()
        }
        self.scene = scene
        self.phantom: Phantom | None = None
        self.dissections: list[dict] = []
        """Every jaw opening the phantom counted as a dissection: ground truth for tests and benchmarks."""
        if scene is not None and scene.phantom is not None:
            from spm_builtins.backends.phantom import Phantom

            self.phantom = Phantom(scene.phantom)
            for name, arm in self.arms.items():
                if arm.jaw is not None and scene.mount(name) is not None:
                    arm.jaw.on_opened = self._jaw_opened
        self.marker = self._tool_marker(scene)
        from spm_builtins.backends.dryrun.camera import DryRunCamera, PhantomCamera  # OpenCV only when a backend is made

        self.scene_distance_mm = options.scene_distance_mm
        self.cameras: dict[str, Camera] = {}
        for name, cfg in setup.cameras.items():
            cam_seed = int(rng.integers(2**31))
            if self.phantom is not None:
                self.cameras[name] = PhantomCamera(name, cfg, self.phantom, self.clock, self.faults, cam_seed, marker=self.marker)
            else:
                self.cameras[name] = DryRunCamera(name, cfg, options.scene_distance_mm, self.clock, self.faults, cam_seed, marker=self.marker)

    def _tool_marker(self, scene: SceneSpec | None):
        """The tool-tip checkerboard of ``scene.tool_marker`` (None without one)."""
        spec = scene.tool_marker if scene is not None else None
        if scene is None or spec is None:
            return None
        if spec.arm not in self.arms:
            raise BackendError(f"setup.scene.tool_marker.arm: '{spec.arm}' is not an arm of the setup ({', '.join(self.arms)})")
        mount = scene.mount(spec.arm)
        if mount is None:
            raise BackendError(f"setup.scene.tool_marker.arm: arm '{spec.arm}' has no mount in setup.scene.arms")
        from spm_builtins.backends.dryrun.marker import ToolMarker

        return ToolMarker(spec, self.arms[spec.arm], mount)

    def _jaw_opened(self, arm: DryRunArm, angle_rad: float) -> None:
        """Opening the jaws at (or inside) the groove surface dissects the phantom there."""
        scene, phantom = self.scene, self.phantom
        mount = scene.mount(arm.name) if scene is not None else None
        if scene is None or phantom is None or mount is None:  # the hook is set only with all three
            return
        tip_cam = mount.base_to_camera(arm._pose.position * 1000.0)
        done = phantom.dissect_if_touching(tip_cam, math.degrees(angle_rad), scene.dissection_reach_mm)
        if done is None:
            return  # opened in the air above the tissue
        step, below = done
        plane = phantom.pose.to_plane(tip_cam)  # where on the phantom, whatever it does later (setup.scene.phantom.motion)
        self.dissections.append({"arm": arm.name, "tip_camera_mm": tip_cam.tolist(), "tip_plane_mm": plane.tolist(), "below_surface_mm": below,
                                 "jaw_deg": math.degrees(angle_rad), "t_s": self.clock.now(), "step": step})

    def camera_calibration(self, camera: str):
        """The simulated camera's exact (rectified pinhole) calibration."""
        from spm.perception.calibration import StereoCalibration

        cfg = self.setup.cameras[camera]
        width_px, height_px = cfg.image_size_px
        return StereoCalibration.rectified_pinhole((width_px, height_px), cfg.focal_px, cfg.baseline_mm)

    def hand_eye(self, arm: str, camera: str):
        """The true camera-to-arm transform of the scene, (R, t_mm): p_base = R p_camera + t."""
        if self.scene is None or self.scene.mount(arm) is None:
            return None
        return self.scene.mount(arm).hand_eye()

    def scene_depth_mm(self, camera: str) -> float:
        """Depth (camera z, mm) of the nearest point of the scene's surface: the phantom's nearest
        corner, or the textured plane's distance. Where a calibration target may safely go."""
        if self.phantom is None:
            return float(self.scene_distance_mm)
        return self.phantom.nearest_depth_mm()

    def start(self) -> None:
        """Nothing to connect to."""

    def stop(self) -> None:
        """Nothing to disconnect."""


class DryRun(BackendPlugin):
    """Kinematic simulation in simulated time: no robot, no physics; the embedded default.

    Arms are PSM-like (outer yaw, outer pitch, insertion about an RCM; a jaw), start disabled and
    are homed to their safe pose. Faults are injected from ``setup.backends.dry-run.faults``.
    """

    name = "dry-run"
    summary = "kinematic PSM-like arms and a stereo camera rendering the phantom in simulated time, with fault injection"
    Options = DryRunOptions
    Scene = SceneSpec
    capabilities = DryRunBackend.capabilities

    drives_hardware = False

    def create(self, setup: SetupSpec, options: DryRunOptions, seed: int | None, scene: SceneSpec | None) -> DryRunBackend:
        return DryRunBackend(setup, options, seed, scene)

    def with_tool_marker(self, scene: SceneSpec | None, arm: str, board: tuple[int, int], square_mm: float) -> SceneSpec:
        """``scene`` with ``tool_marker`` on ``arm`` (:class:`~spm.backend.DrawsToolMarker`): every
        camera draws the board at that arm's tool tip."""
        base = scene if scene is not None else SceneSpec()
        return base.model_copy(update={"tool_marker": ToolMarkerSpec(arm=arm, board=list(board), square_mm=square_mm)})


@hookimpl
def spm_register_backends(register):
    register(DryRun())
