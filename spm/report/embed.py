"""Images into the page: data URIs (small PNGs as they are, camera images as JPEG) from files of the record folder (never outside it), and the
subset of a large run whose images are embedded."""

from __future__ import annotations

import base64
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spm.report.views import crop_box

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SMALL_PNG_BYTES = 60_000
"""PNGs up to this size (plots, drawings) embed as they are; larger images are re-encoded as JPEG."""
MAX_EMBEDDED_GROUPS = 40
"""Above this many iterations with images, images are embedded for a subset only."""


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


@dataclass(frozen=True)
class Embedded:
    """An image ready for the page."""

    uri: str
    size: tuple[int, int] | None
    """(width, height) of the image in the record, in pixels (None: not decoded)."""
    crop: tuple[int, int, int, int] | None = None
    """``(u0, v0, u1, v1)`` (u1, v1 exclusive) of the part embedded, or None: the whole image."""

    @property
    def width(self) -> int | None:
        """The embedded image's width in pixels."""
        if self.crop is not None:
            return self.crop[2] - self.crop[0]
        return None if self.size is None else self.size[0]


def image_uri(run_dir: Path, rel: object) -> tuple[str | None, str | None]:
    """(data URI, None) for the record's image at ``rel``, or (None, why it cannot be shown)."""
    image, problem = embed_image(run_dir, rel)
    return (None, problem) if image is None else (image.uri, None)


def embed_image(run_dir: Path, rel: object, region: tuple[float, float, float, float] | None = None) -> tuple[Embedded | None, str | None]:
    """The record's image at ``rel`` (a path relative to ``run_dir``, never outside it), cropped
    around ``region`` (pixels, see :func:`spm.report.views.crop_box`) if given; or (None, why not)."""
    data, problem = _read(run_dir, rel)
    if data is None:
        return None, problem
    if region is None and data.startswith(PNG_SIGNATURE) and len(data) <= SMALL_PNG_BYTES:
        return Embedded(data_uri(data), None), None
    img = _decode(data)
    if img is None:
        return None, f"{rel}: not an image OpenCV can read"
    h, w = img.shape[:2]
    box = None if region is None else crop_box(region, w, h)
    if box is not None:
        img = img[box[1] : box[3], box[0] : box[2]]
    return Embedded("data:image/jpeg;base64," + base64.b64encode(_jpeg(img)).decode("ascii"), (w, h), box), None


def _read(run_dir: Path, rel: object) -> tuple[bytes | None, str | None]:
    if not isinstance(rel, str) or not rel:
        return None, f"not a path: {rel!r}"
    root = Path(run_dir).resolve()
    path = (root / rel).resolve()
    if not path.is_relative_to(root):
        return None, f"{rel}: outside the record folder, not embedded"
    if not path.is_file():
        return None, f"{rel}: no such image in the record"
    try:
        return path.read_bytes(), None
    except OSError as exc:
        return None, f"{rel}: cannot read: {exc.strerror or exc}"


def _decode(data: bytes):
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _jpeg(img) -> bytes:
    """Camera images and maps embed as JPEG (quality 85): a tenth of the PNG's size."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok, "encoding an 8-bit BGR image does not fail"
    return buf.tobytes()


def pick_subset(n: int, limit: int = MAX_EMBEDDED_GROUPS, always: tuple[int, ...] = ()) -> list[int]:
    """Indices in range(n): all if n <= limit, else the first, the last and evenly spaced ones
    (``limit`` in all), plus ``always`` (up to ``limit // 4`` more)."""
    if n <= limit:
        return list(range(n))
    chosen = {round(i * (n - 1) / (limit - 1)) for i in range(limit)}
    chosen.update(i for i in list(always)[: max(limit // 4, 1)] if 0 <= i < n)
    return sorted(chosen)
