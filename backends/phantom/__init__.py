"""The blunt-dissection phantom (after Elek, Nagy et al. 2017) and a pinhole stereo renderer with
ground truth, shared by the dry-run and PyBullet backends.

Two silicone layers joined by a softer layer along a dissection line; the top layer is retracted so
a groove is open along the line. :class:`Phantom` holds the true state (groove depth and width
along the line, changed by :meth:`Phantom.dissect`); :func:`render` casts rays into it from a
rectified stereo pair and returns both images and the left view's ground truth.

    from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render
    phantom = Phantom(PhantomParams(texture="tissue", rotation_deg=30))
    frame = render(phantom, StereoRigParams())        # frame.left, frame.right, frame.disparity_px, ...
    phantom.dissect((0.0, 0.0), jaw_open_deg=40)       # deepen the groove at the line's middle
    phantom.exposure_fraction(4.0)                     # fraction of the line at least 4 mm deep

Worlds beyond the default (for judging the perception where it was not tuned): photo textures
(``texture="photo:porcine_opencas"``; :data:`TUNE_TEXTURES` / :data:`HELD_OUT_TEXTURES` in
:mod:`spm_builtins.backends.phantom.photos`), rig presets (:data:`PAPER_RIG_650`, :data:`PAPER_RIG_1200`,
:data:`LAPAROSCOPE_RIG`, :data:`LAPAROSCOPE_HD_RIG` in :mod:`spm_builtins.backends.phantom.rig`) with a phantom
fitted to a rig's view (:func:`phantom_for_rig`), a light at the camera with inverse-square falloff
and vignetting (``StereoRigParams.light_at``, ``light_falloff``, ``vignetting``), an asymmetric
groove (``PhantomParams.groove_asymmetry``) and a curved line (``LineParams.bend_mm``).

Frames: camera frame = the LEFT camera, OpenCV axes (x right, y down, z forward), mm; phantom
plane (u, v) mm from its centre, w into the phantom (see :mod:`spm_builtins.backends.phantom.geometry`).
"""

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the names as a type checker sees them; at run time __getattr__ imports each when first used
    from spm_builtins.backends.phantom.params import DEFAULT_FOCAL_PX, DissectionParams, DuctParams, LineParams, PhantomParams, StereoRigParams
    from spm_builtins.backends.phantom.phantom import Phantom
    from spm_builtins.backends.phantom.photos import HELD_OUT_TEXTURES, PHOTO_TEXTURES, PROCEDURAL_TEXTURES, TEXTURES, TUNE_TEXTURES
    from spm_builtins.backends.phantom.progress import DissectionStep, GrooveProfile
    from spm_builtins.backends.phantom.renderer import StereoRender, StereoRenderer, render
    from spm_builtins.backends.phantom.rig import (
        LAPAROSCOPE_DISTANCE_MM,
        LAPAROSCOPE_HD_RIG,
        LAPAROSCOPE_RIG,
        PAPER_DISTANCE_MM,
        PAPER_RIG_650,
        PAPER_RIG_1200,
        camera_matrix,
        project,
        q_matrix,
    )
    from spm_builtins.backends.phantom.worlds import phantom_for_rig

_HOME = {
    **dict.fromkeys(("DEFAULT_FOCAL_PX", "DissectionParams", "DuctParams", "LineParams", "PhantomParams", "StereoRigParams"), "params"),
    "Phantom": "phantom",
    **dict.fromkeys(("HELD_OUT_TEXTURES", "PHOTO_TEXTURES", "PROCEDURAL_TEXTURES", "TEXTURES", "TUNE_TEXTURES"), "photos"),
    **dict.fromkeys(("DissectionStep", "GrooveProfile"), "progress"),
    **dict.fromkeys(("StereoRender", "StereoRenderer", "render"), "renderer"),
    **dict.fromkeys(
        ("LAPAROSCOPE_DISTANCE_MM", "LAPAROSCOPE_HD_RIG", "LAPAROSCOPE_RIG", "PAPER_DISTANCE_MM", "PAPER_RIG_650", "PAPER_RIG_1200", "camera_matrix", "project", "q_matrix"),
        "rig",
    ),
    "phantom_for_rig": "worlds",
}
"""The module of each name below: imported when the name is first used (PEP 562), so that a
backend's scene model (:mod:`spm_builtins.backends.phantom.params`), which ``spm validate`` needs, does not
import the renderer and the textures, which only a run needs."""


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))


__all__ = [
    "DEFAULT_FOCAL_PX",
    "HELD_OUT_TEXTURES",
    "LAPAROSCOPE_DISTANCE_MM",
    "LAPAROSCOPE_HD_RIG",
    "LAPAROSCOPE_RIG",
    "PAPER_DISTANCE_MM",
    "PAPER_RIG_1200",
    "PAPER_RIG_650",
    "PHOTO_TEXTURES",
    "PROCEDURAL_TEXTURES",
    "TEXTURES",
    "TUNE_TEXTURES",
    "DissectionParams",
    "DissectionStep",
    "DuctParams",
    "GrooveProfile",
    "LineParams",
    "Phantom",
    "PhantomParams",
    "StereoRender",
    "StereoRenderer",
    "StereoRigParams",
    "camera_matrix",
    "phantom_for_rig",
    "project",
    "q_matrix",
    "render",
]
