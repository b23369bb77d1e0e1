"""Kinematics of a PSM-like instrument arm: forward and closed-form inverse, for every backend that
simulates one (the PyBullet backend's joints; usable by the dry run).

Joints (SI): outer yaw and outer pitch, whose axes cross at the remote centre of motion (RCM, the
base frame's origin); insertion along the shaft through the RCM; roll about the shaft; wrist pitch
and wrist yaw; the jaw. With yaw = pitch = 0 the shaft points along the base -z axis (the dVRK
convention, as :func:`spm.geometry.rcm_position`). The tool-tip frame's z axis is the direction
the jaws point; the tip lies ``tip_length_m`` beyond the wrist along it.

Because yaw and pitch rotate about axes through the RCM and the insertion runs along the shaft
through it, the shaft passes the RCM for every joint value: the chain itself enforces it.
Limits are the dVRK PSM's with a large needle driver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LIMITS = {
    "yaw": (-1.588, 1.588),
    "pitch": (-0.925, 0.925),
    "insertion": (0.0, 0.24),
    "roll": (-4.538, 4.538),
    "wrist_pitch": (-1.396, 1.396),
    "wrist_yaw": (-1.396, 1.396),
    "jaw": (-0.698, 1.396),
}
JOINTS = ("yaw", "pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw")
CANNULA_M = 0.025
"""Within this insertion the tool is still inside its cannula."""


class Unreachable(ValueError):
    """The pose needs a joint outside its limits (the message names the joint)."""


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


_R0 = np.diag([1.0, -1.0, -1.0])
"""The shaft frame at zero joints: z along the base -z (the instrument's direction)."""


def shaft_rotation(yaw: float, pitch: float) -> np.ndarray:
    """Rotation of the shaft frame (z along the shaft, towards the tip) in the base frame."""
    return _ry(-yaw) @ _rx(-pitch) @ _R0


@dataclass(frozen=True)
class PSM:
    tip_length_m: float = 0.0091
    """Wrist to tool tip (the dVRK large needle driver's jaw length is about 9.1 mm)."""

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joints (yaw, pitch, insertion, roll, wrist pitch, wrist yaw) -> (tip position m, tip
        rotation, wrist position m), base frame."""
        yaw, pitch, ins, roll, wp, wy = (float(v) for v in q)
        shaft = shaft_rotation(yaw, pitch)
        wrist = shaft[:, 2] * ins
        rot = shaft @ _rz(roll) @ _rx(wp) @ _ry(wy)
        return wrist + rot[:, 2] * self.tip_length_m, rot, wrist

    def inverse(self, position_m: np.ndarray, rotation: np.ndarray, roll_hint: float = 0.0) -> np.ndarray:
        """Closed-form joints for a tip pose: the wrist point gives yaw, pitch and insertion, the
        rotation relative to the shaft gives roll, wrist pitch and wrist yaw (Z-X-Y angles). Of
        the roll solutions within limits, the one nearest ``roll_hint``. Raises :class:`Unreachable`."""
        rot = np.asarray(rotation, float)
        wrist = np.asarray(position_m, float) - rot[:, 2] * self.tip_length_m
        ins = float(np.linalg.norm(wrist))
        if ins < 1e-9:
            raise Unreachable("the wrist would sit at the RCM")
        d = wrist / ins
        pitch = math.asin(max(-1.0, min(1.0, -d[1])))
        yaw = math.atan2(d[0], -d[2])
        m = shaft_rotation(yaw, pitch).T @ rot  # = Rz(roll) Rx(wp) Ry(wy)
        wp = math.asin(max(-1.0, min(1.0, m[2, 1])))
        wy = math.atan2(-m[2, 0], m[2, 2])
        roll = math.atan2(-m[0, 1], m[1, 1])
        rolls = [r for r in (roll - 2 * math.pi, roll, roll + 2 * math.pi) if LIMITS["roll"][0] <= r <= LIMITS["roll"][1]]
        q = np.array([yaw, pitch, ins, min(rolls, key=lambda r: abs(r - roll_hint)) if rolls else roll, wp, wy])
        for name, value in zip(JOINTS, q):
            lo, hi = LIMITS[name]
            if not lo - 1e-12 <= value <= hi + 1e-12:
                raise Unreachable(f"{name} {value:.4f} outside [{lo}, {hi}]")
        return q

    def shaft_distance_to_rcm(self, q: np.ndarray) -> float:
        """Distance (m) from the RCM to the shaft's line (zero by construction; a check for models)."""
        _, _, wrist = self.forward(q)
        shaft = shaft_rotation(float(q[0]), float(q[1]))[:, 2]
        return float(np.linalg.norm(np.cross(wrist, shaft)))
