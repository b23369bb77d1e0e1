"""The simulated scene of a workflow (``setup.scene``): the phantom and where each arm is mounted.

Frames: the camera frame is the LEFT camera (OpenCV: x right, y down, z forward, mm). Each arm's
base frame has its origin at the arm's RCM and the instrument along its -z at zero joints;
``arms.<name>`` gives that frame's pose in the camera frame. The hand-eye transform the simulated
backends report follows from it: p_base = R p_camera + t.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import numpy as np
from annotated_types import Len
from pydantic import Field

from spm.diagnostics import did_you_mean
from spm.geometry import rotation_rpy
from spm.model.workflow import Id, StrictModel
from spm_builtins.backends.phantom.params import PhantomParams

if TYPE_CHECKING:
    from spm.model.workflow import SetupSpec

MOUNT_REACH_MM = 5000.0
"""An arm's mount lies within this distance (mm, per axis) of the camera: a surgical robot's
RCM is a few hundred mm from its endoscope; farther, no arm could reach what the camera sees."""

# Default mounts: both RCMs about 120 mm in front of the phantom (at 350 mm), left and right of
# the viewing axis; each base frame is the camera frame turned 180 deg about x, so the instrument
# (base -z) points away from the camera, towards the phantom.
DEFAULT_MOUNTS = {
    "psm1": {"position_mm": [45.0, -30.0, 230.0], "rpy_deg": [180.0, 0.0, 0.0]},
    "psm2": {"position_mm": [-55.0, -30.0, 240.0], "rpy_deg": [180.0, 0.0, 0.0]},
}


class ArmMount(StrictModel):
    """Pose of an arm's base frame (origin: its RCM) in the left camera frame."""

    position_mm: Annotated[list[Annotated[float, Field(ge=-MOUNT_REACH_MM, le=MOUNT_REACH_MM)]], Len(3, 3)]
    rpy_deg: Annotated[list[Annotated[float, Field(ge=-360, le=360)]], Len(3, 3)] = [180.0, 0.0, 0.0]
    """Roll, pitch, yaw (deg) of the base frame in the camera frame, R = Rz(yaw) Ry(pitch) Rx(roll)."""

    def rotation(self) -> np.ndarray:
        r, p, y = np.radians(self.rpy_deg)
        return rotation_rpy(r, p, y)

    def base_to_camera(self, p_base_mm: np.ndarray) -> np.ndarray:
        return self.rotation() @ np.asarray(p_base_mm, float) + np.asarray(self.position_mm)

    def hand_eye(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t_mm) with p_base = R p_camera + t (camera to robot)."""
        rot = self.rotation()
        return rot.T, -rot.T @ np.asarray(self.position_mm)


class ToolMarkerSpec(StrictModel):
    """A small checkerboard fixed at an arm's tool tip, facing the camera: the hand-eye calibration
    target (``spm calibrate collect-hand-eye`` sets it for its session; it may be set in YAML too).

    The board's centre (the centre of its inner-corner grid) is the tool tip; its plane is
    perpendicular to the ray from the middle of the stereo baseline to the tip; one square of white
    border surrounds the squares. Every camera of the scene draws it over what it sees (never occluded).
    """

    arm: Id
    board: Annotated[list[Annotated[int, Field(ge=2, le=15)]], Len(2, 2)] = [3, 3]
    """Inner corners (columns, rows), as ``--board COLSxROWS``: (cols + 1) x (rows + 1) squares."""
    square_mm: float = Field(2.5, ge=0.1, le=100)


class SceneSpec(StrictModel):
    """``setup.scene`` of a simulated backend."""

    phantom: PhantomParams | None = Field(default_factory=PhantomParams)
    """The blunt-dissection phantom the camera sees (None: a plain textured plane)."""
    arms: dict[Id, ArmMount] = {}
    """Arm mounts; arms not listed use DEFAULT_MOUNTS (psm1, psm2)."""
    dissection_reach_mm: float = Field(default=1.0, ge=0)
    """Opening the jaws counts as a dissection when the tip is at most this far above the groove
    surface (along the phantom normal) — i.e. touching it or inside the tissue."""
    tool_marker: ToolMarkerSpec | None = None
    """A checkerboard target drawn at an arm's tool tip (None: no marker)."""

    def check_against(self, setup: SetupSpec) -> list[tuple[tuple, str]]:
        """Every mount is of an arm of ``setup`` (a misspelt one leaves the arm on its default
        mount, or none), and the tool marker's arm is one, with a mount (see
        :meth:`spm.plan.validate.Validator.against_setup`)."""
        out = [(("arms", name), f"a mount for unknown arm '{name}'{did_you_mean(name, setup.arms)}") for name in self.arms if name not in setup.arms]
        marker = self.tool_marker
        if marker is not None and marker.arm not in setup.arms:
            out.append((("tool_marker", "arm"), f"unknown arm '{marker.arm}'{did_you_mean(marker.arm, setup.arms)}"))
        elif marker is not None and self.mount(marker.arm) is None:
            out.append((("tool_marker", "arm"), f"arm '{marker.arm}' has no mount: give it one in setup.scene.arms"))
        return out

    def mount(self, arm: str) -> ArmMount | None:
        if arm in self.arms:
            return self.arms[arm]
        default = DEFAULT_MOUNTS.get(arm)
        return ArmMount(**default) if default else None
