"""The operator's dissection line followed from frame to frame (line: operator): a small shift is
tracked, a jump beyond track_max_jump_px or a lost track is refused (the operator marks again),
never guessed. Real OpenCV optical flow on a textured image and its shifted copies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spm_builtins.subtasks.blunt_dissection.operator_line import track_line

LINE = ([219.0, 241.0], [420.0, 238.0])


def texture(seed: int = 3) -> np.ndarray:
    """A 640x480 BGR image with blob texture everywhere (tissue-like for the tracker)."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (480, 640)).astype(np.float32)
    grey = cv2.GaussianBlur(noise, (0, 0), 3.0)
    grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    return cv2.warpAffine(image, np.float32([[1, 0, dx], [0, 1, dy]]), (image.shape[1], image.shape[0]), borderMode=cv2.BORDER_REFLECT)


def test_a_small_shift_is_followed():
    img = texture()
    line, problem = track_line(img, shifted(img, 6.0, -4.0), LINE, max_jump_px=25)
    assert problem is None
    assert line[0] == pytest.approx([225.0, 237.0], abs=0.5) and line[1] == pytest.approx([426.0, 234.0], abs=0.5)


def test_a_jump_beyond_the_limit_is_refused_not_guessed():
    img = texture()
    line, problem = track_line(img, shifted(img, 12.0, 0.0), LINE, max_jump_px=8)
    assert line is None and "jumped 12 px" in problem and "track_max_jump_px 8" in problem


def test_a_lost_track_is_refused():
    img = texture()
    other = texture(seed=99)  # the tissue under the line is not there any more
    line, problem = track_line(img, other, LINE, max_jump_px=25)
    assert line is None and ("lost" in problem or "could not be followed" in problem or "jumped" in problem)
