"""Rebuild the photo textures of this folder from their sources (run by hand, never at run time).

    python tests/data/photo_textures/make_photo_textures.py --skimage-data /path/to/skimage/data

The two laparoscope frames come from this repository's tests/data/; the four scikit-image photos
from the ``skimage/data/`` folder of a scikit-image wheel (0.26.0 was used: ``pip download
--no-deps scikit-image`` and unzip it; scikit-image itself is not needed). What is done to each
photo is in README.md beside this script; every step is here.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent
JPEG_QUALITY = 90


def flatten_illumination(bgr: np.ndarray, sigma_px: float, level_quantile: float = 0.9) -> np.ndarray:
    """Divide out the slow brightness variation (the scope light's falloff and vignetting) so the
    photo is an albedo map: each pixel's colour over a Gaussian low-pass (``sigma_px``) of the
    luminance, scaled back to the ``level_quantile`` of that low-pass (the best-lit level)."""
    img = bgr.astype(np.float32)
    lum = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    low = np.maximum(cv2.GaussianBlur(lum, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT), 1.0)
    level = float(np.quantile(low, level_quantile))
    return np.clip(img * (level / low)[..., None], 0, 255).astype(np.uint8)


def inpaint(bgr: np.ndarray, mask: np.ndarray, grow_px: int = 2) -> np.ndarray:
    """Fill ``mask`` (uint8, 255 = replace) from its surroundings (Telea), grown by ``grow_px``."""
    k = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
    return cv2.inpaint(bgr, cv2.dilate(mask, k), 5, cv2.INPAINT_TELEA)


def highlights(bgr: np.ndarray, value_min: int, saturation_max: int) -> np.ndarray:
    """Specular glints: bright and nearly white pixels (uint8 mask)."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return (((hsv[..., 2] >= value_min) & (hsv[..., 1] <= saturation_max)) * 255).astype(np.uint8)


def porcine_opencas() -> np.ndarray:
    """Open-CAS frame 22, left raw image: the tissue left of the incision, markers and glints filled,
    the video's scan lines softened (a vertical [1 2 1] / 4 filter), the illumination divided out."""
    img = cv2.imread(str(DATA / "opencas_porcine_stereo" / "Stereo_SD_d_complete_22_IMG_left.bmp"))
    crop = img[100:490, 212:366]
    hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
    green = ((hsv[..., 0] >= 60) & (hsv[..., 0] <= 100) & (hsv[..., 1] >= 60)).astype(np.uint8)  # the fiducial markers' green rims
    lum = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY).astype(np.float32)
    bright = lum > cv2.GaussianBlur(lum, (0, 0), 6) + 25  # white marker centres and glints
    mask = cv2.dilate((bright * 255).astype(np.uint8), np.ones((5, 5), np.uint8))
    n, _, stats, centres = cv2.connectedComponentsWithStats(green)
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] >= 4:  # a marker and the pale halo of its glossy rim
            cv2.circle(mask, (int(round(centres[k][0])), int(round(centres[k][1]))), 16, 255, -1)
    crop = inpaint(crop, mask, grow_px=1)
    crop = cv2.filter2D(crop, -1, np.array([[0.25], [0.5], [0.25]], np.float32))  # soften the scan lines
    return flatten_illumination(crop, sigma_px=40)


def hamlyn_heart() -> np.ndarray:
    """Hamlyn heart phantom, left frame 100: the phantom's lower middle, highlights filled."""
    img = cv2.imread(str(DATA / "hamlyn_heart_phantom" / "f7_dynamic_deint_L_0100.png"))
    crop = img[95:285, 45:300]
    crop = inpaint(crop, highlights(crop, 215, 90), grow_px=2)
    return flatten_illumination(crop, sigma_px=35)


def retina(skimage_data: Path) -> np.ndarray:
    """scikit-image's retina.jpg: a square inside the fundus, right of the optic disc, resized."""
    img = cv2.imread(str(skimage_data / "retina.jpg"))
    return cv2.resize(img[260:1130, 330:1200], (400, 400), interpolation=cv2.INTER_AREA)


def immunohistochemistry(skimage_data: Path) -> np.ndarray:
    img = cv2.imread(str(skimage_data / "ihc.png"))
    return cv2.resize(img, (400, 400), interpolation=cv2.INTER_AREA)


def grey(skimage_data: Path, name: str) -> np.ndarray:
    img = cv2.imread(str(skimage_data / name), cv2.IMREAD_GRAYSCALE)
    return cv2.resize(img, (400, 400), interpolation=cv2.INTER_AREA)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skimage-data", type=Path, required=True, help="the skimage/data folder of an unpacked scikit-image wheel")
    args = ap.parse_args()
    out = {
        "porcine_opencas.jpg": porcine_opencas(),
        "hamlyn_heart.jpg": hamlyn_heart(),
        "retina.jpg": retina(args.skimage_data),
        "ihc.jpg": immunohistochemistry(args.skimage_data),
        "grass.jpg": grey(args.skimage_data, "grass.png"),
        "gravel.jpg": grey(args.skimage_data, "gravel.png"),
    }
    for name, img in out.items():
        cv2.imwrite(str(HERE / name), img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        print(f"{name}: {img.shape[1]}x{img.shape[0]}, {(HERE / name).stat().st_size // 1024} KB")


if __name__ == "__main__":
    main()
