"""Images into the page: data URIs (small PNGs as they are, camera images as JPEG) from files of the record folder (never outside it), and the
subset of a large run whose images are embedded."""

from __future__ import annotations

import base64
from pathlib import Path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SMALL_PNG_BYTES = 60_000
"""PNGs up to this size (plots, drawings) embed as they are; larger images are re-encoded as JPEG."""
MAX_EMBEDDED_GROUPS = 40
"""Above this many iterations with images, images are embedded for a subset only."""


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def image_uri(run_dir: Path, rel: object) -> tuple[str | None, str | None]:
    """(data URI, None) for the record's image at ``rel``, or (None, why it cannot be shown)."""
    if not isinstance(rel, str) or not rel:
        return None, f"not a path: {rel!r}"
    root = Path(run_dir).resolve()
    path = (root / rel).resolve()
    if not path.is_relative_to(root):
        return None, f"{rel}: outside the record folder, not embedded"
    if not path.is_file():
        return None, f"{rel}: no such image in the record"
    try:
        data = path.read_bytes()
    except OSError as exc:
        return None, f"{rel}: cannot read: {exc.strerror or exc}"
    if data.startswith(PNG_SIGNATURE) and len(data) <= SMALL_PNG_BYTES:
        return data_uri(data), None
    jpeg = _to_jpeg(data)
    if jpeg is None:
        return None, f"{rel}: not an image OpenCV can read"
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii"), None


def _to_jpeg(data: bytes) -> bytes | None:
    """Camera images and maps embed as JPEG (quality 85): a tenth of the PNG's size."""
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return buf.tobytes() if ok else None


def pick_subset(n: int, limit: int = MAX_EMBEDDED_GROUPS, always: tuple[int, ...] = ()) -> list[int]:
    """Indices in range(n): all if n <= limit, else the first, the last and evenly spaced ones
    (``limit`` in all), plus ``always`` (up to ``limit // 4`` more)."""
    if n <= limit:
        return list(range(n))
    chosen = {round(i * (n - 1) / (limit - 1)) for i in range(limit)}
    chosen.update(i for i in list(always)[: max(limit // 4, 1)] if 0 <= i < n)
    return sorted(chosen)
