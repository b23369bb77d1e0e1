"""A stereo camera rendering a textured fronto-parallel plane with exact disparity.

The left image is band-limited noise texture; the right image is the left shifted by
d = f * B / Z pixels (x_right = x_left - d), as a rectified pair would show a plane at distance Z.
The blunt-dissection phantom replaces this scene in its own issue. Either camera draws the scene's
tool-tip checkerboard (``setup.scene.tool_marker``, :mod:`spm_builtins.backends.dryrun.marker`) over both views.
"""

from __future__ import annotations

import cv2
import numpy as np

from spm.backend import NoFrame, StereoFrame
from spm.model.workflow import CameraConfig
from spm_builtins.backends.dryrun.clock import SimClock
from spm_builtins.backends.dryrun.faults import FaultBook


def _next_frame(camera, timeout_s: float) -> None:
    """Count the capture; an injected ``camera_no_frame`` waits out the timeout and raises NoFrame."""
    camera.captures += 1
    if camera.faults.take(camera=camera.name, index=camera.captures) == "camera_no_frame":
        camera.clock.sleep(timeout_s)
        raise NoFrame(f"camera {camera.name} returned no frame within {timeout_s:.2f} s (injected fault)")
    camera.clock.sleep(camera.FRAME_PERIOD_S)


class DryRunCamera:
    FRAME_PERIOD_S = 1.0 / 30.0

    def __init__(self, name: str, config: CameraConfig, distance_mm: float, clock: SimClock, faults: FaultBook, seed: int, marker=None):
        self.name = name
        self.marker = marker
        """A :class:`~spm_builtins.backends.dryrun.marker.ToolMarker` drawn over both views (None: none)."""
        self.config = config
        self.clock = clock
        self.faults = faults
        self.captures = 0
        w, h = config.image_size_px
        self.disparity_px = config.focal_px * config.baseline_mm / distance_mm
        rng = np.random.default_rng(seed)
        noise = rng.random((h // 4 + 1, w // 4 + 1)).astype(np.float32)
        texture = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
        texture = cv2.normalize(texture, None, 20, 235, cv2.NORM_MINMAX)
        self._left = cv2.cvtColor(texture.astype(np.uint8), cv2.COLOR_GRAY2BGR)
        shift = np.array([[1, 0, -self.disparity_px], [0, 1, 0]], np.float32)
        self._right = cv2.warpAffine(self._left, shift, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        _next_frame(self, timeout_s)
        left, right = self._left.copy(), self._right.copy()
        meta = {"disparity_px": self.disparity_px}
        if self.marker is not None:
            meta["tool_marker"] = self.marker.draw(left, right, self.config, np.random.default_rng(self.captures), 0.0)
        return StereoFrame(left, right, self.clock.now(), self.name, meta)


class PhantomCamera:
    """The stereo camera rendering the scene's phantom (ground-truth geometry, dissection state).

    The rig is the camera's ``setup.cameras`` entry (image size, focal, baseline): a rectified pinhole
    pair; each capture draws new sensor noise.
    """

    FRAME_PERIOD_S = 1.0 / 30.0

    def __init__(self, name: str, config: CameraConfig, phantom, clock: SimClock, faults: FaultBook, seed: int, marker=None):
        from spm_builtins.backends.phantom import StereoRigParams

        self.name = name
        self.marker = marker
        """A :class:`~spm_builtins.backends.dryrun.marker.ToolMarker` drawn over both views (None: none)."""
        self.config = config
        self.phantom = phantom
        self.clock = clock
        self.faults = faults
        self.captures = 0
        self.rig = StereoRigParams(image_size_px=list(config.image_size_px), focal_px=config.focal_px, baseline_mm=config.baseline_mm, seed=seed)
        self.rng = np.random.default_rng(seed)

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        from spm_builtins.backends.phantom import render

        _next_frame(self, timeout_s)
        self.phantom.before_capture()  # the scene's motion between captures (setup.scene.phantom.motion)
        frame = render(self.phantom, self.rig, self.rng)
        meta = {"ground_truth": frame}
        if self.marker is not None:  # the pair's ground truth stays the phantom's; the marker's is its own
            meta["tool_marker"] = self.marker.draw(frame.left, frame.right, self.config, self.rng, self.rig.noise_sigma)
        return StereoFrame(frame.left, frame.right, self.clock.now(), self.name, meta)
