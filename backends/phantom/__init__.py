"""The blunt-dissection phantom (after Elek, Nagy et al. 2017) and a pinhole stereo renderer with
ground truth, shared by the dry-run and PyBullet backends.

Two silicone layers joined by a softer layer along a dissection line; the top layer is retracted so
a groove is open along the line. :class:`Phantom` holds the true state (groove depth and width
along the line, changed by :meth:`Phantom.dissect`); :func:`render` casts rays into it from a
rectified stereo pair and returns both images and the left view's ground truth.

    from backends.phantom import Phantom, PhantomParams, StereoRigParams, render
    phantom = Phantom(PhantomParams(texture="tissue", rotation_deg=30))
    frame = render(phantom, StereoRigParams())        # frame.left, frame.right, frame.disparity_px, ...
    phantom.dissect((0.0, 0.0), jaw_open_deg=40)       # deepen the groove at the line's middle
    phantom.exposure_fraction(4.0)                     # fraction of the line at least 4 mm deep

Frames: camera frame = the LEFT camera, OpenCV axes (x right, y down, z forward), mm; phantom
plane (u, v) mm from its centre, w into the phantom (see :mod:`backends.phantom.geometry`).
"""

from backends.phantom.params import DEFAULT_FOCAL_PX, DissectionParams, DuctParams, LineParams, PhantomParams, StereoRigParams
from backends.phantom.phantom import Phantom
from backends.phantom.progress import DissectionStep, GrooveProfile
from backends.phantom.renderer import StereoRender, StereoRenderer, render
from backends.phantom.rig import camera_matrix, project, q_matrix

__all__ = [
    "DEFAULT_FOCAL_PX",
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
    "project",
    "q_matrix",
    "render",
]
