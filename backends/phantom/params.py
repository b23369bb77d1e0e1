"""Parameters of the blunt-dissection phantom and of the stereo rig that looks at it.

Units are in the field names (``_mm``, ``_deg``, ``_px``). Phantom-plane coordinates ``(u, v)`` are
in mm from the centre of the phantom: ``u`` along its width, ``v`` along its height; with
``rotation_deg = tilt_deg = 0`` they are parallel to the left camera's x (right) and y (down).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from annotated_types import Len
from pydantic import AfterValidator, Field, model_validator

from spm.model.workflow import StrictModel
from spm_builtins.backends.phantom.geometry import arc_through, rotation_matrix
from spm_builtins.backends.phantom.photos import TEXTURES

Vec2 = Annotated[list[float], Len(2, 2)]
Seed = Annotated[int, Field(ge=0)]
"""A random generator's seed: numpy's take a non-negative integer."""
TextureKind = Literal["checkerboard", "kraft", "tissue", "plain", "specular"]
"""The procedural textures (:mod:`spm_builtins.backends.phantom.textures`); :data:`TextureName` adds the photos."""


def _known_texture(name: str) -> str:
    if name not in TEXTURES:
        raise ValueError(f"texture {name!r} is not one of: {', '.join(TEXTURES)}")
    return name


TextureName = Annotated[str, AfterValidator(_known_texture), Field(json_schema_extra={"enum": list(TEXTURES)})]
"""A procedural texture (:data:`TextureKind`) or a photo texture ``photo:<name>``
(:mod:`spm_builtins.backends.phantom.photos`); any other name is refused, with the list of the valid ones."""

MIN_NEAREST_DEPTH_MM = 5.0
"""The phantom's nearest corner must be at least this far in front of the camera (camera z)."""

DEFAULT_FOCAL_PX = 1200.0
"""Chosen so that at the default 350 mm the 100 x 80 mm phantom covers 343 x 274 px (54 % x 57 % of
640 x 480) *and* the whole default 60 mm line stays inside the right view too: with a 50 mm
baseline the disparity is f*B/Z = 171 px, so only left pixels x >= 171 have a correspondence, and
the line's left end is at x = 217. A focal that makes the phantom fill 85 % of the width
(~1900 px) would put a third of the line outside the right image."""


class LineParams(StrictModel):
    """The dissection line in the phantom plane (mm), from ``start_mm`` to ``end_mm``: straight, or
    a circular arc through both ends when ``bend_mm`` is not 0."""

    start_mm: Vec2 = [-30.0, 0.0]
    end_mm: Vec2 = [30.0, 0.0]
    bend_mm: float = 0.0
    """Sagitta of the arc: how far (mm) the line's middle lies off the straight chord between its
    ends, positive towards the chord's normal (the normal of a line along +u is +v), at most a
    quarter of the chord (an arc of at most 106 deg). 0: straight (:class:`~spm_builtins.backends.phantom.geometry.Segment`)."""

    @model_validator(mode="after")
    def _length(self) -> LineParams:
        chord = math.dist(self.start_mm, self.end_mm)
        if chord < 5.0:
            raise ValueError("the dissection line must be at least 5 mm long")
        if abs(self.bend_mm) > chord / 4:
            raise ValueError(f"line.bend_mm {self.bend_mm} exceeds a quarter of the {chord:.1f} mm chord between the line's ends")
        return self


class DuctParams(StrictModel):
    """A target structure (a duct) lying under the dissection line, shown once the groove reaches it."""

    depth_mm: float = Field(5.0, gt=0)
    """Depth of the duct's top below the phantom surface."""
    diameter_mm: float = Field(3.0, gt=0, le=10)
    color_bgr: Annotated[list[Annotated[int, Field(ge=0, le=255)]], Len(3, 3)] = [70, 180, 170]
    """Yellow-green (bile-duct like), distinct from every texture."""


class DissectionParams(StrictModel):
    """How one dissection (push in, open the jaw, pull out) deepens and widens the groove."""

    depth_step_mm: float = Field(1.5, gt=0, le=5)
    """Depth added at the centre of the bump by one dissection of an unopened groove; the step shrinks
    linearly to zero as the depth approaches ``max_depth_mm``."""
    width_step_mm: float = Field(1.0, ge=0, le=5)
    """Width added at the centre of the bump, shrinking likewise towards ``max_width_mm``."""
    max_depth_mm: float = Field(8.0, gt=0, le=20)
    max_width_mm: float = Field(14.0, gt=0, le=40)
    jaw_length_mm: float = Field(9.0, gt=0, le=30)
    """Jaw length: the bump's span along the line (FWHM) is the jaw tip separation 2 L sin(angle/2)."""
    miss_sigma_mm: float = Field(2.0, gt=0)
    """A dissection off the groove (beyond its half width) counts less: Gaussian fall-off of this sigma."""


class PhantomMotion(StrictModel):
    """Scene motion between captures (``setup.scene.phantom.motion``): the tissue drifting under a
    still camera and still arms (breathing, a retraction that gives), so that following the
    operator's marks from frame to frame can be tested.

    Before each capture from ``from_capture`` to ``until_capture`` (counted over every camera that
    renders the phantom; the first capture is 1, and shows the scene as the params place it), the
    phantom is shifted by ``shift_mm`` (camera frame: x right, y down, z away from the camera) and
    turned by ``turn_deg`` about the viewing axis (camera z) through its centre (positive: clockwise
    in the image, as ``rotation_deg``). The arms' mounts and the hand-eye transforms stay as they
    are: only the tissue moves."""

    shift_mm: Annotated[list[Annotated[float, Field(ge=-100, le=100)]], Len(3, 3)] = [0.0, 0.0, 0.0]
    turn_deg: float = Field(0.0, ge=-90, le=90)
    from_capture: int = Field(2, ge=2, le=1_000_000)
    """The first capture that sees the phantom moved (2: it moves between the first and the second)."""
    until_capture: int | None = Field(None, ge=2, le=1_000_000)
    """The last capture before which it moves (None: it never stops)."""

    @model_validator(mode="after")
    def _range(self) -> PhantomMotion:
        if self.until_capture is not None and self.until_capture < self.from_capture:
            raise ValueError(f"until_capture {self.until_capture} is before from_capture {self.from_capture}: the phantom would never move")
        return self

    def moves_before(self, capture: int) -> bool:
        """Whether the phantom moves just before capture number ``capture`` (1-based)."""
        return capture >= self.from_capture and (self.until_capture is None or capture <= self.until_capture)


class PhantomParams(StrictModel):
    """Two silicone layers joined along a dissection line; the top layer retracted so a groove is open."""

    size_mm: Vec2 = [100.0, 80.0]
    """Width (along u) and height (along v) of the phantom."""
    line: LineParams = Field(default_factory=LineParams)
    rotation_deg: float = Field(0.0, ge=0, lt=360)
    """Rotation about the viewing axis (camera z); positive turns u towards the camera's y (clockwise
    in the image, whose y points down)."""
    tilt_deg: float = Field(0.0, ge=-30, le=30)
    """Tilt about the camera x axis, applied after the rotation (right-hand rule: positive turns y
    towards z, so the part of the phantom below the image centre, +y, moves away from the camera)."""
    distance_mm: float = Field(350.0, ge=30, le=1000)
    """Distance from the left camera centre to the phantom centre, along the optical axis: 250-500
    for the paper's rig, 50-150 for a stereo laparoscope (see :func:`spm_builtins.backends.phantom.worlds.phantom_for_rig`)."""
    texture: TextureName = "tissue"
    """Procedural (``checkerboard``, ``kraft``, ``tissue``, ``plain``, ``specular``) or a photo
    (``photo:porcine_opencas``, ...: :data:`spm_builtins.backends.phantom.photos.PHOTO_TEXTURES`)."""
    groove_depth_mm: float = Field(2.0, ge=0, le=20)
    """Initial depth of the groove along the line (tapering to zero just beyond its ends)."""
    groove_width_mm: float = Field(6.0, gt=0, le=40)
    """Initial width of the groove at the surface."""
    groove_asymmetry: float = Field(0.0, ge=-0.8, le=0.8)
    """Lateral asymmetry ``a`` of the groove's cross-section: the wall on the line's normal side
    (+v for a line along +u) spans ``(1 + a) w / 2`` from the bottom to the rim, the other wall
    ``(1 - a) w / 2``; the bottom stays on the line and the surface width stays ``w``, so the
    narrower wall is the steeper. 0: symmetric."""
    duct: DuctParams | None = Field(default_factory=DuctParams)
    dissection: DissectionParams = Field(default_factory=DissectionParams)
    texel_mm: float = Field(0.2, ge=0.05, le=0.5)
    """Resolution of the texture and of the height field."""
    seed: Seed = 0
    motion: PhantomMotion | None = None
    """Scene motion between captures (None: the phantom stays where it is); the dry-run backend
    moves its rendered phantom, the pybullet backend every body of its physical phantom, the same
    way (see :class:`PhantomMotion`)."""

    @model_validator(mode="after")
    def _consistent(self) -> PhantomParams:
        w, h = self.size_mm
        if not (20 <= w <= 300 and 20 <= h <= 300):
            raise ValueError(f"size_mm {self.size_mm}: each side must be in [20, 300] mm")
        for name in ("start_mm", "end_mm"):
            u, v = getattr(self.line, name)
            if abs(u) > w / 2 or abs(v) > h / 2:
                raise ValueError(f"line.{name} {[u, v]} is outside the {w} x {h} mm phantom")
        if self.groove_depth_mm > self.dissection.max_depth_mm:
            raise ValueError(f"groove_depth_mm {self.groove_depth_mm} exceeds dissection.max_depth_mm {self.dissection.max_depth_mm}")
        if self.groove_width_mm > self.dissection.max_width_mm:
            raise ValueError(f"groove_width_mm {self.groove_width_mm} exceeds dissection.max_width_mm {self.dissection.max_width_mm}")
        if self.line.bend_mm != 0.0:
            self._check_bent_line()
        self._check_in_front_of_the_camera()
        return self

    def _check_bent_line(self) -> None:
        """A bent line must stay on the phantom, and bend gently enough that the groove, at its
        widest, never folds over itself (radius of curvature >= ``dissection.max_width_mm``)."""
        arc = arc_through(self.line.start_mm, self.line.end_mm, self.line.bend_mm)
        if arc.radius_mm < self.dissection.max_width_mm:
            raise ValueError(f"line.bend_mm {self.line.bend_mm}: the arc's radius {arc.radius_mm:.1f} mm is below dissection.max_width_mm {self.dissection.max_width_mm}")
        w, h = self.size_mm
        uv = arc.point(np.linspace(0.0, arc.length_mm, 65))
        if np.any(np.abs(uv[:, 0]) > w / 2 + 1e-9) or np.any(np.abs(uv[:, 1]) > h / 2 + 1e-9):
            raise ValueError(f"line.bend_mm {self.line.bend_mm}: the bent line leaves the {w} x {h} mm phantom")

    def _check_in_front_of_the_camera(self) -> None:
        w, h = self.size_mm
        corners = np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        z = (corners @ rotation_matrix(self.rotation_deg, self.tilt_deg).T)[:, 2] + self.distance_mm
        if z.min() < MIN_NEAREST_DEPTH_MM:
            raise ValueError(f"distance_mm {self.distance_mm}: the phantom's nearest corner is {z.min():.1f} mm from the camera (tilted "
                             f"{self.tilt_deg} deg); it must be at least {MIN_NEAREST_DEPTH_MM} mm in front of it")


class StereoRigParams(StrictModel):
    """A rectified pinhole stereo pair; both cameras share K, the right one is at +baseline along x."""

    image_size_px: Annotated[list[int], Len(2, 2)] = [640, 480]
    """Width, height."""
    focal_px: float = Field(DEFAULT_FOCAL_PX, gt=0)
    principal_point_px: Vec2 | None = None
    """(cx, cy); default the image centre ((w - 1) / 2, (h - 1) / 2)."""
    baseline_mm: float = Field(50.0, gt=0)
    noise_sigma: float = Field(1.0, ge=0)
    """Sensor noise: standard deviation in grey levels, independent per pixel and channel."""
    light_offset_mm: Annotated[list[float], Len(3, 3)] | None = None
    """Point light in the left camera frame (mm); None: where ``light_at`` says."""
    light_at: Literal["baseline_middle", "left_camera"] = "baseline_middle"
    """Where the point light is when ``light_offset_mm`` is None: the middle of the baseline
    ``(B/2, 0, 0)``, or the left camera's centre (a light on the scope's tip, beside the lens)."""
    light_falloff: Literal["none", "inverse_square"] = "none"
    """``inverse_square``: the shading (ambient, diffuse and specular: the light is the only source)
    is scaled by ``(d0 / d)**2``, ``d`` the distance (mm) from the light to the surface point and
    ``d0`` the reference below, so a farther surface is darker. ``none``: no falloff."""
    light_reference_mm: float | None = Field(None, gt=0)
    """The light-to-surface distance ``d0`` (mm) at which the inverse-square falloff leaves the
    shading as it is without falloff: a fixed exposure, so the whole image darkens as the phantom
    moves away. None: the distance from the light to the phantom's centre, as an auto exposure
    would keep the middle of the view exposed and let the falloff show across the scene only.
    Ignored when ``light_falloff`` is ``none``."""
    vignetting: float = Field(0.0, ge=0, le=0.9)
    """Fraction of the brightness lost at the image corners: both images are scaled by
    ``1 - vignetting * (r / r_corner)**2``, ``r`` the distance (px) from the principal point and
    ``r_corner`` that of the farthest image corner. 0: none."""
    seed: Seed = 0

    @model_validator(mode="after")
    def _size(self) -> StereoRigParams:
        w, h = self.image_size_px
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise ValueError(f"image_size_px {self.image_size_px}: each side must be in [16, 4096]")
        if self.light_offset_mm is not None and self.light_at != "baseline_middle":
            raise ValueError(f"give light_offset_mm or light_at ({self.light_at!r}), not both")
        return self
