"""The tool-tip checkerboard (``setup.scene.tool_marker``), drawn into both views of a dry-run camera.

The board is planar, centred on the arm's tool tip (the centre of its inner-corner grid is the tip),
and faces the rig: its normal is the ray from the middle of the baseline to the tip, its x axis the
camera's x projected into that plane. One square of white border surrounds the squares. The tip
is the arm's actual pose (what ``measured_cp`` reports before tracking noise), carried into the
camera frame by the scene mount (``ArmMount.base_to_camera``).

Each view is a pinhole with the camera's K (``cx = (w - 1) / 2``, as ``StereoCalibration.rectified_pinhole``);
the right one sits at ``(baseline, 0, 0)``, so a point at depth Z appears at x_right = x_left - f B / Z.
The board plane maps to a view by a homography; every pixel of the board's bounding box is
supersampled (4 x 4) through its inverse, which anti-aliases the edges and the border, and the
camera's sensor noise is added over the drawn pixels. The board is drawn over the scene, never occluded.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from spm.model.workflow import CameraConfig

BLACK, WHITE = 25.0, 225.0
"""Grey levels of the squares (and white border)."""
BORDER_SQUARES = 1.0
"""Width of the white border around the squares, in squares."""
SUPERSAMPLE = 4
BLUR_PX = 0.7
"""Optical blur (Gaussian sigma, pixels) of the board's edges: a lens is never perfectly sharp, and
the corner refinement needs the gradient spread over more than one pixel to find sub-pixel corners."""


class ToolMarker:
    """Draws ``spec`` (a :class:`~spm_builtins.backends.phantom.scene.ToolMarkerSpec`) at the tip of ``arm``."""

    def __init__(self, spec, arm, mount):
        self.spec = spec
        self.arm = arm
        self.mount = mount
        cols, rows = spec.board
        sq = spec.square_mm
        self.half_squares = ((cols + 1) * sq / 2.0, (rows + 1) * sq / 2.0)
        """Half extent (a, b) of the squares in the board plane (mm)."""
        self.half_outline = (self.half_squares[0] + BORDER_SQUARES * sq, self.half_squares[1] + BORDER_SQUARES * sq)
        a = (np.arange(cols) - (cols - 1) / 2.0) * sq
        b = (np.arange(rows) - (rows - 1) / 2.0) * sq
        aa, bb = np.meshgrid(a, b)
        self.corners_ab = np.column_stack([aa.ravel(), bb.ravel()])
        """Inner corners (a, b) in the board plane, row by row (mm)."""

    # -- geometry -------------------------------------------------------------------------------

    def tip_camera_mm(self) -> np.ndarray:
        return self.mount.base_to_camera(self.arm.actual_pose.position * 1000.0)

    def frame(self, baseline_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tip C and the board's in-plane axes ex, ey (camera frame, mm / unit vectors)."""
        c = self.tip_camera_mm()
        n = c - np.array([baseline_mm / 2.0, 0.0, 0.0])
        n /= np.linalg.norm(n)
        ex = np.array([1.0, 0.0, 0.0]) - n * n[0]
        ex /= np.linalg.norm(ex)
        ey = np.cross(n, ex)
        return c, ex, ey

    def corners_camera_mm(self, baseline_mm: float) -> np.ndarray:
        """(cols * rows, 3) inner corners in the left camera frame, row by row."""
        c, ex, ey = self.frame(baseline_mm)
        return c + self.corners_ab[:, :1] * ex + self.corners_ab[:, 1:] * ey

    # -- drawing --------------------------------------------------------------------------------

    def draw(self, left: np.ndarray, right: np.ndarray, config: CameraConfig, rng: np.random.Generator, noise_sigma: float) -> dict:
        """Paint the board into ``left`` and ``right`` (H x W x 3 uint8, in place); returns the ground truth."""
        w, h = config.image_size_px
        f, base = config.focal_px, config.baseline_mm
        K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        c, ex, ey = self.frame(base)
        corners = c + self.corners_ab[:, :1] * ex + self.corners_ab[:, 1:] * ey
        truth = {"arm": self.arm.name, "centre_mm": c.tolist(), "corners_mm": corners.tolist(), "visible": {}}
        for view, img, centre in (("left", left, np.zeros(3)), ("right", right, np.array([base, 0.0, 0.0]))):
            rel = c - centre
            if rel[2] <= 1.0:
                truth["visible"][view] = False
                continue
            H = K @ np.column_stack([ex, ey, rel])
            truth["visible"][view] = self._paint(img, H, rng, noise_sigma)
            p = (corners - centre) @ K.T
            truth[f"corners_{view}_px"] = (p[:, :2] / p[:, 2:]).tolist()
        return truth

    def _paint(self, img: np.ndarray, H: np.ndarray, rng: np.random.Generator, noise_sigma: float) -> bool:
        """Composite the board seen through homography ``H`` (board mm -> pixels); True if all of it
        (border included) is inside the image."""
        A, B = self.half_outline
        outline = np.array([[-A, -B, 1.0], [A, -B, 1.0], [A, B, 1.0], [-A, B, 1.0]]) @ H.T
        if np.any(outline[:, 2] <= 0):
            return False
        px = outline[:, :2] / outline[:, 2:]
        h, w = img.shape[:2]
        whole = bool(np.all(px >= 0) and np.all(px[:, 0] <= w - 1) and np.all(px[:, 1] <= h - 1))
        pad = 1 + math.ceil(3 * BLUR_PX)
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - pad
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 1 + pad
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x0 >= x1 or y0 >= y1:
            return False
        s = SUPERSAMPLE
        offs = (np.arange(s) + 0.5) / s - 0.5
        xs = (np.arange(x0, x1)[:, None] + offs[None, :]).ravel()
        ys = (np.arange(y0, y1)[:, None] + offs[None, :]).ravel()
        xx, yy = np.meshgrid(xs, ys)
        q = np.stack([xx, yy, np.ones_like(xx)], axis=-1) @ np.linalg.inv(H).T
        a, b = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
        inside = (np.abs(a) <= A) & (np.abs(b) <= B)
        ha, hb = self.half_squares
        sq = self.spec.square_mm
        squares = (np.abs(a) < ha) & (np.abs(b) < hb)
        dark = squares & ((np.floor((a + ha) / sq) + np.floor((b + hb) / sq)) % 2 == 0)
        value = np.where(dark, BLACK, WHITE)
        ny, nx = y1 - y0, x1 - x0
        alpha = inside.reshape(ny, s, nx, s).mean(axis=(1, 3))
        colour = np.where(inside, value, 0.0).reshape(ny, s, nx, s).sum(axis=(1, 3)) / (s * s)
        if BLUR_PX > 0:  # blur the board (premultiplied colour and coverage) before compositing
            alpha = cv2.GaussianBlur(alpha, (0, 0), BLUR_PX, borderType=cv2.BORDER_CONSTANT)
            colour = cv2.GaussianBlur(colour, (0, 0), BLUR_PX, borderType=cv2.BORDER_CONSTANT)
        patch = img[y0:y1, x0:x1].astype(np.float32)
        out = patch * (1.0 - alpha)[..., None] + colour[..., None]
        if noise_sigma > 0:
            out += (alpha > 0)[..., None] * rng.normal(0.0, noise_sigma, out.shape)
        img[y0:y1, x0:x1] = np.clip(np.rint(out), 0, 255).astype(np.uint8)
        return whole
