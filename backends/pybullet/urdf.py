"""The PSM-like instrument arm as URDF text, written for this project (lengths in mm).

Chain (see :mod:`spm_builtins.backends.psm_kinematics`, whose forward kinematics this URDF reproduces):

==============  =========  =====================  ===========================================
joint           type       axis (parent frame)    limits (dVRK PSM, large needle driver)
==============  =========  =====================  ===========================================
outer_yaw       revolute   -y of the base         +/-1.588 rad
outer_pitch     revolute   -x                     +/-0.925 rad
insertion       prismatic  shaft z (origin Rx pi) 0 - 240 mm
roll            revolute   shaft z                +/-4.538 rad
wrist_pitch     revolute   x                      +/-1.396 rad
wrist_yaw       revolute   y                      +/-1.396 rad
jaw_1, jaw_2    revolute   y                      each half the jaw angle: jaw -0.698..1.396 rad
==============  =========  =====================  ===========================================

The base frame's origin is the remote centre of motion: yaw and pitch rotate about axes through it
and the insertion runs along the shaft through it, so the shaft passes the RCM for every joint
value. The jaws rotate about the wrist-yaw axis, opening in the tool frame's x-z plane; the tool
tip (the closed jaws' tip) lies ``tip_length_mm`` beyond the wrist along the tool z axis.
"""

from __future__ import annotations

import math

from spm_builtins.backends.psm_kinematics import LIMITS, PSM

JOINT_NAMES = ("outer_yaw", "outer_pitch", "insertion", "roll", "wrist_pitch", "wrist_yaw", "jaw_1", "jaw_2")
SHAFT_RADIUS_MM = 4.2
"""An 8.4 mm instrument shaft, as the dVRK's."""
SHAFT_VISIBLE_MM = 50.0
"""The part of the shaft modelled behind the wrist (the rest, beyond the RCM, is outside the
patient and outside the camera's view)."""
JAW_WIDTH_MM = 3.0
JAW_THICKNESS_MM = 1.2


def _link(name: str, mass_kg: float, inertia: float, visual: str = "", collision: str = "") -> str:
    return f"""
  <link name="{name}">
    <inertial><origin xyz="0 0 0"/><mass value="{mass_kg}"/>
      <inertia ixx="{inertia}" iyy="{inertia}" izz="{inertia}" ixy="0" ixz="0" iyz="0"/></inertial>{visual}{collision}
  </link>"""


def _joint(name: str, kind: str, parent: str, child: str, axis: str, lo: float, hi: float, rpy: str = "0 0 0", effort: float = 1e9, velocity: float = 10.0) -> str:
    return f"""
  <joint name="{name}" type="{kind}">
    <parent link="{parent}"/><child link="{child}"/>
    <origin xyz="0 0 0" rpy="{rpy}"/><axis xyz="{axis}"/>
    <limit lower="{lo}" upper="{hi}" effort="{effort}" velocity="{velocity}"/>
  </joint>"""


def _shaft_geometry() -> str:
    z = -SHAFT_VISIBLE_MM / 2
    geom = f'<origin xyz="0 0 {z}"/><geometry><cylinder radius="{SHAFT_RADIUS_MM}" length="{SHAFT_VISIBLE_MM}"/></geometry>'
    return f'\n    <visual>{geom}<material name="steel"><color rgba="0.55 0.57 0.6 1"/></material></visual>'


def _jaw_geometry(tip_mm: float) -> tuple[str, str]:
    """(visual, collision) of one jaw: a box from the wrist to the tip along the jaw's z."""
    geom = f'<origin xyz="0 0 {tip_mm / 2}"/><geometry><box size="{JAW_THICKNESS_MM} {JAW_WIDTH_MM} {tip_mm}"/></geometry>'
    return f'\n    <visual>{geom}<material name="dark"><color rgba="0.2 0.2 0.22 1"/></material></visual>', f"\n    <collision>{geom}</collision>"


def psm_urdf(name: str, psm: PSM = PSM()) -> str:
    """URDF text of one PSM-like arm named ``name`` (lengths in mm, angles in rad)."""
    tip_mm = psm.tip_length_m * 1000.0
    jlo, jhi = LIMITS["jaw"]
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">']
    parts.append(_link("base", 0.0, 1.0))
    parts.append(_link("yaw_link", 0.05, 10.0))
    parts.append(_link("pitch_link", 0.05, 10.0))
    parts.append(_link("shaft_link", 0.05, 10.0, visual=_shaft_geometry()))
    parts.append(_link("roll_link", 0.01, 1.0))
    parts.append(_link("wrist_pitch_link", 0.01, 1.0))
    parts.append(_link("wrist_yaw_link", 0.01, 1.0))
    jaw_visual, jaw_collision = _jaw_geometry(tip_mm)
    parts.append(_link("jaw_1_link", 0.005, 0.1, jaw_visual, jaw_collision))
    parts.append(_link("jaw_2_link", 0.005, 0.1, jaw_visual, jaw_collision))
    parts.append(_joint("outer_yaw", "revolute", "base", "yaw_link", "0 -1 0", *LIMITS["yaw"]))
    parts.append(_joint("outer_pitch", "revolute", "yaw_link", "pitch_link", "-1 0 0", *LIMITS["pitch"]))
    lo, hi = LIMITS["insertion"]
    parts.append(_joint("insertion", "prismatic", "pitch_link", "shaft_link", "0 0 1", lo * 1000.0, hi * 1000.0, rpy=f"{math.pi} 0 0", velocity=1000.0))
    parts.append(_joint("roll", "revolute", "shaft_link", "roll_link", "0 0 1", *LIMITS["roll"]))
    parts.append(_joint("wrist_pitch", "revolute", "roll_link", "wrist_pitch_link", "1 0 0", *LIMITS["wrist_pitch"]))
    parts.append(_joint("wrist_yaw", "revolute", "wrist_pitch_link", "wrist_yaw_link", "0 1 0", *LIMITS["wrist_yaw"]))
    parts.append(_joint("jaw_1", "revolute", "wrist_yaw_link", "jaw_1_link", "0 1 0", jlo / 2, jhi / 2))
    parts.append(_joint("jaw_2", "revolute", "wrist_yaw_link", "jaw_2_link", "0 1 0", -jhi / 2, -jlo / 2))
    parts.append("\n</robot>\n")
    return "".join(parts)
