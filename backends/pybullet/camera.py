"""The stereo camera: two views rendered by PyBullet (TinyRenderer headless, or the GUI's OpenGL).

The rig is the camera's ``setup.cameras`` entry: a rectified pinhole pair, both views with
K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] (cx, cy = the image centre, (w - 1) / 2 and (h - 1) / 2, as
:meth:`spm.perception.calibration.StereoCalibration.rectified_pinhole` assumes), the left camera at
the world origin looking along +z with y down (the world *is* the left camera frame), the right one
``baseline_mm`` along +x. Each capture adds Gaussian sensor noise. The depth buffer of the left view
comes with the frame as ground truth (``meta["depth_mm"]``: camera z, mm; NaN where nothing is hit).
Before each frame it calls ``before_capture`` (the backend's scene motion, ``setup.scene.phantom.motion``),
then lets one frame period of physics pass, then renders: a capture that an injected
``camera_no_frame`` fault swallows does not count for the motion, as on the dry run.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from spm.backend import NoFrame, StereoFrame
from spm.model.workflow import CameraConfig
from spm_builtins.backends.pybullet.world import World

NEAR_MM, FAR_MM = 50.0, 2000.0
BACKGROUND_BGR = (26, 26, 28)
"""Where the views see nothing (the rest of the abdomen, dark): painted after rendering, which
costs nothing, where a backdrop body would cost a full-frame fill in TinyRenderer."""


def projection_matrix(width: int, height: int, focal_px: float) -> list[float]:
    """OpenGL projection (column-major, as PyBullet takes it) of a pinhole camera whose principal
    point is the image centre: NDC x = 2 f X / (w Z), y likewise, depth in [NEAR_MM, FAR_MM]."""
    n, f = NEAR_MM, FAR_MM
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 * focal_px / width
    m[1, 1] = 2.0 * focal_px / height
    m[2, 2] = -(f + n) / (f - n)
    m[2, 3] = -2.0 * f * n / (f - n)
    m[3, 2] = -1.0
    return m.T.ravel().tolist()


def view_matrix(eye_mm: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major) of a camera at ``eye_mm`` with the world's axes: OpenCV
    looks along +z with y down, OpenGL along -z with y up, hence the flip of y and z."""
    m = np.eye(4)
    m[:3, 3] = -np.asarray(eye_mm, float)
    return (np.diag([1.0, -1.0, -1.0, 1.0]) @ m).T.ravel().tolist()


def linear_depth(buffer: np.ndarray) -> np.ndarray:
    """OpenGL depth buffer values in [0, 1] -> camera z (mm); NaN at the far plane (nothing hit)."""
    n, f = NEAR_MM, FAR_MM
    z = f * n / (f - (f - n) * buffer)
    return np.where(buffer >= 1.0 - 1e-7, np.nan, z)


class StereoCamera:
    FRAME_PERIOD_S = 1.0 / 30.0

    def __init__(self, name: str, config: CameraConfig, world: World, noise_sigma: float, seed: int, specular: float = 0.0, renderer: str = "tiny", faults=(),
                 before_capture: Callable[[], None] | None = None):
        self.name = name
        self.before_capture = before_capture
        """Called before each frame is rendered (the scene's motion); None: nothing moves."""
        self.config = config
        self.world = world
        self.noise_sigma = noise_sigma
        self.rng = np.random.default_rng(seed)
        self.specular = specular
        self.captures = 0
        self.faults = list(faults)
        w, h = config.image_size_px
        self.size = (int(w), int(h))
        self.projection = projection_matrix(int(w), int(h), config.focal_px)
        self.views = {"left": view_matrix(np.zeros(3)), "right": view_matrix(np.array([config.baseline_mm, 0.0, 0.0]))}
        c = world.client
        self.renderer = c.ER_TINY_RENDERER if renderer == "tiny" else c.ER_BULLET_HARDWARE_OPENGL
        self.render_ms: list[float] = []

    def render(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """One view: (H x W x 3 uint8 BGR without noise, H x W depth mm)."""
        c = self.world.client
        w, h = self.size
        _, _, rgba, depth, _ = c.getCameraImage(
            w, h, self.views[view], self.projection,
            renderer=self.renderer, shadow=0, lightDirection=[0.0, 0.0, -1.0],
            lightAmbientCoeff=0.55, lightDiffuseCoeff=0.45, lightSpecularCoeff=self.specular,
            flags=c.ER_NO_SEGMENTATION_MASK,
        )
        bgr = np.ascontiguousarray(np.reshape(np.asarray(rgba, np.uint8), (h, w, 4))[:, :, 2::-1])
        z = linear_depth(np.reshape(np.asarray(depth, np.float32), (h, w)))
        bgr[np.isnan(z)] = BACKGROUND_BGR
        return bgr, z

    def _noisy(self, image: np.ndarray) -> np.ndarray:
        if self.noise_sigma <= 0:
            return image
        noise = self.rng.standard_normal(image.shape, dtype=np.float32) * np.float32(self.noise_sigma)
        return np.clip(image + noise, 0, 255).astype(np.uint8)

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        import time

        self.captures += 1
        if any(f.kind == "camera_no_frame" and f.camera in (None, self.name) and f.at_command == self.captures for f in self.faults):
            self.world.sleep(timeout_s)
            raise NoFrame(f"camera {self.name} returned no frame within {timeout_s:.2f} s (injected fault)")
        if self.before_capture is not None:
            self.before_capture()
        self.world.sleep(self.FRAME_PERIOD_S)
        t0 = time.perf_counter()
        left, depth = self.render("left")
        right, _ = self.render("right")
        self.render_ms.append((time.perf_counter() - t0) * 1000.0)
        return StereoFrame(self._noisy(left), self._noisy(right), self.world.now(), self.name, {"depth_mm": depth})
