"""A workflow's simulated world for ``spm dvrk-sim --scene``: the dry-run phantom seen by the
workflow's stereo cameras, dissected where a simulated jaw opens at (or in) the groove surface.
It lives in the camera process (:mod:`spm_builtins.backends.dvrk.sim.cameras`); the arms' tips come to it as
positions in their base frames (m).

Frames and rules are the dry-run backend's (:mod:`spm_builtins.backends.phantom.scene`): the camera frame is
the left camera (mm); each arm's base frame is placed by ``setup.scene.arms``. The truth the node
publishes as parameters: per arm the camera-to-base transform (R, t_mm), per camera the depth of
the scene's nearest point (mm).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from spm_builtins.backends.dvrk.calibration import rectified_info


class SimWorld:
    def __init__(self, setup, scene, seed: int, marker_arm: str | None = None):
        from spm_builtins.backends.phantom import Phantom, StereoRigParams

        self.setup, self.scene = setup, scene
        self.tips: dict = {}
        """Setup arm name -> the arm's tip :class:`~spm.geometry.Pose` in its base frame (for the marker)."""
        self.lock = threading.Lock()
        self.phantom = Phantom(scene.phantom) if scene.phantom is not None else None
        self.dissections: list[dict] = []
        rng = np.random.default_rng(seed)
        self.rigs = {}
        self.rngs = {}
        for name, cfg in setup.cameras.items():
            cam_seed = int(rng.integers(2**31))
            self.rigs[name] = StereoRigParams(image_size_px=list(cfg.image_size_px), focal_px=cfg.focal_px, baseline_mm=cfg.baseline_mm, seed=cam_seed)
            self.rngs[name] = np.random.default_rng(cam_seed)
        self.marker = self._marker(marker_arm)

    def _marker(self, marker_arm: str | None):
        from spm_builtins.backends.phantom.scene import ToolMarkerSpec

        spec = self.scene.tool_marker
        if marker_arm is not None:
            spec = ToolMarkerSpec(arm=marker_arm)
        if spec is None:
            return None
        if spec.arm not in self.setup.arms or self.scene.mount(spec.arm) is None:
            raise ValueError(f"marker arm '{spec.arm}' is not a mounted arm of the scene ({', '.join(self.setup.arms)})")
        from spm_builtins.backends.dryrun.marker import ToolMarker

        return ToolMarker(spec, _Named(spec.arm, self.tips), self.scene.mount(spec.arm))

    def jaw_opened(self, arm: str, tip_m, angle_rad: float) -> None:
        """A jaw of ``arm`` finished opening to ``angle_rad`` with the tip at ``tip_m`` (base frame):
        a dissection if the tip touches or is in the tissue (:meth:`Phantom.dissect_if_touching`,
        the dry run's rule)."""
        mount = self.scene.mount(arm)
        if mount is None or self.phantom is None:
            return
        tip_cam = mount.base_to_camera(np.asarray(tip_m, float) * 1000.0)
        with self.lock:
            done = self.phantom.dissect_if_touching(tip_cam, math.degrees(angle_rad), self.scene.dissection_reach_mm)
            if done is None:
                return
            step, below_mm = done
            exposure = self.exposure()
        self.dissections.append({
            "arm": arm, "tip_camera_mm": [round(float(x), 3) for x in tip_cam], "below_surface_mm": round(below_mm, 3), "jaw_deg": round(math.degrees(angle_rad), 2),
            "step": _jsonable(step), "exposure": exposure,
        })

    def exposure(self) -> dict:
        """Fraction of the line exposed to 3, 4 and 5 mm depth (keys in mm)."""
        if self.phantom is None:
            return {}
        return {f"{d}": round(float(self.phantom.exposure_fraction(float(d))), 4) for d in (3, 4, 5)}

    def render(self, camera: str):
        """(left, right) BGR images of ``camera`` with new sensor noise."""
        from spm_builtins.backends.phantom import render

        rig, cfg = self.rigs[camera], self.setup.cameras[camera]
        with self.lock:
            if self.phantom is None:
                raise ValueError("the scene has no phantom to render")
            frame = render(self.phantom, rig, self.rngs[camera])
        if self.marker is not None:
            self.marker.draw(frame.left, frame.right, cfg, self.rngs[camera], rig.noise_sigma)
        return frame.left, frame.right

    def camera_infos(self, camera: str) -> tuple[dict, dict]:
        cfg = self.setup.cameras[camera]
        w, h = cfg.image_size_px
        return rectified_info(w, h, cfg.focal_px, cfg.baseline_mm, "left"), rectified_info(w, h, cfg.focal_px, cfg.baseline_mm, "right")



def scene_truth(setup, scene) -> dict:
    """Parameters for ``/dvrk_sim``: per arm the camera-to-base transform (R, t_mm; p_base = R
    p_camera + t, valid for every camera of the setup: the scene has one camera frame), per camera
    the depth of the phantom's nearest corner (mm)."""
    hand_eye = {}
    for arm in setup.arms:
        mount = scene.mount(arm)
        if mount is not None:
            R, t = mount.hand_eye()
            hand_eye[arm] = {"cameras": list(setup.cameras), "R": np.asarray(R).tolist(), "t_mm": np.asarray(t).tolist()}
    depth = {}
    if scene.phantom is not None:
        from spm_builtins.backends.phantom import Phantom

        nearest = Phantom(scene.phantom).nearest_depth_mm()
        depth = {cam: nearest for cam in setup.cameras}
    return {"hand_eye": hand_eye, "scene_depth_mm": depth}


class _Named:
    """What :class:`~spm_builtins.backends.dryrun.marker.ToolMarker` needs of an arm: ``name``, ``actual_pose``."""

    def __init__(self, name: str, tips: dict):
        self.name, self.tips = name, tips

    @property
    def actual_pose(self):
        return self.tips[self.name]


def _jsonable(value):
    if hasattr(value, "__dataclass_fields__"):
        from dataclasses import asdict

        value = asdict(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
