"""Sweep functions of the simulated phantom scene (a built-in plugin, ``spm_register_sweep_functions``;
beside :mod:`spm_builtins.backends.phantom`, not in it, so that loading the plugins imports no OpenCV):

- ``line_clicks`` (derive): where the surgeon would click for this sample's phantom — the true
  line's ends projected into the left image of the camera, plus the sampled click noise, rounded
  to whole pixels — set as a blunt-dissection subtask's ``line``;
- ``phantom_truth`` (measure): every dissection an arm made, against the phantom's ground truth
  (in-plane distance from the true line segment, mm), and the true exposure of the duct at the
  end, on a backend that simulates the phantom (the dry run, PyBullet).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field

from spm.hookspecs import hookimpl
from spm.model.workflow import StrictModel
from spm.sweep.functions import SweepFunction, SweepMeasure


class LineClicksParams(StrictModel):
    subtask: str
    """The blunt-dissection subtask whose ``params.line`` is set."""
    noise_px: list[list[float]] = [[0.0, 0.0], [0.0, 0.0]]
    """[[du, dv] of the start, [du, dv] of the end] added to the true ends (px): usually ``$click_noise_px``."""


def true_line_px(phantom_params: dict, camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """The true line's end points (px) in the left image of the phantom as the run first sees it."""
    from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render

    phantom = Phantom(PhantomParams.model_validate(phantom_params))
    rig = StereoRigParams(image_size_px=list(camera.get("image_size_px", [640, 480])), focal_px=camera.get("focal_px", 800.0), baseline_mm=camera.get("baseline_mm", 5.0))
    frame = render(phantom, rig)
    return frame.line_px[0], frame.line_px[-1]


class LineClicks(SweepFunction):
    """The surgeon's clicks for the sample's phantom: true line ends + noise (px), whole pixels."""

    name = "line_clicks"
    summary = "set a subtask's line.start_px/end_px to the phantom's true line ends in the left image plus noise"
    Params = LineClicksParams

    def derive(self, doc: dict, params: LineClicksParams) -> dict[str, Any]:
        from spm.sweep.variant import get_path

        phantom = get_path(doc, "setup.scene.phantom")
        sub_params = get_path(doc, f"subtasks.{params.subtask}.params") if _has(doc, f"subtasks.{params.subtask}.params") else {}
        camera_name = sub_params.get("camera", "stereo") if isinstance(sub_params, dict) else "stereo"
        camera = get_path(doc, f"setup.cameras.{camera_name}")
        start, end = true_line_px(phantom, camera)
        noise = np.asarray(params.noise_px, float).reshape(2, 2)
        clicks = {"start_px": np.round(start + noise[0]).tolist(), "end_px": np.round(end + noise[1]).tolist()}
        return {f"subtasks.{params.subtask}.params.line": clicks}


def _has(doc: dict, path: str) -> bool:
    from spm.sweep.variant import PathError, get_path

    try:
        get_path(doc, path)
    except PathError:
        return False
    return True


class PhantomTruthParams(StrictModel):
    arm: str = "psm1"
    """The dissecting arm: its jaw openings are the dissections measured."""
    duct_depth_mm: float = Field(default=5.0, gt=0)
    """The duct is exposed where the true groove is at least this deep."""
    exposed_fraction: float = Field(default=0.85, gt=0, le=1)
    """... along at least this share of the line."""


class _Probe:
    """Listener: the true line points when each of the arm's jaw openings is commanded, and the
    last perceived exposure."""

    def __init__(self, engine, arm: str):
        self.engine = engine
        self.arm = arm
        self.before: dict[int, np.ndarray] = {}
        self.perceived: float | None = None

    def __call__(self, event: dict) -> None:
        backend = self.engine.backend
        if event["type"] == "perception" and event.get("status") == "ok" and event.get("exposure_fraction") is not None:
            self.perceived = event["exposure_fraction"]
        if backend is None or getattr(backend, "phantom", None) is None:
            return
        if event["type"] == "command" and event.get("arm") == self.arm and event.get("command") == "jaw.move_jp":
            self.before[len(backend.dissections)] = backend.phantom.line_points()[1]


class PhantomTruth(SweepMeasure):
    """Dissection errors against the phantom's ground truth. Columns: ``dissections`` (count),
    ``line_mm`` (each dissection's in-plane distance from the true line segment, mm: a list),
    ``line_mm_max``, ``line_mm_mean``, ``d3_mm_max`` (3-D distance to the groove bottom as it was
    at the jaw opening, worst), ``true_exposure`` (fraction of the line at least
    ``duct_depth_mm`` deep at the end), ``duct_exposed``, ``perceived_exposure`` (the last
    perception's)."""

    name = "phantom_truth"
    summary = "each dissection's distance from the phantom's true line, and the duct's true exposure at the end"
    Params = PhantomTruthParams

    def start(self, engine, params: PhantomTruthParams):
        return _Probe(engine, params.arm)

    def finish(self, state: _Probe, engine, result, params: PhantomTruthParams) -> dict[str, Any]:
        backend = engine.backend
        phantom = getattr(backend, "phantom", None)
        if phantom is None:
            return {
                "dissections": None, "line_mm": None, "line_mm_max": None, "line_mm_mean": None, "d3_mm_max": None, "true_exposure": None, "duct_exposed": None,
                "perceived_exposure": state.perceived,
            }
        length = phantom.line_length_mm
        line, d3 = [], []
        for i, d in enumerate(getattr(backend, "dissections", [])):
            if d["arm"] != params.arm:
                continue
            tip = np.asarray(d["tip_camera_mm"], float)
            s, offset = phantom.line_position(tip)
            beyond = max(0.0, -s, s - length)
            line.append(round(math.hypot(offset, beyond), 4))
            at_time = state.before.get(i)
            if at_time is not None:
                d3.append(float(np.min(np.linalg.norm(at_time - tip, axis=1))))
        exposure = float(phantom.exposure_fraction(params.duct_depth_mm))
        return {
            "dissections": len(line),
            "line_mm": line,
            "line_mm_max": max(line) if line else None,
            "line_mm_mean": round(float(np.mean(line)), 4) if line else None,
            "d3_mm_max": round(max(d3), 4) if d3 else None,
            "true_exposure": round(exposure, 4),
            "duct_exposed": exposure >= params.exposed_fraction,
            "perceived_exposure": state.perceived,
        }


@hookimpl
def spm_register_sweep_functions(register):
    register(LineClicks())
    register(PhantomTruth())
