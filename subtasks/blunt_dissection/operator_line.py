"""The dissection line marked by the operator on the console (``line: operator``), and followed
from frame to frame.

The subtask asks for the line on a frame captured with the dissector out of view; the operator
clicks its two ends on the page and confirms. A mark the line checks refuse (an end outside the
image, a band that leaves it, no stereo depth there) is refused on the page with the reason and
can be given again. Between iterations the two ends are tracked from the previous left image to
the new one (pyramidal Lucas-Kanade optical flow, checked forwards and backwards); a track that is
lost or jumps farther than ``track_max_jump_px`` is never guessed: the operator marks the line again.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from spm.subtask import Refusal
from spm_builtins.subtasks.blunt_dissection.params import DissectionLine, line_problems

Line = tuple[list[float], list[float]]
"""(start_px, end_px) in the left image."""

LK_WINDOW_PX = 31
LK_LEVELS = 3
FORWARD_BACKWARD_MAX_PX = 1.5
"""An end tracked to the new frame and back must land within this of where it started, else the
track is lost (occluded, textureless or torn tissue)."""


class OperatorLine:
    """The line's marks of one ``blunt_dissection`` run: requests to the operator and tracking."""

    def __init__(self, ctx, params):
        if ctx.operator is None:
            raise Refusal("line: operator: the operator marks the line on the console, and this run has none (spm run --console)")
        self.ctx, self.p = ctx, params
        self.request = None
        self.marks = 0

    def ask(self, frame, problem: str | None = None) -> None:
        """Ask the operator to mark the line on ``frame``'s left image (every arm holds meanwhile)."""
        self.marks += 1
        path = self.ctx.save_image(f"mark_{self.marks:02d}_left.png", frame.left)
        h, w = frame.left.shape[:2]
        for arm in self.ctx.arms.values():
            arm.arm.hold()
        self.request = self.ctx.operator.request_mark(self.ctx.spec.id, "line", path, (w, h), self.p.camera, problem)
        self.ctx.record("operator_request", kind="line", request=self.request.id, frame=path, problem=problem)

    def answer(self) -> Line | None:
        """The operator's confirmed line, checked; None while it is awaited (one slice of waiting)
        or refused (the operator is asked again, with the reason)."""
        points = self.ctx.operator.answered(self.request)
        if points is None:
            self.ctx.wait_for_operator()
            return None
        request = self.request
        problems = self._problems(points)
        if problems:
            reason = "; ".join(problems)
            self.ctx.record("operator_mark_refused", kind="line", request=request.id, who=request.who, pixels=points, reason=reason)
            self.request = self.ctx.operator.request_mark(request.subtask, "line", request.frame, request.image_size_px, request.camera, f"the line was refused: {reason}; mark it again")
            return None
        self.ctx.record("operator_mark", kind="line", request=request.id, who=request.who, when=request.answered_wall, frame=request.frame, pixels=points)
        return points[0], points[1]

    def _problems(self, points: list[list[float]]) -> list[str]:
        try:
            line = DissectionLine(start_px=points[0], end_px=points[1])
        except ValueError as exc:
            return [str(exc).splitlines()[-1]]
        camera = self.ctx.cameras_config.get(self.p.camera)
        if camera is None:
            return []
        return [message for _field, message in line_problems(self.p.model_copy(update={"line": line}), self.p.camera, camera)]


def track_line(previous: np.ndarray, current: np.ndarray, line: Line, max_jump_px: float) -> tuple[Line | None, str | None]:
    """``line``'s ends followed from the left image ``previous`` to ``current`` (BGR or grey):
    ``(line, None)``, or ``(None, why)`` when a track is lost or jumps more than ``max_jump_px``."""
    grey = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img for img in (previous, current)]
    ends = np.array(line, np.float32).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)
    lk: dict[str, Any] = {"winSize": (LK_WINDOW_PX, LK_WINDOW_PX), "maxLevel": LK_LEVELS, "criteria": criteria}
    moved, found, _ = cv2.calcOpticalFlowPyrLK(grey[0], grey[1], ends, None, **lk)
    back, found_back, _ = cv2.calcOpticalFlowPyrLK(grey[1], grey[0], moved, None, **lk)
    names = ("start", "end")
    for i, name in enumerate(names):
        if not (found[i][0] and found_back[i][0]):
            return None, f"the line's {name} was lost from one frame to the next"
        drift = float(np.linalg.norm(back[i, 0] - ends[i, 0]))
        if drift > FORWARD_BACKWARD_MAX_PX:
            return None, f"the line's {name} could not be followed reliably (tracked back {drift:.1f} px off)"
        jump = float(np.linalg.norm(moved[i, 0] - ends[i, 0]))
        if jump > max_jump_px:
            return None, f"the line's {name} jumped {jump:.0f} px between frames (track_max_jump_px {max_jump_px:g})"
    h, w = grey[1].shape[:2]
    new = [[round(float(u), 2), round(float(v), 2)] for u, v in moved[:, 0]]
    if not all(0 <= u <= w - 1 and 0 <= v <= h - 1 for u, v in new):
        return None, "the line left the image"
    return (new[0], new[1]), None
