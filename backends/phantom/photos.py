"""Photo textures: real photographs (surgical frames, natural textures) mapped onto the phantom
plane, and the names of every texture, split into the sets the perception may be tuned on and
the ones kept for the benchmark.

A photo texture is named ``photo:<name>`` (``PhantomParams(texture="photo:porcine_opencas")``).
Its albedo is a crop of the photo stretched over the whole phantom: per phantom seed, one of
the 8 turns/flips of the photo, then a window of the phantom's aspect ratio covering 70-100 % of
the largest that fits, at a random place; resampled onto the texel grid (Gaussian pre-filter
where the photo is reduced, bicubic where it is enlarged). Its apparent scale therefore follows
``size_mm``: a smaller phantom shows the same photo detail finer. Colours are kept (grey photos
are grey). Shaded like the procedural textures (Lambert, no highlights): the photos are
prepared as albedo maps (the laparoscope frames with their illumination divided out and their
markers and highlights filled in; see ``tests/data/photo_textures/README.md``).

The files are read from ``tests/data/photo_textures/`` of this repository (:data:`PHOTO_DIR`),
once per process.

Texture sets (a benchmark that judges the perception on worlds it was not tuned on uses them):

* :data:`TUNE_TEXTURES`: the procedural textures, the Hamlyn heart phantom and the gravel photo:
  the perception's parameters may be chosen looking at these.
* :data:`HELD_OUT_TEXTURES`: the Open-CAS ex-vivo porcine frame, grass, the retina fundus and the
  immunohistochemistry slide: only the benchmark looks at these; never tune on them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spm.plugins.lazy import lazy_import
from spm_builtins.backends.phantom.geometry import PlaneGrid
from spm_builtins.backends.phantom.textures import GENERATORS, Material, Texture, make_texture

cv2 = lazy_import("cv2")  # OpenCV loads on first use: spm validate imports this module and needs none of it

PHOTO_DIR = Path(__file__).resolve().parents[2] / "tests" / "data" / "photo_textures"
"""Where the photo files are (in this repository, beside their README with source and licence)."""
PHOTO_PREFIX = "photo:"
CROP_FRACTION = (0.7, 1.0)
"""The crop's side, as a fraction of the largest window of the phantom's aspect that fits the photo."""
PHOTO_MATERIAL = Material(ambient=0.35, diffuse=0.65)


@dataclass(frozen=True)
class Photo:
    """One photograph usable as a texture."""

    file: str
    """File name in :data:`PHOTO_DIR`."""
    what: str
    source: str
    licence: str


PHOTOS: dict[str, Photo] = {
    "porcine_opencas": Photo(
        "porcine_opencas.jpg",
        "ex-vivo porcine tissue through a stereo laparoscope (Open-CAS, frame 22, left raw image), left of the incision",
        "Maier-Hein et al., IEEE TMI 2014 (Open-CAS), via UCL/scikit-surgerysurfacematch",
        "no licence stated: testing only",
    ),
    "hamlyn_heart": Photo(
        "hamlyn_heart.jpg",
        "silicone heart phantom through a stereo laparoscope (Hamlyn Centre dataset 12, frame 100, left)",
        "D. Stoyanov and P. Mountney, Hamlyn Centre, Imperial College, via UCL/scikit-surgerysurfacematch",
        "no licence stated: testing only",
    ),
    "retina": Photo("retina.jpg", "fundus photograph of a normal left eye (vessels on red tissue)", "M. Haggstrom (2014), Wikimedia Commons, via scikit-image 0.26 data", "CC0 1.0"),
    "ihc": Photo(
        "ihc.jpg", "immunohistochemistry slide of colonic glands (DAB, hematoxylin)",
        "Center for Microscopy and Molecular Imaging (CMMI), via scikit-image 0.26 data", "no known copyright restrictions",
    ),
    "grass": Photo("grass.jpg", "grass and leaves, grey", "linolafett (DeviantArt), via scikit-image 0.26 data", "CC0"),
    "gravel": Photo("gravel.jpg", "gravel, grey", "CC0Textures Gravel04, via scikit-image 0.26 data", "CC0"),
}

PROCEDURAL_TEXTURES: tuple[str, ...] = tuple(GENERATORS)
PHOTO_TEXTURES: tuple[str, ...] = tuple(PHOTO_PREFIX + name for name in PHOTOS)
TEXTURES: tuple[str, ...] = PROCEDURAL_TEXTURES + PHOTO_TEXTURES
"""Every valid ``PhantomParams.texture``."""

TUNE_TEXTURES: tuple[str, ...] = PROCEDURAL_TEXTURES + ("photo:hamlyn_heart", "photo:gravel")
"""Textures the perception may be tuned on (its parameters chosen by looking at results on them)."""
HELD_OUT_TEXTURES: tuple[str, ...] = ("photo:porcine_opencas", "photo:grass", "photo:retina", "photo:ihc")
"""Textures only the benchmark sees: results on them judge the perception on worlds it was not tuned on."""


def is_photo(texture: str) -> bool:
    return texture.startswith(PHOTO_PREFIX)


@functools.lru_cache(maxsize=len(PHOTOS))
def load_photo(name: str) -> np.ndarray:
    """The photo ``name`` (a key of :data:`PHOTOS`) as (h, w, 3) float32 BGR in [0, 1], read-only."""
    path = PHOTO_DIR / PHOTOS[name].file
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"photo texture {name!r}: cannot read {path}")
    out = img.astype(np.float32) / 255.0
    out.flags.writeable = False
    return out


def oriented(photo: np.ndarray, turns: int, flip: bool) -> np.ndarray:
    """The photo turned by ``turns`` x 90 deg, then mirrored left-right if ``flip``."""
    out = np.rot90(photo, turns)
    return out[:, ::-1] if flip else out


def crop_window(photo_shape: tuple[int, int], aspect: float, fraction: float, place: tuple[float, float]) -> tuple[float, float, float, float]:
    """(x0, y0, width, height) in photo pixels: a window of ``width / height = aspect`` whose size
    is ``fraction`` of the largest that fits the photo ((rows, cols) ``photo_shape``), placed at
    ``place`` = fractions (0..1) of the free room along x and y."""
    rows, cols = photo_shape
    width = min(float(cols), rows * aspect) * fraction
    height = width / aspect
    return (cols - width) * place[0], (rows - height) * place[1], width, height


def resample(photo: np.ndarray, window: tuple[float, float, float, float], shape: tuple[int, int]) -> np.ndarray:
    """The photo's ``window`` (x0, y0, width, height in photo pixels) resampled onto ``shape``
    (rows, cols): Gaussian pre-filtered where the photo is reduced (anti-aliasing), bicubic where it is enlarged."""
    x0, y0, width, height = window
    rows, cols = shape
    sx, sy = width / cols, height / rows  # photo pixels per texel
    src = np.ascontiguousarray(photo)
    if max(sx, sy) > 1.0:
        sig_x, sig_y = (0.5 * np.sqrt(max(k * k - 1.0, 0.0)) for k in (sx, sy))
        src = cv2.GaussianBlur(src, (0, 0), sigmaX=max(sig_x, 1e-3), sigmaY=max(sig_y, 1e-3), borderType=cv2.BORDER_REFLECT)
    # texel centre (j + 0.5, i + 0.5) of the grid -> photo pixel x0 + (j + 0.5) sx - 0.5
    m = np.array([[sx, 0.0, x0 + 0.5 * sx - 0.5], [0.0, sy, y0 + 0.5 * sy - 0.5]])
    interp = cv2.INTER_LINEAR if max(sx, sy) > 1.0 else cv2.INTER_CUBIC
    out = cv2.warpAffine(src, m, (cols, rows), flags=interp | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)
    return np.clip(out, 0.0, 1.0)


def photo_texture(name: str, grid: PlaneGrid, rng: np.random.Generator) -> Texture:
    """The photo ``name`` (without the prefix) over the whole phantom, cropped and turned as
    ``rng`` draws (see the module docstring)."""
    turns, flip = int(rng.integers(4)), bool(rng.integers(2))
    fraction = float(rng.uniform(*CROP_FRACTION))
    place = (float(rng.uniform()), float(rng.uniform()))
    photo = oriented(load_photo(name), turns, flip)
    rows, cols = grid.shape
    window = crop_window(photo.shape[:2], grid.size_mm[0] / grid.size_mm[1], fraction, place)
    return Texture(resample(photo, window, (rows, cols)), PHOTO_MATERIAL)


def surface_texture(texture: str, grid: PlaneGrid, seed: int) -> Texture:
    """Any valid ``PhantomParams.texture`` on ``grid``, reproducible from ``seed``."""
    if is_photo(texture):
        return photo_texture(texture[len(PHOTO_PREFIX) :], grid, np.random.default_rng(seed))
    return make_texture(texture, grid, seed)
