"""The PyBullet backend under the engine: perception on PyBullet's rendered images, a short
closed-loop blunt dissection whose tissue really opens, and the three faults the subtask must
survive (a joint limit mid-move, a target outside the workspace, the retractor losing its grasp),
each ending in the safe state with the reason."""

from __future__ import annotations

import json

import numpy as np
from pybullet_support import dissection, enabled, line_px, make_backend, write_workflow  # skips without PyBullet

from spm.plan.validate import validate_file
from spm.run.engine import Engine

SHORT_LINE_MM = 12.0
"""Half length of the short line the closed-loop tests dissect (the workflow's is 30)."""


def _short(doc: dict) -> dict:
    """The workflow with a 24 mm line (drawn where the phantom's line lies in the left image)."""
    doc["setup"]["scene"]["phantom"]["line"] = {"start_mm": [-SHORT_LINE_MM, 0], "end_mm": [SHORT_LINE_MM, 0]}
    dissection(doc)["params"]["line"] = {"start_px": line_px(-SHORT_LINE_MM), "end_px": line_px(SHORT_LINE_MM)}
    return doc


def _run(tmp_path, edit=None, options=None):
    def change(doc):
        _short(doc)
        doc["setup"]["backends"]["pybullet"] = options or {}
        if edit is not None:
            edit(doc)

    path = write_workflow(tmp_path, change)
    wf = validate_file(path, backend="pybullet")
    engine = Engine(wf, tmp_path / "run", seed=3)
    result = engine.run()
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    sub = next(r for r in result.results if r.id == "dissect_calot_triangle")
    return result, sub, events, engine.backend


def test_perception_finds_the_line_on_rendered_images():
    from spm_builtins.subtasks.blunt_dissection.pipeline import BluntDissectionPerceptionParams, DissectionPipeline, disparity_range

    be = enabled(make_backend())
    try:
        frame = be.cameras["stereo"].get_stereo(1.0)
        calib = be.camera_calibration("stereo")
        params = BluntDissectionPerceptionParams()
        lo, num = disparity_range(1200.0, 50.0, 290.0, 420.0)
        params.stereo.disparity = params.stereo.disparity.model_copy(update={"min_disparity": lo, "num_disparities": num})
        located = DissectionPipeline(calib, params).locate(frame.left, frame.right, line_px(-30), line_px(30))
        r = located.result
        assert r.status == "ok", r.reason
        # the profile follows the rendered groove, whose deepest row is 239.5 (its floor is 5 mm,
        # 17 px, wide and only 0.5 mm deeper on the line than at its sides: the profile wanders a little)
        offset = r.profile_px[:, 1] - 239.5
        assert abs(float(np.nanmedian(offset))) < 1.0 and float(np.nanmedian(np.abs(offset))) < 3.0
        # the target against the depth buffer: back-project its pixel at the true depth
        x, y = r.target["px"]
        z = float(frame.meta["depth_mm"][int(round(y)), int(round(x))])
        truth = np.array([(x - 319.5) * z / 1200.0, (y - 239.5) * z / 1200.0, z])
        assert np.linalg.norm(np.asarray(r.target["mm"]) - truth) < 2.0
        # the groove's true depth on the line at the start; stereo reads it within a millimetre
        true_depth = float(np.median(be.tissue.groove_depth_mm()))
        assert abs(float(np.nanmedian(r.groove_depth_mm)) - true_depth) < 1.0
    finally:
        be.stop()


def test_a_short_closed_loop_dissection_opens_the_tissue_until_exposed(tmp_path):
    result, sub, events, backend = _run(tmp_path)
    assert result.status == "succeeded" and result.exit_code == 0, result.reason
    assert sub.iterations >= 2
    assert backend.tissue.exposure_fraction(5.0) >= 0.8, "perception said exposed but the tissue is not open"
    breaks = backend.tissue.breaks
    assert breaks and {b["arm"] for b in breaks} == {"psm1"}
    images = list((tmp_path / "run" / "images").glob("*_overlay.jpg"))
    assert len(images) == sub.iterations + 1
    assert any(e["type"] == "target" and e.get("jaw_direction") for e in events)


def _safe_stopped(events, arm):
    return [e for e in events if e["type"] == "safe_stop" and e["arm"] == arm]


def test_a_joint_limit_reached_mid_move_ends_in_the_safe_state(tmp_path):
    faults = [{"kind": "joint_limit", "arm": "psm1", "joint": "outer_pitch", "at_command": 2}]
    result, sub, events, _ = _run(tmp_path, options={"faults": faults})
    assert sub.status not in ("succeeded", "skipped") and "joint limit reached mid-move" in sub.reason
    assert "outer_pitch" in sub.reason
    assert _safe_stopped(events, "psm1") and _safe_stopped(events, "psm2")
    assert result.exit_code == 1


def test_a_target_outside_the_workspace_is_refused_before_the_arm_moves(tmp_path):
    def narrow(doc):
        doc["setup"]["arms"]["psm1"]["workspace"]["insertion_mm"] = [25, 100]

    result, sub, events, _ = _run(tmp_path, narrow)
    assert sub.status not in ("succeeded", "skipped") and "rejected before motion" in sub.reason
    moves = [e for e in events if e["type"] == "command" and e.get("arm") == "psm1" and e.get("subtask") == "dissect_calot_triangle" and e["command"] == "move_cp"]
    assert moves == [], "psm1 was sent a move towards a target outside its workspace"
    assert _safe_stopped(events, "psm2")


def test_the_retractor_losing_its_grasp_aborts_the_dissection_safely(tmp_path):
    faults = [{"kind": "grip_loss", "arm": "psm2", "at_s": 22.0, "grip_force_n": 0.2}]
    result, sub, events, backend = _run(tmp_path, options={"faults": faults})
    assert sub.status == "aborted", sub.reason
    assert "slipped" in sub.reason and "counter-traction" in sub.reason
    lost = [e for e in events if e["type"] == "grasp_lost"]
    assert lost and lost[0]["arm"] == "psm2"
    assert _safe_stopped(events, "psm1")
    assert backend.top_layer.grasp is None


def test_gui_needs_a_backend_with_a_window(tmp_path):
    from conftest import run_spm

    r = run_spm("run", str(write_workflow(tmp_path)), "--gui", "--out", str(tmp_path / "run"))
    assert r.code == 2 and "--gui: backend 'dry-run' has no window" in r.err
    assert not (tmp_path / "run").exists()
