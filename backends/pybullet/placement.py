"""Where the physical phantom is now: the rigid placement of the tissue frame in the world.

Scene motion (``setup.scene.phantom.motion``) moves the whole phantom under a still camera and
still arms. The PyBullet bodies of the tissue are therefore built in the **tissue frame**: the
world (= left camera) frame as it was when the phantom was made, before any motion. A
:class:`Placement` maps that frame to the world now: ``x_world = R @ x_tissue + t`` (mm). It is
derived from the :class:`~spm_builtins.backends.phantom.Phantom`'s plane pose, which the phantom's own
:meth:`~spm_builtins.backends.phantom.Phantom.before_capture` moves exactly as the dry run does (turn about
the camera's z axis through the phantom's centre, then shift, in the camera frame), so both
backends share one definition of the motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spm_builtins.backends import quaternion
from spm_builtins.backends.phantom.geometry import PlanePose


@dataclass(frozen=True)
class Placement:
    """A rigid transform of the tissue frame into the world frame (mm): ``x_world = rotation @ x + translation_mm``."""

    rotation: np.ndarray
    """3 x 3 rotation matrix (tissue axes in the world)."""
    translation_mm: np.ndarray
    """(3,) mm, where the tissue frame's origin is in the world."""

    @classmethod
    def identity(cls) -> Placement:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def between(cls, initial: PlanePose, now: PlanePose) -> Placement:
        """The placement that carries the phantom plane from ``initial`` to ``now`` (both in the world frame)."""
        rotation = now.rotation @ initial.rotation.T
        return cls(rotation, now.origin_mm - rotation @ initial.origin_mm)

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.rotation, np.eye(3), atol=1e-12) and np.allclose(self.translation_mm, 0.0, atol=1e-9))

    @property
    def orientation(self) -> tuple[float, float, float, float]:
        """The rotation as a PyBullet quaternion (x, y, z, w)."""
        return quaternion.from_matrix(self.rotation)

    def to_world(self, points_mm: np.ndarray) -> np.ndarray:
        """(..., 3) tissue-frame points -> (..., 3) world points, mm."""
        return np.asarray(points_mm, float) @ self.rotation.T + self.translation_mm

    def to_tissue(self, points_mm: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 3) tissue-frame points, mm."""
        return (np.asarray(points_mm, float) - self.translation_mm) @ self.rotation

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        """(..., 3) tissue-frame directions (velocities, offsets) -> world directions."""
        return np.asarray(vectors, float) @ self.rotation.T

    def world_pose(self, position_mm, orientation) -> tuple[list[float], tuple[float, float, float, float]]:
        """A body pose given in the tissue frame (position mm, quaternion x, y, z, w) in the world."""
        rotation = self.rotation @ quaternion.to_matrix(*orientation)
        return self.to_world(np.asarray(position_mm, float)).tolist(), quaternion.from_matrix(rotation)

    def then(self, other: Placement) -> Placement:
        """``other`` after this one: ``x -> other(self(x))``."""
        return Placement(other.rotation @ self.rotation, other.rotation @ self.translation_mm + other.translation_mm)

    def inverse(self) -> Placement:
        return Placement(self.rotation.T, -self.rotation.T @ self.translation_mm)
