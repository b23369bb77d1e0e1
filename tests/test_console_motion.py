"""Scene motion (``setup.scene.phantom.motion``) and the operator's line following it.

The phantom shifts and turns between captures under a still camera; the real renderer draws it, the
real tracker (optical flow) follows the line's ends, and a run with ``line: operator`` tracks a
drift and asks the operator again after a jump too large to track. The operator is an in-process
:class:`~spm.console.operator.Operator` whose marks a record listener gives the moment they are
asked (deterministic: no browser, no timing), at the line's true position in the frame shown."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import confirmed_on_the_console, events, run_spm
from test_console import GRASP, small_workflow

from spm.console.operator import Operator
from spm.plan.validate import validate_file
from spm.run.engine import Engine
from spm_builtins.backends.phantom import Phantom, PhantomParams, StereoRigParams, render
from spm_builtins.backends.phantom.params import PhantomMotion
from spm_builtins.subtasks.blunt_dissection.operator_line import track_line

RIG = StereoRigParams()
"""640 x 480, f = 1200 px, 50 mm baseline: the operator workflow's rig."""


def line_px(phantom: Phantom, inset: float = 0.05) -> list[list[float]]:
    """Where the phantom's dissection line (``inset`` of its length in from each end) is seen in
    the left image now (pixels), from its true pose: what an operator would click."""
    length = phantom.segment.length_mm
    uv = phantom.segment.point(np.array([inset * length, (1 - inset) * length]))
    xyz = phantom.pose.to_camera(np.column_stack([uv, np.zeros(2)]))
    w, h = RIG.image_size_px
    cx, cy = (w - 1) / 2, (h - 1) / 2
    return [[float(cx + RIG.focal_px * x / z), float(cy + RIG.focal_px * y / z)] for x, y, z in xyz]


def test_the_phantom_moves_between_captures_as_its_motion_says():
    motion = PhantomMotion(shift_mm=[2.0, -1.0, 0.0], turn_deg=1.5, from_capture=2, until_capture=3)
    phantom = Phantom(PhantomParams(motion=motion))
    origins, lines = [], []
    for _ in range(5):
        phantom.before_capture()
        origins.append(phantom.pose.origin_mm.copy())
        lines.append(line_px(phantom))
    assert phantom.moves == 2, "it moves before captures 2 and 3 only"
    assert np.allclose(origins[0], [0, 0, 350]) and np.allclose(origins[1], [2, -1, 350]) and np.allclose(origins[2], [4, -2, 350])
    assert np.allclose(origins[4], origins[2])
    turned = np.degrees(np.arctan2(*(np.subtract(lines[2][1], lines[2][0])[::-1])))
    assert turned == pytest.approx(3.0, abs=0.05), "two turns of 1.5 deg, clockwise in the image"


def test_a_drift_is_followed_by_the_tracker_and_a_jump_is_refused():
    """The real renderer and the real tracker: 1 mm and 1 deg between frames is followed to the
    line's true position; a 20 mm jump (about 69 px) is refused, never guessed."""
    phantom = Phantom(PhantomParams(motion=PhantomMotion(shift_mm=[1.0, 0.5, 0.0], turn_deg=1.0)))
    rng = np.random.default_rng(0)
    phantom.before_capture()
    before, line = render(phantom, RIG, rng).left, line_px(phantom)
    phantom.before_capture()
    after, truth = render(phantom, RIG, rng).left, line_px(phantom)
    tracked, problem = track_line(before, after, (line[0], line[1]), max_jump_px=25)
    assert problem is None
    assert np.abs(np.subtract(tracked, truth)).max() < 1.0, (tracked, truth)
    assert np.abs(np.subtract(line, truth)).max() > 3.0, "the drift is more than the tracker's error"
    phantom.move([20.0, 0.0, 0.0])
    jumped = render(phantom, RIG, rng).left
    lost, why = track_line(after, jumped, tracked, max_jump_px=25)
    assert lost is None and why is not None


def _operator_run(tmp_path, motion: str, workflow_path=None):
    """The small operator workflow (test_console) with ``motion`` (YAML flow mapping) on the
    phantom, run in this process with an operator who marks the grasp and every line asked for
    where the line truly is in the frame shown."""
    path = workflow_path or small_workflow(tmp_path)
    text = path.read_text()
    text = text.replace("      seed: 7\n", f"      seed: 7\n      motion: {motion}\n", 1)
    assert f"motion: {motion}" in text
    path.write_text(text)
    operator = Operator()
    engine = Engine(validate_file(path), tmp_path / "run", seed=1, operator=operator)
    asked: list[dict] = []

    def answer(event: dict) -> None:
        if event["type"] != "operator_request":
            return
        points = [list(GRASP)] if event["kind"] == "grasp_point" else line_px(engine.backend.phantom)
        asked.append({**event, "answer": points})
        assert operator.command("mark", "page-test", request=event["request"], points=points) is None

    engine.listeners.append(answer)
    engine.hand_overs = confirmed_on_the_console(operator)
    return engine.run(), events(tmp_path / "run"), asked


def test_a_drifting_scene_is_tracked_and_the_run_succeeds(tmp_path):
    result, evs, asked = _operator_run(tmp_path, "{shift_mm: [0.8, 0.4, 0], turn_deg: 0.5, from_capture: 3}")
    assert result.status == "succeeded", result.reason
    assert [a["kind"] for a in asked] == ["grasp_point", "line"], "the line is marked once: the drift is followed"
    tracked = [e for e in evs if e["type"] == "line_tracked"]
    assert len(tracked) >= 1 and not any(e["type"] == "line_lost" for e in evs)
    shift = np.subtract(tracked[-1]["pixels"][0], asked[1]["answer"][0])
    assert np.linalg.norm(shift) > 2.0 * len(tracked), "the line moved with the scene on the page and in the record"


def test_a_jump_too_large_to_track_asks_the_operator_again_and_the_run_goes_on(tmp_path):
    result, evs, asked = _operator_run(tmp_path, "{shift_mm: [20, 0, 0], from_capture: 3, until_capture: 3}")
    assert result.status == "succeeded", result.reason
    assert [a["kind"] for a in asked] == ["grasp_point", "line", "line"]
    lost = next(e for e in evs if e["type"] == "line_lost")
    assert "jumped" in lost["reason"] or "lost" in lost["reason"] or "followed" in lost["reason"]
    again = asked[2]
    assert "mark the line again" in again["problem"] and again["seq"] > lost["seq"]
    assert again["answer"][0][0] - asked[1]["answer"][0][0] == pytest.approx(1200 * 20 / 350, abs=1.0), "the new mark is where the line jumped to"
    marks = [e for e in evs if e["type"] == "operator_mark" and e["kind"] == "line"]
    assert len(marks) == 2 and marks[1]["pixels"] == again["answer"]
    states = [e.get("state") for e in evs if e["type"] == "state" and e.get("subtask") == "dissect_calot_triangle"]
    assert states.count("await_line") >= 2
    after = [e for e in evs if e["type"] == "perception" and e["seq"] > marks[1]["seq"]]
    assert after and after[0]["status"] == "ok", "perception reads the profile along the new mark"


def test_motion_is_validated_with_its_location(tmp_path):
    path = small_workflow(tmp_path)
    text = path.read_text().replace("      seed: 7\n", "      seed: 7\n      motion: {shift_mm: [1, 0], turn_deg: 400}\n", 1)
    path.write_text(text)
    res = run_spm("validate", path)
    assert res.code == 2 and "Traceback" not in res.err
    assert "setup.scene.phantom.motion.shift_mm" in res.err and "turn_deg" in res.err, res.err
    text = path.read_text().replace("motion: {shift_mm: [1, 0], turn_deg: 400}", "motion: {from_capture: 5, until_capture: 3}")
    path.write_text(text)
    res = run_spm("validate", path)
    assert res.code == 2 and "until_capture 3 is before from_capture 5" in res.err, res.err

