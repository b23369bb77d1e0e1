"""Scene motion on the PyBullet backend (``setup.scene.phantom.motion``): the physical phantom (its
bottom layer, its connective elements and fibres, the flap) moves rigidly between captures under a
still camera and still arms, as the dry run defines the motion.

Real PyBullet, real TinyRenderer frames: the groove is seen shifted by the pixels the pinhole model
predicts, the ground truth (the true line, the groove depths) moves with it, no fibre is stretched
by the move, a grasped flap stays in the jaws while the tissue moves under it, and a short blunt
dissection with ``line: operator`` follows the drifting line (tracked, never re-asked)."""

from __future__ import annotations

import copy
import json
import math

import cv2
import numpy as np
import pytest
from conftest import confirmed_on_the_console
from pybullet_support import dissection, enabled, make_backend, to_base, workflow_doc, write_workflow  # skips without PyBullet

from spm.geometry import Pose
from spm_builtins.backends.pybullet.placement import Placement

F_PX, CX, CY, DISTANCE_MM = 1200.0, 319.5, 239.5, 350.0
"""The workflow's rig (640 x 480, f = 1200 px) and phantom distance."""


def _phantom_doc(**motion) -> dict:
    doc = copy.deepcopy(workflow_doc()["setup"]["scene"]["phantom"])
    doc["motion"] = motion
    return doc


def _project(xyz_mm: np.ndarray) -> np.ndarray:
    """(N, 3) left-camera points (mm) -> (N, 2) pixels of the rectified pinhole model."""
    xyz = np.asarray(xyz_mm, float)
    return np.column_stack([CX + F_PX * xyz[:, 0] / xyz[:, 2], CY + F_PX * xyz[:, 1] / xyz[:, 2]])


def _groove_pixels(depth_mm: np.ndarray, deeper_than_mm: float = 1.0) -> np.ndarray:
    """(N, 2) pixels (x, y) of the left depth buffer at least ``deeper_than_mm`` behind the phantom's
    flat surface (its median depth): the open groove as rendered."""
    surface = float(np.nanmedian(depth_mm))
    ys, xs = np.nonzero(np.nan_to_num(depth_mm, nan=0.0) > surface + deeper_than_mm)
    return np.column_stack([xs, ys]).astype(float)


def _line_angle_deg(points: np.ndarray) -> float:
    """Direction (deg, image x towards y: clockwise on the screen) of the principal axis of ``points``."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    dx, dy = vt[0] if vt[0][0] >= 0 else -vt[0]
    return math.degrees(math.atan2(dy, dx))


def test_the_rendered_groove_and_the_truth_move_by_the_pinhole_prediction():
    shift = np.array([3.0, 2.0, 0.0])
    be = enabled(make_backend(scene={"phantom": _phantom_doc(shift_mm=shift.tolist(), from_capture=2, until_capture=2)}))
    try:
        cam = be.cameras["stereo"]
        first = cam.get_stereo(1.0)
        line_before = be.tissue.line_points()[1]
        second = cam.get_stereo(1.0)
        line_after = be.tissue.line_points()[1]
        third = cam.get_stereo(1.0)
        expected_px = F_PX * shift[:2] / DISTANCE_MM  # (10.29, 6.86) px at 350 mm
        grey = [cv2.cvtColor(f.left, cv2.COLOR_BGR2GRAY).astype(np.float32) for f in (first, second, third)]
        window = (slice(140, 340), slice(170, 470))  # the groove and the tissue around it, away from the phantom's outline
        (dx, dy), _ = cv2.phaseCorrelate(grey[0][window], grey[1][window])
        assert (dx, dy) == pytest.approx(tuple(expected_px), abs=0.35), "the left image did not move by f * shift / z"
        (dx_right, dy_right), _ = cv2.phaseCorrelate(*(cv2.cvtColor(f.right, cv2.COLOR_BGR2GRAY).astype(np.float32)[window] for f in (first, second)))
        assert (dx_right, dy_right) == pytest.approx(tuple(expected_px), abs=0.35), "the right view moved otherwise"
        (still_x, still_y), _ = cv2.phaseCorrelate(grey[1][window], grey[2][window])
        assert abs(still_x) < 0.2 and abs(still_y) < 0.2, "it moved after until_capture"
        # the groove in the depth buffer moved by the same pixels
        g0, g1 = _groove_pixels(first.meta["depth_mm"]), _groove_pixels(second.meta["depth_mm"])
        assert len(g0) > 500 and len(g1) > 500
        assert g1.mean(axis=0) - g0.mean(axis=0) == pytest.approx(tuple(expected_px), abs=0.5)
        # the truth: the true line moved by the shift, it projects on the rendered groove, and the
        # rendered depth there is the true bottom's
        assert np.allclose(line_after - line_before, shift, atol=1e-9)
        px = np.round(_project(line_after)).astype(int)
        rendered_z = second.meta["depth_mm"][px[:, 1], px[:, 0]]
        assert np.nanmax(np.abs(rendered_z - line_after[:, 2])) < 0.6, "the true line is not on the rendered groove's bottom"
        assert np.allclose(be.phantom.pose.origin_mm, [3.0, 2.0, DISTANCE_MM]) and be.phantom.moves == 1
        assert be.scene_depth_mm("stereo") == pytest.approx(DISTANCE_MM, abs=1e-9), "a shift in x, y keeps the nearest depth"
        assert np.allclose(be.top_layer.grasp_point_world - be.tissue.placement.translation_mm, be.top_layer.grasp_point_tissue)
    finally:
        be.stop()


def test_a_turn_turns_the_groove_in_the_image_about_the_phantom_centre():
    be = enabled(make_backend(scene={"phantom": _phantom_doc(shift_mm=[0.0, 0.0, 0.0], turn_deg=6.0, from_capture=2)}))
    try:
        cam = be.cameras["stereo"]
        frames = [cam.get_stereo(1.0) for _ in range(3)]  # turned 0, 6 and 12 deg
        angles = [_line_angle_deg(_groove_pixels(f.meta["depth_mm"])) for f in frames]
        assert angles == pytest.approx([0.0, 6.0, 12.0], abs=0.3), angles
        # the true line: the dry run's phantom line (turned about the centre), at the groove's true depth
        s, line = be.tissue.line_points()
        uv = be.phantom.segment.point(s)
        expected = be.phantom.pose.to_camera(np.column_stack([uv, be.tissue.depth_at(s)]))
        assert np.allclose(line, expected, atol=1e-9)
        centre = be.tissue.placement.to_world(be.tissue.geometry.pose.origin_mm)
        assert np.allclose(centre, [0.0, 0.0, DISTANCE_MM], atol=1e-9), "the turn is about the phantom's centre"
    finally:
        be.stop()


def test_live_elements_move_with_their_fibres_unstretched():
    """A tip over the groove makes its bins live (dynamic bodies on breakable fibres); the scene then
    turns and shifts: the live elements move with the bottom layer, no fibre breaks, and the
    reach test follows the tissue (the bins near the tip are those it is over now)."""
    be = enabled(make_backend(scene={"phantom": _phantom_doc(shift_mm=[1.5, -1.0, 0.5], turn_deg=2.0, from_capture=2)}))
    try:
        tissue, arm = be.tissue, be.arms["psm1"]
        above = be.phantom.pose.to_camera(np.array([0.0, 0.0, 1.5]))  # 0.5 mm above the connective layer's top on the line's middle
        arm.move_cp(Pose.from_position(to_base(be, "psm1", above)), 0.02).wait(20)
        be.world.sleep(0.1)
        assert tissue.live, "no element is live: the test would pass whatever the move did"
        cam = be.cameras["stereo"]
        cam.get_stereo(1.0)
        for _ in range(3):
            cam.get_stereo(1.0)
        be.world.sleep(0.5)
        c = be.world.client
        keys = list(tissue.live)
        positions = np.array([c.getBasePositionAndOrientation(tissue.live[k].body)[0] for k in keys])
        # where each element's rest place is now, from the phantom's pose alone (the dry run's motion)
        now = Placement.between(tissue.geometry.pose, be.phantom.pose)
        anchors = now.to_world(np.array([tissue.live[k].anchor_mm for k in keys]))
        assert np.linalg.norm(now.translation_mm) > 1.0
        assert np.abs(positions - anchors).max() < 0.3, "a live element was left behind by the move"
        base_position, _ = c.getBasePositionAndOrientation(tissue.base)
        assert np.allclose(base_position, now.translation_mm, atol=1e-6), "the bottom layer did not move"
        assert tissue.breaks == [], "the move stretched a fibre"
        assert be.phantom.moves == 3
        s_tip = tissue.to_line(arm.body.tip_world_mm())[0]
        assert all(abs(tissue.geometry.s_centres[i] - s_tip) <= 5.5 + 1e-9 for i in tissue.live_bins())
    finally:
        be.stop()


def test_a_grasped_flap_stays_in_the_jaws_while_the_tissue_moves_under_it():
    be = enabled(make_backend(scene={"phantom": _phantom_doc(shift_mm=[0.0, 2.0, 0.0], from_capture=2, until_capture=3)}))
    try:
        top, arm = be.top_layer, be.arms["psm2"]
        point = to_base(be, "psm2", top.grasp_point_world)
        arm.jaw.move_jp(math.radians(45), math.radians(90)).wait(5)
        arm.move_cp(Pose.from_position(point), 0.02).wait(20)
        arm.jaw.move_jp(0.0, math.radians(90)).wait(5)
        be.world.sleep(0.5)
        assert top.grasp is not None
        held_before, rest_before = top.held_point(), top.rest_world
        cam = be.cameras["stereo"]
        for _ in range(3):
            cam.get_stereo(1.0)
        be.world.sleep(1.0)
        assert top.grasp is not None and arm.jaw.holding_lost() is None, "the flap left the jaws"
        assert np.linalg.norm(top.held_point() - arm.body.tip_world_mm()) < 1.0
        assert np.linalg.norm(top.held_point() - held_before) < 1.0, "the held flap was moved out of the still jaws"
        assert np.allclose(top.rest_world - rest_before, [0.0, 4.0, 0.0], atol=1e-9), "the flap's rest place moved with the tissue"
        moved = [e for e in top.events if e["event"] == "tissue_moved_under_grasp"]
        assert len(moved) == 2 and moved[-1]["displacement_after_mm"] > moved[0]["displacement_before_mm"] + 3.0
        assert top.tension_n() == pytest.approx(be.options.tissue.tension_n, rel=0.1), "4 mm from its rest place: the full pull"
    finally:
        be.stop()


SHORT_LINE_MM = 12.0
"""Half length of the short line dissected (as tests/test_pybullet_scenario.py: a short run)."""


def _operator_line_px(phantom, inset: float = 0.05) -> list[list[float]]:
    """Where the phantom's line (``inset`` of its length in from each end, on the surface) is seen in
    the left image now: what an operator clicks on the frame shown."""
    length = phantom.segment.length_mm
    uv = phantom.segment.point(np.array([inset * length, (1 - inset) * length]))
    return _project(phantom.pose.to_camera(np.column_stack([uv, np.zeros(2)]))).tolist()


def test_a_drifting_physical_phantom_is_dissected_with_the_operator_line_tracked(tmp_path):
    """A short closed-loop dissection (``line: operator``) while the tissue, held by the retractor,
    drifts 0.6 mm right and 0.3 mm down per capture (about 2.3 px) from the second capture on: the
    line is marked once and tracked every iteration, the breaks follow the moved groove, and the
    tissue opens until exposed."""
    from spm.console.operator import Operator
    from spm.plan.validate import validate_file
    from spm.run.engine import Engine

    shift = np.array([0.6, 0.3, 0.0])

    def edit(doc):
        phantom = doc["setup"]["scene"]["phantom"]
        phantom["line"] = {"start_mm": [-SHORT_LINE_MM, 0], "end_mm": [SHORT_LINE_MM, 0]}
        phantom["motion"] = {"shift_mm": shift.tolist(), "from_capture": 2}
        dissection(doc)["params"]["line"] = "operator"
        doc["setup"]["backends"]["pybullet"] = {}

    path = write_workflow(tmp_path, edit)
    operator = Operator()
    engine = Engine(validate_file(path, backend="pybullet"), tmp_path / "run", seed=3, operator=operator)
    asked: list[dict] = []

    def answer(event: dict) -> None:
        if event["type"] != "operator_request":
            return
        assert event["kind"] == "line", event
        points = _operator_line_px(engine.backend.phantom)
        asked.append({**event, "answer": points})
        assert operator.command("mark", "page-test", request=event["request"], points=points) is None

    engine.listeners.append(answer)
    engine.hand_overs = confirmed_on_the_console(operator)
    result = engine.run()
    backend = engine.backend
    evs = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    sub = next(r for r in result.results if r.id == "dissect_calot_triangle")
    assert result.status == "succeeded" and sub.status == "succeeded", (result.reason, sub.reason)
    assert len(asked) == 1, "the drift is followed: the line is marked once"
    tracked = [e for e in evs if e["type"] == "line_tracked"]
    assert len(tracked) >= 2 and not any(e["type"] == "line_lost" for e in evs)
    # the tracked line is where the line truly is in the last frame (the phantom moved since the mark)
    moves = backend.phantom.moves
    assert moves >= len(tracked)
    drift_px = F_PX * shift[:2] / DISTANCE_MM * moves
    truth = np.array(_operator_line_px(backend.phantom))
    assert np.linalg.norm(truth[0] - np.asarray(asked[0]["answer"][0])) == pytest.approx(np.linalg.norm(drift_px), abs=0.5)
    assert np.abs(np.asarray(tracked[-1]["pixels"]) - truth).max() < 2.0, (tracked[-1]["pixels"], truth)
    # the tissue really opened along the moved line, by psm1, and the retractor held throughout
    assert backend.tissue.exposure_fraction(5.0) >= 0.8, "perception said exposed but the tissue is not open"
    assert backend.tissue.breaks and {b["arm"] for b in backend.tissue.breaks} == {"psm1"}
    grasp_events = [e["event"] for e in backend.top_layer.events]
    assert "tissue_moved_under_grasp" in grasp_events and "slipped" not in grasp_events, grasp_events
    assert grasp_events[0] == "grasped" and grasp_events[-1] in ("tissue_moved_under_grasp", "released"), grasp_events
